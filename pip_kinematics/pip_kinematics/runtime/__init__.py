"""The ROS-free runtime of the suite: the per-frame stages with their state (message bytes in, message bytes out),
the CDR codecs, the parameter specs and the graph table. The nodes (``pip_kinematics.ros``, ``pip_physics.ros``)
are thin shells around these stages and ``pip-process`` runs the same stages in one process (docs/runtime.md).
Nothing here imports rclpy or a message package (a test holds it so)."""
