"""TotalCapture (real IMUs) -> :class:`ImuTake`: the DIP authors' SMPL-fitted pickles + the official Vicon
translation, preprocessed as docs/kinematics.md#test-sets describes.

Inputs:

* ``--pickles DIR``: the DIP-hosted pickles ("TotalCapture data w/ corresponding reference SMPL poses"), Python 2
  latin-1 dicts with ``ori`` (N, 6, 3, 3) world bone orientations, ``acc`` (N, 6, 3) world free accelerations
  (m/s^2) and ``gt`` (N, 72) SMPL axis-angle poses, 60 Hz; sensors reordered with [2, 3, 0, 1, 4, 5] into our
  ``IMU_SITES`` order;
* ``--gt DIR``: the official ``S1..S5/<motion>/gt_skel_gbl_pos.txt`` files: a header row of joint names, then one
  row per frame with 3 numbers (x y z, inches, Vicon world) per joint. The ``Spine`` joint's 3 values give the
  translation: x 0.0254 m/in, x and z negated (-> the DIP/SMPL y-up world), relative to the first frame.

Pairing: the pickles sorted by file name and the official folders (S1..S5, motion folders sorted, S5/acting3
skipped: it has no SMPL pose) line up one-to-one (:func:`pair_takes`). Arrays are truncated to a common length.

Acceleration bias re-calibration (PIP, applied first to the world-frame free accelerations): accelerations are
synthesised from the ground-truth poses and translation (:func:`synthesis.synthesize_imu`, on OUR skeleton and
mount points: PIP uses the SMPL mean shape and vertices), and per sequence, IMU and axis the constant
``mean(synthetic) - mean(measured)`` is added (computed after the fixed rotation into our world, which commutes
with the means, so it equals PIP's correction in the dataset world). World conventions as in :mod:`dip`
(W = C); floor at z = 0; facing +x at frame 0.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from pip_kinematics.core.body.skeleton import Skeleton
from pip_kinematics.core.data import safe_pickle
from pip_kinematics.core.data.dip import ImuTake, _field, check_imu_values, check_nan_fraction, imu_take_from_smpl
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.smpl import W_Y_UP
from pip_kinematics.core.data.source import INCH_M, check_translation_m, read_text

__all__ = ["TC_SENSOR_ORDER", "SUBJECTS", "SKIPPED", "TakePair", "read_gt_translation", "pair_takes",
           "recalibrate_acceleration_bias", "load_totalcapture_take", "load_totalcapture"]

TC_SENSOR_ORDER: tuple[int, ...] = (2, 3, 0, 1, 4, 5)
SUBJECTS: tuple[str, ...] = ("S1", "S2", "S3", "S4", "S5")
SKIPPED: frozenset[tuple[str, str]] = frozenset({("S5", "acting3")})
GT_FILE = "gt_skel_gbl_pos.txt"
TRANSLATION_JOINT = "Spine"


def read_gt_translation(path: str | Path, joint: str = TRANSLATION_JOINT) -> np.ndarray:
    """Translation (N, 3) m in the DIP world from ``gt_skel_gbl_pos.txt``: the ``joint`` column's x y z (inches)
    x 0.0254, x and z negated, minus the first frame. Raises :class:`MotionFileError` with the line number."""
    p = str(path)
    lines = read_text(p).splitlines()
    if not lines or not lines[0].split():
        raise MotionFileError(p, 1, "empty file: expected a header row of joint names")
    names = lines[0].split()
    if joint not in names:
        raise MotionFileError(p, 1, f"no {joint!r} column in the header ({len(names)} joint names)")
    k = names.index(joint)
    width = 3 * len(names)
    rows = []
    for lineno, line in enumerate(lines[1:], start=2):
        tok = line.split()
        if not tok:
            continue
        if len(tok) != width:
            raise MotionFileError(p, lineno, f"expected {width} numbers (3 per joint), got {len(tok)}")
        try:
            rows.append([float(t) for t in tok[3 * k:3 * k + 3]])
        except ValueError:
            raise MotionFileError(p, lineno, f"not a number in the {joint} column: {' '.join(tok[3*k:3*k+3])!r}") \
                from None
    if not rows:
        raise MotionFileError(p, 2, "no frames after the header")
    pos = np.array(rows) * INCH_M
    if not np.all(np.isfinite(pos)):
        raise MotionFileError(p, None, f"non-finite {joint} positions")
    pos *= np.array([-1.0, 1.0, -1.0])
    check_translation_m(pos, f"{joint} position", p)
    return pos - pos[0]


@dataclass(frozen=True)
class TakePair:
    """One take: its pickle, its ``gt_skel_gbl_pos.txt``, subject and motion; ``names_match`` says whether the
    pickle's name looks like ``<subject>_<motion>`` (a hint that the sorted lists really line up)."""

    pickle: Path
    gt_file: Path
    subject: str
    motion: str

    @property
    def names_match(self) -> bool:
        norm = lambda s: re.sub(r"[^a-z0-9]", "", s.lower())  # noqa: E731
        return norm(self.pickle.stem) == norm(f"{self.subject}{self.motion}")


def pair_takes(pickles_dir: str | Path, gt_dir: str | Path) -> list[TakePair]:
    """Line the sorted pickles up with the sorted official folders (see the module docstring)."""
    pdir, gdir = Path(pickles_dir), Path(gt_dir)
    if not pdir.is_dir():
        raise MotionFileError(str(pdir), None, "not a directory (--pickles)")
    if not gdir.is_dir():
        raise MotionFileError(str(gdir), None, "not a directory (--gt)")
    pickles = sorted(p for p in pdir.iterdir() if p.suffix == ".pkl" and p.is_file())
    folders = []
    for subject in SUBJECTS:
        sdir = gdir / subject
        if not sdir.is_dir():
            continue
        for motion in sorted(d.name for d in sdir.iterdir() if d.is_dir()):
            if (subject, motion) in SKIPPED:
                continue
            folders.append((subject, motion, sdir / motion / GT_FILE))
    if not pickles:
        raise MotionFileError(str(pdir), None, "no .pkl files")
    if not folders:
        raise MotionFileError(str(gdir), None, "no S1..S5/<motion>/ folders")
    if len(pickles) != len(folders):
        raise MotionFileError(str(pdir), None, f"{len(pickles)} pickles but {len(folders)} official take folders in "
                              f"{gdir} (S5/acting3 skipped): they must line up one-to-one")
    return [TakePair(p, g, s, m) for p, (s, m, g) in zip(pickles, folders)]


def recalibrate_acceleration_bias(measured: np.ndarray, synthetic: np.ndarray) -> np.ndarray:
    """``measured + (mean(synthetic) - mean(measured))`` per IMU and axis (means over frames); (N, 6, 3)."""
    measured = np.asarray(measured, dtype=np.float64)
    return measured + (np.asarray(synthetic).mean(axis=0) - measured.mean(axis=0))


def load_totalcapture_take(pickle_path: str | Path, gt_file: str | Path, *, height_m: float = 1.75,
                           recalibrate: bool = True, name: str | None = None) -> ImuTake:
    """One TotalCapture take (see the module docstring)."""
    from pip_kinematics.core.data.synthesis import synthesize_imu  # synthesis imports datasets.motion; keep the import local

    p = str(pickle_path)
    d = safe_pickle.load(p)
    if not isinstance(d, dict):
        raise MotionFileError(p, None, f"expected a dict with ori/acc/gt, got {type(d).__name__}")
    ori = _field(d, "ori", p, (6, 3, 3))
    acc = _field(d, "acc", p, (6, 3))
    gt = _field(d, "gt", p, (72,))
    tran = read_gt_translation(gt_file)
    n = min(len(ori), len(acc), len(gt), len(tran))
    order = list(TC_SENSOR_ORDER)
    ori, acc, gt, tran = ori[:n, order], acc[:n, order], gt[:n], tran[:n]
    check_nan_fraction(p, {"ori": ori, "acc": acc, "gt": gt})
    for key, a in (("ori", ori), ("acc", acc), ("gt", gt)):
        if not np.all(np.isfinite(a)):
            raise MotionFileError(p, None, "non-finite values", field=key)
    check_imu_values(p, acc, ori, gt)
    take = imu_take_from_smpl(name or Path(p).stem, gt, tran, ori, acc, world=W_Y_UP,
                              skeleton=Skeleton(height_m), source=p, activity=Path(gt_file).parent.name)
    if not recalibrate:
        return take
    syn = synthesize_imu(take.motion).free_acceleration
    return ImuTake(take.motion, take.orientation, recalibrate_acceleration_bias(take.free_acceleration, syn))


def load_totalcapture(pickles_dir: str | Path, gt_dir: str | Path, *, height_m: float = 1.75,
                      recalibrate: bool = True) -> Iterator[ImuTake]:
    """Every take of :func:`pair_takes`, in order."""
    for pair in pair_takes(pickles_dir, gt_dir):
        yield load_totalcapture_take(pair.pickle, pair.gt_file, height_m=height_m, recalibrate=recalibrate)
