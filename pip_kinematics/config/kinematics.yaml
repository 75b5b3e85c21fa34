# Parameters of the kinematics node (pip_kinematics). Values shown are the defaults.
/**/kinematics:
  ros__parameters:
    # Period of /diagnostics messages, s (read-only). 0.05..60
    diagnostics_period: 1.0
