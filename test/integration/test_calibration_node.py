"""Calibration through the running imu_ingest node, driven by a ``--calibration-prefix`` bag (pip-convert layout)
with a known random heading offset R_MI and random mounting rotations R_SB, replayed by ``pip-replay``:

after the HEADING and TPOSE service calls the calibrated ImuFrame orientations equal the ground-truth bone
orientations within 1 degree, ``/pip/calibrated`` (latched) turns true, the recovered calibration matches the
bag's known one, and the calibration is persisted to ``calibration_file``. Every wait is bounded.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from pip_msgs.msg import ImuFrame  # noqa: E402
from pip_msgs.srv import Calibrate  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from pip_bringup_scripts import bag_io, convert  # noqa: E402
from pip_bringup_scripts.processes import start_node, start_process, stop_process  # noqa: E402
from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until, wait_for_matches  # noqa: E402
from pip_kinematics.core.body import rotations as rot  # noqa: E402
from pip_kinematics.core.imu.calibration_store import load_calibration_file  # noqa: E402
from pip_kinematics.core.body.skeleton import IMU_JOINTS, IMU_SITES, Skeleton, forward_kinematics  # noqa: E402
from pip_kinematics.ros.msg_conversions import imu_frame_to_arrays  # noqa: E402
from pip_kinematics.ros.node_common import LATCHED_QOS, STREAM_QOS  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1] / "pip_kinematics"))  # the synthetic-motion helper
from synthetic_motion import walking_motion  # noqa: E402

pytestmark = pytest.mark.integration

READY_TIMEOUT = 30.0
HEADING_S, TPOSE_S, BLEND_S, MOTION_FRAMES = 2.0, 2.0, 0.5, 60
STEP_S = 1.0          # averaging window of each calibration step (the phases leave ~1 s of slack)
SEED = 11


@pytest.fixture(scope="module")
def prefix_bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("calibration_bag")
    opts = convert.ConvertOptions(out=out, calibration_prefix_s=TPOSE_S, heading_s=HEADING_S, blend_s=BLEND_S,
                                  seed=SEED, progress=False)
    content = convert.build_bag_content(walking_motion(MOTION_FRAMES, name="walk_cal"),
                                        convert.random_calibration(SEED), opts, source_format="synthetic")
    return convert.write_bag(content, out / "walk_cal", progress=False)


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_heading_and_tpose_through_the_node(prefix_bag, tmp_path):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    known = bag_io.read_calibration(prefix_bag)
    phases = bag_io.read_take_info(prefix_bag)["calibration_prefix"]
    heading_t0, heading_t1 = phases["heading"]
    tpose_t0, tpose_t1 = phases["tpose"]
    assert not np.allclose(known.heading, np.eye(3)), "the bag must have a real heading offset"

    cal_file = tmp_path / "calibration" / "imu.yaml"
    env = dict(os.environ)
    log_dir = tmp_path / "logs"
    ingest = start_node("pip_kinematics", "imu_ingest", env=env, log_dir=log_dir, ros_args=[
        "-p", f"calibration_file:={cal_file}", "-p", "sync.input_rate:=60.0", "-p", "diagnostics_period:=0.25"])
    replay = None
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_calibration_node", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def logs() -> str:
        return "\n".join(f"--- {p.name} (rc={p.poll()}) ---\n{p.read_log()[-3000:]}" for p in (ingest, replay) if p)

    frames: list = []
    calibrated: list[bool] = []
    diag: list = []
    subs = [node.create_subscription(ImuFrame, "/pip/imu_frame", frames.append, STREAM_QOS),
            node.create_subscription(Bool, "/pip/calibrated", lambda m: calibrated.append(m.data), LATCHED_QOS),
            node.create_subscription(DiagnosticArray, "/diagnostics", lambda a: diag.extend(
                s for s in a.status if s.name == "/pip/imu_ingest"), 50)]
    client = node.create_client(Calibrate, "/pip/imu_ingest/calibrate")

    def call(step: int, duration: float = STEP_S, reference: str = "") -> tuple[Calibrate.Response, int]:
        """Call the service; returns the response and the newest frame stamp seen when it came back."""
        future = client.call_async(Calibrate.Request(step=step, reference_sensor=reference, duration=duration))
        assert spin_until(executor, future.done, 10.0), logs()
        return future.result(), (_stamp(frames[-1]) if frames else 0)

    try:
        ready = ReadyWatcher(node, ["imu_ingest"])
        assert spin_until(executor, lambda: ready.all_ready or ingest.poll() is not None, READY_TIMEOUT), logs()
        assert ready.all_ready and spin_until(executor, client.service_is_ready, READY_TIMEOUT), logs()
        assert wait_for_matches(executor, [subs[0]], READY_TIMEOUT), logs()
        assert spin_until(executor, lambda: bool(calibrated), 10.0) and calibrated[-1] is False
        # no data yet: a step is refused (and says why)
        response, _ = call(Calibrate.Request.HEADING)
        assert not response.accepted and "no synchronised IMU frames" in response.message

        replay = start_process([sys.executable, "-m", "pip_bringup_scripts.replay", str(prefix_bag), "--keep-stamps",
                                "--topics", *[bag_io.imu_topic(s) for s in IMU_SITES]],
                               name="replay", env=env, log_dir=log_dir)
        assert spin_until(executor, lambda: bool(frames) or replay.poll() is not None, READY_TIMEOUT), logs()
        assert heading_t0 <= _stamp(frames[0]) < heading_t0 + 0.5e9, "frames start in the heading phase"

        response, at = call(Calibrate.Request.HEADING, reference="pelvis")
        assert response.accepted, response.message
        assert at + STEP_S * 1e9 < heading_t1 - 0.2e9, "the HEADING window must end inside the heading phase"
        busy, _ = call(Calibrate.Request.TPOSE)
        assert not busy.accepted and "already running" in busy.message
        bad, _ = call(7)
        assert not bad.accepted and "unknown step" in bad.message

        assert spin_until(executor, lambda: frames and _stamp(frames[-1]) >= tpose_t0 + 0.2e9, 10.0), logs()
        response, at = call(Calibrate.Request.TPOSE)
        assert response.accepted, response.message
        assert at + STEP_S * 1e9 < tpose_t1 - 0.2e9, "the TPOSE window must end inside the T-pose phase"
        assert spin_until(executor, lambda: bool(calibrated) and calibrated[-1], 10.0), logs()
        assert spin_until(executor, lambda: replay.poll() is not None, 30.0), logs()
        assert replay.poll() == 0, logs()

        # a late joiner sees the latched state
        late: list[bool] = []
        node.create_subscription(Bool, "/pip/calibrated", lambda m: late.append(m.data), LATCHED_QOS)
        assert spin_until(executor, lambda: bool(late), 10.0) and late[-1] is True
        # the diagnostics say so too (wait for the first message that does: no fixed delay)
        says_calibrated = lambda: next((v for v in ({kv.key: kv.value for kv in s.values} for s in diag)  # noqa: E731
                                        if v.get("calibrated") == "true"), None)
        assert spin_until(executor, lambda: says_calibrated() is not None, 10.0), logs()
        values = says_calibrated()
        assert values["calibration.heading"] == "service" and values["calibration.tpose"] == "service"
        assert values["calibration.last_result"].startswith("tpose done")
    finally:
        codes = [stop_process(p, timeout=10.0, kill_timeout=5.0) for p in (replay, ingest) if p is not None]
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert codes[-1] == 0, logs()

    # calibrated frames == ground-truth bone orientations (within 1 degree)
    gt = bag_io.read_pose_topic(prefix_bag)
    skeleton = Skeleton(bag_io.read_take_info(prefix_bag)["height_m"])
    glob, _ = forward_kinematics(gt.local_rot, skeleton.offsets, gt.root_translation)
    bone = {int(s): glob[k][list(IMU_JOINTS)] for k, s in enumerate(gt.stamps)}
    cal_frames = [imu_frame_to_arrays(m) for m in frames if m.calibrated]
    assert len(cal_frames) >= MOTION_FRAMES + int(BLEND_S * 60), f"only {len(cal_frames)} calibrated frames"
    assert min(f.stamp_ns for f in cal_frames) >= tpose_t0 + STEP_S * 1e9
    errors = np.array([np.degrees(rot.geodesic_angle(rot.quat_to_matrix(f.orientation), bone[f.stamp_ns]))
                       for f in cal_frames])
    assert errors.max() < 1.0, f"max error {errors.max():.3f} deg"
    print(f"calibrated vs ground-truth bone orientation: max {errors.max():.2e} deg over {errors.size} values")
    # the uncalibrated ones before it carry the raw sensor orientation
    assert not frames[0].calibrated

    # the recovered calibration equals the bag's known one, and it was persisted with both parts done
    state = load_calibration_file(cal_file)
    assert state.heading_calibrated and state.tpose_calibrated
    heading_err, sb_err = state.calibration.angle_errors(known)
    assert np.degrees(heading_err) < 0.1 and np.degrees(sb_err).max() < 0.1
