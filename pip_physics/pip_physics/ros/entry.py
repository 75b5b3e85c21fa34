"""The physics executable's entry point (:func:`pip_kinematics.ros.entry.run_node_main`: a Ctrl-C while the node
module is imported exits 130 without a traceback)."""
from __future__ import annotations

from pip_kinematics.ros.entry import run_node_main

__all__ = ["physics"]


def physics() -> int:
    return run_node_main("pip_physics.ros.physics_node")
