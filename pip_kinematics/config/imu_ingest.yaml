# Parameters of the imu_ingest node (pip_kinematics). Values shown are the defaults. Use:
#   ros2 run pip_kinematics imu_ingest --ros-args --params-file this.yaml   (or -p name:=value)
# Read-only parameters can only be given at start-up; the others can be changed at run time
# (ros2 param set /pip/imu_ingest sync.tolerance 0.006), validated before they apply. Keep
# floating-point values written with a decimal point (0.0, not 0): rclpy refuses an integer for a double.
# Generated from the parameter specs by `make params`; do not edit by hand.
/**/imu_ingest:
  ros__parameters:
    # --- node
    # IMU site names, in the network's order; topics are imu/<name> (read-only)
    sensor_names: [left_forearm, right_forearm, left_shank, right_shank, head, pelvis]
    # frame_id written into imu_frame headers (the world frame) (read-only)
    frame_id: odom
    # queue depth of each imu/<site> subscription (sensor-data QoS) (1..1000; read-only)
    imu_qos_depth: 60
    # period of /diagnostics messages, s (0.05..60; read-only)
    diagnostics_period: 1.0
    # rate of imu_frame, Hz; other sensor rates are resampled onto this grid (1..1000; read-only)
    output_rate: 60.0
    # publish frames before calibration (raw sensor orientations, calibrated=false)
    publish_uncalibrated: true
    # --- sync
    # max stamp spread of the six samples of one frame, s (keep below half the sample period) (0.0005..0.1)
    sync.tolerance: 0.008
    # a sensor silent this long (stamps) is timed out: no frames until it is back, s (0.05..10)
    sync.sensor_timeout: 0.5
    # site whose sample stamp a synchronised frame carries
    sync.stamp_sensor: pelvis
    # the sensors' frame rate, Hz; 0 = estimate it from the stamps (0..2000)
    sync.input_rate: 0.0
    # relative band around output_rate within which frames pass through without resampling (0..0.5)
    sync.rate_tolerance: 0.1
    # --- validation
    # drop samples whose |quaternion| differs from 1 by more (smaller errors are renormalised) (1e-06..0.5)
    validation.quaternion_norm_tolerance: 0.01
    # drop samples whose |linear_acceleration| exceeds this, m/s^2 (0 = no check) (0..10000)
    validation.max_specific_force: 156.96
    # --- node
    # YAML calibration loaded at start and written after each calibration step ('' = none) (read-only)
    calibration_file: ""
    # --- calibration
    # write calibration_file after each successful step
    calibration.save: true
    # site held in the known orientation (x forward, z up) during the HEADING step
    calibration.reference_sensor: pelvis
    # default averaging window of a calibration step, s (0.1..60)
    calibration.duration: 3.0
    # HEADING: keep only the rotation about z (REP 145 reference frames are z up)
    calibration.heading_only: true
    # frames a step needs at least (1..100000)
    calibration.min_samples: 10
    # warn when the sensors moved more than this (rms, deg) during a step (0.1..180)
    calibration.max_spread_deg: 5.0
