"""The nodes' wire fast path: the CDR bytes of the messages they publish and take, straight from and to arrays.

Building an rclpy message object per frame (a Python object for every Quaternion, Vector3 and ContactPoint) and
having rclpy convert it again to serialise it cost the nodes more than their computing. Here a message is
written as its CDR bytes in one pass over the arrays (``Publisher.publish`` accepts ``bytes``), and a
subscription created with ``raw=True`` hands its bytes to a decoder that returns the arrays.

The encoding is what rmw_fastrtps (the RMW installed here) puts on the wire for ROS messages: plain CDR,
little-endian, the 4-byte encapsulation header ``00 01 00 00``, then the fields in order, each primitive aligned
to its own size (float64 to 8) counting from the end of that header; a string is a uint32 length (with the NUL)
then its UTF-8 bytes and a NUL; a sequence is a uint32 count then its elements (a float64[] is aligned even when
empty, as Fast CDR writes it; an empty sequence of messages is not); fixed arrays (covariances) have no count.
Other encapsulations (big-endian, XCDR2) are refused as malformed; other RMWs were not tried. The tests hold
every encoder to ``rclpy.serialization.serialize_message`` of the message that :mod:`.msg_conversions` (the
reference mapping, also what the offline tools use) builds from the same arrays, byte for byte outside the
padding bytes (which rclpy leaves uninitialised), and every decoder to ``msg_conversions``' ``*_to_arrays``.
"""
from __future__ import annotations

import struct
from functools import lru_cache
from typing import Sequence

import numpy as np

from .messages import (BodyKinematicsArrays, ImuFrameArrays, ImuSample, as_quaternion, as_quaternions,
                              contact_arrays)

__all__ = ["CdrError", "CdrWriter", "CdrReader", "imu_frame_cdr", "body_kinematics_cdr", "body_pose_cdr",
           "joint_state_cdr", "odometry_cdr", "wrench_cdr", "contact_forces_cdr", "string_cdr", "TfMessageEncoder",
           "read_imu", "read_imu_frame",
           "read_body_kinematics"]

_HEADER = b"\x00\x01\x00\x00"   # CDR_LE encapsulation, options 0
_NS = 1_000_000_000
_ZERO36 = bytes(36 * 8)


class CdrError(ValueError):
    """Bytes that are not a CDR message of the expected type (truncated, wrong encapsulation, bad counts)."""


class CdrWriter:
    """Appends CDR fields to a bytearray; alignment counts from the end of the encapsulation header."""

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER)

    def _align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += bytes(pad)

    def u8(self, v: int) -> None:
        self.buf.append(int(v) & 0xFF)

    def boolean(self, v: bool) -> None:
        self.buf.append(1 if v else 0)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def i32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<i", v)

    def f32(self, v: float) -> None:
        self._align(4)
        self.buf += struct.pack("<f", v)

    def string(self, s: str) -> None:
        b = s.encode("utf-8")
        self.u32(len(b) + 1)
        self.buf += b
        self.buf.append(0)

    def strings(self, items: Sequence[str]) -> None:
        self.buf += _strings_blob(tuple(items), (len(self.buf) - 4) % 4)

    def f64(self, values) -> None:
        """Fixed float64 fields (any shape, flattened row-major): Point, Quaternion, a covariance array."""
        self._align(8)
        self.buf += np.ascontiguousarray(values, dtype="<f8").tobytes()

    def f64_seq(self, values) -> None:
        """A float64[] sequence: count, then the values, aligned even when there are none (as Fast CDR does)."""
        a = np.ascontiguousarray(values, dtype="<f8").ravel()
        self.u32(a.size)
        self.f64(a)

    def struct_seq(self, values) -> None:
        """A sequence of N messages of k float64 (Quaternion[], Vector3[], Point[]) from (N, k): count, then each
        element aligned as it is written, so an empty sequence has no padding."""
        a = np.ascontiguousarray(values, dtype="<f8")
        self.u32(len(a))
        if len(a):
            self.f64(a)

    def f32_seq(self, values) -> None:
        a = np.ascontiguousarray(values, dtype="<f4").ravel()
        self.u32(a.size)
        self.buf += a.tobytes()

    def header(self, stamp_ns: int, frame_id: str) -> None:
        sec, nsec = divmod(int(stamp_ns), _NS)
        self.i32(sec)
        self.u32(nsec)
        self.string(frame_id)

    def bytes(self) -> bytes:
        return bytes(self.buf)


@lru_cache(maxsize=64)
def _strings_blob(items: tuple[str, ...], phase: int) -> bytes:
    """A string sequence's bytes written at an offset of ``phase`` (mod 4) past the header (the names repeat)."""
    w = CdrWriter()
    w.buf += bytes(phase)
    w.u32(len(items))
    for s in items:
        w.string(s)
    return bytes(w.buf[4 + phase:])


@lru_cache(maxsize=64)
def _decode_strings(blob: bytes, n: int, phase: int, what: str) -> tuple[str, ...]:
    r = CdrReader(_HEADER + bytes(phase) + blob, what)
    r.pos += phase
    return tuple(r.string() for _ in range(n))


class CdrReader:
    """Reads CDR fields from bytes in order; every read checks the bounds (CdrError)."""

    def __init__(self, data: bytes | memoryview, what: str) -> None:
        self.data = memoryview(data).cast("B")
        self.what = what
        if len(self.data) < 4 or bytes(self.data[:2]) != b"\x00\x01":
            raise CdrError(f"{what}: not little-endian plain CDR (encapsulation 00 01, what rmw_fastrtps sends; "
                           f"got {bytes(self.data[:2]).hex() or 'nothing'})")
        self.pos = 4

    def _take(self, n: int, align: int) -> memoryview:
        if n == 0:                                    # nothing read, nothing aligned (an empty struct sequence)
            return self.data[self.pos:self.pos]
        self.pos += -(self.pos - 4) % align
        end = self.pos + n
        if n < 0 or end > len(self.data):
            raise CdrError(f"{self.what}: truncated at byte {self.pos} (needs {n} more, has {len(self.data)})")
        out = self.data[self.pos:end]
        self.pos = end
        return out

    def u8(self) -> int:
        return self._take(1, 1)[0]

    def boolean(self) -> bool:
        return self._take(1, 1)[0] != 0

    def u32(self) -> int:
        return struct.unpack("<I", self._take(4, 4))[0]

    def i32(self) -> int:
        return struct.unpack("<i", self._take(4, 4))[0]

    def string(self) -> str:
        n = self.u32()
        raw = self._take(n, 1)
        if n == 0 or raw[-1] != 0:
            raise CdrError(f"{self.what}: malformed string at byte {self.pos - n}")
        return bytes(raw[:-1]).decode("utf-8", errors="replace")

    def strings(self) -> tuple[str, ...]:
        n = self._count(5)
        start = p = self.pos
        data = self.data
        for _ in range(n):                            # find the end (the names repeat: decode them once)
            p += -(p - 4) % 4
            p += 4 + int.from_bytes(data[p:p + 4], "little")
        if p > len(data):
            raise CdrError(f"{self.what}: truncated string sequence at byte {start}")
        names = _decode_strings(bytes(data[start:p]), n, (start - 4) % 4, self.what)
        self.pos = p
        return names

    def _count(self, min_bytes: int) -> int:
        n = self.u32()
        if n * min_bytes > len(self.data) - self.pos:
            raise CdrError(f"{self.what}: sequence of {n} cannot fit in the {len(self.data)} bytes")
        return n

    def f64(self, n: int) -> np.ndarray:
        return np.frombuffer(self._take(8 * n, 8), dtype="<f8").astype(np.float64)

    def f64_seq(self, k: int) -> np.ndarray:
        """A sequence of messages of ``k`` float64 each -> (N, k) (no padding when empty, as written)."""
        n = self._count(8 * k)
        return self.f64(n * k).reshape(n, k)

    def f32_seq(self) -> np.ndarray:
        n = self._count(4)
        return np.frombuffer(self._take(4 * n, 4), dtype="<f4").astype(np.float64)

    def header(self) -> tuple[int, str]:
        sec = self.i32()
        nsec = self.u32()
        return sec * _NS + nsec, self.string()

    def done(self) -> None:
        """The message must end here (up to 3 bytes of padding to a 4-byte boundary may follow)."""
        if len(self.data) - self.pos > 3:
            raise CdrError(f"{self.what}: {len(self.data) - self.pos} bytes left after the message (another type?)")


def _rows(values, k: int, what: str, n: int | None = None) -> np.ndarray:
    """values as (N, k) float64; with ``n``, N must be n."""
    a = np.asarray(values, dtype=np.float64)
    if a.size % k or (n is not None and a.size != n * k):
        raise ValueError(f"{what}: expected {'N' if n is None else n} x {k} values, got shape {a.shape}")
    return a.reshape(-1, k)


# --- encoders (what the nodes publish) ---------------------------------------------------------------------

def imu_frame_cdr(stamp: int, sensor_names: Sequence[str], orientation, free_acceleration, *, calibrated: bool,
                  resampled: bool, frame_id: str) -> bytes:
    """``pip_msgs/ImuFrame`` (as ``imu_frame_from_arrays``; ``free_acceleration`` (N, 3) or None)."""
    w = CdrWriter()
    w.header(stamp, frame_id)
    w.strings(sensor_names)
    w.struct_seq(_rows(as_quaternions(orientation), 4, "orientation", len(sensor_names)))
    acc = np.zeros((0, 3)) if free_acceleration is None else free_acceleration
    w.struct_seq(_rows(acc, 3, "free_acceleration", None if free_acceleration is None else len(sensor_names)))
    w.boolean(calibrated)
    w.boolean(resampled)
    return w.bytes()


def body_kinematics_cdr(stamp: int, joint_names: Sequence[str], local_rotation, joint_velocity, joint_position,
                        contact_probability, *, frame_id: str) -> bytes:
    """``pip_msgs/BodyKinematics`` (as ``body_kinematics_from_arrays``)."""
    w = CdrWriter()
    w.header(stamp, frame_id)
    w.strings(joint_names)
    w.struct_seq(_rows(as_quaternions(local_rotation), 4, "local_rotation"))
    w.struct_seq(_rows(joint_velocity, 3, "joint_velocity"))
    w.struct_seq(_rows(joint_position, 3, "joint_position"))
    w.f32_seq(contact_probability)
    return w.bytes()


def body_pose_cdr(stamp: int, joint_names: Sequence[str], local_rotation, root_translation, joint_position, *,
                  frame_id: str) -> bytes:
    """``pip_msgs/BodyPose`` (as ``body_pose_from_arrays``)."""
    w = CdrWriter()
    w.header(stamp, frame_id)
    w.strings(joint_names)
    w.struct_seq(_rows(as_quaternions(local_rotation), 4, "local_rotation"))
    w.f64(_rows(root_translation, 3, "root_translation", 1))
    w.struct_seq(_rows(joint_position, 3, "joint_position"))
    return w.bytes()


def joint_state_cdr(stamp: int, names: Sequence[str], position, velocity=None, effort=None, *,
                    frame_id: str = "") -> bytes:
    """``sensor_msgs/JointState`` (as ``joint_state_from_arrays``: None or empty = not reported)."""
    w = CdrWriter()
    w.header(stamp, frame_id)
    w.strings(names)
    for field_name, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        v = np.zeros(0) if values is None else np.asarray(values, dtype=np.float64).ravel()
        if v.size and v.size != len(names):
            raise ValueError(f"JointState.{field_name}: {v.size} values for {len(names)} names")
        w.f64_seq(v)
    return w.bytes()


def odometry_cdr(stamp: int, position, orientation, linear_velocity=None, angular_velocity=None, *,
                 frame_id: str = "odom", child_frame_id: str = "pelvis") -> bytes:
    """``nav_msgs/Odometry`` with zero (unknown) covariances (as ``odometry_from_arrays``)."""
    w = CdrWriter()
    w.header(stamp, frame_id)
    w.string(child_frame_id)
    w.f64(np.concatenate([_rows(position, 3, "position", 1).ravel(), as_quaternion(orientation)]))
    w.buf += _ZERO36                                  # pose covariance (8-aligned after the 7 float64)
    twist = [np.zeros(3) if v is None else _rows(v, 3, "velocity", 1).ravel() for v in (linear_velocity,
                                                                                        angular_velocity)]
    w.f64(np.concatenate(twist))
    w.buf += _ZERO36
    return w.bytes()


def wrench_cdr(stamp: int, force, torque=None, *, frame_id: str) -> bytes:
    """``geometry_msgs/WrenchStamped`` (as ``wrench_from_arrays``)."""
    w = CdrWriter()
    w.header(stamp, frame_id)
    w.f64(np.concatenate([_rows(force, 3, "force", 1).ravel(),
                          np.zeros(3) if torque is None else _rows(torque, 3, "torque", 1).ravel()]))
    return w.bytes()


def string_cdr(text: str) -> bytes:
    """``std_msgs/String``."""
    w = CdrWriter()
    w.string(text)
    return w.bytes()


class TfMessageEncoder:
    """``tf2_msgs/TFMessage`` bytes for a FIXED list of (parent, child) frame pairs, all with one stamp.

    The layout (count, strings, padding) depends only on the frame names, so it is written once; :meth:`encode`
    copies it and puts the stamp and the poses at their offsets (a TF tree of 70 transforms per frame costs a
    few microseconds instead of a Python pass per transform)."""

    def __init__(self, parents: Sequence[str], children: Sequence[str]) -> None:
        if len(parents) != len(children):
            raise ValueError(f"{len(parents)} parent frames for {len(children)} child frames")
        w = CdrWriter()
        w.u32(len(parents))
        stamps, poses = [], []
        for parent, child in zip(parents, children):
            w._align(4)
            stamps.append(len(w.buf))
            w.header(0, parent)
            w.string(child)
            w._align(8)
            poses.append(len(w.buf))
            w.buf += bytes(56)
        self.size = len(parents)
        self._template = bytes(w.buf)
        self._stamp_at = np.array(stamps, dtype=np.int64)[:, None] + np.arange(8)
        self._pose_at = np.array(poses, dtype=np.int64)[:, None] + np.arange(56)

    def encode(self, stamp_ns: int, translations, rotations) -> bytes:
        """``translations`` (n, 3) m, ``rotations`` (n, 4) quaternions (x, y, z, w), in the frame-pair order."""
        sec, nsec = divmod(int(stamp_ns), _NS)
        pose = np.concatenate([_rows(translations, 3, "translation", self.size),
                               _rows(rotations, 4, "rotation", self.size)], axis=1)
        buf = bytearray(self._template)
        a = np.frombuffer(buf, dtype=np.uint8)
        a[self._stamp_at] = np.frombuffer(struct.pack("<iI", sec, nsec), dtype=np.uint8)
        a[self._pose_at] = np.ascontiguousarray(pose, dtype="<f8").view(np.uint8)
        return bytes(buf)


def contact_forces_cdr(stamp: int, names: Sequence[str], positions, forces, in_contact, *, total_force=None,
                       center_of_pressure=None, zero_moment_point=None, solver_status: int = 0,
                       solve_time: float = 0.0, fallback_count: int = 0, frame_id: str = "odom") -> bytes:
    """``pip_msgs/ContactForces`` (as ``contact_forces_from_arrays``: total force defaults to the sum, CoP and
    ZMP to NaN)."""
    pos, frc, flags = contact_arrays(names, positions, forces, in_contact)
    w = CdrWriter()
    w.header(stamp, frame_id)
    w.u32(len(names))
    for n, pf, c in zip(names, np.concatenate([pos, frc], axis=1), flags):
        w.string(str(n))
        w.f64(pf)                                     # ContactPoint: position then force, 6 float64
        w.boolean(bool(c))
    nan3 = np.full(3, np.nan)
    w.f64(np.concatenate([_rows(frc.sum(axis=0) if total_force is None else total_force, 3, "total_force", 1),
                          _rows(nan3 if center_of_pressure is None else center_of_pressure, 3, "cop", 1),
                          _rows(nan3 if zero_moment_point is None else zero_moment_point, 3, "zmp", 1)]))
    w.u8(solver_status)
    w.f32(solve_time)
    w.u32(fallback_count)
    return w.bytes()


# --- decoders (what the nodes take) ------------------------------------------------------------------------

def read_imu(data: bytes) -> ImuSample:
    """``sensor_msgs/Imu`` bytes -> :class:`~.msg_conversions.ImuSample` (as ``imu_to_arrays``)."""
    r = CdrReader(data, "sensor_msgs/Imu")
    stamp, frame_id = r.header()
    q = r.f64(4)
    ori_cov0 = r.f64(9)[0]
    w = r.f64(3)
    r.f64(9)
    a = r.f64(3)
    r.f64(9)
    r.done()
    return ImuSample(stamp, frame_id, q, w, a, bool(ori_cov0 != -1.0))


def read_imu_frame(data: bytes) -> ImuFrameArrays:
    """``pip_msgs/ImuFrame`` bytes -> :class:`~.msg_conversions.ImuFrameArrays` (as ``imu_frame_to_arrays``)."""
    r = CdrReader(data, "pip_msgs/ImuFrame")
    stamp, frame_id = r.header()
    names = r.strings()
    q = r.f64_seq(4)
    a = r.f64_seq(3)
    calibrated = r.boolean()
    resampled = r.boolean()
    r.done()
    return ImuFrameArrays(stamp, names, q, a, calibrated, resampled, frame_id)


def read_body_kinematics(data: bytes) -> BodyKinematicsArrays:
    """``pip_msgs/BodyKinematics`` bytes -> :class:`~.msg_conversions.BodyKinematicsArrays`."""
    r = CdrReader(data, "pip_msgs/BodyKinematics")
    stamp, frame_id = r.header()
    names = r.strings()
    q = r.f64_seq(4)
    v = r.f64_seq(3)
    p = r.f64_seq(3)
    c = r.f32_seq()
    r.done()
    return BodyKinematicsArrays(stamp, names, q, v, p, c, frame_id)
