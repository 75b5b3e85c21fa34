"""The ROS-free physics stage (see pip_kinematics.runtime)."""
