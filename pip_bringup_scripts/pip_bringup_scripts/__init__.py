"""pip_bringup_scripts: converters, replay/record, pipeline runner, evaluation, benchmarks and demo (PIP ROS 2)."""


import pip_kinematics.ros  # noqa: E402,F401  (one BLAS thread per process, set before numpy loads)
