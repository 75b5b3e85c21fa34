"""The tools' console-script entry points (:func:`pip_kinematics.process_start.run_main`: one BLAS thread per
process, set before numpy loads; a Ctrl-C while importing exits 130)."""
from __future__ import annotations

from pip_kinematics.process_start import run_main

TOOLS = {"pip-convert": "convert", "pip-replay": "replay", "pip-record": "record", "pip-pipeline": "pipeline",
         "pip-process": "process", "pip-evaluate": "evaluate", "pip-bench": "bench", "pip-demo": "demo",
         "pip_suite": "suite", "pip-plot": "plots"}


def _tool(module: str):
    def main() -> int:
        return run_main(f"pip_bringup_scripts.{module}")
    main.__name__ = module.replace("-", "_")
    return main


convert, replay, record, pipeline, process, evaluate, bench, demo, suite, plot = (
    _tool(m) for m in TOOLS.values())
