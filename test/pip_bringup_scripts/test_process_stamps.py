"""pip-process handles IMU stamps and bad samples as the live ingest does (the node's ImuSynchronizer): duplicate,
backwards and gapped stamps and bad quaternions are dropped and counted by cause and sensor, reported in the
summary; a sensor whose samples are all bad fails the bag with one line naming it. Also: the sample bag's
calibration prefix without a heading window falls back to the known calibration in the default ``auto`` mode.

The bags are fabricated from one pip-convert bag (a short synthetic walk) by rewriting its messages.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "pip_kinematics"))
from synthetic_motion import walking_motion  # noqa: E402

from pip_bringup_scripts import bag_io  # noqa: E402
from pip_bringup_scripts.convert import ConvertOptions, convert_take, random_calibration  # noqa: E402
from pip_bringup_scripts.process import (  # noqa: E402
    ProcessOptions, drops_line, ingest_sync_config, main, prefix_problem, process_bag,
)
from pip_kinematics.core.body.skeleton import IMU_SITES  # noqa: E402

torch.set_num_threads(1)
FRAMES = 48
INGEST = ProcessOptions(stages=("ingest",))
SAMPLE_BAG = Path(__file__).resolve().parents[2] / "pip_bringup_scripts" / "data" / "16_17"


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("clean")
    return convert_take(walking_motion(FRAMES, name="walk_s"), ConvertOptions(out=out, progress=False),
                        source_format="synthetic", calibration=random_calibration(5))


def _index(topic: str) -> int | None:
    return IMU_SITES.index(topic.rsplit("/", 1)[1]) if topic.startswith("/pip/imu/") else None


def rewrite(src: Path, dst: Path, edit: Callable[[str, int, int, object], Iterable[tuple[int, object]]]) -> Path:
    """A copy of bag ``src`` at ``dst`` (metadata kept) whose every message goes through
    ``edit(topic, k, log_ns, msg) -> [(log_ns, msg), ...]`` (k: the message's index on its topic)."""
    counts: dict[str, int] = {}
    with bag_io.BagWriter(dst) as w:
        w.set_calibration(bag_io.read_calibration(src))
        w.set_metadata("take", bag_io.read_take_info(src))
        for topic, msgtype, log_ns, msg in bag_io.read_bag(src):
            k = counts.get(topic, 0)
            counts[topic] = k + 1
            for t, m in edit(topic, k, log_ns, msg):
                w.write(topic, msgtype, t, m)
    return dst


def with_stamp(msg, stamp_ns: int):
    stamp = dataclasses.replace(msg.header.stamp, sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return dataclasses.replace(msg, header=dataclasses.replace(msg.header, stamp=stamp))


def header_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def imu_frame_stamps(out: Path) -> np.ndarray:
    return np.array([header_ns(m) for _, _, _, m in bag_io.read_bag(out, ["/pip/imu_frame"])], dtype=np.int64)


def test_a_clean_bag_passes_through_unchanged(clean, tmp_path):
    """The synchroniser changes nothing on a clean 60 Hz bag: one frame per sample stamp, none resampled, and
    the calibrated orientations are the known calibration applied to the bag's samples."""
    from pip_kinematics.core.body import rotations as rot
    from pip_kinematics.core.imu.ingest import ingest

    stamps, r_is, f_s = bag_io.read_imu_arrays(clean)
    s = process_bag(clean, tmp_path, INGEST)
    assert s["frames"] == FRAMES and s["ingest"]["drops"] == {} and drops_line(s["ingest"]) is None
    assert s["ingest"]["resampling"] is False
    frames = [m for _, _, _, m in bag_io.read_bag(s["out"], ["/pip/imu_frame"])]
    np.testing.assert_array_equal([header_ns(m) for m in frames], stamps)
    assert all(m.calibrated and not m.resampled for m in frames)
    cal = bag_io.read_calibration(clean)
    for k in (0, FRAMES // 2, FRAMES - 1):
        r_mb, a_m = ingest(r_is[k], f_s[k], cal)
        q = np.array([[o.x, o.y, o.z, o.w] for o in frames[k].orientation])
        np.testing.assert_allclose(rot.quat_to_matrix(q), r_mb, atol=1e-12)
        np.testing.assert_allclose([[a.x, a.y, a.z] for a in frames[k].free_acceleration], a_m, atol=1e-12)


def test_the_node_configuration_is_used():
    from pip_kinematics.runtime.ingest_stage import PARAMETERS

    cfg, defaults = ingest_sync_config(), {p.name: p.default for p in PARAMETERS}
    assert cfg.tolerance_s == defaults["sync.tolerance"] and cfg.sensor_timeout_s == defaults["sync.sensor_timeout"]
    assert cfg.quaternion_norm_tolerance == defaults["validation.quaternion_norm_tolerance"]
    assert IMU_SITES[cfg.stamp_sensor] == defaults["sync.stamp_sensor"] == "pelvis"


def test_duplicated_messages_are_dropped_and_counted(clean, tmp_path):
    def dup(topic, k, log_ns, msg):
        return [(log_ns, msg)] * (2 if _index(topic) is not None and 10 <= k < 20 else 1)

    bag = rewrite(clean, tmp_path / "dup", dup)
    s = process_bag(bag, tmp_path / "out", INGEST)
    assert s["frames"] == FRAMES                                  # not 48 + 10
    assert s["ingest"]["drops"] == {"duplicate": 60}
    assert s["ingest"]["drops_by_sensor"] == {site: {"duplicate": 10} for site in IMU_SITES}
    stamps = imu_frame_stamps(Path(s["out"]))
    np.testing.assert_array_equal(stamps, bag_io.read_imu_arrays(clean)[0])
    assert any("duplicate 60 (left_forearm 10" in n for n in s["notes"])


def test_backwards_stamps_are_dropped_and_counted(clean, untrained_weights, tmp_path):
    """Ten frames stamped 0.25 s in the past (all six sensors): dropped as stamp_backwards, the output stamps
    stay strictly increasing, the gap they leave is counted, and the whole pipeline runs on what is left."""
    grid = bag_io.read_imu_arrays(clean)[0]

    def back(topic, k, log_ns, msg):
        if _index(topic) is not None and 20 <= k < 30:
            msg = with_stamp(msg, int(grid[k - 15]))
        return [(log_ns, msg)]

    bag = rewrite(clean, tmp_path / "back", back)
    s = process_bag(bag, tmp_path / "out", ProcessOptions(weights=str(untrained_weights)))
    assert s["frames"] == FRAMES - 10
    assert s["ingest"]["drops"] == {"stamp_backwards": 60}
    assert all(c == {"stamp_backwards": 10} for c in s["ingest"]["drops_by_sensor"].values())
    assert s["ingest"]["events"]["gap"] == 6 and s["ingest"]["events"]["missing_frames"] == 10
    out = Path(s["out"])
    for topic in ("/pip/imu_frame", "/pip/body_kinematics", "/pip/body_pose"):
        stamps = np.array([header_ns(m) for _, _, _, m in bag_io.read_bag(out, [topic])])
        assert len(stamps) == FRAMES - 10 and np.all(np.diff(stamps) > 0), topic
    # the process metadata records the report
    assert bag_io._pip_meta(out, "process")["ingest"]["drops"] == {"stamp_backwards": 60}


def test_a_gap_is_counted_not_filled(clean, tmp_path):
    def gap(topic, k, log_ns, msg):
        return [] if _index(topic) is not None and 20 <= k < 30 else [(log_ns, msg)]

    s = process_bag(rewrite(clean, tmp_path / "gap", gap), tmp_path / "out", INGEST)
    assert s["frames"] == FRAMES - 10 and s["ingest"]["dropped"] == 0
    assert s["ingest"]["events"] == {"gap": 6, "frame_gap": 1, "missing_frames": 10}


def test_bad_pelvis_quaternions_are_named_and_dropped(clean, tmp_path, capsys):
    def bad(topic, k, log_ns, msg):
        if topic == bag_io.imu_topic("pelvis") and 10 <= k < 20:
            q = msg.orientation
            msg = dataclasses.replace(msg, orientation=dataclasses.replace(q, x=2 * q.x + 0.5, w=2 * q.w))
        return [(log_ns, msg)]

    bag = rewrite(clean, tmp_path / "badq", bad)
    s = process_bag(bag, tmp_path / "out", INGEST)
    assert s["frames"] == FRAMES - 10
    per = s["ingest"]["drops_by_sensor"]
    assert per["pelvis"] == {"bad_quaternion": 10}
    # the other sensors' samples of those frames have no pelvis partner: unmatched, as in the node
    assert all(per[site] == {"unmatched": 10} for site in IMU_SITES if site != "pelvis")
    assert "bad_quaternion 10 (pelvis 10)" in drops_line(s["ingest"])
    # the CLI says it, once, on stderr, even with --quiet
    assert main([str(bag), "--out", str(tmp_path / "cli"), "--stages", "ingest", "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0] and "bad_quaternion 10 (pelvis 10)" in err[0]


def test_a_sensor_with_only_bad_samples_fails_the_bag_naming_it(clean, tmp_path, capsys):
    def nan(topic, k, log_ns, msg):
        if topic == bag_io.imu_topic("left_shank"):
            msg = dataclasses.replace(msg, orientation=dataclasses.replace(msg.orientation, x=float("nan")))
        return [(log_ns, msg)]

    bag = rewrite(clean, tmp_path / "nan", nan)
    with pytest.raises(bag_io.BagError, match=f"IMU left_shank: all {FRAMES} samples dropped \\(nan {FRAMES}\\)"):
        process_bag(bag, tmp_path / "direct", INGEST)
    assert main([str(bag), "--out", str(tmp_path / "cli"), "--stages", "ingest", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "left_shank" in err[0] and err[0].startswith("pip-process: error:")
    assert not (tmp_path / "cli" / "nan").exists()


# ------------------------------------------------------------------------------ the sample bag, defaults


def test_an_empty_prefix_window_is_named():
    stamps = np.arange(10) * 10
    ok = {"heading": [0, 30], "tpose": [30, 60]}
    assert prefix_problem(stamps, ok) is None
    assert "heading window [30, 30) ns is empty" in prefix_problem(stamps, {"heading": [30, 30], "tpose": [30, 60]})
    assert "no IMU frame" in prefix_problem(stamps, {"heading": [0, 30], "tpose": [200, 300]})


def test_the_sample_bag_processes_with_default_options(tmp_path):
    """The shipped sample bag has a T-pose prefix without the heading phase (heading window [1e9, 1e9) ns):
    ``auto`` uses its known calibration and says so; ``prefix`` refuses it in one line."""
    s = process_bag(SAMPLE_BAG, tmp_path, INGEST)
    assert s["calibration"] == "known" and s["frames"] == 439 and s["ingest"]["dropped"] == 0
    assert any("heading window [1000000000, 1000000000) ns is empty" in n and "known calibration" in n
               for n in s["notes"])
    heading, sb = bag_io.read_calibration(s["out"]).angle_errors(bag_io.read_calibration(SAMPLE_BAG))
    assert heading < 1e-12 and sb.max() < 1e-12
    with pytest.raises(ValueError, match="--calibration prefix: the calibration prefix's heading window"):
        process_bag(SAMPLE_BAG, tmp_path / "p", ProcessOptions(stages=("ingest",), calibration="prefix"))

