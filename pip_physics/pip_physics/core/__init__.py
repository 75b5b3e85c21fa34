"""ROS-free physics core. Never import rclpy or any message package here (test_core_purity)."""
