"""The kinematics node as a real process: readiness after warm-up, outputs with the input stamps, SIGINT exit 0,
and exit status 2 with a clear message for missing or malformed weights.

The weights are an UNTRAINED fixture (a tiny random stack written into the test's tmp dir with
``networks.save_weights``): these tests check the node's plumbing, not accuracy.
"""
from __future__ import annotations

import math
import time

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("pip_msgs.msg", reason="pip_msgs is not built into this interpreter's prefix: run `make setup`")

from geometry_msgs.msg import Quaternion, Vector3  # noqa: E402
from pip_msgs.msg import BodyKinematics, BodyPose, ImuFrame  # noqa: E402

from pip_bringup_scripts.processes import stop_process  # noqa: E402
from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until, wait_for_matches  # noqa: E402
from pip_kinematics.core.skeleton import IMU_SITES, JOINT_NAMES  # noqa: E402
from pip_kinematics.ros.node_common import STREAM_QOS  # noqa: E402

pytestmark = pytest.mark.integration

READY_TIMEOUT = 60.0   # process start (torch import, TorchScript warm-up) on 2 busy cores
FLOW_TIMEOUT = 20.0


@pytest.fixture
def untrained_weights(tmp_path):
    """UNTRAINED test fixture: a tiny random kinematics stack (tmp dir only)."""
    import torch

    from pip_kinematics.core.networks import KinematicsStack, StackConfig, save_weights

    torch.manual_seed(0)
    path = tmp_path / "untrained_tiny_fixture.pt"
    save_weights(KinematicsStack(StackConfig(hidden=16, contact_hidden=8, init_widths=(8, 16))), path,
                 {"note": "UNTRAINED random test fixture, not for use"})
    return path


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


def _wait_exit(proc, timeout: float) -> int | None:
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    return proc.poll()


def test_outputs_carry_the_input_stamps_and_sigint_exits_0(start_ros_node, ros_node, untrained_weights):
    node, executor = ros_node
    proc = start_ros_node("pip_kinematics", "kinematics", ros_args=["-p", f"weights:={untrained_weights}",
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
def test_bad_weights_exit_2_with_a_clear_message(start_ros_node, tmp_path, problem):
    path = tmp_path / "weights.pt"
    if problem == "malformed":
        path.write_bytes(b"this is not a torch file\n" * 10)
    proc = start_ros_node("pip_kinematics", "kinematics", ros_args=["-p", f"weights:={path}"],
                          name=f"kinematics_{problem}")
    assert _wait_exit(proc, READY_TIMEOUT) == 2, proc.read_log()
    log = proc.read_log()
    expected = "weights file not found" if problem == "missing" else "cannot load kinematics weights"
    assert expected in log and str(path) in log, log
    assert "Traceback" not in log, log
