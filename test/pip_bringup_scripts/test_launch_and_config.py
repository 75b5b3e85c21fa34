"""Files for full ROS installs that cannot run here (launch, RViz) and the ingest node's YAML: checked statically."""
from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "pip_bringup_scripts" / "launch" / "pipeline.launch.py"
RVIZ = REPO / "pip_bringup_scripts" / "rviz" / "pip.rviz"
INGEST_YAML = REPO / "pip_kinematics" / "config" / "imu_ingest.yaml"


def test_launch_file_imports_without_launch_installed():
    tree = ast.parse(LAUNCH.read_text())
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    names = [a.name for n in top for a in n.names] + [n.module for n in top if isinstance(n, ast.ImportFrom)]
    assert not any(str(m).startswith(("launch", "ament_index")) for m in names), names
    spec = importlib.util.spec_from_file_location("pipeline_launch", LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert callable(module.generate_launch_description)
    for pkg, exe in (("pip_kinematics", "imu_ingest"), ("pip_kinematics", "kinematics"), ("pip_physics", "physics")):
        assert f'executable="{exe}"' in LAUNCH.read_text()
        assert (REPO / pkg / "config" / f"{exe}.yaml").is_file(), f"{pkg}/config/{exe}.yaml"


def test_rviz_config_shows_the_model_tf_and_both_wrenches():
    doc = yaml.safe_load(RVIZ.read_text())
    displays = doc["Visualization Manager"]["Displays"]
    by_class = {}
    for d in displays:
        by_class.setdefault(d["Class"], []).append(d)
    model = by_class["rviz_default_plugins/RobotModel"][0]
    assert model["Description Topic"]["Value"] == "/pip/robot_description"
    assert "rviz_default_plugins/TF" in by_class
    assert sorted(d["Topic"]["Value"] for d in by_class["rviz_default_plugins/Wrench"]) == ["/pip/grf/left",
                                                                                           "/pip/grf/right"]
    # the physics node publishes odom -> pelvis on /tf: the body moves in the world frame, nothing else needed
    assert doc["Visualization Manager"]["Global Options"]["Fixed Frame"] == "odom"
    assert [d["Topic"]["Value"] for d in by_class["rviz_default_plugins/Odometry"] if d["Enabled"]] == ["/pip/odom"]


def test_the_ingest_yaml_configures_the_synchroniser():
    from pip_kinematics.runtime.ingest_stage import sync_config

    values = yaml.safe_load(INGEST_YAML.read_text())["/**/imu_ingest"]["ros__parameters"]
    cfg = sync_config(values, values["sensor_names"])
    assert cfg.stamp_sensor == 5 and cfg.output_rate_hz == 60.0
    with pytest.raises(ValueError, match="sync.stamp_sensor"):
        sync_config({**values, "sync.stamp_sensor": "tail"}, values["sensor_names"])
