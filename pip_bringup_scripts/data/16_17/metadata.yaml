rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    pip.calibration: '{"device_to_bone_xyzw": {"head": [0.2699537235161689, -0.35131565308954577,
      -0.8897572771604333, 0.1097008969611169], "left_forearm": [0.15509169814250168,
      -0.7518590452431144, -0.12315320495610775, 0.6288782309497016], "left_shank":
      [0.4652650053733392, 0.22916301232172845, -0.015194567535794599, 0.8548578324352992],
      "pelvis": [0.7580330606371676, -0.3690106359445958, 0.19499698310281943, 0.5011917857682944],
      "right_forearm": [-0.20140359509567146, -0.7263105330903088, -0.5275113921805381,
      0.39197108633719496], "right_shank": [0.1402799717983878, 0.798825464382623,
      0.4694988923268574, 0.348955866937331]}, "heading_xyzw": [0.0, 0.0, 0.4171233249385809,
      0.9088498950828915]}'
    pip.take: '{"calibration_prefix": {"blend": [3000000000, 4000000000], "heading":
      [1000000000, 1000000000], "motion_start": 4000000000, "reference_alignment_xyzw":
      [0.0, 0.0, 0.0, 1.0], "reference_sensor": "pelvis", "tpose": [1000000000, 3000000000]},
      "format": "amc", "fps": 60.0, "height_m": 1.75, "imu_sites": ["left_forearm",
      "right_forearm", "left_shank", "right_shank", "head", "pelvis"], "imu_source":
      "synthetic", "motion_start_index": 180, "name": "16_17", "num_frames": 439,
      "seed": 0, "source": "/work/shared/data/mocap/cmu_amc/16/16_17.amc.gz", "stamp0_ns":
      1000000000}'
  duration:
    nanoseconds: 7300000000
  files:
  - duration:
      nanoseconds: 7300000000
    message_count: 3073
    path: 16_17.mcap
    starting_time:
      nanoseconds_since_epoch: 1000000000
  message_count: 3073
  relative_file_paths:
  - 16_17.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 439
    topic_metadata:
      name: /pip/imu/left_forearm
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 439
    topic_metadata:
      name: /pip/imu/right_forearm
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 439
    topic_metadata:
      name: /pip/imu/left_shank
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 439
    topic_metadata:
      name: /pip/imu/right_shank
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 439
    topic_metadata:
      name: /pip/imu/head
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 439
    topic_metadata:
      name: /pip/imu/pelvis
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 439
    topic_metadata:
      name: /pip/ground_truth
      offered_qos_profiles: []
      serialization_format: cdr
      type: pip_msgs/msg/BodyPose
      type_description_hash: 
        RIHS01_4807f2192eb79f6e12929d132a0ea3769eaee8c8b77a71fab8d1877186cc8bcd
  version: 9
