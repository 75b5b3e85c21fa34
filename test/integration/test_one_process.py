"""One-process mode (issue 18 item 2): ``pip_suite``, ``pip-pipeline --composed`` and ``pip-bench e2e``.

* the argument split of ``pip_suite`` (no ROS): node-targeted ``-p NODE:NAME:=VALUE`` rules become that node's
  local arguments, the rest stays global; ``pip-pipeline``'s per-node arguments map onto one suite command line;
* ``pip_suite --nodes imu_ingest,physics`` as a real process: both nodes ready, a node-targeted override reaches
  only its node while a ``--params-file`` section and a global ``-p`` reach theirs, parameters are settable at run
  time per node through each node's own parameter services, the calibrate service answers, and SIGTERM stops it
  cleanly (exit 0, both nodes' final counts, no traceback);
* ``pip-pipeline --composed`` on the sample bag (the three nodes in one ``pip_suite`` process): zero dropped frames,
  each node's counts from its own /diagnostics, and on every topic the same messages as ``pip-process`` (the
  three-process run is held to the same in test_pipeline.py);
* ``pip-bench e2e`` on a 60-frame prefix with one executor: the table and the JSON of both modes (structure only:
  a benchmark measures, the test does not assert timings).

Every wait is bounded.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from pip_bringup_scripts import bag_io
from pip_bringup_scripts.processes import find_executable, start_process, stop_process
from pip_bringup_scripts.suite import NODE_CLASSES, split_ros_args, suite_ros_args
from pip_kinematics.runtime.graph import GRAPH

sys.path.append(str(Path(__file__).resolve().parent))
from test_pipeline import _counts_ok, _latency_ok, assert_same_as_offline, run_pipeline  # noqa: E402

pytestmark = pytest.mark.integration

READY_TIMEOUT = 60.0
CALL_TIMEOUT = 20.0


def test_node_targeted_parameters_become_node_local_arguments():
    assert tuple(NODE_CLASSES) == GRAPH.names, "pip_suite runs every node of the graph, in its order"
    global_args, local = split_ros_args(
        ["--params-file", "a.yaml", "-p", "physics:humanoid.mass_kg:=80.0", "-p", "diagnostics_period:=2.0",
         "--param", "imu_ingest:calibration_file:=/x:y.yaml", "-p", "kinematics:weights:=w.pt", "-r", "__ns:=/q"],
        ["imu_ingest", "physics"])
    assert global_args == ["--params-file", "a.yaml", "-p", "diagnostics_period:=2.0", "-r", "__ns:=/q"]
    assert local == {"imu_ingest": ["-p", "calibration_file:=/x:y.yaml"], "physics": ["-p", "humanoid.mass_kg:=80.0"]}
    with pytest.raises(ValueError, match="no node 'phys'"):
        split_ros_args(["-p", "phys:dt:=0.01"], ["physics"])
    with pytest.raises(ValueError, match="one name"):
        split_ros_args(["-r", "__node:=x"], ["physics"])
    # pip-pipeline's per-node arguments: the shared files once, each -p targeted at its node
    assert suite_ros_args({"imu_ingest": ["--params-file", "/p.yaml", "-p", "sync.input_rate:=60.0"],
                           "kinematics": ["--params-file", "/p.yaml", "-p", "height_m:=1.8"]}) == \
        ["--params-file", "/p.yaml", "-p", "imu_ingest:sync.input_rate:=60.0", "-p", "kinematics:height_m:=1.8"]


def test_suite_parameters_per_node_services_and_sigterm(ros_node, tmp_path):
    from pip_msgs.srv import Calibrate
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until

    node, executor = ros_node
    params = tmp_path / "params.yaml"
    params.write_text("/**/imu_ingest:\n  ros__parameters:\n    sync.tolerance: 0.006\n"
                      "/**/physics:\n  ros__parameters:\n    friction.mu: 0.7\n")
    cmd = [find_executable("pip_bringup_scripts", "pip_suite"), "--nodes", "imu_ingest,physics", "--ros-args",
           "--params-file", str(params), "-p", "physics:diagnostics_period:=0.5", "-p", "warmup_frames:=3",
           "-p", "imu_ingest:sync.sensor_timeout:=0.8"]
    proc = start_process(cmd, name="pip_suite", env=dict(os.environ), log_dir=tmp_path)
    try:
        ready = ReadyWatcher(node, ["imu_ingest", "physics"])
        assert spin_until(executor, lambda: ready.all_ready or proc.poll() is not None, READY_TIMEOUT), \
            proc.read_log()[-3000:]
        assert ready.all_ready, f"not ready: {ready.not_ready()}\n{proc.read_log()[-3000:]}"
        clients = {n: AsyncParameterClient(node, f"/pip/{n}") for n in ("imu_ingest", "physics")}
        assert spin_until(executor, lambda: all(c.services_are_ready() for c in clients.values()), CALL_TIMEOUT)

        def call(future):
            assert spin_until(executor, future.done, CALL_TIMEOUT), proc.read_log()[-3000:]
            return future.result()

        def get(name: str, names: list[str]) -> list:
            return [v for v in (call(clients[name].get_parameters(names)).values)]

        ingest = get("imu_ingest", ["diagnostics_period", "sync.tolerance", "sync.sensor_timeout"])
        physics = get("physics", ["diagnostics_period", "friction.mu", "warmup_frames"])
        assert [v.double_value for v in ingest] == [1.0, 0.006, 0.8], "the physics-targeted -p stays off the ingest"
        assert [physics[0].double_value, physics[1].double_value, physics[2].integer_value] == [0.5, 0.7, 3]
        # run-time changes go to one node through its own parameter services
        result = call(clients["imu_ingest"].set_parameters([Parameter("sync.tolerance", value=0.007)])).results[0]
        assert result.successful, result.reason
        assert not call(clients["imu_ingest"].set_parameters([Parameter("sync.tolerance", value=0.5)])
                        ).results[0].successful, "out of range: refused as in the ingest's own process"
        assert get("imu_ingest", ["sync.tolerance"])[0].double_value == 0.007
        # the ingest's service answers (no IMU data yet: a refusal that says why)
        client = node.create_client(Calibrate, "/pip/imu_ingest/calibrate")
        assert spin_until(executor, client.service_is_ready, CALL_TIMEOUT)
        answer = call(client.call_async(Calibrate.Request(step=Calibrate.Request.HEADING)))
        assert not answer.accepted and "no synchronised IMU frames" in answer.message
        os.killpg(proc.pid, signal.SIGTERM)
        code = proc.popen.wait(timeout=20.0)
    finally:
        stop_process(proc)
    log = proc.read_log()
    assert code == 0 and "Traceback" not in log, log[-3000:]
    assert "[imu_ingest] final counts:" in log and "[physics] final counts:" in log and "srv:calibrate=1" in log


def test_composed_pipeline_equals_offline(tmp_path):
    from pip_bringup_scripts.demo import SAMPLE_BAG

    out = tmp_path / "out_composed"
    frames = bag_io.bag_topics(SAMPLE_BAG)["/pip/imu/pelvis"][1]
    code, text, summary = run_pipeline(SAMPLE_BAG, out, "--composed", "--no-evaluate")
    assert code == 0, text
    assert summary["composed"] is True and set(summary["exit_codes"]) == {"pip_suite", "record", "replay"}
    assert all(c == 0 for c in summary["exit_codes"].values()), summary["exit_codes"]
    assert summary["dropped_frames"] == 0 and summary["unmatched_output_stamps"] == 0, text
    _counts_ok(summary, frames)
    assert _latency_ok(summary["latency_ms"]) and "END-TO-END LATENCY" in text
    assert (Path(summary["log_dir"]) / "pip_suite.log").is_file()
    assert_same_as_offline(SAMPLE_BAG, out, tmp_path / "offline")


def test_bench_e2e_runs_both_modes(tmp_path):
    out = tmp_path / "e2e.json"
    proc = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.bench", "e2e", "--frames", "60",
                           "--executors", "events", "--json", str(out), "--work-dir", str(tmp_path / "work")],
                          capture_output=True, text=True, timeout=400, env=dict(os.environ))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["frames"] == 60 and res["machine"]["model"]
    assert [(r["mode"], r["executor"], r["processes"]) for r in res["runs"]] == \
        [("3 processes", "events", 3), ("1 process", "events", 1)]
    for r in res["runs"]:
        assert r["frames_replayed"] == 60 and r["dropped_frames"] == r["frames_replayed"] - r["frames_answered"]
        assert _latency_ok(r["latency_ms"]) and r["ready_s"] is not None and math.isfinite(r["other_load_pct"])
        assert set(r["hop_median_ms"]) == {"/pip/imu_frame", "/pip/body_kinematics"}
        assert all(v is not None and math.isfinite(v) for v in r["hop_median_ms"].values()), r["hop_median_ms"]
        assert set(r["step_ms_median"]) <= {"kinematics", "physics"}
        assert all(c == 0 for c in r["exit_codes"].values()), r
    lines = proc.stdout.splitlines()
    assert res["machine"]["model"] in lines[0] + lines[1], "the CPU in the header"
    header = next(i for i, line in enumerate(lines) if line.startswith("mode"))
    assert "p99 ms" in lines[header] and [line.split()[:3] for line in lines[header + 1:header + 3]] == \
        [["3", "processes", "events"], ["1", "process", "events"]]
    bad = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.bench", "e2e", "--executors", "threads"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--executors" in bad.stderr
