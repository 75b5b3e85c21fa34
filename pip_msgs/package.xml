<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_msgs</name>
  <version>0.1.0</version>
  <description>
    Messages and services of the PIP ROS 2 suite (full-body motion from six IMUs, after Physical Inertial Poser):
    the calibrated IMU frame, the kinematic estimate, the body pose and the contact forces of the physics stage,
    and the calibration service.
  </description>
  <maintainer email="pip-ros2@example.org">PIP ROS 2 maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <test_depend>ament_lint_common</test_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
