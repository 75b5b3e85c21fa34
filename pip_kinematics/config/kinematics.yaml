# Parameters of the kinematics node (pip_kinematics). Values shown are the defaults; all are read-only (given at
# start: ros2 run pip_kinematics kinematics --ros-args --params-file this.yaml, or -p name:=value).
/**/kinematics:
  ros__parameters:
    # Kinematics weights file (.pt, weights_only loadable); empty: the shipped weights (pip_kinematics/weights/).
    # A missing or malformed file: one error line, exit status 2.
    weights: ""
    # torch device: cpu, or cuda (falls back to cpu with a warning when CUDA is not available).
    device: cpu
    # torch intra-op threads (process-wide). 1..256
    threads: 1
    # Inference kernel of KinematicsEstimator: int8 (default: the C kernel with int8 LSTM matrices, 0.30 ms/frame
    # on one core here; 0.08 deg / 0.7 mm mean difference to fp32 on the test split), script (the fused TorchScript
    # kernel in fp32, bit-compatible with offline pip-process, 1.12 ms/frame), eager, module (reference nn.LSTM).
    backend: int8
    # Subject height, m: skeleton of the T-pose seed (learned initialisation) and of kinematics_pose. 1.0..2.5
    height_m: 1.75
    # A stamp gap longer than this re-seeds the networks from the last estimated pose, s. 0.001..3600
    reseed_after_gap_s: 0.5
    # Start of the integrated root translation (x, y, z) in the world frame, m. NaN components (the default,
    # [.nan, .nan, .nan]) mean x = y = 0 and z = the T-pose pelvis height of height_m. Example:
    # initial_root_translation: [0.0, 0.0, 0.97]
    # Process ImuFrames with calibrated=false (raw orientations; throttled warning) instead of dropping them;
    # the first calibrated frame then resets the estimator to the calibration T-pose.
    process_uncalibrated: true
    # Dummy frames run through the kernel before kinematics/ready turns true. 0..10000
    warmup_frames: 10
    # Period of /diagnostics messages, s. 0.05..60
    diagnostics_period: 1.0
