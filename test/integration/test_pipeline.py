"""``pip-pipeline`` on a short converted take at real-time rate, as a real multi-process run (nodes, pip-record,
pip-replay, each in its own process group, one ROS domain):

* the ingest stage alone, on a ``--calibration-prefix`` take calibrated through the node's service by the runner
  (``--calibration service``): ZERO dropped frames, every output stamp equals an input stamp (in the live
  recording) and, in OUT, the input bag's own stamp; latency median / p99 / max reported; the recovered
  calibration equals the bag's known one; the evaluation is skipped with a note (no pose topic);
* the whole chain (imu_ingest, kinematics with the shipped weights, physics) on the demo's sample bag (the CMU
  test take 16_17, converted): ZERO dropped frames, every output stamp of every topic equals an input stamp,
  latency to /pip/joint_states reported (median, p99) and every metric present for both pose topics.

In both, each node's counts in the summary come from its last /diagnostics status in the live recording: built
after its last output, and its main-output counter equals the frames recorded on that topic.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pip_bringup_scripts import bag_io, convert  # noqa: E402
from pip_bringup_scripts.bag_raw import cdr_stamp, read_raw  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1] / "pip_kinematics"))  # the synthetic-motion helper
from synthetic_motion import walking_motion  # noqa: E402

pytestmark = pytest.mark.integration

FRAMES = 120   # 2 s at 60 Hz


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pipeline_bag")
    opts = convert.ConvertOptions(out=out, seed=5, progress=False)
    content = convert.build_bag_content(walking_motion(FRAMES, name="walk_pipe"), convert.random_calibration(5), opts,
                                        source_format="synthetic")
    return convert.write_bag(content, out / "walk_pipe", progress=False)


@pytest.fixture(scope="module")
def prefix_take(tmp_path_factory) -> Path:
    """A take with a calibration prefix: 1 s HEADING, 1 s T-pose, 0.5 s blend, then 1 s of walking."""
    out = tmp_path_factory.mktemp("pipeline_prefix_bag")
    opts = convert.ConvertOptions(out=out, seed=6, calibration_prefix_s=1.0, heading_s=1.0, blend_s=0.5,
                                  progress=False)
    content = convert.build_bag_content(walking_motion(60, name="walk_prefix"), convert.random_calibration(6), opts,
                                        source_format="synthetic")
    return convert.write_bag(content, out / "walk_prefix", progress=False)


def run_pipeline(take: Path, out: Path, *extra: str, timeout: float = 240.0) -> tuple[int, str, dict]:
    cmd = [sys.executable, "-m", "pip_bringup_scripts.pipeline", "--bag", str(take), "--out", str(out),
           "--json", str(out.parent / "summary.json"), "--tail-quiet", "3", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))
    text = proc.stdout + proc.stderr
    summary = json.loads((out.parent / "summary.json").read_text()) if (out.parent / "summary.json").is_file() else {}
    return proc.returncode, text, summary


def _counts_ok(summary: dict, frames: int) -> None:
    """Every node's counts (its last /diagnostics in the recording) cover its last output: ``frames`` counted."""
    main_out = {"imu_ingest": "out:imu_frame", "kinematics": "out:body_kinematics", "physics": "out:joint_states"}
    for stage in summary["stages"]:
        diag = summary["node_diagnostics"][stage]
        assert diag["after_last_output_s"] >= 0.0 and diag["output_counted"], (stage, diag)
        assert summary["node_final_counts"][stage][main_out[stage]] == frames, (stage, summary["node_final_counts"])
    if "physics" in summary["stages"]:     # the optimizer's counters: one QP step per frame but the (re)starts
        phys = summary["node_final_counts"]["physics"]
        assert phys["qp:frames"] + phys["reset"] == frames, phys
        assert phys["qp:ok"] + phys["qp:fallback"] + phys["qp:failed"] == phys["qp:frames"], phys


def _latency_ok(lat: dict | None) -> bool:
    return bool(lat) and lat["count"] > 0 and all(math.isfinite(lat[k]) and lat[k] >= 0.0
                                                   for k in ("median_ms", "p99_ms", "max_ms"))


def test_ingest_plumbing_zero_drops_input_stamps_and_service_calibration(prefix_take, tmp_path):
    """The ingest alone on a --calibration-prefix take, calibrated live through its service by the runner."""
    out = tmp_path / "out_ingest"
    code, text, summary = run_pipeline(prefix_take, out, "--stages", "imu_ingest", "--calibration", "service")
    assert code == 0, text
    frames = bag_io.bag_topics(prefix_take)["/pip/imu/pelvis"][1]
    assert summary["frames_replayed"] == frames
    assert summary["dropped_frames"] == 0 and summary["frames_answered"] == frames, text
    assert summary["unmatched_output_stamps"] == 0
    assert summary["ingest_drops"] == {}
    _counts_ok(summary, frames)
    assert summary["node_final_counts"]["imu_ingest"]["srv:calibrate"] == 2, "HEADING and TPOSE requests counted"
    assert _latency_ok(summary["latency_ms"]), summary["latency_ms"]
    assert "END-TO-END LATENCY" in text and "DROPPED 0" in text
    assert "skipped" in summary["evaluation"], "no pose topic from the ingest alone"
    assert all(c == 0 for c in summary["exit_codes"].values()), summary["exit_codes"]
    # HEADING and TPOSE went through the service and recovered the bag's known calibration
    assert [(c["step"], c["accepted"]) for c in summary["calibration_steps"]] == [("heading", True), ("tpose", True)]
    cal = summary["calibration"]
    assert cal["calibrated"] and cal["heading_error_deg"] < 0.1 and max(cal["device_to_bone_error_deg"]) < 0.1
    # OUT carries the input bag's own stamps, log times = receive (wall) times; the motion frames are calibrated
    in_stamps = [cdr_stamp(r) for _, _, _, r in read_raw(prefix_take, ["/pip/imu/pelvis"])]
    rows = list(read_raw(out, ["/pip/imu_frame"]))
    assert [cdr_stamp(r) for _, _, _, r in rows] == in_stamps
    assert all(log > st + 1e9 for (_, _, log, _), st in zip(rows, in_stamps)), "log time is the wall clock"
    motion_start = bag_io.read_take_info(prefix_take)["calibration_prefix"]["motion_start"]
    frames_out = [m for _, _, _, m in bag_io.read_bag(out, ["/pip/imu_frame"])]
    stamp = lambda m: m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec  # noqa: E731
    assert all(m.calibrated == (stamp(m) >= motion_start) for m in frames_out[:30] + frames_out[-60:])
    assert all(m.calibrated for m in frames_out if stamp(m) >= motion_start)
    assert (out / "pip_pipeline.json").is_file()
    print(f"ingest only: latency {summary['latency_ms']}")




def test_whole_chain_on_a_converted_test_take(tmp_path):
    from pip_bringup_scripts.demo import SAMPLE_BAG

    out = tmp_path / "out_full"
    frames = bag_io.bag_topics(SAMPLE_BAG)["/pip/imu/pelvis"][1]
    code, text, summary = run_pipeline(SAMPLE_BAG, out)
    assert code == 0, text
    topics = summary["topics"]
    assert summary["final_topic"] == "/pip/joint_states"
    assert summary["dropped_frames"] == 0, text
    assert summary["unmatched_output_stamps"] == 0 and all(t["unmatched_stamps"] == 0 for t in topics.values())
    assert all(t["duplicate_stamps"] == 0 for t in topics.values())
    _counts_ok(summary, frames)
    assert summary["ingest_drops"] == {}, summary["node_final_counts"]["imu_ingest"]
    for topic in ("/pip/imu_frame", "/pip/body_kinematics", "/pip/joint_states", "/pip/body_pose"):
        assert topics[topic]["matched_frames"] == frames, (topic, text)
    assert _latency_ok(summary["latency_ms"])
    assert np.isfinite(summary["latency_ms"]["median_ms"]) and np.isfinite(summary["latency_ms"]["p99_ms"])
    evaluation = summary["evaluation"]["topics"]
    for topic in ("/pip/kinematics_pose", "/pip/body_pose"):
        metrics = evaluation[topic]
        for key in ("sip_error_deg", "angular_error_deg", "positional_error_cm", "relative_jitter_km_s3",
                    "absolute_jitter_km_s3", "foot_skating_mm_per_frame", "penetration_mean_mm",
                    "translation_error_end_m", "zmp_distance_m"):
            assert np.isfinite(metrics[key]), (topic, key, text)
    in_stamps = set(bag_io.read_pose_topic(SAMPLE_BAG).stamps.tolist())
    js = [cdr_stamp(r) for _, _, _, r in read_raw(out, ["/pip/joint_states"])]
    assert len(js) == frames and set(js) <= in_stamps, "every output stamp is an input stamp (bag time in OUT)"
    print(f"whole chain: {frames}/{frames} frames, latency {summary['latency_ms']}")
    assert_same_as_offline(SAMPLE_BAG, out, tmp_path / "offline")


def _numbers(value, skip: frozenset = frozenset({"solve_time"})) -> list[float]:
    """Every number of a decoded message, depth first (``skip``: fields that are wall-clock measurements)."""
    import dataclasses

    if dataclasses.is_dataclass(value):
        return [x for f in dataclasses.fields(value) if f.name not in skip and f.name != "__msgtype__"
                for x in _numbers(getattr(value, f.name), skip)]
    if isinstance(value, np.ndarray):
        return value.astype(np.float64).ravel().tolist()
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _numbers(v, skip)]
    if isinstance(value, (bool, int, float, np.number)):
        return [float(value)]
    return []


def assert_same_as_offline(bag: Path, live_out: Path, offline_dir: Path) -> None:
    """Offline is the graph run in one process: ``pip-process`` with its defaults gives, on every topic the nodes
    publish, the same messages as the live run: the same count, the same stamps in the same order and the same
    values. Tolerance: exact (max |difference| 0), since both run the same stage objects on the same bytes; only
    ``solve_time`` (a wall-clock measurement) is left out."""
    from pip_bringup_scripts.process import ProcessOptions, process_bag
    from pip_kinematics.runtime.graph import GRAPH

    offline = Path(process_bag(bag, offline_dir, ProcessOptions())["out"])
    worst = {}
    latched = {t.absolute(GRAPH.namespace) for n in GRAPH.nodes for t in n.publishes if t.qos == "latched"}
    for topic in GRAPH.outputs():
        live = [m for _, _, _, m in bag_io.read_bag(live_out, [topic])]
        off = [m for _, _, _, m in bag_io.read_bag(offline, [topic])]
        if topic in latched:   # states published once (robot_description, /tf_static): the last one is the same;
            # pip-process writes no /pip/calibrated (a state of the live ingest, not a product of the stream)
            if topic != "/pip/calibrated":
                assert live and off and _numbers(live[-1]) == _numbers(off[-1]) and \
                    getattr(live[-1], "data", None) == getattr(off[-1], "data", None), topic
            continue
        assert len(live) == len(off), (topic, len(live), len(off))
        head = lambda m: m.transforms[0].header if topic == "/tf" else m.header  # noqa: E731
        stamp = lambda m: head(m).stamp.sec * 1_000_000_000 + head(m).stamp.nanosec  # noqa: E731
        assert [stamp(m) for m in live] == [stamp(m) for m in off], topic
        a = np.array([_numbers(m) for m in live])
        b = np.array([_numbers(m) for m in off])
        assert a.shape == b.shape, topic
        worst[topic] = float(np.max(np.abs(a - b), initial=0.0, where=np.isfinite(a - b)))
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=topic)
    print(f"live vs offline, max |difference| per topic: {worst}")
    assert all(v == 0.0 for v in worst.values()), worst
