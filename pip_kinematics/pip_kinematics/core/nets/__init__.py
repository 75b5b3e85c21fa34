"""The kinematics networks: the stack, its input, the estimator and its int8 kernel."""
