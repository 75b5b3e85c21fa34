"""The node executables' entry points: import the node module, then run its ``main``.

A Ctrl-C (SIGINT) that lands while a node module is still being imported (numpy, scipy, rclpy: the first second of
a start) happens before the node's own SIGINT handling exists; here it ends the process quietly with exit status
130, like a Ctrl-C at any later moment, instead of a traceback.
"""
from __future__ import annotations

import importlib
import sys

__all__ = ["run_node_main", "imu_ingest", "kinematics"]


def run_node_main(module: str) -> int:
    """Import ``module`` and return its ``main()``; 130 if interrupted while importing."""
    try:
        main = importlib.import_module(module).main
    except KeyboardInterrupt:
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: interrupted while starting", file=sys.stderr)
        return 130
    return main()


def imu_ingest() -> int:
    return run_node_main("pip_kinematics.ros.imu_ingest_node")


def kinematics() -> int:
    return run_node_main("pip_kinematics.ros.kinematics_node")
