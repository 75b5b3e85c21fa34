"""``pip-replay`` + ``pip-record`` round trip as real processes: the recorded messages are the bag's (byte for
byte apart from the header stamp), restamped by one constant offset (or kept with ``--keep-stamps``), with
receive times as log times; the stamp map; the error exits. Every wait is bounded.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pip_bringup_scripts import bag_io, convert  # noqa: E402
from pip_bringup_scripts.bag_raw import cdr_stamp, read_raw, with_cdr_stamp  # noqa: E402
from pip_bringup_scripts.processes import start_process, stop_process  # noqa: E402
from pip_kinematics.core.body.skeleton import IMU_SITES  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1] / "pip_kinematics"))  # the synthetic-motion helper
from synthetic_motion import walking_motion  # noqa: E402

pytestmark = pytest.mark.integration

FRAMES = 60
TOPICS = [bag_io.imu_topic(s) for s in IMU_SITES] + [bag_io.GROUND_TRUTH_TOPIC]
TYPES = {**{bag_io.imu_topic(s): bag_io.IMU_TYPE for s in IMU_SITES}, bag_io.GROUND_TRUTH_TOPIC: bag_io.BODY_POSE_TYPE}


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay_bag")
    opts = convert.ConvertOptions(out=out, seed=3, progress=False)
    content = convert.build_bag_content(walking_motion(FRAMES, name="walk_rr"), convert.random_calibration(3), opts,
                                        source_format="synthetic")
    return convert.write_bag(content, out / "walk_rr", progress=False)


def _module(name: str, *args: str) -> list[str]:
    return [sys.executable, "-m", f"pip_bringup_scripts.{name}", *map(str, args)]


def _wait(proc, timeout: float) -> int | None:
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    return proc.poll()


def _round_trip(bag: Path, tmp_path: Path, *replay_args: str) -> tuple[Path, dict, str, str]:
    env = dict(os.environ)
    out = tmp_path / "recorded"
    rec = start_process(_module("record", "--out", out, "--discovery-timeout", "0.5",
                                *[f"{t}:{TYPES[t]}" for t in TOPICS]), name="record", env=env, log_dir=tmp_path)
    replay = None
    try:
        # the recorder subscribes at once (explicit types); the replay waits until it is matched
        replay = start_process(_module("replay", bag, "--stamp-map", tmp_path / "map.json", "--wait-timeout", "30",
                                       *replay_args), name="replay", env=env, log_dir=tmp_path)
        assert _wait(replay, 60.0) == 0, replay.read_log() + rec.read_log()
        time.sleep(0.3)
    finally:
        code = stop_process(rec, timeout=10.0, kill_timeout=5.0)
        if replay is not None:
            stop_process(replay)
    assert code == 0, rec.read_log()
    return out, json.loads((tmp_path / "map.json").read_text()), replay.read_log(), rec.read_log()


def test_round_trip_restamped(bag, tmp_path):
    out, stamp_map, replay_log, rec_log = _round_trip(bag, tmp_path)
    assert f"published {FRAMES * len(TOPICS)} messages ({FRAMES} distinct stamps)" in replay_log
    assert "wrote" in rec_log and "Traceback" not in rec_log + replay_log
    original = {(t, cdr_stamp(r)): r for t, _, _, r in read_raw(bag)}
    recorded = list(read_raw(out))
    assert bag_io.bag_topics(out) == {t: (TYPES[t], FRAMES) for t in TOPICS}
    offset = stamp_map["offset_ns"]
    assert offset > 0 and not stamp_map["keep_stamps"]
    rows = np.array(stamp_map["stamps"])
    assert rows.shape == (FRAMES, 3)
    np.testing.assert_array_equal(rows[:, 1] - rows[:, 0], offset)   # one constant offset
    publish = dict(zip(rows[:, 1].tolist(), rows[:, 2].tolist()))
    lat = []
    for topic, msgtype, log_ns, raw in recorded:
        sent = cdr_stamp(raw)
        orig = sent - offset
        assert with_cdr_stamp(raw, orig) == original[(topic, orig)], "same bytes apart from the stamp"
        assert log_ns >= publish[sent], "log time = receive time, after the publish"
        lat.append((log_ns - publish[sent]) / 1e6)
    assert np.median(lat) < 50.0, f"median transport latency {np.median(lat):.1f} ms"
    # real time: the 60 frames took about one second to publish
    assert 0.9e9 < rows[-1, 2] - rows[0, 2] < 1.5e9


def test_round_trip_keep_stamps_at_double_rate(bag, tmp_path):
    out, stamp_map, replay_log, _ = _round_trip(bag, tmp_path, "--keep-stamps", "--rate", "2.0", "--topics",
                                                *TOPICS[:6])
    assert stamp_map["keep_stamps"] and stamp_map["offset_ns"] == 0
    rows = np.array(stamp_map["stamps"])
    np.testing.assert_array_equal(rows[:, 0], rows[:, 1])
    assert rows[-1, 2] - rows[0, 2] < 0.75e9, "rate 2: about half a second"
    original = {(t, cdr_stamp(r)): r for t, _, _, r in read_raw(bag)}
    recorded = list(read_raw(out))
    assert len(recorded) == FRAMES * 6 and all(original[(t, cdr_stamp(r))] == r for t, _, _, r in recorded)


def test_replay_errors(bag, tmp_path):
    env = dict(os.environ)
    missing = start_process(_module("replay", tmp_path / "nope"), name="missing", env=env, log_dir=tmp_path)
    topic = start_process(_module("replay", bag, "--topics", "/nope"), name="topic", env=env, log_dir=tmp_path)
    alone = start_process(_module("replay", bag, "--wait-timeout", "0.5"), name="alone", env=env, log_dir=tmp_path)
    assert _wait(missing, 30.0) == 2 and "no such bag" in missing.read_log()
    assert _wait(topic, 30.0) == 2 and "no topic(s) /nope" in topic.read_log()
    assert _wait(alone, 30.0) == 3 and "subscriber(s)" in alone.read_log()


def test_record_refuses_an_existing_output(bag, tmp_path):
    rec = start_process(_module("record", "--out", bag, "/pip/imu/pelvis"), name="rec", env=dict(os.environ),
                        log_dir=tmp_path)
    assert _wait(rec, 30.0) == 2 and "exists already" in rec.read_log()
