"""Real six-IMU recordings -> the arrays of a REP 145 bag (``pip-convert imu``): readers and conventions.

No ROS here; the bag writing is ``pip_bringup_scripts.convert``. Frames and notation (I, S, B, M; R_XY = frame Y
in X): docs/frames.md; the ingest math (R_MB = R_MI R_IS R_SB, a_M = R_MI R_IS f_S + g): docs/calibration.md.

1. CALIBRATED recordings (the format of the original PIP / TransPose, :func:`load_calibrated`): bone orientations
   ``ori`` (N, 6, 3, 3) (or (N, 6, 9), row-major) and world FREE accelerations ``acc`` (N, 6, 3) m/s^2 (gravity
   removed), y-up world with SMPL axes (x left, y up, z forward: the body faces +z), sensors in our site order
   (docs/frames.md#imu-sites), one frame every 1/fps s. Converted once to our z-up world as DIP-IMU is
   (docs/frames.md#dataset-conventions, W = C): ``R_MB = C ori C^T``, ``a_M = C acc``. Files: ``.npz`` (read
   without pickle) or ``.pt`` (``torch.load(weights_only=True)``): a dict with ``ori`` / ``acc`` (key names
   configurable) or a tuple/list ``(ori, acc)``; each value a tensor / array (one take) or a list of them (one
   take per entry, as the originals' preprocessed test sets store several sequences).
2. RAW per-sensor logs (:func:`read_raw_table` + :func:`raw_to_rep145`), one file per sensor, each with its own
   time stamps (kept: the ingest synchronises the six streams; nothing is resampled here):

   * CSV (``.csv`` / ``.txt``; comma, semicolon, tab or space separated; ``#`` comment lines and one header line
     allowed): POSITIONAL columns ``time, q1, q2, q3, q4, ax, ay, az`` and optionally ``gx, gy, gz`` (8 or 11
     columns on every row), the quaternion in ``--quat-order``;
   * NPZ: arrays ``time`` (N,), ``quat`` (N, 4) (in ``--quat-order``), ``acc`` (N, 3), optional ``gyro`` (N, 3).

   The conventions (:class:`RawConventions`) say how to read them: quaternion order (``wxyz`` / ``xyzw``), the
   orientation's world frame (``enu``, ``ned``, ``nwu``, ``yup``: :data:`WORLD_FRAMES`) and body frame
   (``flu``, ``frd``, ``rfu``: :data:`BODY_FRAMES`), acceleration unit (``m/s2`` or ``g`` = 9.80665 m/s^2) and
   kind (``specific``: what an accelerometer reads, gravity included, a sensor at rest reads +1 g along its up
   axis; ``specific-negated``: the same with the opposite sign;
   ``free-world``: gravity removed, in the world frame; ``free-sensor``: gravity removed, in the body frame),
   gyro unit (``rad/s`` / ``deg/s``, body frame) and time unit (``s``, ``ms``, ``us``, ``ns``). The readings
   become REP 145 (docs/frames.md#sensor-bone-and-world-frames): ``R_IS = W R_raw B^T`` (a z-up reference I,
   body FLU), ``f_S`` the specific force in S, m/s^2, ``omega_S`` the body rates in S, rad/s. Without a gyro,
   ``omega_S`` is estimated from the orientation differences over each sensor's own stamps
   (:func:`rates_from_orientation`, the rule of the other converters' bags), unless asked to leave it unknown.

Refused, never silently passed on (:class:`MotionFileError`, ``FILE:LINE:`` / ``FILE:FIELD:`` one line): a wrong
shape or column count, NaN / infinite values, quaternions whose norm is off 1 by more than
:data:`QUAT_NORM_TOLERANCE` (smaller errors are renormalised), matrices that are not rotations (|R^T R - I| above
:data:`ROTATION_TOLERANCE` or det < 0; smaller errors projected onto SO(3)), stamps that do not increase strictly,
accelerations beyond :data:`MAX_ACCELERATION` and rates beyond :data:`MAX_RATE`, and a recording whose mean
vertical specific force is far from +g (:func:`check_gravity`: the usual sign of a wrong world / body / unit /
kind option). Hostile files cost bounded memory: regular files only, at most :data:`MAX_CSV_BYTES` per CSV,
:data:`MAX_PT_BYTES` per ``.pt`` (zip format with stored members only), the npz limits of :mod:`smpl`, and at most
:data:`MAX_SAMPLES` samples per file.
"""
from __future__ import annotations

import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.body.skeleton import IMU_SITES
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.smpl import W_Y_UP, read_npz, world_orientation_to_ros
from pip_kinematics.core.imu.ingest import GRAVITY

__all__ = ["STANDARD_G", "WORLD_FRAMES", "BODY_FRAMES", "QUAT_ORDERS", "ACC_UNITS", "ACC_KINDS", "GYRO_UNITS",
           "TIME_UNITS", "CalibratedRecording", "RawConventions", "RawTable", "RawStream", "load_calibrated",
           "calibrated_from_smpl", "read_raw_table", "raw_to_rep145", "rates_from_orientation", "check_gravity"]

#: One g (m/s^2), the unit of accelerometers that report in g (README "Wiring real IMUs").
STANDARD_G = 9.80665
#: Orientation world frames -> a z-up reference frame I (REP 145): ``v_I = W v_world``. ENU and NWU are both
#: z up (their heading differs by 90 deg, calibrated away); NED (north, east, down) -> (east, north, up); ``yup``
#: is the y-up world of the calibrated datasets (SMPL axes, docs/frames.md#dataset-conventions).
WORLD_FRAMES: dict[str, np.ndarray] = {
    "enu": np.eye(3),
    "nwu": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "ned": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "yup": W_Y_UP,
}
#: Sensor body frames -> FLU (REP 103 body axes x forward, y left, z up): ``v_S = B v_body``.
BODY_FRAMES: dict[str, np.ndarray] = {
    "flu": np.eye(3),
    "frd": np.diag([1.0, -1.0, -1.0]),
    "rfu": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}
QUAT_ORDERS = ("wxyz", "xyzw")
ACC_UNITS = {"m/s2": 1.0, "g": STANDARD_G}
ACC_KINDS = ("specific", "specific-negated", "free-world", "free-sensor")
GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0}
#: Time unit -> nanoseconds per unit.
TIME_UNITS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}

#: Largest CSV log read (bytes): an hour at 100 Hz with a gyro is ~40 MB.
MAX_CSV_BYTES = 256 * 2**20
#: Largest ``.pt`` file read (bytes), as the weights reader's limit.
MAX_PT_BYTES = 256 * 2**20
#: Most samples (rows / frames) of one file: 2^22 = 11.6 h at 100 Hz.
MAX_SAMPLES = 2**22
#: Refused when | |q| - 1 | is larger (smaller errors are renormalised; the ingest's drop tolerance is 1e-2).
QUAT_NORM_TOLERANCE = 1e-3
#: Largest |R^T R - I| entry of a calibrated orientation matrix (float32 data are orthonormal to ~1e-6).
ROTATION_TOLERANCE = 1e-2
#: |acceleration| bound, m/s^2 (~100 g; IMUs saturate at 16-20 g), as the DIP reader's.
MAX_ACCELERATION = 1e3
#: |angular rate| bound, rad/s (gyros saturate near 35 rad/s = 2000 deg/s).
MAX_RATE = 1e3
#: :func:`check_gravity`: recordings at least this long (s) must have a mean vertical specific force within
#: GRAVITY_BAND of +g (free accelerations: a mean vertical free acceleration within it of 0).
GRAVITY_CHECK_MIN_S = 1.0
GRAVITY_BAND = 0.5 * GRAVITY


# --- 1. calibrated recordings ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class CalibratedRecording:
    """One take of calibrated readings in OUR world (z up, docs/frames.md): ``orientation`` (N, 6, 3, 3) R_MB,
    ``free_acceleration`` (N, 6, 3) a_M m/s^2 (gravity removed), sites in ``IMU_SITES`` order, ``fps`` Hz."""

    name: str
    source: str
    orientation: np.ndarray
    free_acceleration: np.ndarray
    fps: float

    @property
    def num_frames(self) -> int:
        return int(self.orientation.shape[0])


def calibrated_from_smpl(ori: np.ndarray, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """y-up SMPL-axes readings -> ours (docs/frames.md#dataset-conventions, W = C): ``(C ori C^T, C acc)``."""
    r_mb = world_orientation_to_ros(ori, W_Y_UP)
    return r_mb, np.asarray(acc, dtype=np.float64) @ W_Y_UP.T


def _first_bad_frame(bad: np.ndarray) -> int:
    return int(np.argmax(bad.reshape(len(bad), -1).any(axis=1)))


def _check_calibrated(path: str, ori: np.ndarray, acc: np.ndarray, keys: tuple[str, str]) -> np.ndarray:
    """Refuse NaN, non-rotations and absurd accelerations; returns the orientations projected onto SO(3)."""
    for key, a in zip(keys, (ori, acc)):
        bad = ~np.isfinite(a)
        if bad.any():
            raise MotionFileError(path, None, f"non-finite value at frame {_first_bad_frame(bad)} "
                                              f"({int(bad.any(axis=tuple(range(1, a.ndim))).sum())} frames)",
                                  field=key)
    big = np.abs(acc) > MAX_ACCELERATION
    if big.any():
        raise MotionFileError(path, None, f"acceleration {np.abs(acc).max():.6g} m/s^2 at frame "
                                          f"{_first_bad_frame(big)} beyond {MAX_ACCELERATION:g} m/s^2", field=keys[1])
    err = np.abs(np.swapaxes(ori, -1, -2) @ ori - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(ori)
    bad = (err > ROTATION_TOLERANCE) | (det < 0.0)
    if bad.any():
        k, s = np.argwhere(bad)[0]
        raise MotionFileError(path, None, f"not a rotation matrix at frame {k}, sensor {s} ({IMU_SITES[s]}): "
                                          f"|R^T R - I| = {err[k, s]:.3g}, det = {det[k, s]:.3g}", field=keys[0])
    return rot.project_to_so3(ori)


def _as_take_arrays(path: str, ori, acc, keys: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """(ori (N, 6, 3, 3), acc (N, 6, 3)) float64 of one take's values, shapes checked."""
    try:
        o = np.asarray(ori.numpy() if hasattr(ori, "numpy") else ori, dtype=np.float64)
        a = np.asarray(acc.numpy() if hasattr(acc, "numpy") else acc, dtype=np.float64)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise MotionFileError(path, None, f"not a numeric array ({exc})", field=keys[0]) from None
    if o.ndim == 3 and o.shape[1:] == (6, 9):
        o = o.reshape(-1, 6, 3, 3)
    if o.ndim != 4 or o.shape[1:] != (6, 3, 3) or o.shape[0] < 1:
        raise MotionFileError(path, None, f"expected shape (N, 6, 3, 3) or (N, 6, 9), got {o.shape}", field=keys[0])
    if a.ndim != 3 or a.shape[1:] != (6, 3):
        raise MotionFileError(path, None, f"expected shape (N, 6, 3), got {a.shape}", field=keys[1])
    if len(a) != len(o):
        raise MotionFileError(path, None, f"{len(a)} frames but {keys[0]} has {len(o)}", field=keys[1])
    if len(o) > MAX_SAMPLES:
        raise MotionFileError(path, None, f"{len(o)} frames, more than the limit of {MAX_SAMPLES}", field=keys[0])
    return o, a


def _open_pt(path: str):
    """A handle of a ``.pt`` file: regular, at most :data:`MAX_PT_BYTES`, torch's zip format with STORED members
    whose sizes add up to at most the file's (so loading allocates about the file's size)."""
    from pip_kinematics.core.data.source import open_regular

    fh = open_regular(path, max_bytes=MAX_PT_BYTES, what=".pt file")
    try:
        size = os.fstat(fh.fileno()).st_size
        if fh.read(4) != b"PK\x03\x04":
            raise MotionFileError(path, None, "not a torch .pt file in zip format (torch.save's default)")
        fh.seek(0)
        try:
            with zipfile.ZipFile(fh) as zf:
                infos = zf.infolist()
        except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as exc:
            raise MotionFileError(path, None, f"not a readable .pt file ({exc})") from None
        if any(i.compress_type != zipfile.ZIP_STORED for i in infos) or sum(i.file_size for i in infos) > size:
            raise MotionFileError(path, None, "not a torch .pt file (compressed or oversized zip members)")
        fh.seek(0)
        return fh
    except BaseException:
        fh.close()
        raise


def _load_pt(path: str):
    import torch

    with _open_pt(path) as fh:
        try:
            return torch.load(fh, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - unpickling errors, truncated files, non-tensor objects
            raise MotionFileError(path, None, f"not a readable .pt file ({type(exc).__name__}: "
                                              f"{' '.join(str(exc).split())[:200]})") from None


def _payload_values(path: str, payload, keys: tuple[str, str]) -> tuple[object, object]:
    """(ori, acc) values of a loaded file: a mapping with ``keys`` or a tuple/list ``(ori, acc, ...)``."""
    if isinstance(payload, dict):
        missing = [k for k in keys if k not in payload]
        if missing:
            raise MotionFileError(path, None, f"missing {' and '.join(map(repr, missing))} (keys: "
                                              f"{', '.join(map(str, list(payload)[:20]))})", field=missing[0])
        return payload[keys[0]], payload[keys[1]]
    if isinstance(payload, (tuple, list)) and len(payload) >= 2:
        return payload[0], payload[1]
    raise MotionFileError(path, None, f"expected a dict with {keys[0]!r}/{keys[1]!r} or a tuple (ori, acc), got "
                                      f"{type(payload).__name__}")


def _take_name(path: str) -> str:
    name = Path(path).name
    for ext in (".npz", ".pt"):
        if name.lower().endswith(ext):
            name = name[: -len(ext)]
    return name


def load_calibrated(path: str | os.PathLike, *, fps: float = 60.0, ori_key: str = "ori",
                    acc_key: str = "acc", gravity_check: bool = True) -> list[CalibratedRecording]:
    """Read a calibrated recording (``.npz`` or ``.pt``, module docstring, item 1) -> its takes in our world
    (one per list entry; named after the file, ``<stem>_<k>`` for several). Raises :class:`MotionFileError`."""
    p = os.fspath(path)
    if not (math.isfinite(fps) and 1.0 <= fps <= 2000.0):
        raise ValueError(f"--fps must be in [1, 2000] Hz, got {fps}")
    keys = (ori_key, acc_key)
    if p.lower().endswith(".npz"):
        payload = read_npz(p)
    elif p.lower().endswith(".pt"):
        payload = _load_pt(p)
    else:
        raise MotionFileError(p, None, "expected a .npz or .pt file of calibrated readings")
    ori, acc = _payload_values(p, payload, keys)
    many = isinstance(ori, (list, tuple))
    if many != isinstance(acc, (list, tuple)) or (many and len(ori) != len(acc)):
        raise MotionFileError(p, None, f"{keys[0]} and {keys[1]} must both be arrays or lists of the same length",
                              field=keys[1])
    pairs = list(zip(ori, acc)) if many else [(ori, acc)]
    if not pairs:
        raise MotionFileError(p, None, "no takes (empty lists)", field=keys[0])
    out = []
    for k, (o, a) in enumerate(pairs):
        where = f"{p}[{k}]" if many else p
        o, a = _as_take_arrays(where, o, a, keys)
        o = _check_calibrated(where, o, a, keys)
        r_mb, a_m = calibrated_from_smpl(o, a)
        if gravity_check:
            check_gravity(where, a_m[..., 2], len(a_m) / fps, free=True, field=keys[1])
        name = f"{_take_name(p)}_{k:03d}" if many else _take_name(p)
        out.append(CalibratedRecording(name, p, r_mb, a_m, float(fps)))
    return out


def check_gravity(path: str, vertical: np.ndarray, duration_s: float, *, free: bool, field: str | None = None,
                  line: int | None = None) -> None:
    """Refuse a recording (at least :data:`GRAVITY_CHECK_MIN_S` long) whose mean vertical specific force
    (``free=False``, m/s^2, world z) is not +g within :data:`GRAVITY_BAND`, or whose mean vertical free
    acceleration (``free=True``) is not 0 within it: a body-worn sensor returns to its height, so its mean
    vertical acceleration over seconds is small; a wrong frame, sign, unit or kind option shows as about
    -g, 0 or +-2g instead."""
    if duration_s < GRAVITY_CHECK_MIN_S or vertical.size == 0:
        return
    mean = float(np.mean(vertical))
    want = 0.0 if free else GRAVITY
    if abs(mean - want) > GRAVITY_BAND:
        what = "free acceleration" if free else "specific force"
        hint = ("gravity not removed, or the world is not y-up?" if free else
                "check --world/--acc-unit/--acc-kind (or --no-gravity-check)")
        raise MotionFileError(path, line, f"mean vertical {what} {mean:.3g} m/s^2 over {duration_s:.1f} s, expected "
                                          f"{want:+.3g} (+-{GRAVITY_BAND:.3g}): {hint}", field=field)


# --- 2. raw per-sensor logs -----------------------------------------------------------------------------

@dataclass(frozen=True)
class RawConventions:
    """How a raw log is to be read (module docstring, item 2); validated on construction."""

    quat_order: str = "wxyz"
    world: str = "enu"
    body: str = "flu"
    acc_unit: str = "m/s2"
    acc_kind: str = "specific"
    gyro_unit: str = "rad/s"
    time_unit: str = "s"

    def __post_init__(self) -> None:
        for name, allowed in (("quat_order", QUAT_ORDERS), ("world", WORLD_FRAMES), ("body", BODY_FRAMES),
                              ("acc_unit", ACC_UNITS), ("acc_kind", ACC_KINDS), ("gyro_unit", GYRO_UNITS),
                              ("time_unit", TIME_UNITS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")


@dataclass(frozen=True, eq=False)
class RawTable:
    """One raw log as read: ``time`` (N,) in the file's unit (float64, or int64 from an npz integer array),
    ``quat`` (N, 4) in the file's order, ``acc`` (N, 3), ``gyro`` (N, 3) or None; ``lines`` (N,) the CSV line
    of each sample (None for npz: errors name the array and the sample index)."""

    path: str
    time: np.ndarray
    quat: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray | None
    lines: np.ndarray | None = None

    def where(self, k: int, field: str) -> dict:
        """``MotionFileError`` location keywords of sample ``k``: its line, else the array name."""
        if self.lines is not None:
            return {"line": int(self.lines[k])}
        return {"line": None, "field": field}


@dataclass(frozen=True, eq=False)
class RawStream:
    """One sensor in REP 145: ``stamps`` (N,) int64 ns (strictly increasing), ``r_is`` (N, 3, 3) sensor (FLU) in
    a z-up reference I, ``f_s`` (N, 3) specific force in S m/s^2, ``omega_s`` (N, 3) body rates in S rad/s
    (``gyro_measured``: from the log's gyro, else estimated or unknown, see :func:`raw_to_rep145`)."""

    site: str
    source: str
    stamps: np.ndarray
    r_is: np.ndarray
    f_s: np.ndarray
    omega_s: np.ndarray
    gyro_measured: bool
    rates_known: bool = True

    @property
    def num_samples(self) -> int:
        return int(self.stamps.shape[0])


def _split_fields(text: str) -> list[str]:
    for sep in (",", ";", "\t"):
        text = text.replace(sep, " ")
    return text.split()


def _parse_row(fields: list[str], path: str, line: int) -> list[float] | None:
    """Floats of a data row; None for a header row (first field not a number)."""
    try:
        return [float(f) for f in fields]
    except ValueError:
        try:
            float(fields[0])
        except ValueError:
            return None
        bad = next(f for f in fields if not _is_float(f))
        raise MotionFileError(path, line, f"not a number: {bad[:40]!r}") from None


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _read_csv(path: str, max_rows: int) -> RawTable:
    """CSV log, positional columns (module docstring); rows into a growing float64 array (bounded memory)."""
    from pip_kinematics.core.data.source import open_regular

    data = np.empty((1024, 11))
    lines = np.empty(1024, dtype=np.int64)
    n, ncol, header_seen = 0, 0, False
    with open_regular(path, max_bytes=MAX_CSV_BYTES, what="CSV log") as fh:
        for lineno, raw in enumerate(fh, 1):
            try:
                text = raw.decode("utf8").strip()
            except UnicodeDecodeError:
                raise MotionFileError(path, lineno, "not UTF-8 text") from None
            if not text or text.startswith("#"):
                continue
            fields = _split_fields(text)
            row = _parse_row(fields, path, lineno)
            if row is None:
                if header_seen or n:
                    raise MotionFileError(path, lineno, f"not a number: {fields[0][:40]!r} (one header line only, "
                                                        "before the data)")
                header_seen = True
                continue
            if ncol == 0:
                if len(row) not in (8, 11):
                    raise MotionFileError(path, lineno, f"{len(row)} columns: expected 8 (time, 4 quaternion, 3 "
                                                        "acceleration) or 11 (and 3 gyro)")
                ncol = len(row)
            elif len(row) != ncol:
                raise MotionFileError(path, lineno, f"{len(row)} columns, the first data row has {ncol}")
            if n == max_rows:
                raise MotionFileError(path, lineno, f"more than {max_rows} samples (the limit)")
            if n == len(data):
                data = np.concatenate([data, np.empty_like(data)])
                lines = np.concatenate([lines, np.empty_like(lines)])
            data[n, :ncol] = row
            lines[n] = lineno
            n += 1
    if n == 0:
        raise MotionFileError(path, None, "no data rows")
    d = data[:n]
    return RawTable(path, d[:, 0].copy(), d[:, 1:5].copy(), d[:, 5:8].copy(),
                    d[:, 8:11].copy() if ncol == 11 else None, lines[:n].copy())


def _npz_array(d: dict, key: str, path: str, width: int | None, required: bool = True):
    if key not in d:
        if not required:
            return None
        raise MotionFileError(path, None, f"missing array {key!r} (keys: {', '.join(map(str, d))})", field=key)
    a = d[key]
    if a.dtype.kind not in "iuf":
        raise MotionFileError(path, None, f"not a numeric array (dtype {a.dtype})", field=key)
    shape_ok = a.ndim == 1 if width is None else (a.ndim == 2 and a.shape[1] == width)
    if not shape_ok or len(a) < 1:
        want = "(N,)" if width is None else f"(N, {width})"
        raise MotionFileError(path, None, f"expected shape {want}, got {a.shape}", field=key)
    return a if (width is None and a.dtype.kind in "iu") else a.astype(np.float64)


def _read_npz_log(path: str, max_rows: int) -> RawTable:
    d = read_npz(path)
    t = _npz_array(d, "time", path, None)
    q = _npz_array(d, "quat", path, 4)
    a = _npz_array(d, "acc", path, 3)
    g = _npz_array(d, "gyro", path, 3, required=False)
    for key, arr in (("quat", q), ("acc", a), ("gyro", g)):
        if arr is not None and len(arr) != len(t):
            raise MotionFileError(path, None, f"{len(arr)} samples but time has {len(t)}", field=key)
    if len(t) > max_rows:
        raise MotionFileError(path, None, f"{len(t)} samples, more than the limit of {max_rows}", field="time")
    return RawTable(path, t, q, a, g, None)


def read_raw_table(path: str | os.PathLike, *, max_rows: int = MAX_SAMPLES) -> RawTable:
    """Read one raw sensor log (``.npz``, else CSV text; module docstring, item 2)."""
    p = os.fspath(path)
    if p.lower().endswith(".npz"):
        return _read_npz_log(p, max_rows)
    return _read_csv(p, max_rows)


def _check_finite(table: RawTable) -> None:
    for key, a in (("time", table.time), ("quat", table.quat), ("acc", table.acc), ("gyro", table.gyro)):
        if a is None or a.dtype.kind in "iu":
            continue
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise MotionFileError(table.path, problem=f"non-finite {key} at sample {k} ({int(bad.sum())} samples)",
                                  **table.where(k, key))


def _stamps_ns(table: RawTable, unit: str) -> np.ndarray:
    """Stamps (N,) int64 ns, strictly increasing (else refused, naming the sample)."""
    scale = TIME_UNITS[unit]
    t = table.time
    if t.dtype.kind in "iu":
        if np.abs(t).max() > np.iinfo(np.int64).max // scale:
            raise MotionFileError(table.path, None, "time beyond the int64 nanosecond range", field="time")
        ns = t.astype(np.int64) * scale
    else:
        if np.abs(t).max() * scale >= 2.0**63:
            raise MotionFileError(table.path, problem=f"time beyond the int64 nanosecond range ({unit})",
                                  **table.where(int(np.argmax(np.abs(t))), "time"))
        ns = np.round(t * scale).astype(np.int64)
    step = np.diff(ns)
    if (step <= 0).any():
        k = int(np.argmax(step <= 0)) + 1
        what = "repeats" if step[k - 1] == 0 else "goes backwards"
        raise MotionFileError(table.path, problem=f"time {what} ({t[k].item()} after {t[k - 1].item()} {unit}): "
                                                  "stamps must increase strictly", **table.where(k, "time"))
    return ns


def _unit_quaternions(table: RawTable, order: str) -> np.ndarray:
    """(N, 4) xyzw unit quaternions (norm within :data:`QUAT_NORM_TOLERANCE` of 1, renormalised)."""
    q = table.quat
    norm = np.linalg.norm(q, axis=1)
    bad = np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE
    if bad.any():
        k = int(np.argmax(bad))
        raise MotionFileError(table.path, problem=f"quaternion norm {norm[k]:.6g} at sample {k} is not 1 (tolerance "
                                                  f"{QUAT_NORM_TOLERANCE:g}; {int(bad.sum())} samples)",
                              **table.where(k, "quat"))
    q = q / norm[:, None]
    return q if order == "xyzw" else rot.wxyz_to_xyzw(q)


def _check_bound(table: RawTable, key: str, v: np.ndarray, bound: float, unit: str) -> None:
    mag = np.linalg.norm(v, axis=1)
    big = mag > bound
    if big.any():
        k = int(np.argmax(big))
        raise MotionFileError(table.path, problem=f"|{key}| {mag[k]:.6g} {unit} at sample {k} beyond {bound:g} {unit}",
                              **table.where(k, key))


def _specific_force(table: RawTable, conv: RawConventions, r_is: np.ndarray, w: np.ndarray,
                    b: np.ndarray) -> np.ndarray:
    """f_S (N, 3) m/s^2 from the log's acceleration of kind ``conv.acc_kind`` (module docstring)."""
    a = table.acc * ACC_UNITS[conv.acc_unit]
    up = np.array([0.0, 0.0, GRAVITY])        # -g_vec: the specific force of a resting sensor, in I
    if conv.acc_kind == "specific":
        return a @ b.T
    if conv.acc_kind == "specific-negated":
        return -a @ b.T
    if conv.acc_kind == "free-world":
        f_i = a @ w.T + up
    else:  # free-sensor: a in the body frame
        return a @ b.T + np.einsum("nji,j->ni", r_is, up)
    return np.einsum("nji,nj->ni", r_is, f_i)   # R_IS^T f_I


def rates_from_orientation(r_is: np.ndarray, stamps_ns: np.ndarray) -> np.ndarray:
    """Body rates (N, 3) rad/s in S from orientations R_IS (N, 3, 3) at their own stamps (ns): central
    differences ``log(R(k-1)^T R(k+1)) / (t(k+1) - t(k-1))``, one-sided at the ends, zeros for one sample (the
    rule of ``pip_bringup_scripts.bag_io.body_rates`` on a uniform grid)."""
    r = np.asarray(r_is, dtype=np.float64)
    n = len(r)
    w = np.zeros((n, 3))
    if n < 2:
        return w
    t = (np.asarray(stamps_ns, dtype=np.int64) - int(stamps_ns[0])) * 1e-9
    rel = lambda a, c: rot.so3_log(np.swapaxes(a, -1, -2) @ c)  # noqa: E731
    if n > 2:
        w[1:-1] = rel(r[:-2], r[2:]) / (t[2:] - t[:-2])[:, None]
    w[0] = rel(r[0], r[1]) / (t[1] - t[0])
    w[-1] = rel(r[-2], r[-1]) / (t[-1] - t[-2])
    return w


def raw_to_rep145(table: RawTable, conv: RawConventions, site: str, *, estimate_rates: bool = True,
                  gravity_check: bool = True) -> RawStream:
    """One raw log -> REP 145 (module docstring, item 2): ``R_IS = W R_raw B^T``, ``f_S`` per ``acc_kind``,
    ``omega_S = B gyro`` (rad/s), or without a gyro :func:`rates_from_orientation` (``estimate_rates``) or zeros
    with ``rates_known = False`` (the bag marks them unknown). Raises :class:`MotionFileError`."""
    _check_finite(table)
    stamps = _stamps_ns(table, conv.time_unit)
    w, b = WORLD_FRAMES[conv.world], BODY_FRAMES[conv.body]
    r_is = w @ rot.quat_to_matrix(_unit_quaternions(table, conv.quat_order)) @ b.T
    _check_bound(table, "acc", table.acc * ACC_UNITS[conv.acc_unit], MAX_ACCELERATION, "m/s^2")
    f_s = _specific_force(table, conv, r_is, w, b)
    if gravity_check:
        vertical = np.einsum("nij,nj->ni", r_is, f_s)[:, 2]   # (R_IS f_S)_z: world-vertical specific force
        check_gravity(table.path, vertical, (stamps[-1] - stamps[0]) * 1e-9, free=False,
                      field=None if table.lines is not None else "acc")
    if table.gyro is not None:
        _check_bound(table, "gyro", table.gyro * GYRO_UNITS[conv.gyro_unit], MAX_RATE, "rad/s")
        omega, known = table.gyro * GYRO_UNITS[conv.gyro_unit] @ b.T, True
    elif estimate_rates:
        omega, known = rates_from_orientation(r_is, stamps), True
    else:
        omega, known = np.zeros((len(stamps), 3)), False
    return RawStream(site, table.path, stamps, r_is, f_s, omega, table.gyro is not None, known)
