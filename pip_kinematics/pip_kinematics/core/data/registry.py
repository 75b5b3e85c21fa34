"""The one public entry of the motion-file readers: :func:`load_motion` (file -> MotionSequence on our skeleton).

Dispatch is on the file name: ``.bvh`` / ``.bvh.gz`` (BVH, any rig with a registered skeleton map) and ``.amc`` /
``.amc.gz`` (ASF/AMC; the ``.asf`` is ``asf=`` or ``NN.asf`` beside ``NN_MM.amc``). Other readers (DIP, AMASS,
...) can add their extensions with :func:`register_reader`. Malformed files raise
:class:`~.errors.MotionFileError` (one line: ``FILE:LINE: problem``).
"""
from __future__ import annotations

import os
from typing import Callable

from pip_kinematics.core.body.skeleton import Skeleton
from pip_kinematics.core.data.asf_amc import AsfSkeleton, read_asf_amc
from pip_kinematics.core.data.bvh import read_bvh
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.motion import MotionSequence
from pip_kinematics.core.data.retarget import retarget
from pip_kinematics.core.data.source import SourceMotion, check_translation_m

__all__ = ["load_motion", "load_source", "register_reader", "reader_for", "take_name"]

#: extension (lower case, with the leading dot, ``.gz`` included) -> reader(path, **options) -> MotionSequence
_READERS: dict[str, Callable[..., MotionSequence]] = {}


def register_reader(extension: str, reader: Callable[..., MotionSequence], *, replace: bool = False) -> None:
    """Route files ending with ``extension`` (e.g. ``".npz"``) to ``reader(path, **options)``."""
    ext = extension.lower()
    if not ext.startswith("."):
        raise ValueError("extension must start with '.'")
    if ext in _READERS and not replace:
        raise ValueError(f"a reader for {ext!r} is registered already")
    _READERS[ext] = reader


def reader_for(path: str | os.PathLike) -> Callable[..., MotionSequence]:
    name = os.path.basename(os.fspath(path)).lower()
    for ext in sorted(_READERS, key=len, reverse=True):  # longest first: .bvh.gz before .gz
        if name.endswith(ext):
            return _READERS[ext]
    raise MotionFileError(path, None, f"unknown motion file type (known: {', '.join(sorted(_READERS))})")


def take_name(path: str | os.PathLike) -> str:
    """``.../07_10.bvh.gz`` -> ``07_10``."""
    base = os.path.basename(os.fspath(path))
    for ext in (".gz", ".bvh", ".amc", ".BVH", ".AMC"):
        if base.endswith(ext):
            base = base[: -len(ext)]
    return base


def load_source(path: str | os.PathLike, *, asf: str | os.PathLike | AsfSkeleton | None = None) -> SourceMotion:
    """The raw source take (source skeleton, axes, units, rate) of a BVH or AMC file."""
    name = os.path.basename(os.fspath(path)).lower()
    if name.endswith((".bvh", ".bvh.gz")):
        return read_bvh(path)
    if name.endswith((".amc", ".amc.gz")):
        return read_asf_amc(path, asf)
    raise MotionFileError(path, None, "not a .bvh(.gz) or .amc(.gz) file")


def _load_mocap(path, *, asf=None, height_m: float = 1.75, keep_rest_frame: bool = False) -> MotionSequence:
    src = load_source(path, asf=asf)
    try:
        seq = retarget(src, Skeleton(height_m), keep_rest_frame=keep_rest_frame, name=take_name(path))
    except MotionFileError:
        raise
    except ValueError as exc:    # e.g. non-finite after the unit and leg scaling: the file's values are garbage
        raise MotionFileError(path, None, f"cannot retarget: {exc}") from None
    check_translation_m(seq.root_translation, "retargeted root translation", os.fspath(path))
    return seq


def load_motion(path: str | os.PathLike, *, asf: str | os.PathLike | AsfSkeleton | None = None,
                height_m: float = 1.75, keep_rest_frame: bool = False) -> MotionSequence:
    """Read a motion file and retarget it onto our skeleton of ``height_m``: 60 Hz, z up, floor z = 0, facing
    +x at frame 0 (docs/frames.md#world-frame). ``keep_rest_frame``: keep a BVH conversion's added T-pose (and blend)
    frames. The take is named after the file (``07_10``)."""
    reader = reader_for(path)
    if reader is _load_mocap:
        return _load_mocap(path, asf=asf, height_m=height_m, keep_rest_frame=keep_rest_frame)
    return reader(path, height_m=height_m, keep_rest_frame=keep_rest_frame)


for _ext in (".bvh", ".bvh.gz", ".amc", ".amc.gz"):
    register_reader(_ext, _load_mocap)
