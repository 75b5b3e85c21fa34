"""ROS 2 node shells of pip_kinematics: parameters, message <-> core conversion, one Node class per executable."""
