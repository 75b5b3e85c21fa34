"""Serialized (CDR) messages: read and write bags without deserialising, and read / patch header stamps in place.

Used by ``pip-replay`` (bag bytes -> ``Publisher.publish(bytes)``; rclpy Jazzy publishes ``bytes`` as a serialized
message), ``pip-record`` (``create_subscription(..., raw=True)`` bytes -> bag) and ``pip-pipeline`` (maps the
recorded header stamps back to the input bag's clock). No rclpy import here except in :func:`message_class`.

Header stamps in CDR: every message whose FIRST field is ``std_msgs/Header`` (Imu, ImuFrame, BodyKinematics,
BodyPose, JointState, Odometry, WrenchStamped, ContactForces, DiagnosticArray, ...) starts with the 4-byte
encapsulation header (``00 01`` = little endian, ``00 00`` = big endian, then 2 option bytes) followed by
``header.stamp.sec`` (int32) and ``header.stamp.nanosec`` (uint32) at bytes 4..11, so the stamp is read and
replaced without touching the rest of the message. ``tf2_msgs/TFMessage`` (``/tf``) has no header but one per
transform: its stamps are every transform's (:func:`stamp_offsets`), the first one being the message's.
"""
from __future__ import annotations

import importlib
import struct
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from . import bag_io

__all__ = ["TF_TYPE", "has_header", "stamp_offsets", "cdr_stamp", "with_cdr_stamp", "read_raw", "bag_summary", "bag_rate_hz", "RawBagWriter",
           "message_class"]

_NS = 1_000_000_000
_LE = struct.Struct("<iI")
_BE = struct.Struct(">iI")
TF_TYPE = "tf2_msgs/msg/TFMessage"


@lru_cache(maxsize=None)
def has_header(msgtype: str) -> bool:
    """True when ``msgtype`` (e.g. ``sensor_msgs/msg/Imu``) starts with a ``std_msgs/msg/Header`` field, or is a
    ``TFMessage`` with at least one transform (stamped per transform)."""
    if msgtype == TF_TYPE:
        return True
    try:
        fields = bag_io.typestore().fielddefs[msgtype][1]
    except KeyError:
        return False
    if not fields:
        return False
    name, (_, desc) = fields[0]
    return name == "header" and desc == "std_msgs/msg/Header"


def _codec(raw: bytes | memoryview) -> struct.Struct:
    if len(raw) < 12:
        raise ValueError(f"serialized message too short for a header ({len(raw)} bytes)")
    kind = raw[1]
    if raw[0] != 0 or kind not in (0, 1):
        raise ValueError(f"unsupported CDR encapsulation {bytes(raw[:2]).hex()} (expected plain CDR LE/BE)")
    return _LE if kind == 1 else _BE


def _tf_stamp_offsets(raw: bytes | memoryview, codec: struct.Struct) -> list[int]:
    u32 = "<I" if codec is _LE else ">I"
    count = struct.unpack_from(u32, raw, 4)[0]
    if count == 0 or count > (len(raw) - 8) // 72:     # a transform takes at least 72 bytes
        raise ValueError(f"TFMessage with {count} transforms in {len(raw)} bytes")
    offsets, pos = [], 8
    for _ in range(count):
        pos += -(pos - 4) % 4
        offsets.append(pos)
        pos += 8
        for _ in range(2):                              # frame_id, child_frame_id
            pos += -(pos - 4) % 4
            if pos + 4 > len(raw):
                raise ValueError("TFMessage truncated")
            pos += 4 + struct.unpack_from(u32, raw, pos)[0]
        pos += -(pos - 4) % 8 + 56                      # translation + rotation, 7 float64
        if pos > len(raw):
            raise ValueError("TFMessage truncated")
    return offsets


def stamp_offsets(raw: bytes | memoryview, msgtype: str | None = None) -> list[int]:
    """Byte offsets of the stamps (int32 sec, uint32 nanosec) of a serialized message: ``[4]`` (its header) for
    a message that starts with a Header, one per transform for ``TF_TYPE``. ValueError when malformed."""
    codec = _codec(raw)
    return _tf_stamp_offsets(raw, codec) if msgtype == TF_TYPE else [4]


def cdr_stamp(raw: bytes | memoryview, msgtype: str | None = None) -> int:
    """``header.stamp`` (int ns) of a serialized message whose first field is a Header (a TFMessage: its first
    transform's)."""
    sec, nsec = _codec(raw).unpack_from(raw, stamp_offsets(raw, msgtype)[0])
    return sec * _NS + nsec


def with_cdr_stamp(raw: bytes | memoryview, stamp_ns: int, msgtype: str | None = None) -> bytes:
    """A copy of the serialized message with ``header.stamp`` (every transform's in a TFMessage) replaced by
    ``stamp_ns``."""
    codec = _codec(raw)
    out = bytearray(raw)
    sec, nsec = divmod(int(stamp_ns), _NS)
    for offset in stamp_offsets(raw, msgtype):
        codec.pack_into(out, offset, sec, nsec)
    return bytes(out)


def read_raw(bag: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield ``(topic, msgtype, log_time_ns, serialized bytes)`` in log-time order (optionally only ``topics``).

    Raises :class:`bag_io.BagError` for a missing or unreadable bag."""
    return bag_io.read_bag(bag, topics, raw=True)


def bag_summary(bag: str | Path) -> dict:
    """``{"topics": {topic: (msgtype, count)}, "start_ns", "end_ns", "duration_s"}`` (log times). Raises
    :class:`bag_io.BagError` for a missing, malformed or truncated bag."""
    path = Path(bag)
    topics = bag_io.bag_topics(path)
    reader = bag_io._open_reader(path)   # the checks and the one error type of bag_io's readers
    try:
        start, end = int(reader.start_time), int(reader.end_time)
    finally:
        reader.close()
    return {"topics": topics, "start_ns": start, "end_ns": end, "duration_s": max(0, end - start) / 1e9}


class RawBagWriter(bag_io.BagWriter):
    """:class:`bag_io.BagWriter` plus :meth:`write_raw` for already serialized messages (atomic like its base)."""

    def write_raw(self, topic: str, msgtype: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Store serialized ``data`` of ``msgtype`` on ``topic`` at log time ``log_time_ns`` (ns)."""
        if self._writer is None:
            raise bag_io.BagError(f"{self.path}: writer is not open (use it as a context manager)")
        key = (topic, msgtype)
        conn = self._connections.get(key)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=bag_io.typestore())
            self._connections[key] = conn
        self._writer.write(conn, int(log_time_ns), data)
        self.message_count += 1


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Type`` (imports the generated Python module)."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a message type name: {msgtype!r} (expected pkg/msg/Type)")
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {msgtype} is not available in this environment: {exc}") from None


def bag_rate_hz(bag: str | Path) -> float | None:
    """The IMU rate of a bag, Hz: ``pip.take`` ``fps`` when recorded, else from the pelvis topic's log times
    (median of the first 200 intervals); None when it cannot be told."""
    fps = bag_io.read_take_info(bag).get("fps")
    if isinstance(fps, (int, float)) and fps > 0:
        return float(fps)
    stamps = [log for _, _, log, _ in read_raw(bag, [bag_io.imu_topic("pelvis")])][:200]
    if len(stamps) < 3:
        return None
    return 1e9 / float(np.median(np.diff(stamps)))
