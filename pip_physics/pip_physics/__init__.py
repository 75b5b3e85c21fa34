"""pip_physics: humanoid model, dual PD controller and QP physics optimizer (PIP ROS 2).

``pip_physics.core`` is ROS-free (numpy/pinocchio/QP solvers); ``pip_physics.ros`` holds the node shell.
"""
