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
import os
import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import MotionFileError

__all__ = ["SourceMotion", "source_fk", "read_text", "open_text_for_write", "detect_length_unit",
           "LENGTH_UNITS_M", "INCH_M", "ASF_UNIT_M", "axes_to_ros"]

INCH_M = 0.0254
#: CMU ASF length unit: 1/0.45 inch (CMU FAQ) = 0.056444 m.
ASF_UNIT_M = INCH_M / 0.45
#: Candidate length units (metres per source unit) for :func:`detect_length_unit`.
LENGTH_UNITS_M: dict[str, float] = {"m": 1.0, "asf": ASF_UNIT_M, "in": INCH_M, "cm": 0.01, "mm": 0.001}
#: Typical adult hip-to-ankle length (m) that the unit detection aims at.
_TYPICAL_HIP_TO_ANKLE_M = 0.82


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


def read_text(path: str | os.PathLike) -> str:
    """The text of a plain or gzip-compressed file (gzip recognised by its magic bytes 1f 8b, not the name).

    Raises :class:`MotionFileError` for an unreadable file or a corrupt/truncated gzip stream. Text is UTF-8,
    falling back to Latin-1 (old exporters).
    """
    p = os.fspath(path)
    try:
        with open(p, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise MotionFileError(p, None, f"cannot read: {exc.strerror or exc}") from exc
    if data[:2] == b"\x1f\x8b":
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as exc:
            raise MotionFileError(p, None, f"corrupt or truncated gzip stream ({exc})") from exc
    if b"\x00" in data[:4096]:
        raise MotionFileError(p, 1, "binary data, not a text motion file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def open_text_for_write(path: str | os.PathLike):
    """A text file handle for writing, gzip-compressed when the name ends with ``.gz``."""
    p = os.fspath(path)
    if p.endswith(".gz"):
        return gzip.open(p, "wt", encoding="utf-8", newline="\n")
    return open(p, "w", encoding="utf-8", newline="\n")
