"""pip_physics: humanoid model, dual PD controller and QP physics optimizer (PIP ROS 2).

``pip_physics.core`` (numpy/pinocchio/QP solvers) and ``pip_physics.runtime`` (the physics stage) are ROS-free;
``pip_physics.ros`` holds the node shell.
"""
