"""ROS 2 node shell of pip_physics."""


import pip_kinematics.ros  # noqa: E402,F401  (one BLAS thread per process, set before numpy loads)
