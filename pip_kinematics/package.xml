<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_kinematics</name>
  <version>0.1.0</version>
  <description>
    Body model, rotations, IMU ingest and calibration, and the recurrent kinematics networks of the PIP ROS 2 suite.
    Nodes: imu_ingest (six sensor_msgs/Imu -> pip_msgs/ImuFrame) and kinematics (ImuFrame -> pip_msgs/BodyKinematics).
    The algorithm core (pip_kinematics.core) is Python/numpy/torch, with forward kinematics in plain C
    (pip_kinematics/core/_kernels.c, built by setup.py), and never imports ROS.
  </description>
  <maintainer email="pip-ros2@example.org">PIP ROS 2 maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <build_depend>python3-dev</build_depend>  <!-- Python headers for the C forward kinematics (and a C compiler) -->

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>pip_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- No rosdep keys used for these PyPI packages (pip install -r requirements.txt): torch==2.13.0, roma==1.8.0 -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
