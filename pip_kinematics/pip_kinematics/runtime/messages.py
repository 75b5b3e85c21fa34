"""Message payloads as arrays: the frozen dataclasses the CDR codecs (:mod:`.cdr`) and the rclpy mapping
(``pip_kinematics.ros.msg_conversions``) both return, with no ROS import.

Conventions (docs/frames.md): stamps are ``int`` nanoseconds; quaternions are ROS order (x, y, z, w) arrays
``(..., 4)``; vectors and points ``(..., 3)`` float64; world frame REP 103.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pip_kinematics.core.body import rotations as rot

def as_quaternions(r: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw quaternions from (N, 4) quaternions or (N, 3, 3) rotation matrices."""
    r = np.asarray(r, dtype=np.float64)
    if r.ndim >= 2 and r.shape[-2:] == (3, 3):
        return rot.matrix_to_quat(r)
    if r.shape[-1] != 4:
        raise ValueError(f"expected quaternions (N, 4) or rotation matrices (N, 3, 3), got shape {r.shape}")
    return r


def as_quaternion(r) -> np.ndarray:
    """One xyzw quaternion (4,) from a quaternion (4,) or a rotation matrix (3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    return as_quaternions(r[None] if r.ndim == 2 else r).reshape(4)


@dataclass(frozen=True, eq=False)
class ImuSample:
    """One ``sensor_msgs/Imu`` as arrays (REP 145): ``orientation`` (4,) xyzw R_IS, ``angular_velocity`` (3,)
    rad/s and ``linear_acceleration`` (3,) m/s^2 (specific force) in the sensor frame; ``has_orientation`` is
    False when ``orientation_covariance[0] == -1`` (REP 145: "no orientation estimate")."""

    stamp_ns: int
    frame_id: str
    orientation: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    has_orientation: bool = True


@dataclass(frozen=True, eq=False)
class ImuFrameArrays:
    """``pip_msgs/ImuFrame``: ``orientation`` (N, 4) xyzw bone orientations in the world (raw R_IS when not
    calibrated), ``free_acceleration`` (N, 3) m/s^2 world (shape (0, 3) when absent)."""

    stamp_ns: int
    sensor_names: tuple[str, ...]
    orientation: np.ndarray
    free_acceleration: np.ndarray
    calibrated: bool = False
    resampled: bool = False
    frame_id: str = "odom"


@dataclass(frozen=True, eq=False)
class BodyKinematicsArrays:
    """``pip_msgs/BodyKinematics``: ``local_rotation`` (24, 4) xyzw, ``joint_velocity`` (24, 3) m/s world,
    ``joint_position`` (24, 3) m root-relative (world axes), ``contact_probability`` (2,) (left, right)."""

    stamp_ns: int
    joint_names: tuple[str, ...]
    local_rotation: np.ndarray
    joint_velocity: np.ndarray
    joint_position: np.ndarray
    contact_probability: np.ndarray
    frame_id: str = "odom"


@dataclass(frozen=True, eq=False)
class BodyPoseArrays:
    """``pip_msgs/BodyPose``: ``local_rotation`` (24, 4) xyzw, ``root_translation`` (3,) m, ``joint_position``
    (24, 3) m global (world)."""

    stamp_ns: int
    joint_names: tuple[str, ...]
    local_rotation: np.ndarray
    root_translation: np.ndarray
    joint_position: np.ndarray
    frame_id: str = "odom"


@dataclass(frozen=True, eq=False)
class ContactForcesArrays:
    """``pip_msgs/ContactForces``: per contact ``names`` (K,), ``positions`` (K, 3) m, ``forces`` (K, 3) N (on the
    body, world), ``in_contact`` (K,) bool; ``total_force`` (3,) N; ``center_of_pressure`` and
    ``zero_moment_point`` (3,) m (NaN when undefined); ``solver_status`` (ContactForces.SOLVER_*),
    ``solve_time`` s, ``fallback_count``."""

    stamp_ns: int
    names: tuple[str, ...]
    positions: np.ndarray
    forces: np.ndarray
    in_contact: np.ndarray
    total_force: np.ndarray
    center_of_pressure: np.ndarray
    zero_moment_point: np.ndarray
    solver_status: int = 0     # ContactForces.SOLVER_OK
    solve_time: float = 0.0
    fallback_count: int = 0
    frame_id: str = "odom"


def contact_arrays(names: Sequence[str], positions, forces, in_contact):
    """(positions (K, 3), forces (K, 3), in_contact (K,) bool) checked to have one row per name (ValueError)."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    frc = np.asarray(forces, dtype=np.float64).reshape(-1, 3)
    flags = np.asarray(in_contact, dtype=bool).reshape(-1)
    if not len(names) == len(pos) == len(frc) == len(flags):
        raise ValueError(f"contact arrays differ in length: {len(names)} names, {len(pos)} positions, "
                         f"{len(frc)} forces, {len(flags)} flags")
    return pos, frc, flags


@dataclass(frozen=True, eq=False)
class JointStateArrays:
    """``sensor_msgs/JointState``: ``position`` rad, ``velocity`` rad/s, ``effort`` N*m, each (J,) or (0,)."""

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    frame_id: str = ""


@dataclass(frozen=True, eq=False)
class OdometryArrays:
    """``nav_msgs/Odometry``: pose of ``child_frame_id`` in ``frame_id`` (position (3,) m, orientation (4,) xyzw);
    twist in ``child_frame_id`` (linear (3,) m/s, angular (3,) rad/s)."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
