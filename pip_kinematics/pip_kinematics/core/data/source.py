"""The raw source structure the BVH and ASF/AMC readers return, before retargeting (and the shared file helpers).

A :class:`SourceMotion` is a take on the SOURCE's own skeleton, in the source's own axes and length unit, at its own
frame rate: joint names and parents, rest offsets, the channel layout, per-frame local rotations (matrices, rest =
identity) and joint translations. BVH semantics are used for both formats: a joint's offset is its position in
its parent's frame in the rest pose (every rest frame aligned with the source world), its local rotation turns
its children's offsets, and the root's translation is its world position. :func:`source_fk` gives global joint
rotations and positions; :mod:`retarget` maps them onto our skeleton.
"""
from __future__ import annotations

import gzip
import io
import os
import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from pip_kinematics.core import safe_files
from pip_kinematics.core.data.errors import MotionFileError

__all__ = ["SourceMotion", "source_fk", "read_text", "read_bytes", "open_regular", "open_text_for_write",
           "detect_length_unit", "check_translation_m", "LENGTH_UNITS_M", "INCH_M", "ASF_UNIT_M", "axes_to_ros",
           "MAX_FILE_BYTES", "MAX_TEXT_BYTES", "MAX_TRANSLATION_M", "MAX_ANGLE_DEG", "MIN_FRAME_TIME_S",
           "MAX_FRAME_TIME_S", "MAX_JOINT_FRAMES"]

INCH_M = 0.0254
#: CMU ASF length unit: 1/0.45 inch (CMU FAQ) = 0.056444 m.
ASF_UNIT_M = INCH_M / 0.45
#: Candidate length units (metres per source unit) for :func:`detect_length_unit`.
LENGTH_UNITS_M: dict[str, float] = {"m": 1.0, "asf": ASF_UNIT_M, "in": INCH_M, "cm": 0.01, "mm": 0.001}
#: Typical adult hip-to-ankle length (m) that the unit detection aims at.
_TYPICAL_HIP_TO_ANKLE_M = 0.82

# --- limits on hostile input (every reader refuses beyond them with a MotionFileError) -----------------
#: Largest input file on disk, plain or compressed (bytes). The largest shared take is 4.2 MB of text
#: (1.4 MB gzip); 256 MiB is 60x that, and parsing a text of this size already needs ~2-3 GB.
MAX_FILE_BYTES = 256 * 2**20
#: Largest decompressed text (bytes). Decompression is streamed and counted first, in constant memory, so a
#: gzip bomb is refused after inflating this much, without holding it.
MAX_TEXT_BYTES = 256 * 2**20
#: Bound on any position (joint translation, offset, root position) after conversion to metres: no capture
#: volume is 10 km wide; beyond it a value is garbage (1e308 overflowed the FK into inf before this check).
MAX_TRANSLATION_M = 1e4
#: Bound on an Euler-angle channel (degrees): exporters that unwrap spins stay far below 1e5 deg (278 turns);
#: beyond it cos/sin no longer resolve a hundredth of a degree and the value is garbage.
MAX_ANGLE_DEG = 1e5
#: Accepted frame times (s): 2 kHz (the fastest mocap / IMU rates) to 1 Hz. A BVH ``Frame Time: 1e-300``
#: resampled to 60 Hz gave a 1-frame take.
MIN_FRAME_TIME_S = 1.0 / 2000.0
MAX_FRAME_TIME_S = 1.0
#: Frames x joints of one take (the (N, J, 3, 3) rotations are 72 bytes each: 2^24 of them are 1.2 GB). The
#: longest shared take has ~0.6 M; a header declaring 10^9 frames or a rig of 10^5 joints is refused before
#: anything of that size is allocated.
MAX_JOINT_FRAMES = 2**24


@dataclass(frozen=True, eq=False)
class SourceMotion:
    """A take on the source skeleton (see module docstring).

    ``joint_names`` (J,), ``parents`` (J,) (-1 for the root, parents before children), ``offsets`` (J, 3) rest
    offsets in source units; ``end_sites`` {joint: (3,) offset of the bone tip} for joints whose tip is not a
    child joint (BVH ``End Site``, ASF bone ends); ``channels`` per joint (e.g. ``("Zrotation", "Xrotation",
    "Yrotation")``; ASF: ``("rx", "ry", "rz")``); ``local_rot`` (N, J, 3, 3); ``translations`` {joint: (N, 3)} for
    joints whose translation is animated (the root at least: its world position, source units); ``frame_time``
    (s); ``length_unit_m`` metres per source unit; ``up_axis`` "y" or "z". ``rest_frames``: number of leading
    frames that are an added rest pose / blend, not motion (the readers keep them; retargeting drops them unless
    asked not to). ``reference_frame``: index of a frame that is a T-pose in OUR sense (the BVH conversions' added
    frame 0) or None. ``kind``: skeleton-map name when known.
    """

    name: str
    path: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    local_rot: np.ndarray
    translations: dict[int, np.ndarray]
    frame_time: float
    length_unit_m: float
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)
    channels: tuple[tuple[str, ...], ...] = ()
    up_axis: str = "y"
    format: str = ""
    rest_frames: int = 0
    reference_frame: int | None = None
    kind: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.local_rot.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def fps(self) -> float:
        """Frame rate (Hz), snapped to the nearest integer when within 0.05 % (BVH ``Frame Time: .0083333``)."""
        fps = 1.0 / self.frame_time
        r = round(fps)
        return float(r) if r > 0 and abs(fps - r) <= 5e-4 * fps else fps

    def index(self, name: str) -> int:
        return self.joint_names.index(name)

    @property
    def root_position(self) -> np.ndarray:
        """(N, 3) world position of the root joint (source units)."""
        if 0 in self.translations:
            return self.translations[0]
        return np.broadcast_to(self.offsets[0], (self.num_frames, 3))

    def frames(self, start: int, stop: int | None = None) -> "SourceMotion":
        """Frames [start, stop) (rest-frame bookkeeping adjusted)."""
        n = self.num_frames
        s, e, _ = slice(start, stop).indices(n)
        ref = self.reference_frame
        ref = ref - s if ref is not None and s <= ref < e else None
        return replace(self, local_rot=self.local_rot[s:e],
                       translations={j: t[s:e] for j, t in self.translations.items()},
                       rest_frames=max(0, min(self.rest_frames - s, e - s)), reference_frame=ref)

    def children(self, j: int) -> list[int]:
        return [k for k, p in enumerate(self.parents) if p == j]


def source_fk(src: SourceMotion, local_rot: np.ndarray | None = None,
              translations: dict[int, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Global rotations (N, J, 3, 3) and joint positions (N, J, 3) of the source (source axes and units).

    ``local_rot``/``translations`` default to the take's; pass others (same joints) for e.g. a reference pose.
    """
    lr = src.local_rot if local_rot is None else np.asarray(local_rot, dtype=np.float64)
    tr = src.translations if translations is None else translations
    n = lr.shape[0]
    glob = np.empty_like(lr)
    pos = np.empty((n, src.num_joints, 3))
    for j, p in enumerate(src.parents):
        t = tr[j] if j in tr else src.offsets[j]
        if p < 0:
            glob[:, j] = lr[:, j]
            pos[:, j] = t
        else:
            glob[:, j] = glob[:, p] @ lr[:, j]
            pos[:, j] = pos[:, p] + np.einsum("nab,nb->na", glob[:, p], np.broadcast_to(t, (n, 3)))
    return glob, pos


def axes_to_ros(up_axis: str) -> np.ndarray:
    """Rotation A taking source-axis vectors to REP 103 axes (x forward, y left, z up).

    ``"y"``: the CMU/BVH convention x left, y up, z forward (A = [[0,0,1],[1,0,0],[0,1,0]]); ``"z"``: already
    z-up (identity). Heading is normalised later anyway (the take is turned to face +x at its first frame).
    """
    if up_axis == "y":
        return np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if up_axis == "z":
        return np.eye(3)
    raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


def detect_length_unit(hip_to_ankle: float) -> float:
    """Metres per source unit: the candidate of :data:`LENGTH_UNITS_M` giving the most adult-like leg.

    ``hip_to_ankle``: thigh + shank length in source units. The candidate whose hip-to-ankle length in metres is
    closest (in ratio) to 0.82 m wins. Neighbouring candidates are at least 2.2x apart, so any adult leg
    (0.6-1.1 m) is classified right (in cm it reads 60-110, which as inches would be 1.5-2.8 m).
    """
    if not np.isfinite(hip_to_ankle) or hip_to_ankle <= 0:
        raise ValueError("leg length must be positive")
    best = min(LENGTH_UNITS_M.values(), key=lambda u: abs(np.log(hip_to_ankle * u / _TYPICAL_HIP_TO_ANKLE_M)))
    return float(best)


def open_regular(path: str | os.PathLike, *, max_bytes: int = MAX_FILE_BYTES, what: str = "file"):
    """A binary file handle of ``path`` if it is a REGULAR file of at most ``max_bytes``
    (:func:`pip_kinematics.core.safe_files.open_regular`). Raises :class:`MotionFileError` (``FILE: problem``)."""
    p = os.fspath(path)
    try:
        return safe_files.open_regular(p, max_bytes=max_bytes, what=what)
    except safe_files.FileRefused as exc:
        raise MotionFileError(p, None, exc.problem) from None
    except OSError as exc:
        raise MotionFileError(p, None, f"cannot read: {exc.strerror or exc}") from None


def _gunzip_bounded(data: bytes, path: str, max_out: int) -> bytes:
    """Decompress a gzip stream of at most ``max_out`` bytes: a first streamed pass counts in constant memory
    (a bomb is refused there), only then the text is inflated for real. The trailer's ISIZE (the last member's
    size mod 2^32, a lower bound of the true size of a valid stream) refuses most bombs without inflating."""
    if len(data) >= 18 and int.from_bytes(data[-4:], "little") > max_out:
        raise MotionFileError(path, None, f"gzip stream declares {int.from_bytes(data[-4:], 'little')} bytes, beyond "
                                          f"the limit of {max_out} bytes (a decompression bomb or not a motion file)")
    try:
        total = 0
        with gzip.GzipFile(fileobj=io.BytesIO(data)) as gz:
            while chunk := gz.read(1 << 20):
                total += len(chunk)
                if total > max_out:
                    raise MotionFileError(path, None, f"gzip stream inflates beyond the limit of {max_out} bytes "
                                                      "(a decompression bomb or not a motion file)")
        with gzip.GzipFile(fileobj=io.BytesIO(data)) as gz:
            return gz.read()
    except (OSError, EOFError, zlib.error) as exc:
        raise MotionFileError(path, None, f"corrupt or truncated gzip stream ({exc})") from None


def read_bytes(path: str | os.PathLike, *, max_bytes: int = MAX_FILE_BYTES, max_decompressed: int = MAX_TEXT_BYTES,
               what: str = "file") -> bytes:
    """The bytes of a regular file (:func:`open_regular`), gunzipped when it starts with the gzip magic 1f 8b;
    at most ``max_bytes`` on disk and ``max_decompressed`` inflated. Raises :class:`MotionFileError`."""
    p = os.fspath(path)
    with open_regular(p, max_bytes=max_bytes, what=what) as fh:
        try:
            data = fh.read(max_bytes + 1)   # the file may grow after the fstat
        except OSError as exc:
            raise MotionFileError(p, None, f"cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise MotionFileError(p, None, f"{what} grew beyond the limit of {max_bytes} bytes while read")
    if data[:2] == b"\x1f\x8b":
        data = _gunzip_bounded(data, p, max_decompressed)
    return data


def read_text(path: str | os.PathLike) -> str:
    """The text of a plain or gzip-compressed file (gzip recognised by its magic bytes 1f 8b, not the name).

    Raises :class:`MotionFileError` for an unreadable or non-regular file, one beyond :data:`MAX_FILE_BYTES` on
    disk or :data:`MAX_TEXT_BYTES` inflated, or a corrupt/truncated gzip stream. Text is UTF-8, falling back to
    Latin-1 (old exporters).
    """
    p = os.fspath(path)
    data = read_bytes(p, what="motion file")
    if b"\x00" in data[:4096]:
        raise MotionFileError(p, 1, "binary data, not a text motion file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def check_translation_m(values_m: np.ndarray, what: str, path: str, line_of=None) -> None:
    """Refuse positions (any shape, metres) beyond :data:`MAX_TRANSLATION_M` or non-finite. ``line_of(index)``
    (index into the first axis) gives the line to report, else none is named."""
    v = np.asarray(values_m, dtype=np.float64)
    bad = ~(np.abs(v) <= MAX_TRANSLATION_M)   # NaN counts as bad
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), v.shape) if v.ndim else ()
        val = float(v[idx]) if v.ndim else float(v)
        line = line_of(int(idx[0])) if (line_of is not None and v.ndim) else None
        raise MotionFileError(path, line, f"{what}: {val:.6g} m is beyond the physical bound of "
                                          f"{MAX_TRANSLATION_M:g} m")


def open_text_for_write(path: str | os.PathLike):
    """A text file handle for writing, gzip-compressed when the name ends with ``.gz``."""
    p = os.fspath(path)
    if p.endswith(".gz"):
        return gzip.open(p, "wt", encoding="utf-8", newline="\n")
    return open(p, "w", encoding="utf-8", newline="\n")
