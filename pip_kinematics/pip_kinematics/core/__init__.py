"""ROS-free algorithm core of pip_kinematics. Never import rclpy or any message package here (test_core_purity)."""
