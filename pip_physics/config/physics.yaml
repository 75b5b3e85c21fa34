# Parameters of the physics node (pip_physics). Values shown are the defaults.
/**/physics:
  ros__parameters:
    # Period of /diagnostics messages, s (read-only). 0.05..60
    diagnostics_period: 1.0
    # World frame: header.frame_id of odom, contact_forces and body_pose (read-only).
    odom_frame: odom
    # child_frame_id of odom: the root body (read-only).
    base_frame: pelvis
