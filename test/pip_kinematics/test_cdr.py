"""The wire fast path (pip_kinematics.runtime.cdr) against rclpy's own serialisation of the messages that
msg_conversions (the reference mapping) builds from the same arrays."""
from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from pip_msgs.msg import BodyKinematics, BodyPose, ContactForces, ImuFrame
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu, JointState

from pip_kinematics.core.body.skeleton import IMU_SITES, JOINT_NAMES
from pip_kinematics.runtime import cdr
from pip_kinematics.ros import msg_conversions as mc

RNG = np.random.default_rng(0)
STAMP = 1_797_000_123_456_789_012


def _quats(n: int) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _same_wire(mine: bytes, msg) -> None:
    """Same length as rclpy's bytes, and equal wherever ours is not a zero (our padding is zero; rclpy leaves its
    padding uninitialised, so a zero of ours may face anything there)."""
    ref = serialize_message(msg)
    assert len(mine) == len(ref)
    a, b = np.frombuffer(mine, np.uint8), np.frombuffer(ref, np.uint8)
    nz = a != 0
    assert np.array_equal(a[nz], b[nz]), np.flatnonzero(nz & (a != b))[:10]


def _assert_fields_equal(x, y) -> None:
    for name in x.__dataclass_fields__:
        u, v = getattr(x, name), getattr(y, name)
        if isinstance(u, np.ndarray):
            np.testing.assert_array_equal(u, v, err_msg=name)     # NaN == NaN here
        else:
            assert u == v, name


@pytest.mark.parametrize("frame_id", ["odom", "", "wörld"])
def test_body_kinematics_and_pose(frame_id):
    q, v, p, c = _quats(24), RNG.normal(size=(24, 3)), RNG.normal(size=(24, 3)), RNG.uniform(size=2)
    mine = cdr.body_kinematics_cdr(STAMP, JOINT_NAMES, q, v, p, c, frame_id=frame_id)
    ref = mc.body_kinematics_from_arrays(STAMP, JOINT_NAMES, q, v, p, c, frame_id=frame_id)
    _same_wire(mine, ref)
    _assert_fields_equal(mc.body_kinematics_to_arrays(deserialize_message(mine, BodyKinematics)),
                         mc.body_kinematics_to_arrays(ref))
    _assert_fields_equal(cdr.read_body_kinematics(mine), mc.body_kinematics_to_arrays(ref))
    r = RNG.normal(size=3)
    mine = cdr.body_pose_cdr(STAMP, JOINT_NAMES, q, r, p, frame_id=frame_id)
    ref = mc.body_pose_from_arrays(STAMP, JOINT_NAMES, q, r, p, frame_id=frame_id)
    _same_wire(mine, ref)
    _assert_fields_equal(mc.body_pose_to_arrays(deserialize_message(mine, BodyPose)), mc.body_pose_to_arrays(ref))


def test_rotation_matrices_are_accepted_like_quaternions():
    from pip_kinematics.core.body import rotations as rot

    q = _quats(24)
    args = (RNG.normal(size=(24, 3)), RNG.normal(size=(24, 3)), [0.2, 0.9])
    a = cdr.body_kinematics_cdr(STAMP, JOINT_NAMES, rot.quat_to_matrix(q), *args, frame_id="odom")
    ref = mc.body_kinematics_from_arrays(STAMP, JOINT_NAMES, rot.quat_to_matrix(q), *args, frame_id="odom")
    _same_wire(a, ref)


@pytest.mark.parametrize("with_acc", [True, False])
def test_imu_frame(with_acc):
    q, a = _quats(6), RNG.normal(size=(6, 3))
    kw = dict(calibrated=True, resampled=with_acc, frame_id="odom")
    mine = cdr.imu_frame_cdr(STAMP, IMU_SITES, q, a if with_acc else None, **kw)
    ref = mc.imu_frame_from_arrays(STAMP, IMU_SITES, q, a if with_acc else None, **kw)
    _same_wire(mine, ref)
    _assert_fields_equal(cdr.read_imu_frame(mine), mc.imu_frame_to_arrays(ref))


def test_joint_state_odometry_wrench():
    names = [f"joint_{k}_{'abc'[k % 3]}" for k in range(69)]
    pos, vel, eff = RNG.normal(size=69), RNG.normal(size=69), RNG.normal(size=69)
    for v, e in ((vel, eff), (None, None), (vel, [])):
        mine = cdr.joint_state_cdr(STAMP, names, pos, v, e, frame_id="")
        ref = mc.joint_state_from_arrays(STAMP, names, pos, v, e, frame_id="")
        _same_wire(mine, ref)
        _assert_fields_equal(mc.joint_state_to_arrays(deserialize_message(mine, JointState)),
                             mc.joint_state_to_arrays(ref))
    args = (RNG.normal(size=3), _quats(1)[0], RNG.normal(size=3), RNG.normal(size=3))
    mine = cdr.odometry_cdr(STAMP, *args, frame_id="odom", child_frame_id="pelvis")
    ref = mc.odometry_from_arrays(STAMP, *args, frame_id="odom", child_frame_id="pelvis")
    _same_wire(mine, ref)
    _assert_fields_equal(mc.odometry_to_arrays(deserialize_message(mine, Odometry)), mc.odometry_to_arrays(ref))
    f, t = RNG.normal(size=3), RNG.normal(size=3)
    for torque in (t, None):
        mine = cdr.wrench_cdr(STAMP, f, torque, frame_id="l_sole")
        ref = mc.wrench_from_arrays(STAMP, f, torque, frame_id="l_sole")
        _same_wire(mine, ref)
        got = mc.wrench_to_arrays(deserialize_message(mine, WrenchStamped))
        assert got[:2] == (STAMP, "l_sole")
        np.testing.assert_array_equal(np.concatenate(got[2:]), np.concatenate(mc.wrench_to_arrays(ref)[2:]))


@pytest.mark.parametrize("defaults", [False, True])
def test_contact_forces(defaults):
    k = 22
    names = [f"{'lr'[i % 2]}_point_{i}" for i in range(k)]                # names of varying length: alignment
    names[3] = "x"
    pos, frc, flags = RNG.normal(size=(k, 3)), RNG.normal(size=(k, 3)), RNG.uniform(size=k) > 0.5
    kw = {} if defaults else dict(total_force=RNG.normal(size=3), center_of_pressure=RNG.normal(size=3),
                                  zero_moment_point=RNG.normal(size=3), solver_status=ContactForces.SOLVER_FALLBACK,
                                  solve_time=1.25e-4, fallback_count=7)
    mine = cdr.contact_forces_cdr(STAMP, names, pos, frc, flags, frame_id="odom", **kw)
    ref = mc.contact_forces_from_arrays(STAMP, names, pos, frc, flags, frame_id="odom", **kw)
    _same_wire(mine, ref)
    ref = deserialize_message(serialize_message(ref), ContactForces)       # its float32 solve_time, rounded
    _assert_fields_equal(mc.contact_forces_to_arrays(deserialize_message(mine, ContactForces)),
                         mc.contact_forces_to_arrays(ref))


@pytest.mark.parametrize("has_orientation", [True, False])
def test_read_imu(has_orientation):
    kw = {} if has_orientation else dict(orientation_covariance=[-1.0] + [0.0] * 8)
    msg = mc.imu_from_arrays(STAMP, _quats(1)[0], RNG.normal(size=3), RNG.normal(size=3), "imu_left_wrist",
                             linear_acceleration_covariance=np.arange(9.0), **kw)
    _assert_fields_equal(cdr.read_imu(serialize_message(msg)), mc.imu_to_arrays(msg))


def test_malformed_bytes_are_refused():
    good = cdr.body_kinematics_cdr(STAMP, JOINT_NAMES, _quats(24), np.zeros((24, 3)), np.zeros((24, 3)), [0, 1],
                                   frame_id="odom")
    cdr.read_body_kinematics(good)
    for bad in (good[:-3], good[:40], b"", b"\x01\x00\x00\x00" + good[4:]):
        with pytest.raises(cdr.CdrError):
            cdr.read_body_kinematics(bad)
    huge = bytearray(good)
    huge[20:24] = (10**6).to_bytes(4, "little")                            # an absurd string length
    with pytest.raises(cdr.CdrError):
        cdr.read_body_kinematics(bytes(huge))
    with pytest.raises(cdr.CdrError):
        cdr.read_imu_frame(serialize_message(Imu()))                       # another type's bytes
    with pytest.raises(ValueError):
        cdr.imu_frame_cdr(STAMP, IMU_SITES, _quats(5), None, calibrated=True, resampled=False, frame_id="odom")
    with pytest.raises(ValueError):
        cdr.joint_state_cdr(STAMP, ["a", "b"], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        cdr.contact_forces_cdr(STAMP, ["a"], np.zeros((2, 3)), np.zeros((2, 3)), [True, False])


def test_imu_frame_type_check_against_rclpy():
    """Bytes of ImuFrame decode with rclpy as ImuFrame (the layout is the type's, not only self-consistent)."""
    mine = cdr.imu_frame_cdr(STAMP, IMU_SITES, _quats(6), RNG.normal(size=(6, 3)), calibrated=False,
                             resampled=False, frame_id="odom")
    msg = deserialize_message(mine, ImuFrame)
    assert list(msg.sensor_names) == list(IMU_SITES) and not msg.calibrated and len(msg.free_acceleration) == 6


@pytest.mark.parametrize("names", [(("odom", "pelvis"), ("pelvis", "left_hip_a_link"), ("a", "bc")),
                                   (("wörld/odom", "x"),), ()])
def test_tf_message(names):
    """The TF encoder (layout written once, poses put at offsets) against rclpy's serialisation, for frame
    names of every length modulo the alignments, and an empty message; the stamp patch of bag_raw reads and
    rewrites every transform's stamp."""
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    from pip_bringup_scripts import bag_raw

    parents, children = [p for p, _ in names], [c for _, c in names]
    enc = cdr.TfMessageEncoder(parents, children)
    for _ in range(2):   # the template is not modified by an encode
        t, q = RNG.normal(size=(len(names), 3)), _quats(len(names))
        mine = enc.encode(STAMP, t, q)
        ref = mc.tf_message_from_arrays(STAMP, parents, children, t, q)
        _same_wire(mine, ref)
        stamps, p2, c2, t2, q2 = mc.tf_message_to_arrays(deserialize_message(mine, TFMessage))
        assert (p2, c2) == (tuple(parents), tuple(children))
        np.testing.assert_array_equal(t2, t.reshape(-1, 3))
        np.testing.assert_array_equal(q2, q.reshape(-1, 4))
        assert np.all(stamps == STAMP)
    if names:
        assert bag_raw.cdr_stamp(mine, bag_raw.TF_TYPE) == STAMP
        moved = bag_raw.with_cdr_stamp(mine, 42_000_000_007, bag_raw.TF_TYPE)
        assert np.all(mc.tf_message_to_arrays(deserialize_message(moved, TFMessage))[0] == 42_000_000_007)
        with pytest.raises(ValueError):
            bag_raw.stamp_offsets(mine[:-9], bag_raw.TF_TYPE)
    else:
        with pytest.raises(ValueError):
            bag_raw.cdr_stamp(mine, bag_raw.TF_TYPE)
    with pytest.raises(ValueError):
        enc.encode(STAMP, np.zeros((len(names) + 1, 3)), np.zeros((len(names) + 1, 4)))
    _same_wire(cdr.string_cdr("<robot name='ö'/>"), String(data="<robot name='ö'/>"))


def test_tf_message_type_hash_is_upstream_jazzy():
    """The tf2_msgs built from third_party/ has the RIHS01 type hash of ROS 2 Jazzy's own tf2_msgs (the value a
    Jazzy robot_state_publisher announces on /tf), so a full ROS install interoperates with our /tf."""
    import json
    from pathlib import Path

    from ament_index_python.packages import get_package_share_directory

    desc = json.loads((Path(get_package_share_directory("tf2_msgs")) / "msg" / "TFMessage.json").read_text())
    hashes = {h["type_name"]: h["hash_string"] for h in desc["type_hashes"]}
    assert hashes["tf2_msgs/msg/TFMessage"] == (
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087")
