"""Launch the PIP node suite in one namespace (for a FULL ROS 2 Jazzy install with launch_ros).

    ros2 launch pip_bringup_scripts pipeline.launch.py [namespace:=pip] [calibration_file:=~/.pip/imu.yaml]
        [weights:=/path/kinematics.pt] [height_m:=1.75] [mass_kg:=70.0] [frame_prefix:=] [rviz:=false]

* ``imu_ingest``, ``kinematics`` and ``physics``, each loading ``share/<package>/config/<node>.yaml`` (the
  commented defaults), then the overrides given as launch arguments (``calibration_file`` for imu_ingest,
  ``weights`` and ``height_m`` for kinematics, ``humanoid.height_m`` / ``humanoid.mass_kg`` for physics). Empty
  ``calibration_file`` / ``weights`` are the nodes' defaults (uncalibrated start / the shipped weights).
* No robot_state_publisher: the physics node itself publishes ``robot_description`` (the URDF of the simulated
  body, latched), ``/tf`` (``odom`` -> ``pelvis`` and every URDF joint) and ``/tf_static`` (the soles), every
  frame with ``frame_prefix`` (several bodies in one graph: one namespace and one prefix each).
* ``rviz2`` (``rviz:=true``) with ``share/pip_bringup_scripts/rviz/pip.rviz``: RobotModel, TF, the root path and
  the two ground reaction wrenches, fixed frame ``odom``.

Every ``launch`` import is inside :func:`generate_launch_description`, so this file can be imported (and checked)
where launch is not installed; in the project's venv use ``pip-pipeline`` / ``pip-demo`` instead.
"""

import os


def generate_launch_description():
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument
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
        DeclareLaunchArgument("frame_prefix", default_value="",
                              description="prefix of every frame the physics node publishes (TF included)"),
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
             parameters=[config("pip_physics", "physics"), {"humanoid.height_m": height, "humanoid.mass_kg": mass,
                                                            "frame_prefix": ParameterValue(arg("frame_prefix"),
                                                                                           value_type=str)}]),
        Node(package="rviz2", executable="rviz2", name="rviz2", output="screen",
             arguments=["-d", os.path.join(get_package_share_directory("pip_bringup_scripts"), "rviz", "pip.rviz")],
             condition=IfCondition(arg("rviz"))),
    ]
    return LaunchDescription(args + nodes)
