"""pip_kinematics: body model, rotations, IMU ingest and calibration, kinematics networks (PIP ROS 2).

``pip_kinematics.core`` (algorithms) and ``pip_kinematics.runtime`` (the per-frame stages, codecs, graph) are
ROS-free; ``pip_kinematics.ros`` holds the thin node shells.
"""
