"""Launch the PIP node suite in one namespace (for a FULL ROS 2 Jazzy install with launch_ros).

    ros2 launch pip_bringup_scripts pipeline.launch.py [namespace:=pip] [calibration_file:=~/.pip/imu.yaml]
        [weights:=/path/kinematics.pt] [height_m:=1.75] [mass_kg:=70.0]
        [robot_state_publisher:=true] [rviz:=false]

* ``imu_ingest``, ``kinematics`` and ``physics``, each loading ``share/<package>/config/<node>.yaml`` (the
  commented defaults), then the overrides given as launch arguments (``calibration_file`` for imu_ingest,
  ``weights`` and ``height_m`` for kinematics, ``humanoid.height_m`` / ``humanoid.mass_kg`` for physics). Empty
  ``calibration_file`` / ``weights`` are the nodes' defaults (uncalibrated start / the shipped weights).
* ``robot_state_publisher`` (default on) with ``robot_description`` = the URDF generated from the body model for
  ``height_m`` / ``mass_kg`` (:func:`pip_physics.core.urdf.humanoid_urdf`, same joint names as
  ``/pip/joint_states``): it turns ``joint_states`` into TF below ``pelvis`` (incl. ``l_sole`` / ``r_sole``).
* ``rviz2`` (``rviz:=true``) with ``share/pip_bringup_scripts/rviz/pip.rviz``: RobotModel, TF and the two ground
  reaction wrenches, fixed frame ``pelvis``. The root pose comes as ``nav_msgs/Odometry`` on ``odom`` (no TF
  broadcaster ships here: tf2 is not available as a wheel); broadcast ``odom`` -> ``pelvis`` from it to see the
  body move in the world and set the fixed frame to ``odom``.

Every ``launch`` import is inside :func:`generate_launch_description`, so this file can be imported (and checked)
where launch is not installed; in the project's venv use ``pip-pipeline`` / ``pip-demo`` instead.
"""

import os


def _robot_description(context, namespace):
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from pip_physics.core.humanoid import Humanoid, HumanoidConfig
    from pip_physics.core.urdf import humanoid_urdf

    height = float(LaunchConfiguration("height_m").perform(context))
    mass = float(LaunchConfiguration("mass_kg").perform(context))
    urdf = humanoid_urdf(Humanoid(HumanoidConfig(height_m=height, mass_kg=mass)))
    return [Node(package="robot_state_publisher", executable="robot_state_publisher",
                 name="robot_state_publisher", namespace=namespace, output="screen",
                 parameters=[{"robot_description": urdf}])]


def generate_launch_description():
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.conditions import IfCondition
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node
    from launch_ros.parameter_descriptions import ParameterValue

    namespace = LaunchConfiguration("namespace")
    arg = LaunchConfiguration

    def config(package, executable):
        return os.path.join(get_package_share_directory(package), "config", f"{executable}.yaml")

    args = [
        DeclareLaunchArgument("namespace", default_value="pip", description="namespace of every PIP node"),
        DeclareLaunchArgument("calibration_file", default_value="",
                              description="imu_ingest calibration YAML (loaded at start, written by ~/calibrate)"),
        DeclareLaunchArgument("weights", default_value="", description="kinematics weights (.pt); '' = shipped"),
        DeclareLaunchArgument("height_m", default_value="1.75", description="subject height, m"),
        DeclareLaunchArgument("mass_kg", default_value="70.0", description="subject mass, kg"),
        DeclareLaunchArgument("robot_state_publisher", default_value="true",
                              description="run robot_state_publisher with the generated URDF"),
        DeclareLaunchArgument("rviz", default_value="false", description="start rviz2 with rviz/pip.rviz"),
    ]
    height = ParameterValue(arg("height_m"), value_type=float)
    mass = ParameterValue(arg("mass_kg"), value_type=float)
    ingest = [config("pip_kinematics", "imu_ingest")]
    kinematics = [config("pip_kinematics", "kinematics"), {"height_m": height}]
    nodes = [
        # '' is also the nodes' own default for both (uncalibrated start / the shipped weights)
        Node(package="pip_kinematics", executable="imu_ingest", name="imu_ingest", namespace=namespace,
             output="screen", parameters=ingest + [{"calibration_file": arg("calibration_file")}]),
        Node(package="pip_kinematics", executable="kinematics", name="kinematics", namespace=namespace,
             output="screen", parameters=kinematics + [{"weights": arg("weights")}]),
        Node(package="pip_physics", executable="physics", name="physics", namespace=namespace, output="screen",
             parameters=[config("pip_physics", "physics"), {"humanoid.height_m": height, "humanoid.mass_kg": mass}]),
        OpaqueFunction(function=lambda context: _robot_description(context, namespace),
                       condition=IfCondition(arg("robot_state_publisher"))),
        Node(package="rviz2", executable="rviz2", name="rviz2", output="screen",
             arguments=["-d", os.path.join(get_package_share_directory("pip_bringup_scripts"), "rviz", "pip.rviz")],
             condition=IfCondition(arg("rviz"))),
    ]
    return LaunchDescription(args + nodes)
