"""pip_kinematics's console-script entry points (:func:`pip_kinematics.process_start.run_main`)."""
from __future__ import annotations

from pip_kinematics.process_start import run_main


def imu_ingest() -> int:
    return run_main("pip_kinematics.ros.imu_ingest_node")


def kinematics() -> int:
    return run_main("pip_kinematics.ros.kinematics_node")


def train() -> int:
    return run_main("pip_kinematics.tools.train")


def build_cache() -> int:
    return run_main("pip_kinematics.tools.build_cache")


def evaluate_split() -> int:
    return run_main("pip_kinematics.tools.evaluate_split")
