# One synchronised, calibrated frame of the six body-worn IMUs (output of imu_ingest, input of kinematics).
#
# All arrays are parallel and indexed like sensor_names. Default site order (docs/frames.md#imu-sites):
#   left_forearm, right_forearm, left_shank, right_shank, head, pelvis
# Frame: the project's single world frame (REP 103: x forward, y left, z up; gravity (0, 0, -9.81) m/s^2).

# stamp: the time of this frame's IMU sample (driver stamp, or the 60 Hz grid time when resampled is true);
#        every downstream output copies it, so end-to-end latency = receive time - stamp.
# frame_id: the world frame the vectors below are expressed in (default "odom").
std_msgs/Header header

# Names of the IMU sites, one per sensor, in the order of the arrays below.
string[] sensor_names

# Calibrated BONE orientation of each site's bone in the world frame (rotation bone -> world), ROS order (x, y, z, w).
# At the calibration T-pose every bone orientation is the identity. Before calibration (calibrated == false) this is
# the raw sensor orientation in the sensor's own REP 145 reference frame (z up, arbitrary heading).
geometry_msgs/Quaternion[] orientation

# Free acceleration of each sensor in the world frame, gravity removed, m/s^2
# (a body at rest reads (0, 0, 0)). Empty when not computed.
geometry_msgs/Vector3[] free_acceleration

# true once both calibration steps (heading and T-pose) have been applied to orientation and free_acceleration.
bool calibrated

# true when this frame was interpolated onto the 60 Hz grid from sensors sampled at another rate.
bool resampled
