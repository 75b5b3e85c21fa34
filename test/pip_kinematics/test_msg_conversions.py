"""pip_kinematics.ros.msg_conversions: numpy <-> rclpy message round trips (no ROS process needed)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from pip_kinematics.core.body import rotations as rot  # noqa: E402
from pip_kinematics.core.body.skeleton import IMU_SITES, JOINT_NAMES  # noqa: E402
from pip_kinematics.ros import msg_conversions as mc  # noqa: E402

RNG = np.random.default_rng(0)


def _quats(n: int) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return rot.quat_canonical(q / np.linalg.norm(q, axis=1, keepdims=True))


def _roundtrip(msg):
    """Through CDR as on the wire."""
    return deserialize_message(serialize_message(msg), type(msg))


@pytest.mark.parametrize("ns", [0, 1, 999_999_999, 1_000_000_000, 1_797_000_000_123_456_789])
def test_stamps_are_exact(ns):
    t = mc.ns_to_time(ns)
    assert mc.time_to_ns(t) == ns and 0 <= t.nanosec < 1_000_000_000
    assert mc.stamp_ns(mc.imu_from_arrays(ns, [0, 0, 0, 1], [0, 0, 9.81])) == ns


def test_imu_round_trip_and_no_orientation_flag():
    q, a, w = _quats(1)[0], RNG.normal(size=3), RNG.normal(size=3)
    msg = _roundtrip(mc.imu_from_arrays(123, q, a, w, frame_id="imu_pelvis"))
    s = mc.imu_to_arrays(msg)
    assert s.stamp_ns == 123 and s.frame_id == "imu_pelvis" and s.has_orientation
    np.testing.assert_array_equal(s.orientation, q)
    np.testing.assert_array_equal(s.linear_acceleration, a)
    np.testing.assert_array_equal(s.angular_velocity, w)
    cov = np.zeros(9)
    cov[0] = -1.0
    msg = mc.imu_from_arrays(1, np.eye(3), a, orientation_covariance=cov)   # a matrix orientation works too
    assert not mc.imu_to_arrays(msg).has_orientation
    np.testing.assert_allclose(mc.imu_to_arrays(msg).orientation, [0, 0, 0, 1])


def test_imu_frame_round_trip():
    q, a = _quats(6), RNG.normal(size=(6, 3))
    msg = _roundtrip(mc.imu_frame_from_arrays(5, IMU_SITES, q, a, calibrated=True, resampled=True))
    arr = mc.imu_frame_to_arrays(msg)
    assert arr.stamp_ns == 5 and arr.sensor_names == IMU_SITES and arr.calibrated and arr.resampled
    assert arr.frame_id == "odom"
    np.testing.assert_array_equal(arr.orientation, q)
    np.testing.assert_array_equal(arr.free_acceleration, a)
    arr = mc.imu_frame_to_arrays(mc.imu_frame_from_arrays(5, IMU_SITES, rot.quat_to_matrix(q)))
    assert arr.free_acceleration.shape == (0, 3)
    np.testing.assert_allclose(np.abs(np.sum(arr.orientation * q, axis=1)), 1.0)
    with pytest.raises(ValueError):
        mc.imu_frame_from_arrays(5, IMU_SITES[:5], q)
    with pytest.raises(ValueError):
        mc.imu_frame_from_arrays(5, IMU_SITES, q, a[:5])


def test_body_kinematics_and_pose_round_trip():
    q, v, p = _quats(24), RNG.normal(size=(24, 3)), RNG.normal(size=(24, 3))
    msg = _roundtrip(mc.body_kinematics_from_arrays(7, JOINT_NAMES, q, v, p, [0.25, 0.8]))
    k = mc.body_kinematics_to_arrays(msg)
    assert k.joint_names == JOINT_NAMES and k.stamp_ns == 7
    np.testing.assert_array_equal(k.local_rotation, q)
    np.testing.assert_array_equal(k.joint_velocity, v)
    np.testing.assert_array_equal(k.joint_position, p)
    np.testing.assert_allclose(k.contact_probability, [0.25, 0.8], rtol=1e-7)   # float32 field
    root = np.array([1.0, -2.0, 0.9])
    pose = mc.body_pose_to_arrays(_roundtrip(mc.body_pose_from_arrays(8, JOINT_NAMES, rot.quat_to_matrix(q), root,
                                                                       p)))
    np.testing.assert_allclose(np.abs(np.sum(pose.local_rotation * q, axis=1)), 1.0)
    np.testing.assert_array_equal(pose.root_translation, root)
    np.testing.assert_array_equal(pose.joint_position, p)


def test_contact_forces_round_trip_with_nan_defaults():
    names = ("left_heel", "left_toe", "right_heel", "right_toe")
    pos, frc = RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3))
    msg = _roundtrip(mc.contact_forces_from_arrays(9, names, pos, frc, [True, False, True, True], solver_status=1,
                                                   solve_time=2.0 ** -10, fallback_count=4))
    c = mc.contact_forces_to_arrays(msg)
    assert c.names == names and c.in_contact.tolist() == [True, False, True, True]
    np.testing.assert_array_equal(c.positions, pos)
    np.testing.assert_allclose(c.total_force, frc.sum(axis=0))
    assert np.all(np.isnan(c.center_of_pressure)) and np.all(np.isnan(c.zero_moment_point))
    assert (c.solver_status, c.solve_time, c.fallback_count) == (1, 2.0 ** -10, 4)
    with pytest.raises(ValueError):
        mc.contact_forces_from_arrays(9, names[:3], pos, frc, [True] * 4)


def test_joint_state_odometry_wrench():
    names = [f"j{i}" for i in range(69)]
    pos, vel = RNG.normal(size=69), RNG.normal(size=69)
    js = mc.joint_state_to_arrays(_roundtrip(mc.joint_state_from_arrays(3, names, pos, vel)))
    assert js.names == tuple(names) and js.effort.shape == (0,)
    np.testing.assert_array_equal(js.position, pos)
    np.testing.assert_array_equal(js.velocity, vel)
    with pytest.raises(ValueError):
        mc.joint_state_from_arrays(3, names, pos[:10])
    q = _quats(1)[0]
    od = mc.odometry_to_arrays(_roundtrip(mc.odometry_from_arrays(4, [1, 2, 3], q, [0.1, 0, 0], [0, 0, 0.2])))
    assert (od.frame_id, od.child_frame_id) == ("odom", "pelvis")
    np.testing.assert_array_equal(od.orientation, q)
    np.testing.assert_array_equal(od.angular_velocity, [0, 0, 0.2])
    stamp, frame, force, torque = mc.wrench_to_arrays(_roundtrip(mc.wrench_from_arrays(5, [0, 0, 700.0],
                                                                                       frame_id="l_sole")))
    assert (stamp, frame) == (5, "l_sole") and force[2] == 700.0 and not torque.any()
    assert math.isclose(float(np.linalg.norm(od.orientation)), 1.0)
