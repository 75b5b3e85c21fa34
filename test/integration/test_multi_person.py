"""Several people in one ROS graph (issue 18 item 7): two suites, each in its own namespace with its own TF frame
prefix, fed by two replays of the sample bag (``pip-replay --namespace``), run side by side without crosstalk:
each suite answers every frame of ITS replay and none of the other's, its physics uses its own body mass, and the
one TF tree holds both bodies, every frame under its suite's prefix."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from pip_bringup_scripts import bag_io
from pip_bringup_scripts.processes import find_executable, start_process, stop_process

pytestmark = pytest.mark.integration

SAMPLE_BAG = Path(__file__).resolve().parents[2] / "pip_bringup_scripts" / "data" / "16_17"
READY_TIMEOUT = 90.0
PEOPLE = {"alice": 60.0, "bob": 95.0}          # namespace -> body mass, kg


def _suite_command(name: str, mass_kg: float, calibration: Path) -> list[str]:
    return [find_executable("pip_bringup_scripts", "pip_suite"), "--ros-args", "-r", f"__ns:=/{name}",
            "-p", f"physics:frame_prefix:={name}/", "-p", f"physics:humanoid.mass_kg:={mass_kg}",
            "-p", "physics:warmup_frames:=3", "-p", f"imu_ingest:calibration_file:={calibration}",
            "-p", "imu_ingest:calibration.save:=false", "-p", "imu_ingest:sync.input_rate:=60.0"]


def test_two_people_two_namespaces_one_graph(ros_node, tmp_path):
    from pip_msgs.msg import ContactForces
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage

    from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until
    from pip_kinematics.core.imu.calibration_store import CalibrationState, save_calibration_file
    from pip_kinematics.ros.node_common import STREAM_QOS

    node, executor = ros_node
    calibration = save_calibration_file(tmp_path / "calibration.yaml",
                                        CalibrationState(bag_io.read_calibration(SAMPLE_BAG), True, True))
    procs = {name: start_process(_suite_command(name, mass, calibration), name=f"suite_{name}",
                                 env=dict(os.environ), log_dir=tmp_path) for name, mass in PEOPLE.items()}
    joint_states = {name: [] for name in PEOPLE}
    forces = {name: [] for name in PEOPLE}
    tf_frames: set[tuple[str, str]] = set()

    def on_tf(msg):
        tf_frames.update((t.header.frame_id, t.child_frame_id) for t in msg.transforms[:2])

    subs = [node.create_subscription(TFMessage, "/tf", on_tf, STREAM_QOS)]
    for name in PEOPLE:
        subs.append(node.create_subscription(JointState, f"/{name}/joint_states", joint_states[name].append,
                                             STREAM_QOS))
        subs.append(node.create_subscription(ContactForces, f"/{name}/contact_forces", forces[name].append,
                                             STREAM_QOS))
    logs = lambda: "\n".join(f"--- {n}\n{p.read_log()[-2500:]}" for n, p in procs.items())  # noqa: E731
    replays = {}
    try:
        watchers = {name: ReadyWatcher(node, ["imu_ingest", "kinematics", "physics"], namespace=f"/{name}")
                    for name in PEOPLE}
        assert spin_until(executor, lambda: all(w.all_ready for w in watchers.values())
                          or any(p.poll() is not None for p in procs.values()), READY_TIMEOUT), logs()
        assert all(w.all_ready for w in watchers.values()), logs()
        imu_topics = [bag_io.imu_topic(site) for site in bag_io.IMU_SITES]
        for name in PEOPLE:   # both replays at once, each into its person's namespace
            cmd = [find_executable("pip_bringup_scripts", "pip-replay"), str(SAMPLE_BAG), "--namespace", name,
                   "--topics", *imu_topics, "--stamp-map", str(tmp_path / f"{name}_map.json"), "--settle", "1.0",
                   "--node-name", f"replay_{name}"]
            replays[name] = start_process(cmd, name=f"replay_{name}", env=dict(os.environ), log_dir=tmp_path)
        assert spin_until(executor, lambda: all(r.poll() is not None for r in replays.values()), 120.0), logs()
        assert all(r.poll() == 0 for r in replays.values()), {n: r.read_log()[-1500:] for n, r in replays.items()}
        sent = {name: {row[1] for row in json.loads((tmp_path / f"{name}_map.json").read_text())["stamps"]}
                for name in PEOPLE}
        frames = len(bag_io.read_pose_topic(SAMPLE_BAG).stamps)
        stamp = lambda m: m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec  # noqa: E731
        assert spin_until(executor, lambda: all(len({stamp(m) for m in joint_states[n]}) >= frames for n in PEOPLE),
                          20.0), ({n: len(v) for n, v in joint_states.items()}, frames, logs())
    finally:
        for p in list(replays.values()) + list(procs.values()):
            stop_process(p, timeout=10.0, kill_timeout=5.0)
    assert not sent["alice"] & sent["bob"]
    for name, mass in PEOPLE.items():
        got = {stamp(m) for m in joint_states[name]}
        other = sent["bob" if name == "alice" else "alice"]
        assert got <= sent[name] and not got & other, name        # its own frames, every one, none of the other's
        assert len(got) == frames, (name, len(got), frames)
        # its own body: the floor carries on average the weight of THIS person (within 20 %: a walk with a turn)
        fz = np.mean([m.total_force.z for m in forces[name]])
        assert abs(fz - mass * 9.81) < 0.2 * mass * 9.81, (name, fz, mass)
    # one TF tree, both bodies, every frame under its suite's prefix
    assert {("alice/odom", "alice/pelvis"), ("bob/odom", "bob/pelvis"), ("alice/pelvis", "alice/left_hip_a_link"),
            ("bob/pelvis", "bob/left_hip_a_link")} <= tf_frames, tf_frames
    assert all(p.startswith(("alice/", "bob/")) and c.startswith(p.split("/")[0] + "/") for p, c in tf_frames)
    for name, proc in procs.items():
        log = proc.read_log()
        assert "Traceback" not in log and "final counts:" in log, log[-3000:]
