"""pip_physics's console-script entry point (:func:`pip_kinematics.process_start.run_main`)."""
from __future__ import annotations

from pip_kinematics.process_start import run_main


def physics() -> int:
    return run_main("pip_physics.ros.physics_node")
