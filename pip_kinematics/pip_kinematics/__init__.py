"""pip_kinematics: body model, rotations, IMU ingest and calibration, kinematics networks (PIP ROS 2).

``pip_kinematics.core`` is ROS-free (numpy/scipy/torch); ``pip_kinematics.ros`` holds the thin node shells.
"""
