"""ROS 2 bags without rclpy: writing and reading the project's bags with ``rosbags`` (mcap or sqlite3).

Types: :func:`typestore` is rosbags' ROS 2 Jazzy store plus the ``pip_msgs`` messages parsed from
``pip_msgs/msg/*.msg`` (their RIHS01 type hashes equal the ones rosidl generates, so bags interoperate with
``ros2 bag`` and ``rclpy.serialization``).

Bag layout written by ``pip-convert`` (one bag directory per take, named after the take)
---------------------------------------------------------------------------------------------
``<out>/<take>/metadata.yaml`` + ``<take>.mcap`` (or ``<take>.db3`` with ``--storage sqlite3``) +
``pip_calibration.yaml`` (sidecar, see below). Topics, every message stamped on one 60 Hz grid
``stamp_k = STAMP0_NS + round(k * 1e9 / 60)`` ns (header stamp == bag receive time; ``STAMP0_NS`` = 1 s):

* ``/pip/imu/<site>`` for the six sites in ``skeleton.IMU_SITES`` order, ``sensor_msgs/msg/Imu`` following REP 145,
  ``header.frame_id = "imu_<site>"``: ``orientation`` = R_IS (sensor in its own z-up reference frame I) as a
  quaternion (x, y, z, w); ``linear_acceleration`` = specific force in the sensor frame S (gravity included: a
  resting sensor reads +9.81 m/s^2 along its up axis), m/s^2; ``angular_velocity`` = body rates in S (rad/s) from
  central finite differences of R_IS (``log(R(t-1)^T R(t+1)) / 2dt``; one-sided at the ends). All covariance
  arrays are zero = "covariance unknown" (sensor_msgs convention; the data are noise-free or dataset-given).
  Every field is float64 on the wire, so encode -> bag -> ingest is exact to ~1e-15.
  Bags of real recordings (``pip-convert imu``): ``--sensor`` logs keep each sensor's own stamps (no common
  grid) and, without a gyro, may carry ``angular_velocity_covariance[0] = -1`` (rates not provided).
* ``/pip/ground_truth``, ``pip_msgs/msg/BodyPose``, ``header.frame_id = "odom"`` (absent from bags of real
  recordings, ``pip-convert imu``: they have no ground truth): ``joint_names`` (24,
  ``skeleton.JOINT_NAMES``), ``local_rotation`` (24 quaternions xyzw), ``root_translation`` (m) and
  ``joint_position`` (24 GLOBAL positions, world, m; entry 0 = root_translation).

Metadata: the "known calibration" (absent from ``pip-convert imu --sensor`` bags unless ``--calibration`` gave
one: the mounting of real sensors is unknown) and take facts are stored TWICE with the same content, so any tool
finds them:
(1) in rosbag2's own ``custom_data`` (``metadata.yaml``; rosbags also copies it into the mcap file's ``rosbag2``
metadata record), as JSON strings under the keys ``pip.calibration`` (``ingest.Calibration.to_dict()``: heading
R_MI and per-site device-to-bone R_SB as quaternions xyzw) and ``pip.take`` (a dict: ``name``, ``source``,
``format``, ``fps``, ``num_frames``, ``height_m``, ``seed``, ``imu_sites``, ``imu_source`` ("synthetic" or
"measured"), ``stamp0_ns``, ``calibration_prefix`` (null, or ``{"reference_sensor", "heading": [t0, t1],
"tpose": [t0, t1], "blend": [t0, t1], "motion_start"}`` in bag-time NANOSECONDS, half-open intervals),
``motion_start_index`` (first frame of the take proper)); (2) in the human-readable sidecar
``pip_calibration.yaml`` inside the bag directory: ``{format: pip_bag/1, calibration: ..., take: ...}``.
:func:`read_calibration` / :func:`read_take_info` read (1) and fall back to (2).

Writing is atomic: :class:`BagWriter` writes into a hidden temporary directory beside the target and renames it
into place on success; on any error the temporary directory is removed, so no partial bag is ever left.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
import yaml

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.imu.ingest import Calibration
from pip_kinematics.core.body.skeleton import IMU_SITES, JOINT_NAMES, NUM_JOINTS

__all__ = [
    "BagError", "BagWriter", "PoseArrays", "STAMP0_NS", "FPS", "GROUND_TRUTH_TOPIC", "IMU_TOPIC_PREFIX",
    "WORLD_FRAME", "SIDECAR_NAME", "typestore", "imu_topic", "imu_frame_id", "grid_stamps",
    "imu_message", "body_pose_message", "body_rates", "read_bag", "read_imu_arrays", "read_pose_topic",
    "read_calibration", "read_take_info", "read_custom_data", "bag_topics", "read_imu_frame_topic",
    "read_body_kinematics_topic",
]

STAMP0_NS = 1_000_000_000
FPS = 60.0
IMU_TOPIC_PREFIX = "/pip/imu/"
GROUND_TRUTH_TOPIC = "/pip/ground_truth"
WORLD_FRAME = "odom"
SIDECAR_NAME = "pip_calibration.yaml"
FORMAT_TAG = "pip_bag/1"
KEY_CALIBRATION = "pip.calibration"
KEY_TAKE = "pip.take"
IMU_TYPE = "sensor_msgs/msg/Imu"
BODY_POSE_TYPE = "pip_msgs/msg/BodyPose"
STORAGES = ("mcap", "sqlite3")

# Dependency order: ContactPoint before ContactForces (which references it).
_PIP_MSGS = ("ContactPoint", "ContactForces", "ImuFrame", "BodyPose", "BodyKinematics")
_MSG_DIR = Path(__file__).resolve().parents[2] / "pip_msgs" / "msg"


class BagError(ValueError):
    """A bag that cannot be written or read as this project's bag (the message names the path and the problem)."""


def _msg_dir() -> Path:
    """The ``pip_msgs/msg`` folder: the source tree's, else the installed share folder (ament index)."""
    if _MSG_DIR.is_dir():
        return _MSG_DIR
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("pip_msgs")) / "msg"
        if share.is_dir():
            return share
    except Exception:  # noqa: BLE001 - any lookup failure means "not installed"
        pass
    raise BagError(f"pip_msgs message definitions not found (looked in {_MSG_DIR} and the ament index)")


@lru_cache(maxsize=1)
def typestore():
    """rosbags Typestore: ROS 2 Jazzy standard types + pip_msgs (ContactPoint, ContactForces, ImuFrame, ...)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    folder = _msg_dir()
    types: dict = {}
    for name in _PIP_MSGS:
        types.update(get_types_from_msg((folder / f"{name}.msg").read_text(), f"pip_msgs/msg/{name}"))
    store.register(types)
    return store


def imu_topic(site: str) -> str:
    return f"{IMU_TOPIC_PREFIX}{site}"


def imu_frame_id(site: str) -> str:
    return f"imu_{site}"


def grid_stamps(n: int, stamp0_ns: int = STAMP0_NS, fps: float = FPS) -> np.ndarray:
    """Stamps (n,) int64 ns of a ``fps`` grid starting at ``stamp0_ns``: ``stamp0 + round(k * 1e9 / fps)``."""
    return stamp0_ns + np.round(np.arange(n) * (1e9 / fps)).astype(np.int64)


# --- message construction ---------------------------------------------------------------------------

def _header(stamp_ns: int, frame_id: str):
    t = typestore().types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame_id)


def _quat(q):
    return typestore().types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                            w=float(q[3]))


def _vec3(v):
    return typestore().types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _point(v):
    return typestore().types["geometry_msgs/msg/Point"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def body_rates(r_is: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Angular velocity in the sensor (body) frame (N, ..., 3) rad/s from orientations R_IS (N, ..., 3, 3).

    Central differences ``log(R(t-1)^T R(t+1)) / (2 dt)``; one-sided ``log(R(t)^T R(t+1)) / dt`` at the ends;
    zeros for a single frame."""
    r = np.asarray(r_is, dtype=np.float64)
    n = r.shape[0]
    w = np.zeros(r.shape[:-1])
    if n < 2:
        return w
    dt = 1.0 / fps
    rel = lambda a, b: rot.so3_log(np.swapaxes(a, -1, -2) @ b)  # noqa: E731
    if n > 2:
        w[1:-1] = rel(r[:-2], r[2:]) / (2.0 * dt)
    w[0] = rel(r[0], r[1]) / dt
    w[-1] = rel(r[-2], r[-1]) / dt
    return w


def imu_message(stamp_ns: int, site: str, r_is: np.ndarray, specific_force: np.ndarray,
                angular_velocity: np.ndarray | None = None, *, rates_known: bool = True):
    """``sensor_msgs/msg/Imu`` (REP 145) for one sample: R_IS (3, 3), specific force in S (3,) m/s^2, body rates
    in S (3,) rad/s (zeros if None). Covariances are zero ("unknown"); with ``rates_known=False`` the angular
    velocity is marked as not provided (REP 145: ``angular_velocity_covariance[0] = -1``)."""
    t = typestore().types
    zeros = np.zeros(9)
    q = rot.matrix_to_quat(r_is)
    w = np.zeros(3) if angular_velocity is None else angular_velocity
    w_cov = zeros.copy()
    if not rates_known:
        w_cov[0] = -1.0
    return t[IMU_TYPE](header=_header(stamp_ns, imu_frame_id(site)), orientation=_quat(q),
                       orientation_covariance=zeros.copy(), angular_velocity=_vec3(w),
                       angular_velocity_covariance=w_cov, linear_acceleration=_vec3(specific_force),
                       linear_acceleration_covariance=zeros.copy())


def body_pose_message(stamp_ns: int, local_rot: np.ndarray, root_translation: np.ndarray, positions: np.ndarray,
                      frame_id: str = WORLD_FRAME):
    """``pip_msgs/msg/BodyPose`` for one frame: local rotations (24, 3, 3), root translation (3,) m, global joint
    positions (24, 3) m (world)."""
    t = typestore().types
    quats = rot.matrix_to_quat(local_rot)
    return t[BODY_POSE_TYPE](header=_header(stamp_ns, frame_id), joint_names=list(JOINT_NAMES),
                             local_rotation=[_quat(q) for q in quats], root_translation=_point(root_translation),
                             joint_position=[_point(p) for p in positions])


# --- writing ----------------------------------------------------------------------------------------

class BagWriter:
    """Context manager writing one rosbag2 bag at ``path`` atomically (see the module docstring).

    ``storage``: "mcap" (default) or "sqlite3". ``overwrite``: replace an existing bag at ``path`` (only on
    success). Use :meth:`write` for messages (:meth:`write_raw` for serialised bytes), :meth:`set_metadata` /
    :meth:`set_calibration` for the metadata.
    """

    def __init__(self, path: str | Path, *, storage: str = "mcap", overwrite: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f"{path}: storage must be one of {STORAGES}, got {storage!r}")
        self.path = Path(path)
        self.storage = storage
        self.overwrite = overwrite
        self._tmpdir: Path | None = None
        self._writer = None
        self._connections: dict[tuple[str, str], Any] = {}
        self._meta: dict[str, Any] = {}
        self.message_count = 0

    def __enter__(self) -> "BagWriter":
        from rosbags.rosbag2 import StoragePlugin, Writer

        if self.path.exists() and not self.overwrite:
            raise BagError(f"{self.path}: exists already (choose another --out or remove it)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.partial-", dir=self.path.parent))
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self._tmpdir / self.path.name, version=9, storage_plugin=plugin)
        self._writer.open()
        return self

    def write(self, topic: str, msgtype: str, stamp_ns: int, message: Any) -> None:
        """Serialise ``message`` (a rosbags message object of ``msgtype``) and store it at ``stamp_ns`` (ns)."""
        self.write_raw(topic, msgtype, stamp_ns, typestore().serialize_cdr(message, msgtype))

    def write_raw(self, topic: str, msgtype: str, stamp_ns: int, data: bytes | memoryview) -> None:
        """Store already CDR-serialised ``data`` of ``msgtype`` (a type :func:`typestore` knows) at ``stamp_ns``."""
        if self._writer is None:
            raise BagError(f"{self.path}: writer is not open (use it as a context manager)")
        key = (topic, msgtype)
        conn = self._connections.get(key)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=typestore())
            self._connections[key] = conn
        self._writer.write(conn, int(stamp_ns), data)
        self.message_count += 1

    def set_metadata(self, key: str, value: Any) -> None:
        """Store a JSON-serialisable ``value`` under ``pip.<key>`` (custom_data and the sidecar)."""
        json.dumps(value)  # fail early on non-serialisable values
        self._meta[key] = value

    def set_calibration(self, calibration: Calibration) -> None:
        """Record the bag's known calibration (R_MI, R_SB)."""
        self.set_metadata("calibration", calibration.to_dict())

    def __exit__(self, exc_type, exc, tb) -> bool:
        writer, self._writer = self._writer, None
        tmp, self._tmpdir = self._tmpdir, None
        try:
            if exc_type is not None:
                if writer is not None:
                    try:
                        writer.abort()
                    except Exception:  # noqa: BLE001 - cleanup of a failed bag, the original error wins
                        pass
                return False
            for key, value in self._meta.items():
                writer.set_custom_data(f"pip.{key}", json.dumps(value, sort_keys=True))
            writer.close()
            sidecar = {"format": FORMAT_TAG, **self._meta}
            with open(tmp / self.path.name / SIDECAR_NAME, "w", encoding="utf8") as fh:
                yaml.safe_dump(sidecar, fh, sort_keys=False, default_flow_style=None)
            if self.path.exists():  # overwrite=True (checked on entry)
                shutil.rmtree(self.path)
            (tmp / self.path.name).rename(self.path)
            return False
        finally:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)


# --- reading ----------------------------------------------------------------------------------------

#: Largest ``metadata.yaml`` read (bytes): it lists files and topics, a few kB even for long bags.
MAX_METADATA_BYTES = 16 * 2**20


def _check_bag_files(path: Path) -> None:
    """Every storage / metadata file of the bag directory must be a regular file (a FIFO or a device there
    would block or stream forever inside rosbags) and ``metadata.yaml`` small."""
    if not path.is_dir():
        raise BagError(f"{path}: not a rosbag2 directory")
    for f in path.iterdir():
        if f.suffix in (".mcap", ".db3", ".yaml") and not f.is_file():
            raise BagError(f"{f}: not a regular file")
    if (path / "metadata.yaml").stat().st_size > MAX_METADATA_BYTES:
        raise BagError(f"{path}: metadata.yaml larger than {MAX_METADATA_BYTES} bytes")


def _read_small_text(path: Path) -> str:
    """Text of a regular file of at most :data:`MAX_METADATA_BYTES` (FileNotFoundError passes; else BagError)."""
    from pip_kinematics.core import safe_files

    try:
        data = safe_files.read_regular(path, max_bytes=MAX_METADATA_BYTES, what="bag metadata")
    except safe_files.FileRefused as exc:
        raise BagError(str(exc)) from None
    try:
        return data.decode("utf8")
    except UnicodeDecodeError as exc:
        raise BagError(f"{path}: not UTF-8 text ({exc})") from None


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader, AnyReaderError

    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: not a rosbag2 directory (no metadata.yaml)")
    _check_bag_files(path)
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
    except (AnyReaderError, FileNotFoundError, OSError, ValueError, KeyError) as exc:
        raise BagError(f"{path}: unreadable bag: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - storage back ends raise their own types on garbage files
        raise BagError(f"{path}: unreadable bag: {type(exc).__name__}: {exc}") from None
    return reader


def bag_topics(bag: str | Path) -> dict[str, tuple[str, int]]:
    """{topic: (msgtype, message count)} of a bag."""
    path = Path(bag)
    reader = _open_reader(path)
    try:
        return {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    finally:
        reader.close()


def read_bag(bag: str | Path, topics: Iterable[str] | None = None, *,
             raw: bool = False) -> Iterator[tuple[str, str, int, Any]]:
    """Yield ``(topic, msgtype, stamp_ns, message)`` in bag-time order (``stamp_ns`` = bag receive time, ns),
    optionally only for ``topics``; with ``raw`` the message is its serialized CDR ``bytes``. Raises
    :class:`BagError` for a missing, malformed or truncated bag."""
    path = Path(bag)
    reader = _open_reader(path)
    try:
        conns = reader.connections
        if topics is not None:
            wanted = set(topics)
            conns = [c for c in conns if c.topic in wanted]
            if not conns:
                return
        try:
            for conn, stamp, data in reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, int(stamp), bytes(data) if raw else reader.deserialize(data,
                                                                                                      conn.msgtype)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - truncated storage files fail deep inside the back ends
            raise BagError(f"{path}: cannot read messages: {type(exc).__name__}: {exc}") from None
    finally:
        reader.close()


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _q(m) -> tuple[float, float, float, float]:
    return (m.x, m.y, m.z, m.w)


def _v(m) -> tuple[float, float, float]:
    return (m.x, m.y, m.z)


def read_imu_arrays(bag: str | Path, sites: tuple[str, ...] = IMU_SITES, *, prefix: str = IMU_TOPIC_PREFIX,
                    with_rates: bool = False):
    """The six IMU topics as arrays: ``(stamps (N,) int64 ns (header stamps), R_IS (N, 6, 3, 3), f_S (N, 6, 3))``
    (+ ``omega_S (N, 6, 3)`` if ``with_rates``). Requires every site's topic with identical header stamps."""
    path = Path(bag)
    topics = [f"{prefix}{s}" for s in sites]
    per: dict[str, list] = {t: [] for t in topics}
    for topic, msgtype, _, msg in read_bag(path, topics):
        if msgtype != IMU_TYPE:
            raise BagError(f"{path}: {topic} has type {msgtype}, expected {IMU_TYPE}")
        per[topic].append((_stamp_ns(msg), _q(msg.orientation), _v(msg.linear_acceleration),
                           _v(msg.angular_velocity)))
    missing = [t for t in topics if not per[t]]
    if missing:
        raise BagError(f"{path}: no messages on {', '.join(missing)}")
    counts = {len(v) for v in per.values()}
    if len(counts) != 1:
        raise BagError(f"{path}: IMU topics have different message counts "
                       f"({', '.join(f'{t}: {len(per[t])}' for t in topics)})")
    stamps = np.array([[r[0] for r in per[t]] for t in topics], dtype=np.int64)
    if np.any(stamps != stamps[0]):
        raise BagError(f"{path}: IMU topics are not synchronised (header stamps differ)")
    quats = np.array([[r[1] for r in per[t]] for t in topics]).swapaxes(0, 1)
    norms = np.linalg.norm(quats, axis=-1)
    if not np.all(np.isfinite(quats)) or np.any(np.abs(norms - 1.0) > 1e-6):
        raise BagError(f"{path}: IMU orientations are not unit quaternions")
    r_is = rot.quat_to_matrix(quats)
    f_s = np.array([[r[2] for r in per[t]] for t in topics]).swapaxes(0, 1)
    if with_rates:
        w = np.array([[r[3] for r in per[t]] for t in topics]).swapaxes(0, 1)
        return stamps[0], r_is, f_s, w
    return stamps[0], r_is, f_s


@dataclass(frozen=True, eq=False)
class PoseArrays:
    """A BodyPose topic as arrays: ``stamps`` (N,) ns, ``local_rot`` (N, 24, 3, 3), ``root_translation`` (N, 3) m,
    ``positions`` (N, 24, 3) m (global), ``joint_names`` (24,). Unpacks as (stamps, local_rot, root, positions)."""

    stamps: np.ndarray
    local_rot: np.ndarray
    root_translation: np.ndarray
    positions: np.ndarray
    joint_names: tuple[str, ...]

    def __iter__(self):
        return iter((self.stamps, self.local_rot, self.root_translation, self.positions))


def read_pose_topic(bag: str | Path, topic: str = GROUND_TRUTH_TOPIC) -> PoseArrays:
    """A ``pip_msgs/BodyPose`` topic as :class:`PoseArrays` (header stamps; joints in the bag's joint_names order,
    which must be the 24 of ``skeleton.JOINT_NAMES``)."""
    path = Path(bag)
    stamps, quats, roots, pos = [], [], [], []
    names: tuple[str, ...] | None = None
    for _, msgtype, _, msg in read_bag(path, [topic]):
        if msgtype != BODY_POSE_TYPE:
            raise BagError(f"{path}: {topic} has type {msgtype}, expected {BODY_POSE_TYPE}")
        n = tuple(msg.joint_names)
        if names is None:
            names = n
            if sorted(n) != sorted(JOINT_NAMES) or len(msg.local_rotation) != NUM_JOINTS \
                    or len(msg.joint_position) != NUM_JOINTS:
                raise BagError(f"{path}: {topic}: expected the 24 skeleton joints, got {len(n)} names, "
                               f"{len(msg.local_rotation)} rotations, {len(msg.joint_position)} positions")
        elif n != names:
            raise BagError(f"{path}: {topic}: joint_names change between messages")
        stamps.append(_stamp_ns(msg))
        quats.append([_q(q) for q in msg.local_rotation])
        roots.append(_v(msg.root_translation))
        pos.append([_v(p) for p in msg.joint_position])
    if names is None:
        raise BagError(f"{path}: no messages on {topic}")
    order = [names.index(j) for j in JOINT_NAMES]
    quats_a = np.array(quats)[:, order]
    if not np.all(np.isfinite(quats_a)):
        raise BagError(f"{path}: {topic}: non-finite rotations")
    return PoseArrays(np.array(stamps, dtype=np.int64), rot.quat_to_matrix(quats_a), np.array(roots),
                      np.array(pos)[:, order], JOINT_NAMES)


def _read_typed(path: Path, topic: str, msgtype: str) -> list:
    msgs = []
    for _, t, _, msg in read_bag(path, [topic]):
        if t != msgtype:
            raise BagError(f"{path}: {topic} has type {t}, expected {msgtype}")
        msgs.append(msg)
    if not msgs:
        raise BagError(f"{path}: no messages on {topic}")
    return msgs


def read_imu_frame_topic(bag: str | Path, topic: str = "/pip/imu_frame") -> dict[str, np.ndarray]:
    """A ``pip_msgs/ImuFrame`` topic as arrays: ``stamps`` (N,) ns, ``orientation`` (N, S, 3, 3),
    ``free_acceleration`` (N, S, 3) (NaN where a frame has none), ``calibrated`` / ``resampled`` (N,) bool,
    ``sensor_names`` (S,) of the first message."""
    path = Path(bag)
    msgs = _read_typed(path, topic, "pip_msgs/msg/ImuFrame")
    names = tuple(msgs[0].sensor_names)
    s = len(names)
    quats = np.array([[_q(q) for q in m.orientation] for m in msgs if len(m.orientation) == s])
    if len(quats) != len(msgs):
        raise BagError(f"{path}: {topic}: the number of orientations changes between messages")
    acc = np.full((len(msgs), s, 3), np.nan)
    for k, m in enumerate(msgs):
        if len(m.free_acceleration) == s:
            acc[k] = [_v(v) for v in m.free_acceleration]
    return {"stamps": np.array([_stamp_ns(m) for m in msgs], dtype=np.int64),
            "orientation": rot.quat_to_matrix(quats), "free_acceleration": acc,
            "calibrated": np.array([bool(m.calibrated) for m in msgs]),
            "resampled": np.array([bool(m.resampled) for m in msgs]), "sensor_names": names}


def read_body_kinematics_topic(bag: str | Path, topic: str = "/pip/body_kinematics") -> dict[str, np.ndarray]:
    """A ``pip_msgs/BodyKinematics`` topic as arrays: ``stamps`` (N,) ns, ``local_rot`` (N, 24, 3, 3),
    ``joint_velocity`` (N, 24, 3) m/s (world), ``joint_position`` (N, 24, 3) m (root-relative, world axes),
    ``contact_probability`` (N, 2); joints reordered to ``skeleton.JOINT_NAMES``."""
    path = Path(bag)
    msgs = _read_typed(path, topic, "pip_msgs/msg/BodyKinematics")
    names = tuple(msgs[0].joint_names)
    if sorted(names) != sorted(JOINT_NAMES):
        raise BagError(f"{path}: {topic}: expected the 24 skeleton joints, got {len(names)} names")
    order = [names.index(j) for j in JOINT_NAMES]
    try:
        quats = np.array([[_q(q) for q in m.local_rotation] for m in msgs])[:, order]
        vel = np.array([[_v(v) for v in m.joint_velocity] for m in msgs])[:, order]
        pos = np.array([[_v(v) for v in m.joint_position] for m in msgs])[:, order]
        contact = np.array([np.asarray(m.contact_probability, dtype=np.float64) for m in msgs])
    except (IndexError, ValueError) as exc:
        raise BagError(f"{path}: {topic}: inconsistent per-joint arrays ({exc})") from None
    return {"stamps": np.array([_stamp_ns(m) for m in msgs], dtype=np.int64), "local_rot": rot.quat_to_matrix(quats),
            "joint_velocity": vel, "joint_position": pos, "contact_probability": contact}


def read_custom_data(bag: str | Path) -> dict[str, str]:
    """rosbag2 ``custom_data`` of ``metadata.yaml`` (string -> string; empty if none)."""
    path = Path(bag) / "metadata.yaml"
    try:
        info = yaml.safe_load(_read_small_text(path))["rosbag2_bagfile_information"]
    except FileNotFoundError:
        raise BagError(f"{Path(bag)}: not a rosbag2 directory (no metadata.yaml)") from None
    except (OSError, yaml.YAMLError, KeyError, TypeError, RecursionError) as exc:
        raise BagError(f"{path}: malformed bag metadata: {' '.join(str(exc).split())}") from None
    if not isinstance(info, dict):
        raise BagError(f"{path}: malformed bag metadata: rosbag2_bagfile_information is not a mapping")
    custom = info.get("custom_data") or {}
    if not isinstance(custom, dict):
        raise BagError(f"{path}: custom_data is not a mapping")
    return {str(k): str(v) for k, v in custom.items()}


def _pip_meta(bag: str | Path, key: str) -> Any:
    """``pip.<key>`` from custom_data, else from the sidecar; None if neither has it."""
    custom = read_custom_data(bag)
    if f"pip.{key}" in custom:
        try:
            return json.loads(custom[f"pip.{key}"])
        except json.JSONDecodeError as exc:
            raise BagError(f"{bag}: custom_data pip.{key} is not valid JSON: {exc}") from None
    sidecar = Path(bag) / SIDECAR_NAME
    if sidecar.is_file():
        try:
            doc = yaml.safe_load(_read_small_text(sidecar)) or {}
        except (OSError, yaml.YAMLError, RecursionError) as exc:
            raise BagError(f"{sidecar}: malformed YAML: {' '.join(str(exc).split())}") from None
        return doc.get(key) if isinstance(doc, dict) else None
    return None


def read_calibration(bag: str | Path) -> Calibration:
    """The bag's known calibration (R_MI, R_SB). Raises :class:`BagError` if the bag has none or it is malformed."""
    d = _pip_meta(bag, "calibration")
    if d is None:
        raise BagError(f"{bag}: no known calibration in the bag metadata (pip.calibration / {SIDECAR_NAME})")
    try:
        return Calibration.from_dict(d)
    except ValueError as exc:
        raise BagError(f"{bag}: {exc}") from None


DEFAULT_HEIGHT_M = 1.75


def take_height_m(info: dict[str, Any]) -> float:
    """The subject height of a take (``pip.take`` ``height_m``), m; :data:`DEFAULT_HEIGHT_M` when absent."""
    h = info.get("height_m") if isinstance(info, dict) else None
    return float(h) if isinstance(h, (int, float)) and h > 0 else DEFAULT_HEIGHT_M


def read_take_info(bag: str | Path) -> dict[str, Any]:
    """The ``pip.take`` metadata dict (see the module docstring); {} if the bag has none."""
    d = _pip_meta(bag, "take")
    return d if isinstance(d, dict) else {}
