# Parameters of the kinematics node (pip_kinematics). Values shown are the defaults. Use:
#   ros2 run pip_kinematics kinematics --ros-args --params-file this.yaml   (or -p name:=value)
# All are read-only (given at start-up).
# Generated from the parameter specs by `make params`; do not edit by hand.
/**/kinematics:
  ros__parameters:
    # --- node
    # kinematics weights file (.pt, weights_only loadable); empty: the shipped weights (read-only)
    weights: ""
    # torch device: cpu, or cuda (falls back to cpu with a warning when unavailable) (one of cpu, cuda; read-only)
    device: cpu
    # torch intra-op threads (process-wide) (1..256; read-only)
    threads: 1
    # inference kernel: int8 (the C kernel with int8 LSTM matrices, the default), script (fused TorchScript kernel
    # in fp32), eager, module (reference nn.LSTM); speeds and differences in the README (one of script, eager,
    # module, int8; read-only)
    backend: int8
    # subject height, m: skeleton of the T-pose seed and of kinematics_pose (1..2.5; read-only)
    height_m: 1.75
    # a stamp gap longer than this re-seeds the networks from the last estimated pose, s (0.001..3600; read-only)
    reseed_after_gap_s: 0.5
    # start of the integrated root translation (x, y, z), m, world; NaN: x = y = 0, z = T-pose pelvis height (read-
    # only)
    initial_root_translation: [.nan, .nan, .nan]
    # correct the networks' root velocity towards the one that keeps the supporting foot still, where the contact
    # probabilities say so (docs/kinematics.md#root-translation); it moves the root translation and every
    # BodyKinematics joint velocity; false: the networks' velocity alone (read-only)
    foot_fusion: true
    # largest contact probability at which the feet start to count (0..1; read-only)
    foot_fusion_low: 0.5
    # largest contact probability from which the feet alone set the correction (0..1; read-only)
    foot_fusion_high: 0.9
    # time constant of the feet's velocity correction (low-pass), s (0..10; read-only)
    foot_fusion_time_constant: 0.1
    # process ImuFrames with calibrated=false (warns; their poses are computed from raw sensor orientations) instead
    # of dropping them (the default: no pose reaches a robot before calibration, and the physics starts at the first
    # calibrated frame); the first calibrated frame resets the estimator (read-only)
    process_uncalibrated: false
    # dummy frames run through the kernel before ready (0..10000; read-only)
    warmup_frames: 10
    # period of /diagnostics messages, s (0.05..60; read-only)
    diagnostics_period: 1.0
