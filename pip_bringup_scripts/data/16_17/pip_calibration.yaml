format: pip_bag/1
calibration:
  heading_xyzw: [0.0, 0.0, 0.4171233249385809, 0.9088498950828915]
  device_to_bone_xyzw:
    left_forearm: [0.15509169814250168, -0.7518590452431144, -0.12315320495610775,
      0.6288782309497016]
    right_forearm: [-0.20140359509567146, -0.7263105330903088, -0.5275113921805381,
      0.39197108633719496]
    left_shank: [0.4652650053733392, 0.22916301232172845, -0.015194567535794599, 0.8548578324352992]
    right_shank: [0.1402799717983878, 0.798825464382623, 0.4694988923268574, 0.348955866937331]
    head: [0.2699537235161689, -0.35131565308954577, -0.8897572771604333, 0.1097008969611169]
    pelvis: [0.7580330606371676, -0.3690106359445958, 0.19499698310281943, 0.5011917857682944]
take:
  name: '16_17'
  source: /work/shared/data/mocap/cmu_amc/16/16_17.amc.gz
  format: amc
  fps: 60.0
  num_frames: 439
  height_m: 1.75
  seed: 0
  imu_sites: [left_forearm, right_forearm, left_shank, right_shank, head, pelvis]
  imu_source: synthetic
  stamp0_ns: 1000000000
  motion_start_index: 180
  calibration_prefix:
    reference_sensor: pelvis
    reference_alignment_xyzw: [0.0, 0.0, 0.0, 1.0]
    heading: [1000000000, 1000000000]
    tpose: [1000000000, 3000000000]
    blend: [3000000000, 4000000000]
    motion_start: 4000000000
