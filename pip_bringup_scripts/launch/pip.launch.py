"""Launch the three PIP nodes in the /pip namespace (for a full ROS 2 Jazzy install with launch_ros).

    ros2 launch pip_bringup_scripts pip.launch.py [namespace:=pip]

Each node loads its package's config/<node>.yaml. In the venv made by `make setup` (no launch wheels),
use `pip-demo` / `pip-pipeline` instead.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    namespace = LaunchConfiguration("namespace")
    nodes = [("pip_kinematics", "imu_ingest"), ("pip_kinematics", "kinematics"), ("pip_physics", "physics")]
    return LaunchDescription(
        [DeclareLaunchArgument("namespace", default_value="pip", description="namespace of every PIP node")]
        + [
            Node(
                package=package,
                executable=executable,
                name=executable,
                namespace=namespace,
                parameters=[os.path.join(get_package_share_directory(package), "config", f"{executable}.yaml")],
                output="screen",
            )
            for package, executable in nodes
        ]
    )
