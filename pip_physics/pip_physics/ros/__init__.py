"""ROS 2 node shell of pip_physics."""
