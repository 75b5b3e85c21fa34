"""The three layers (docs/runtime.md): ``core`` and ``runtime`` import no ROS; the offline tools run the graph
without rclpy; the live path does not import the offline one (``core.data``, ``core.learning``, the tools).

The static check reads every import statement of the ROS-free packages (function-level imports included); the
dynamic checks run the code in a fresh interpreter and look at ``sys.modules``.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROS_FREE = [REPO / "pip_kinematics" / "pip_kinematics" / d for d in ("core", "runtime")] + \
           [REPO / "pip_physics" / "pip_physics" / d for d in ("core", "runtime")]
ROS_ROOTS = ("rclpy", "rcl_interfaces", "builtin_interfaces", "rosidl_runtime_py", "pip_msgs", "std_msgs",
             "sensor_msgs", "geometry_msgs", "nav_msgs", "diagnostic_msgs", "tf2_msgs")
ROS_PACKAGES = ("pip_kinematics.ros", "pip_physics.ros")
OFFLINE = ("pip_kinematics.core.data", "pip_kinematics.core.learning", "pip_kinematics.tools", "pip_bringup_scripts")
"""The offline side: dataset readers, IMU synthesis and the cache; training, evaluation and metrics; the tools."""


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def _is_ros(name: str) -> bool:
    return name.split(".")[0] in ROS_ROOTS or any(name == p or name.startswith(p + ".") for p in ROS_PACKAGES)


@pytest.mark.parametrize("folder", ROS_FREE, ids=lambda p: str(p.relative_to(REPO)))
def test_core_and_runtime_import_no_ros(folder):
    files = sorted(folder.rglob("*.py"))
    assert files
    bad = {str(f.relative_to(REPO)): [n for n in _imports(f) if _is_ros(n)] for f in files}
    assert {k: v for k, v in bad.items() if v} == {}


def _modules_after(code: str) -> list[str]:
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))\n"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300,
                          cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_offline_tools_run_the_graph_without_rclpy(tmp_path):
    """pip-process over the sample bag (all stages), pip-evaluate on its output and pip-bench's pipeline part,
    in one interpreter: no ROS module is ever imported."""
    mods = _modules_after(f"""
from pip_bringup_scripts.demo import SAMPLE_BAG
from pip_bringup_scripts.process import ProcessOptions, process_bag
from pip_bringup_scripts.evaluate import evaluate_bags
from pip_bringup_scripts import bench
out = process_bag(SAMPLE_BAG, {str(tmp_path)!r}, ProcessOptions())["out"]
evaluate_bags(SAMPLE_BAG, out)
bench.bench_pipeline_part(20, None, "int8")
""")
    assert [m for m in mods if _is_ros(m)] == []


def test_the_live_path_does_not_import_the_offline_one():
    """The three node modules with their stages built (weights loaded, physics model built): nothing of the
    datasets, training, evaluation or the tools is loaded."""
    mods = _modules_after("""
import pip_kinematics.ros.imu_ingest_node, pip_kinematics.ros.kinematics_node, pip_physics.ros.physics_node
from pip_kinematics.runtime import ingest_stage, kinematics_stage
from pip_kinematics.runtime.params import defaults
from pip_physics.runtime import physics_stage
ingest_stage.IngestStage()
kinematics_stage.stage_from_params(defaults(kinematics_stage.PARAMETERS))
physics_stage.stage_from_params(defaults(physics_stage.all_parameters()))
""")
    assert "rclpy" in mods   # the probe did load the nodes
    assert [m for m in mods if any(m == p or m.startswith(p + ".") for p in OFFLINE)] == []
