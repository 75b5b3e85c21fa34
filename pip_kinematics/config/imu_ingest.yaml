# Parameters of the imu_ingest node (pip_kinematics). Load with:
#   ros2 run pip_kinematics imu_ingest --ros-args --params-file $(ros2 pkg prefix pip_kinematics)/share/pip_kinematics/config/imu_ingest.yaml
# Values shown are the defaults. Read-only parameters can only be given at startup; the others can be changed
# at run time (ros2 param set /pip/imu_ingest sync.tolerance 0.006), validated by the node before they apply.
# Keep floating-point values written with a decimal point (0.0, not 0): an integer is rejected for a double.
/**/imu_ingest:
  ros__parameters:
    # IMU site names in the networks' order; the node subscribes imu/<name> for each (read-only).
    sensor_names: [left_forearm, right_forearm, left_shank, right_shank, head, pelvis]
    # header.frame_id of imu_frame: the world frame (REP 103, z up) (read-only).
    frame_id: odom
    # Queue depth of each imu/<site> subscription (sensor-data QoS, best effort) (read-only). 1..1000
    imu_qos_depth: 60
    # Period of /diagnostics messages, s (read-only). 0.05..60
    diagnostics_period: 1.0
    # Rate of imu_frame, Hz: sensors at another rate are resampled onto this grid (read-only). The networks
    # and the physics assume 60 Hz. 1..1000
    output_rate: 60.0
    # Publish frames before calibration: raw sensor orientations R_IS, free acceleration in the sensor's REP 145
    # reference frame, calibrated=false. false: publish nothing until calibrated.
    publish_uncalibrated: true

    # --- synchronisation (pip_kinematics.core.imu_sync) ---
    # The six samples of one frame may lie at most this far apart, s. Keep it below half the sample period
    # (0.008 groups up to ~8 ms of skew plus jitter at 60 Hz). 0.0005..0.1
    sync.tolerance: 0.008
    # A sensor whose stamps fall this far behind the others is timed out: no frames (PIP needs all six) and
    # diagnostics ERROR until it is back, s. 0.05..10
    sync.sensor_timeout: 0.5
    # Site whose sample stamp a synchronised frame carries (one of sensor_names).
    sync.stamp_sensor: pelvis
    # The sensors' frame rate, Hz; 0.0 = estimate it from the stamps (the first 8 frames are held while it is
    # estimated). 0..2000
    sync.input_rate: 0.0
    # Relative band around output_rate within which frames pass through unresampled. 0..0.5
    sync.rate_tolerance: 0.1

    # --- validation (drops are counted by cause in /diagnostics) ---
    # Drop samples whose quaternion norm differs from 1 by more; smaller errors are renormalised. 1e-6..0.5
    validation.quaternion_norm_tolerance: 0.01
    # Drop samples whose |linear_acceleration| exceeds this, m/s^2 (16 g; 0.0 = no check). 0..1e4
    validation.max_specific_force: 156.96

    # --- calibration (service ~/calibrate, pip_msgs/srv/Calibrate) ---
    # YAML calibration loaded at start and written after each successful step; '' = none (read-only).
    # A missing file is created by the first step; a malformed one stops the node (exit status 2).
    calibration_file: ''
    # Write calibration_file after each successful step (false: load only, e.g. a bag's known calibration).
    calibration.save: true
    # HEADING: the site held in the known orientation (x forward, z up). One of sensor_names.
    calibration.reference_sensor: pelvis
    # Default averaging window of a calibration step, s (a Calibrate request with duration 0 uses it). 0.1..60
    calibration.duration: 3.0
    # HEADING: keep only the rotation about z (REP 145 reference frames are z up: removes the tilt of an
    # imperfectly held reference sensor).
    calibration.heading_only: true
    # Frames a step needs at least. 1..100000
    calibration.min_samples: 10
    # Warn when the sensors moved more than this (rms, deg) during a step. 0.1..180
    calibration.max_spread_deg: 5.0
