"""pip-pipeline's report from a live recording, without ROS processes: each node's counts are read from its LAST
``/diagnostics`` status in the recording (:func:`pipeline.node_diagnostics`), on small fabricated bags written with
the project's bag writer (DiagnosticArray messages laid out as NodeHealth builds them: one status named after the
node's fully qualified name, the counters first as ``str(int)``, then text values, then ``ready``)."""
from __future__ import annotations

import argparse
import struct

import numpy as np
import pytest

from pip_bringup_scripts import bag_io, pipeline
from pip_bringup_scripts.bag_raw import RawBagWriter

NS = 1_000_000_000
T0 = 1_700_000_000 * NS   # wall-clock times, as the live run's


def _status(name: str, counts: dict[str, int], values: dict[str, str] | None = None, level: int = 0,
            message: str = "running"):
    t = bag_io.typestore().types
    kv = [t["diagnostic_msgs/msg/KeyValue"](key=k, value=str(v)) for k, v in counts.items()]
    kv += [t["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in (values or {}).items()]
    kv.append(t["diagnostic_msgs/msg/KeyValue"](key="ready", value="true"))
    return t["diagnostic_msgs/msg/DiagnosticStatus"](level=level, name=name, message=message, hardware_id="",
                                                     values=kv)


def _array(stamp_ns: int, *statuses):
    t = bag_io.typestore().types
    return t["diagnostic_msgs/msg/DiagnosticArray"](header=bag_io._header(stamp_ns, ""), status=list(statuses))


def _frame_bytes(stamp_ns: int) -> bytes:
    """Enough of a serialized stamped message for the raw readers: CDR LE encapsulation + header.stamp."""
    sec, nsec = divmod(stamp_ns, NS)
    return b"\x00\x01\x00\x00" + struct.pack("<iI", sec, nsec) + bytes(8)


def _write_live(path, diagnostics: list[tuple[int, object]], outputs: dict[str, list[int]]):
    """A live recording: (log time, DiagnosticArray) on /diagnostics, and frames on output topics at log times."""
    rows = [(log, "diag", msg) for log, msg in diagnostics]
    rows += [(log, topic, None) for topic, logs in outputs.items() for log in logs]
    with RawBagWriter(path) as w:
        for log, what, msg in sorted(rows, key=lambda r: r[0]):
            if what == "diag":
                w.write(pipeline.DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray", log, msg)
            else:
                w.write_raw(what, pipeline.FINAL_TYPES[what], log, _frame_bytes(log - 5_000_000))
    return path


INGEST_COUNTS = {"in:imu/pelvis": 120, "out:imu_frame": 120, "drop:late": 0, "drop:duplicate": 2, "frames_in": 122}
INGEST_VALUES = {"rate:imu/pelvis": "60.0", "input_rate_hz": "60.00", "calibrated": "true",
                 "timed_out_sensors": "", "calibration_file": "/tmp/calibration.yaml"}


@pytest.fixture()
def live(tmp_path):
    """Ingest and kinematics for 2 s: periodic statuses every second, the ingest's last one after the tail,
    the kinematics' last one 0.4 s before its last frame; one array holds both nodes, one a foreign node."""
    frames = [T0 + k * NS // 60 for k in range(120)]                 # last frame received at ~T0 + 1.98 s
    diags = [
        (T0 + 1 * NS, _array(T0 + 1 * NS - 1000, _status("/pip/imu_ingest", {**INGEST_COUNTS, "out:imu_frame": 60}),
                             _status("/pip/kinematics", {"in:imu_frame": 59, "out:body_kinematics": 59}))),
        (T0 + NS + 2000, _array(T0 + NS + 1500, _status("/pip/pipeline_runner", {"out:imu_frame": 999}))),
        (T0 + 16 * NS // 10, _array(T0 + 16 * NS // 10, _status("/pip/kinematics",
                                                                 {"in:imu_frame": 96, "out:body_kinematics": 96},
                                                                 {"step_ms_median": "1.234", "weights": "/w.pt"},
                                                                 level=1, message="slow"))),
        (T0 + 3 * NS + 3000, _array(T0 + 3 * NS, _status("/pip/imu_ingest", INGEST_COUNTS, INGEST_VALUES))),
    ]
    return _write_live(tmp_path / "live", diags, {"/pip/imu_frame": frames, "/pip/body_kinematics": frames})


def test_last_status_of_each_node_counters_and_values(live):
    d = pipeline.node_diagnostics(live, ["imu_ingest", "kinematics", "physics"])
    assert list(d) == ["imu_ingest", "kinematics"], "physics published nothing: absent, not empty"
    ingest, kin = d["imu_ingest"], d["kinematics"]
    assert ingest["counts"] == INGEST_COUNTS, "the counters of the LAST status, integers only"
    assert ingest["values"] == {**INGEST_VALUES, "ready": "true"}, "text values (rates, states, paths) apart"
    assert ingest["status_name"] == "/pip/imu_ingest" and ingest["level"] == 0 and ingest["message"] == "running"
    assert ingest["statuses"] == 2 and kin["statuses"] == 2, "the foreign node's status is not counted"
    assert ingest["stamp_ns"] == T0 + 3 * NS and ingest["log_time_ns"] == T0 + 3 * NS + 3000
    assert kin["counts"] == {"in:imu_frame": 96, "out:body_kinematics": 96}
    assert kin["values"]["step_ms_median"] == "1.234" and kin["level"] == 1 and kin["message"] == "slow"


def test_age_relative_to_the_last_output_and_the_output_check(live):
    d = pipeline.node_diagnostics(live, ["imu_ingest", "kinematics"])
    last_frame = T0 + 119 * NS // 60
    ingest, kin = d["imu_ingest"], d["kinematics"]
    assert ingest["output_messages"] == 120 and ingest["last_output_log_ns"] == last_frame
    assert ingest["after_last_output_s"] == pytest.approx((T0 + 3 * NS - last_frame) / 1e9)
    assert ingest["after_last_output_s"] > 0 and ingest["output_counted"]
    assert kin["after_last_output_s"] == pytest.approx((T0 + 16 * NS // 10 - last_frame) / 1e9)
    assert kin["after_last_output_s"] < 0 and not kin["output_counted"], "96 counted, 120 recorded"
    lines = pipeline.diagnostics_lines(d, ["imu_ingest", "kinematics", "physics"])
    assert "after its last output" in lines[0] and "out:imu_frame=120 = 120 recorded" in lines[0]
    assert "BEFORE its last output" in lines[1] and "out:body_kinematics=96 != 120 recorded" in lines[1]
    assert "no /diagnostics" in lines[2]


def test_last_is_by_header_stamp_and_no_recording_is_empty(tmp_path):
    """Two statuses of one node received out of stamp order: the newer stamp wins; a missing recording -> {}."""
    diags = [(T0 + 2 * NS, _array(T0 + 2 * NS - 10, _status("/pip/imu_ingest", {"out:imu_frame": 7}))),
             (T0 + 2 * NS + 5, _array(T0 + NS, _status("/pip/imu_ingest", {"out:imu_frame": 3})))]
    live = _write_live(tmp_path / "live", diags, {})
    d = pipeline.node_diagnostics(live, ["imu_ingest"])["imu_ingest"]
    assert d["counts"] == {"out:imu_frame": 7} and d["last_output_log_ns"] is None
    assert d["after_last_output_s"] is None and d["output_messages"] == 0
    assert "no output recorded" in pipeline.diagnostics_lines({"imu_ingest": d}, ["imu_ingest"])[0]
    assert pipeline.node_diagnostics(tmp_path / "absent", ["imu_ingest"]) == {}


def test_summary_fields_from_the_recording(live, tmp_path):
    """collect_figures: the summary keys the tests and pip-bench/pip-demo read, counts from the diagnostics."""
    frames = [T0 + k * NS // 60 for k in range(120)]
    sent = np.array([f - 5_000_000 for f in frames], dtype=np.int64)   # the stamps _frame_bytes wrote
    stamp_map = {"bag": sent - T0, "sent": sent, "publish": sent + 1_000_000, "doc": {"offset_ns": T0}}
    plan = pipeline.Plan(summary={}, imu_topics=[], log_dir=tmp_path, stages=["imu_ingest", "kinematics"],
                         node_args={}, calibration_note="", prefix=None)
    assert plan.live == live
    diags = pipeline.node_diagnostics(plan.live, plan.stages)
    fields = pipeline.collect_figures(argparse.Namespace(bag=None), plan, stamp_map, diags)
    assert fields["frames_replayed"] == 120 and fields["frames_answered"] == 120 and fields["dropped_frames"] == 0
    assert fields["final_topic"] == "/pip/body_kinematics" and fields["unmatched_output_stamps"] == 0
    assert fields["ingest_drops"] == {"duplicate": 2}, "drop:<cause> counters that are not zero"
    assert fields["node_final_counts"] == {"imu_ingest": INGEST_COUNTS,
                                           "kinematics": {"in:imu_frame": 96, "out:body_kinematics": 96}}
    assert "counts" not in fields["node_diagnostics"]["imu_ingest"]
    assert fields["node_diagnostics"]["kinematics"]["after_last_output_s"] < 0
    assert fields["latency_ms"]["count"] == 120 and fields["stamp_offset_ns"] == T0


def test_split_status_values_integers_are_counters():
    t = bag_io.typestore().types
    kv = [t["diagnostic_msgs/msg/KeyValue"](key=k, value=v)
          for k, v in (("out:x", "12"), ("drop:y", "0"), ("neg", "-3"), ("rate", "60.0"), ("ready", "true"),
                       ("path", "/a/1"), ("empty", ""), ("not_ok_frames", "4"))]
    counts, other = pipeline.split_status_values(kv)
    assert counts == {"out:x": 12, "drop:y": 0, "neg": -3, "not_ok_frames": 4}, "an integer value counts too"
    assert other == {"rate": "60.0", "ready": "true", "path": "/a/1", "empty": ""}
