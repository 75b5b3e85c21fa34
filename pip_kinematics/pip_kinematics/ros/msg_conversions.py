"""The reference mapping between numpy arrays and rclpy messages (scripts, tools and the tests use it).

The nodes and ``pip-process`` write and read the same messages as CDR bytes with :mod:`pip_kinematics.runtime.cdr`
(no message objects on the hot path); its tests hold every encoder and decoder to this module.

Conventions (docs/frames.md): stamps are ``int`` nanoseconds <-> ``builtin_interfaces/Time``; quaternions
are ROS order (x, y, z, w) arrays ``(..., 4)``; vectors and points ``(..., 3)`` float64; world frame REP 103.
Functions named ``*_from_arrays`` build a message, ``*_to_arrays`` return a small frozen dataclass of arrays.
Rotation inputs may be given as quaternions ``(N, 4)`` or rotation matrices ``(N, 3, 3)`` (converted with
:mod:`pip_kinematics.core.body.rotations`); outputs are always quaternions.

float32 message fields (``contact_probability``, ``solve_time``) round to float32 on assignment: compare them
with a float32 tolerance after a round trip.
"""
from __future__ import annotations

import array
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Quaternion, TransformStamped, Vector3, WrenchStamped
from nav_msgs.msg import Odometry
from pip_msgs.msg import BodyKinematics, BodyPose, ContactForces, ContactPoint, ImuFrame
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.runtime.messages import (BodyKinematicsArrays, BodyPoseArrays, ContactForcesArrays, ImuFrameArrays,
                                             ImuSample, JointStateArrays, OdometryArrays, as_quaternion,
                                             as_quaternions, contact_arrays)

__all__ = [
    "ns_to_time", "time_to_ns", "stamp_ns", "make_header",
    "quaternions_to_array", "array_to_quaternions", "vectors_to_array", "array_to_vectors",
    "array_to_points", "as_quaternions", "as_quaternion",
    "ImuSample", "imu_to_arrays", "imu_from_arrays",
    "ImuFrameArrays", "imu_frame_to_arrays", "imu_frame_from_arrays",
    "BodyKinematicsArrays", "body_kinematics_to_arrays", "body_kinematics_from_arrays",
    "BodyPoseArrays", "body_pose_to_arrays", "body_pose_from_arrays",
    "ContactForcesArrays", "contact_forces_to_arrays", "contact_forces_from_arrays", "contact_arrays",
    "JointStateArrays", "joint_state_to_arrays", "joint_state_from_arrays",
    "OdometryArrays", "odometry_to_arrays", "odometry_from_arrays",
    "wrench_to_arrays", "wrench_from_arrays", "tf_message_to_arrays", "tf_message_from_arrays", "tf_tree_poses",
]

_NS = 1_000_000_000


# --- stamps and headers ----------------------------------------------------------------------------------

def ns_to_time(ns: int) -> Time:
    """int nanoseconds -> ``builtin_interfaces/Time`` (sec, nanosec; exact for any ns >= 0)."""
    sec, nsec = divmod(int(ns), _NS)
    return Time(sec=sec, nanosec=nsec)


def time_to_ns(t: Time) -> int:
    """``builtin_interfaces/Time`` -> int nanoseconds (exact)."""
    return int(t.sec) * _NS + int(t.nanosec)


def stamp_ns(msg) -> int:
    """``msg.header.stamp`` in int nanoseconds."""
    return time_to_ns(msg.header.stamp)


def make_header(stamp: int, frame_id: str = "") -> Header:
    return Header(stamp=ns_to_time(stamp), frame_id=frame_id)


# --- geometry lists ----------------------------------------------------------------------------------------

def quaternions_to_array(qs: Sequence[Quaternion]) -> np.ndarray:
    """List of ``geometry_msgs/Quaternion`` -> (N, 4) xyzw."""
    return np.array([(q.x, q.y, q.z, q.w) for q in qs], dtype=np.float64).reshape(-1, 4)


def array_to_quaternions(q: np.ndarray) -> list[Quaternion]:
    """(N, 4) xyzw (or (N, 3, 3) matrices) -> list of ``geometry_msgs/Quaternion``."""
    return [Quaternion(x=r[0], y=r[1], z=r[2], w=r[3]) for r in as_quaternions(q).reshape(-1, 4).tolist()]


def vectors_to_array(vs) -> np.ndarray:
    """List of ``Vector3`` or ``Point`` -> (N, 3)."""
    return np.array([(v.x, v.y, v.z) for v in vs], dtype=np.float64).reshape(-1, 3)


def array_to_vectors(v: np.ndarray) -> list[Vector3]:
    return [Vector3(x=r[0], y=r[1], z=r[2]) for r in np.asarray(v, dtype=np.float64).reshape(-1, 3).tolist()]


def array_to_points(v: np.ndarray) -> list[Point]:
    return [Point(x=r[0], y=r[1], z=r[2]) for r in np.asarray(v, dtype=np.float64).reshape(-1, 3).tolist()]


def _vec(v) -> np.ndarray:
    return np.array((v.x, v.y, v.z), dtype=np.float64)


def _point(p) -> Point:
    p = np.asarray(p, dtype=np.float64).reshape(3)
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _vector3(p) -> Vector3:
    p = np.asarray(p, dtype=np.float64).reshape(3)
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _f64(values) -> array.array:
    return array.array("d", np.ascontiguousarray(values, dtype=np.float64).ravel().tobytes())


def _f32(values) -> array.array:
    return array.array("f", np.ascontiguousarray(values, dtype=np.float32).ravel().tobytes())


# --- sensor_msgs/Imu ---------------------------------------------------------------------------------------

def imu_to_arrays(msg: Imu) -> ImuSample:
    o = msg.orientation
    return ImuSample(stamp_ns(msg), msg.header.frame_id, np.array((o.x, o.y, o.z, o.w), dtype=np.float64),
                     _vec(msg.angular_velocity), _vec(msg.linear_acceleration),
                     bool(msg.orientation_covariance[0] != -1.0))


def imu_from_arrays(stamp: int, orientation, linear_acceleration, angular_velocity=None,
                    frame_id: str = "imu_link", *, orientation_covariance=None,
                    angular_velocity_covariance=None, linear_acceleration_covariance=None) -> Imu:
    """``sensor_msgs/Imu``: orientation (4,) xyzw or (3, 3); accelerations m/s^2; rates rad/s (zeros if None);
    covariances (9,) row-major (zeros = unknown, the sensor_msgs convention)."""
    q = as_quaternion(orientation)
    msg = Imu(header=make_header(stamp, frame_id),
              orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
              angular_velocity=_vector3(np.zeros(3) if angular_velocity is None else angular_velocity),
              linear_acceleration=_vector3(linear_acceleration))
    for name, value in (("orientation_covariance", orientation_covariance),
                        ("angular_velocity_covariance", angular_velocity_covariance),
                        ("linear_acceleration_covariance", linear_acceleration_covariance)):
        if value is not None:
            setattr(msg, name, np.asarray(value, dtype=np.float64).reshape(9))
    return msg


# --- pip_msgs/ImuFrame -------------------------------------------------------------------------------------

def imu_frame_to_arrays(msg: ImuFrame) -> ImuFrameArrays:
    return ImuFrameArrays(stamp_ns(msg), tuple(msg.sensor_names), quaternions_to_array(msg.orientation),
                          vectors_to_array(msg.free_acceleration), bool(msg.calibrated), bool(msg.resampled),
                          msg.header.frame_id)


def imu_frame_from_arrays(stamp: int, sensor_names: Sequence[str], orientation, free_acceleration=None, *,
                          calibrated: bool = False, resampled: bool = False, frame_id: str = "odom") -> ImuFrame:
    """``pip_msgs/ImuFrame``; ``orientation`` (N, 4) or (N, 3, 3); ``free_acceleration`` (N, 3) or None."""
    q = as_quaternions(orientation)
    if len(q) != len(sensor_names):
        raise ValueError(f"{len(sensor_names)} sensor names but {len(q)} orientations")
    msg = ImuFrame(header=make_header(stamp, frame_id), sensor_names=list(sensor_names),
                   orientation=array_to_quaternions(q), calibrated=bool(calibrated), resampled=bool(resampled))
    if free_acceleration is not None:
        a = np.asarray(free_acceleration, dtype=np.float64).reshape(-1, 3)
        if len(a) != len(sensor_names):
            raise ValueError(f"{len(sensor_names)} sensor names but {len(a)} accelerations")
        msg.free_acceleration = array_to_vectors(a)
    return msg


# --- pip_msgs/BodyKinematics ------------------------------------------------------------------------------

def body_kinematics_to_arrays(msg: BodyKinematics) -> BodyKinematicsArrays:
    return BodyKinematicsArrays(stamp_ns(msg), tuple(msg.joint_names), quaternions_to_array(msg.local_rotation),
                                vectors_to_array(msg.joint_velocity), vectors_to_array(msg.joint_position),
                                np.asarray(msg.contact_probability, dtype=np.float64), msg.header.frame_id)


def body_kinematics_from_arrays(stamp: int, joint_names: Sequence[str], local_rotation, joint_velocity,
                                joint_position, contact_probability, *, frame_id: str = "odom") -> BodyKinematics:
    return BodyKinematics(header=make_header(stamp, frame_id), joint_names=list(joint_names),
                          local_rotation=array_to_quaternions(local_rotation),
                          joint_velocity=array_to_vectors(joint_velocity),
                          joint_position=array_to_points(joint_position),
                          contact_probability=_f32(contact_probability))


# --- pip_msgs/BodyPose --------------------------------------------------------------------------------------

def body_pose_to_arrays(msg: BodyPose) -> BodyPoseArrays:
    return BodyPoseArrays(stamp_ns(msg), tuple(msg.joint_names), quaternions_to_array(msg.local_rotation),
                          _vec(msg.root_translation), vectors_to_array(msg.joint_position), msg.header.frame_id)


def body_pose_from_arrays(stamp: int, joint_names: Sequence[str], local_rotation, root_translation,
                          joint_position, *, frame_id: str = "odom") -> BodyPose:
    return BodyPose(header=make_header(stamp, frame_id), joint_names=list(joint_names),
                    local_rotation=array_to_quaternions(local_rotation), root_translation=_point(root_translation),
                    joint_position=array_to_points(joint_position))


# --- pip_msgs/ContactForces ---------------------------------------------------------------------------------

def contact_forces_to_arrays(msg: ContactForces) -> ContactForcesArrays:
    c = msg.contacts
    return ContactForcesArrays(
        stamp_ns(msg), tuple(p.name for p in c), vectors_to_array([p.position for p in c]),
        vectors_to_array([p.force for p in c]), np.array([p.in_contact for p in c], dtype=bool),
        _vec(msg.total_force), _vec(msg.center_of_pressure), _vec(msg.zero_moment_point), int(msg.solver_status),
        float(msg.solve_time), int(msg.fallback_count), msg.header.frame_id)


def contact_forces_from_arrays(stamp: int, names: Sequence[str], positions, forces, in_contact, *,
                               total_force=None, center_of_pressure=None, zero_moment_point=None,
                               solver_status: int = ContactForces.SOLVER_OK, solve_time: float = 0.0,
                               fallback_count: int = 0, frame_id: str = "odom") -> ContactForces:
    """``total_force`` defaults to the sum of ``forces``; CoP and ZMP default to NaN (undefined)."""
    pos, frc, flags = contact_arrays(names, positions, forces, in_contact)
    nan3 = np.full(3, np.nan)
    contacts = [ContactPoint(name=str(n), position=_point(p), force=_vector3(f), in_contact=bool(c))
                for n, p, f, c in zip(names, pos, frc, flags)]
    return ContactForces(
        header=make_header(stamp, frame_id), contacts=contacts,
        total_force=_vector3(frc.sum(axis=0) if total_force is None else total_force),
        center_of_pressure=_point(nan3 if center_of_pressure is None else center_of_pressure),
        zero_moment_point=_point(nan3 if zero_moment_point is None else zero_moment_point),
        solver_status=int(solver_status), solve_time=float(solve_time), fallback_count=int(fallback_count))


# --- sensor_msgs/JointState ---------------------------------------------------------------------------------

def joint_state_to_arrays(msg: JointState) -> JointStateArrays:
    return JointStateArrays(stamp_ns(msg), tuple(msg.name), np.array(msg.position, dtype=np.float64),
                            np.array(msg.velocity, dtype=np.float64), np.array(msg.effort, dtype=np.float64),
                            msg.header.frame_id)


def joint_state_from_arrays(stamp: int, names: Sequence[str], position, velocity=None, effort=None, *,
                            frame_id: str = "") -> JointState:
    """Arrays must have one entry per name (or be None / empty = not reported, the sensor_msgs convention)."""
    msg = JointState(header=make_header(stamp, frame_id), name=list(names))
    for field_name, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        if values is None:
            continue
        v = np.asarray(values, dtype=np.float64).ravel()
        if v.size and v.size != len(names):
            raise ValueError(f"JointState.{field_name}: {v.size} values for {len(names)} names")
        setattr(msg, field_name, _f64(v))
    return msg


# --- nav_msgs/Odometry and geometry_msgs/WrenchStamped -------------------------------------------------------

def odometry_to_arrays(msg: Odometry) -> OdometryArrays:
    o = msg.pose.pose.orientation
    return OdometryArrays(stamp_ns(msg), msg.header.frame_id, msg.child_frame_id, _vec(msg.pose.pose.position),
                          np.array((o.x, o.y, o.z, o.w)), _vec(msg.twist.twist.linear),
                          _vec(msg.twist.twist.angular))


def odometry_from_arrays(stamp: int, position, orientation, linear_velocity=None, angular_velocity=None, *,
                         frame_id: str = "odom", child_frame_id: str = "pelvis", pose_covariance=None,
                         twist_covariance=None) -> Odometry:
    """Covariances (36,) row-major; zeros (unknown) by default."""
    q = as_quaternion(orientation)
    msg = Odometry(header=make_header(stamp, frame_id), child_frame_id=child_frame_id)
    msg.pose.pose.position = _point(position)
    msg.pose.pose.orientation = Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    msg.twist.twist.linear = _vector3(np.zeros(3) if linear_velocity is None else linear_velocity)
    msg.twist.twist.angular = _vector3(np.zeros(3) if angular_velocity is None else angular_velocity)
    if pose_covariance is not None:
        msg.pose.covariance = np.asarray(pose_covariance, dtype=np.float64).reshape(36)
    if twist_covariance is not None:
        msg.twist.covariance = np.asarray(twist_covariance, dtype=np.float64).reshape(36)
    return msg


def wrench_to_arrays(msg: WrenchStamped) -> tuple[int, str, np.ndarray, np.ndarray]:
    """(stamp ns, frame_id, force (3,) N, torque (3,) N*m)."""
    return stamp_ns(msg), msg.header.frame_id, _vec(msg.wrench.force), _vec(msg.wrench.torque)


def wrench_from_arrays(stamp: int, force, torque=None, *, frame_id: str) -> WrenchStamped:
    """``geometry_msgs/WrenchStamped`` expressed in ``frame_id`` (e.g. ``l_sole``)."""
    msg = WrenchStamped(header=make_header(stamp, frame_id))
    msg.wrench.force = _vector3(force)
    msg.wrench.torque = _vector3(np.zeros(3) if torque is None else torque)
    return msg


def tf_message_from_arrays(stamp: int, parents: Sequence[str], children: Sequence[str], translations,
                           rotations) -> TFMessage:
    """``tf2_msgs/TFMessage``: transform k maps ``children[k]`` into ``parents[k]``; ``translations`` (n, 3) m,
    ``rotations`` (n, 4) quaternions (x, y, z, w) or (n, 3, 3); every transform stamped ``stamp``."""
    t = np.asarray(translations, dtype=np.float64).reshape(len(parents), 3)
    q = as_quaternions(rotations).reshape(len(parents), 4)
    msg = TFMessage()
    for k, (parent, child) in enumerate(zip(parents, children, strict=True)):
        ts = TransformStamped(header=make_header(stamp, parent), child_frame_id=child)
        ts.transform.translation = _vector3(t[k])
        ts.transform.rotation = Quaternion(x=float(q[k, 0]), y=float(q[k, 1]), z=float(q[k, 2]), w=float(q[k, 3]))
        msg.transforms.append(ts)
    return msg


def tf_message_to_arrays(msg: TFMessage) -> tuple[np.ndarray, tuple[str, ...], tuple[str, ...], np.ndarray,
                                                   np.ndarray]:
    """(stamps (n,) int64 ns, parents, children, translations (n, 3) m, rotations (n, 4) x, y, z, w)."""
    tfs = msg.transforms
    return (np.array([stamp_ns(t) for t in tfs], dtype=np.int64), tuple(t.header.frame_id for t in tfs),
            tuple(t.child_frame_id for t in tfs),
            np.array([_vec(t.transform.translation) for t in tfs]).reshape(-1, 3),
            np.array([(t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w)
                      for t in tfs]).reshape(-1, 4))


def tf_tree_poses(messages: Sequence[TFMessage]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{frame: (R (3, 3), p (3,) m)}: every frame of the transforms in ``messages`` (e.g. one ``/tf`` message and
    ``/tf_static``) expressed in the tree's root frame (which maps to identity), composing down each chain as a
    tf2 lookup of the latest transforms would. ValueError when a frame has two parents or there is not exactly
    one root."""
    edges: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
    for msg in messages:
        _, parents, children, t, q = tf_message_to_arrays(msg)
        for parent, child, tk, qk in zip(parents, children, t, q):
            if child in edges:
                raise ValueError(f"TF frame {child!r} has two parents ({edges[child][0]!r}, {parent!r})")
            edges[child] = (parent, rot.quat_to_matrix(qk[None])[0], tk)
    roots = {parent for parent, _, _ in edges.values()} - set(edges)
    if len(roots) != 1:
        raise ValueError(f"TF tree with roots {sorted(roots)} (expected one)")
    poses = {roots.pop(): (np.eye(3), np.zeros(3))}

    def pose(frame: str) -> tuple[np.ndarray, np.ndarray]:
        chain = []
        while frame not in poses:
            chain.append(frame)
            frame = edges[frame][0]
        for child in reversed(chain):
            parent, R, t = edges[child]
            Rp, pp = poses[parent]
            poses[child] = (Rp @ R, pp + Rp @ t)
        return poses[chain[0]] if chain else poses[frame]

    for child in edges:
        pose(child)
    return poses
