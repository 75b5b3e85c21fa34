"""pip_bringup_scripts: converters, replay/record, pipeline runner, evaluation, benchmarks and demo (PIP ROS 2)."""
