"""ROS 2 node shells of pip_kinematics: one Node class per executable around the stages of
:mod:`pip_kinematics.runtime` (parameters, endpoints from the graph table, diagnostics)."""
