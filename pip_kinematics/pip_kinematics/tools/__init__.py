"""pip_kinematics's command-line tools: each console script's options and ``main`` (algorithms: ``core``)."""
