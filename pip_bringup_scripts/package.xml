<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_bringup_scripts</name>
  <version>0.1.0</version>
  <description>
    Tools around the PIP ROS 2 nodes: dataset-to-bag converters (BVH, ASF/AMC, DIP-IMU, TotalCapture, AMASS),
    bag replay and record, the whole-pipeline runner, evaluation, benchmarks, the demo, a launch file and
    an RViz configuration.
  </description>
  <maintainer email="pip-ros2@example.org">PIP ROS 2 maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>pip_msgs</exec_depend>
  <exec_depend>pip_kinematics</exec_depend>
  <exec_depend>pip_physics</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- Launch files are for full ROS 2 installs (launch/launch_ros are not available as wheels here). -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- No rosdep keys used for these PyPI packages (pip install -r requirements.txt): rosbags==0.11.9 -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
