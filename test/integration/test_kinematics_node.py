"""The kinematics node as a real process: readiness after warm-up, outputs with the input stamps, SIGINT exit 0,
and exit status 2 with a clear message for missing or malformed weights.

The weights are an UNTRAINED fixture (a tiny random stack written into the test's tmp dir with
``networks.save_weights``): these tests check the node's plumbing, not accuracy.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from geometry_msgs.msg import Quaternion, Vector3  # noqa: E402
from pip_msgs.msg import BodyKinematics, BodyPose, ImuFrame  # noqa: E402

from pip_bringup_scripts.processes import stop_process  # noqa: E402
from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until, wait_for_matches  # noqa: E402
from pip_kinematics.core.body.skeleton import IMU_SITES, JOINT_NAMES  # noqa: E402
from pip_kinematics.ros.node_common import STREAM_QOS  # noqa: E402

pytestmark = pytest.mark.integration

READY_TIMEOUT = 60.0   # process start (torch import, TorchScript warm-up) on 2 busy cores
FLOW_TIMEOUT = 20.0




def _ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _frame(k: int, calibrated: bool = True) -> ImuFrame:
    msg = ImuFrame(sensor_names=list(IMU_SITES), calibrated=calibrated)
    msg.header.frame_id = "odom"
    msg.header.stamp.sec = 100 + k // 60
    msg.header.stamp.nanosec = int(round((k % 60) * 1e9 / 60))
    a = 0.05 * k
    msg.orientation = [Quaternion(x=0.0, y=0.0, z=math.sin(a / 2), w=math.cos(a / 2))] * 6
    msg.free_acceleration = [Vector3(x=0.1 * math.sin(a), y=0.0, z=0.0)] * 6
    return msg




CONFIG_YAML = Path(__file__).resolve().parents[2] / "pip_kinematics" / "config" / "kinematics.yaml"


def test_outputs_carry_the_input_stamps_and_sigint_exits_0(start_ros_node, ros_node, untrained_weights):
    node, executor = ros_node
    proc = start_ros_node("pip_kinematics", "kinematics", ros_args=["--params-file", str(CONFIG_YAML),
                                                                     "-p", f"weights:={untrained_weights}",
                                                                     "-p", "warmup_frames:=3"])
    got = {"body_kinematics": [], "kinematics_pose": []}
    subs = [node.create_subscription(BodyKinematics, "/pip/body_kinematics", got["body_kinematics"].append,
                                     STREAM_QOS),
            node.create_subscription(BodyPose, "/pip/kinematics_pose", got["kinematics_pose"].append, STREAM_QOS)]
    pub = node.create_publisher(ImuFrame, "/pip/imu_frame", STREAM_QOS)
    ready = ReadyWatcher(node, ["kinematics"])
    assert spin_until(executor, lambda: ready.all_ready or proc.poll() is not None, READY_TIMEOUT), proc.read_log()
    assert ready.state["kinematics"] is True, proc.read_log()
    assert wait_for_matches(executor, [pub] + subs, FLOW_TIMEOUT), proc.read_log()

    sent = []
    for k in range(8):
        msg = _frame(k)
        sent.append(_ns(msg.header))
        pub.publish(msg)
        spin_until(executor, lambda: False, 1.0 / 60.0)
    done = lambda: all(len(v) >= len(sent) for v in got.values())  # noqa: E731
    assert spin_until(executor, done, FLOW_TIMEOUT), f"{ {k: len(v) for k, v in got.items()} }\n{proc.read_log()}"

    for topic, msgs in got.items():
        assert [_ns(m.header) for m in msgs] == sent, topic
        assert all(m.header.frame_id == "odom" for m in msgs)
    kin = got["body_kinematics"][0]
    assert list(kin.joint_names) == list(JOINT_NAMES)
    assert len(kin.local_rotation) == len(kin.joint_velocity) == len(kin.joint_position) == 24
    assert len(kin.contact_probability) == 2 and all(0.0 <= c <= 1.0 for c in kin.contact_probability)
    pose = got["kinematics_pose"][0]
    assert len(pose.joint_position) == 24 and pose.joint_position[0] == pose.root_translation
    assert abs(pose.root_translation.z - 0.9) < 0.2  # starts at the T-pose pelvis height

    assert stop_process(proc, timeout=10.0, kill_timeout=5.0) == 0, proc.read_log()
    log = proc.read_log()
    assert "final counts:" in log and "out:body_kinematics=8" in log and "Traceback" not in log, log


@pytest.mark.parametrize("problem", ["missing", "malformed"])
def test_bad_weights_exit_2_with_a_clear_message(start_ros_node, tmp_path, problem, wait_exit):
    path = tmp_path / "weights.pt"
    if problem == "malformed":
        path.write_bytes(b"this is not a torch file\n" * 10)
    proc = start_ros_node("pip_kinematics", "kinematics", ros_args=["-p", f"weights:={path}"],
                          name=f"kinematics_{problem}")
    assert wait_exit(proc, READY_TIMEOUT) == 2, proc.read_log()
    log = proc.read_log()
    expected = "weights file not found" if problem == "missing" else "cannot load kinematics weights"
    assert expected in log and str(path) in log, log
    assert "Traceback" not in log, log


def _in_process_node(weights, **params):
    """A KinematicsNode on a private context (no DDS traffic needed: frames go straight into the callback, as the
    CDR bytes its raw subscription hands it; what it publishes comes back as messages)."""
    import rclpy
    from pip_msgs.msg import BodyKinematics, BodyPose
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message
    from rclpy.signals import SignalHandlerOptions

    from pip_kinematics.ros.kinematics_node import KinematicsNode

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    overrides = [Parameter("weights", value=str(weights)), Parameter("warmup_frames", value=1)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    node = KinematicsNode(context=ctx, parameter_overrides=overrides)
    out = []
    node.pubs["body_kinematics"].publish = lambda m: out.append(("kin", deserialize_message(m, BodyKinematics)))
    node.pubs["kinematics_pose"].publish = lambda m: out.append(("pose", deserialize_message(m, BodyPose)))
    return node, ctx, out


def _feed(node, msg) -> None:
    from rclpy.serialization import serialize_message

    node._on_frame(serialize_message(msg))


def test_stream_rules_uncalibrated_invalid_duplicate_gap(untrained_weights):
    import rclpy
    import numpy as np

    from pip_kinematics.core.body.root_translation import integrate as integrate_root_translation

    node, ctx, out = _in_process_node(untrained_weights, process_uncalibrated=True)
    try:
        for k in range(3):
            _feed(node, _frame(k, calibrated=False))           # processed anyway (warned)
        _feed(node, _frame(3))                                 # first calibrated frame: reset to the T-pose
        bad = _frame(4)
        bad.free_acceleration = []
        _feed(node, bad)                                       # invalid: dropped
        node._on_frame(b"\x00\x01\x00\x00 not an ImuFrame")      # malformed bytes: dropped
        _feed(node, _frame(3))                                 # duplicate stamp: dropped
        for k in (4, 5, 6, 120, 121):                          # 120: a 1.9 s gap -> re-seed
            _feed(node, _frame(k))
        c = node.health.counts
        assert c["uncalibrated"] == 3 and c["reset:calibrated"] == 1 and c["drop:invalid"] == 1
        assert c["drop:malformed"] == 1
        assert c["drop:duplicate"] == 1 and c["reseed:gap"] == 1 and c["out:body_kinematics"] == 9
        poses = [m for kind, m in out if kind == "pose"]
        assert len(poses) == 9
        # after the reset the translation restarts at (0, 0, T-pose pelvis height) and integrates the root velocity
        after = poses[3:]
        kins = [m for kind, m in out if kind == "kin"][3:]
        stamps = np.array([_ns(m.header) for m in after])
        v = np.array([[m.joint_velocity[0].x, m.joint_velocity[0].y, m.joint_velocity[0].z] for m in kins])
        start = np.array([0.0, 0.0, node.stage.skeleton.pelvis_height])
        expected = integrate_root_translation(stamps, v, start, 0.5)
        got = np.array([[m.root_translation.x, m.root_translation.y, m.root_translation.z] for m in after])
        np.testing.assert_allclose(got, expected, atol=1e-9)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_no_pose_before_calibration_by_default(untrained_weights):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus

    node, ctx, out = _in_process_node(untrained_weights)
    try:
        assert node.params["process_uncalibrated"] is False
        for k in range(3):
            _feed(node, _frame(k, calibrated=False))
        assert node.health.counts["drop:uncalibrated"] == 3 and out == []          # nothing reaches a robot
        assert node.health._level == DiagnosticStatus.WARN
        assert node.health._message.startswith("waiting for calibration")         # the diagnostics say why
        _feed(node, _frame(3))
        assert len(out) == 2 and node.health._level == DiagnosticStatus.OK       # BodyKinematics + BodyPose
        assert node.health._message == "running"
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
