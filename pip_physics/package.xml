<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pip_physics</name>
  <version>0.1.0</version>
  <description>
    Humanoid body model, dual PD controller and QP physics optimizer of the PIP ROS 2 suite.
    Node: physics (pip_msgs/BodyKinematics -> sensor_msgs/JointState, nav_msgs/Odometry,
    geometry_msgs/WrenchStamped, pip_msgs/ContactForces, pip_msgs/BodyPose).
    The core (pip_physics.core) is Python + numpy + Pinocchio + QP solvers, with a few fixed-size kernels of
    the physics step in plain C (pip_physics/core/_kernels.c, built by setup.py), and never imports ROS.
  </description>
  <maintainer email="pip-ros2@example.org">PIP ROS 2 maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <build_depend>python3-dev</build_depend>  <!-- Python headers for the C kernels (and a C compiler) -->

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>pip_msgs</exec_depend>
  <exec_depend>pip_kinematics</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- No rosdep keys used for these PyPI packages (pip install -r requirements.txt): osqp==1.1.3, daqp==0.11.0,
       qpsolvers==4.13.0, quadprog==0.1.14 -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
