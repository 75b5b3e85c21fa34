# Parameters of the imu_ingest node (pip_kinematics). Load with:
#   ros2 run pip_kinematics imu_ingest --ros-args --params-file $(ros2 pkg prefix pip_kinematics)/share/pip_kinematics/config/imu_ingest.yaml
# Read-only parameters can only be given at startup. Values shown are the defaults.
/**/imu_ingest:
  ros__parameters:
    # IMU site names in the networks' order; the node subscribes imu/<name> for each (read-only).
    sensor_names: [left_forearm, right_forearm, left_shank, right_shank, head, pelvis]
    # header.frame_id of imu_frame: the world frame (REP 103, z up) (read-only).
    frame_id: odom
    # Queue depth of each imu/<site> subscription (sensor-data QoS, best effort) (read-only). 1..1000
    imu_qos_depth: 10
    # Period of /diagnostics messages, s (read-only). 0.05..60
    diagnostics_period: 1.0
    # HEADING calibration: the site held in the known orientation (x forward, z up). One of sensor_names.
    calibration.reference_sensor: pelvis
    # Default averaging window of a calibration step, s (a Calibrate request with duration 0 uses it). 0.1..60
    calibration.duration: 3.0
