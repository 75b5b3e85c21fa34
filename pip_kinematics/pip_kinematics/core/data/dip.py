"""DIP-IMU raw pickles -> :class:`ImuTake` (ground truth on our skeleton + the six measured IMUs).

DIP-IMU files (``s_XX/<motion>.pkl``) are Python 2 pickles (latin-1) of a dict with ``imu_acc`` (N, 17, 3) world
accelerations, ``imu_ori`` (N, 17, 3, 3) world bone orientations (already calibrated by the DIP authors; no
T-pose step, TransPose #5) and ``gt`` (N, 72) SMPL axis-angle poses at 60 Hz. Preprocessing
(docs/kinematics.md#test-sets), in this order:

1. sensors [7, 8, 11, 12, 0, 2] = left forearm, right forearm, left shin, right shin, head, pelvis (our
   ``IMU_SITES`` order);
2. NaN filling of ``imu_acc`` / ``imu_ori``: 4 passes, each copying every NaN from the previous frame (forward)
   and then from the next frame (backward);
3. the first and last 6 frames are trimmed (all three arrays, after truncating them to a common length);
4. a sequence with NaN left (IMU data or pose) is discarded (:class:`DiscardedSequence`).

Garbage is refused (:class:`MotionFileError`, not a discard): an array (the six sensors' data, or the poses) more
than :data:`MAX_NAN_FRACTION` NaN, accelerations beyond :data:`MAX_ACCELERATION`, orientations that are not
rotation matrices, poses beyond :data:`MAX_POSE_RAD` (limits shared with :mod:`totalcapture`).

Frames: DIP's world is y-up with SMPL axes (W = C, :mod:`smpl`): poses ``C R C^T``; IMU orientations
``W R C^T``; accelerations ``W a``. DIP has no translation: the pelvis stays at x = y = 0 and a constant height
with the lowest sole point of the take at z = 0. The take is then turned to face +x at its first frame (IMU data
rotated with it). Accelerations are world FREE accelerations (m/s^2), gravity removed, as DIP stores them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.body.skeleton import Skeleton
from pip_kinematics.core.data import safe_pickle
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.motion import FPS, MotionSequence
from pip_kinematics.core.data.smpl import W_Y_UP, normalize_take, smpl_pose_to_local_rot, world_orientation_to_ros

__all__ = ["DIP_SENSORS", "NAN_FILL_PASSES", "TRIM_FRAMES", "ImuTake", "DiscardedSequence", "fill_nan",
           "load_dip", "imu_take_from_smpl"]

#: DIP's 17-sensor columns of our six sites (left forearm, right forearm, left shin, right shin, head, pelvis).
DIP_SENSORS: tuple[int, ...] = (7, 8, 11, 12, 0, 2)
NAN_FILL_PASSES = 4
TRIM_FRAMES = 6
#: An array more NaN than this (fraction of its values) is not a take with dropouts but garbage: refused. A
#: whole sensor lost is 1/6 of the IMU values, which stays a PIP discard.
MAX_NAN_FRACTION = 0.5
#: |free acceleration| bound (m/s^2), ~100 g: IMUs saturate at 16-20 g.
MAX_ACCELERATION = 1e3
#: |axis-angle| bound of an SMPL pose component (rad): 16 turns; fits stay within a few rad.
MAX_POSE_RAD = 100.0
#: Largest |R^T R - I| entry of a measured orientation (float32 sensor matrices are orthonormal to ~1e-6).
MAX_ORTHONORMALITY_ERROR = 0.1


class DiscardedSequence(MotionFileError):
    """A well-formed file whose take is unusable by the dataset's rules (NaN left, too short). Converters skip it
    with a warning instead of failing."""


@dataclass(frozen=True, eq=False)
class ImuTake:
    """A take with MEASURED IMUs: ``motion`` (ground truth, our skeleton, 60 Hz); ``orientation`` (N, 6, 3, 3)
    calibrated bone orientations R_MB and ``free_acceleration`` (N, 6, 3) m/s^2 (world, gravity removed), sites in
    ``IMU_SITES`` order, same frames as ``motion``."""

    motion: MotionSequence
    orientation: np.ndarray
    free_acceleration: np.ndarray

    def __post_init__(self) -> None:
        n = self.motion.num_frames
        if self.orientation.shape != (n, 6, 3, 3) or self.free_acceleration.shape != (n, 6, 3):
            raise ValueError(f"{self.motion.name}: IMU arrays must be ({n}, 6, 3, 3) and ({n}, 6, 3), got "
                             f"{self.orientation.shape} and {self.free_acceleration.shape}")

    @property
    def name(self) -> str:
        return self.motion.name

    @property
    def num_frames(self) -> int:
        return self.motion.num_frames


def fill_nan(x: np.ndarray, passes: int = NAN_FILL_PASSES) -> np.ndarray:
    """Copy of ``x`` (N, ...) with NaNs filled from neighbouring frames: ``passes`` times, forward (from t-1) then
    backward (from t+1), each a one-frame step on the result of the previous step."""
    x = np.array(x, dtype=np.float64)
    for _ in range(passes):
        nan = np.isnan(x[1:])
        x[1:][nan] = x[:-1][nan]
        nan = np.isnan(x[:-1])
        x[:-1][nan] = x[1:][nan]
    return x


def _field(d: dict, key: str, path: str, tail: tuple[int, ...]) -> np.ndarray:
    if key not in d:
        raise MotionFileError(path, None, f"missing array {key!r} (keys: {', '.join(map(str, d))})", field=key)
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MotionFileError(path, None, f"not a numeric array ({exc})", field=key) from None
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail or a.shape[0] < 1:
        want = "(N, " + ", ".join(map(str, tail)) + ")"
        raise MotionFileError(path, None, f"expected shape {want}, got {a.shape}", field=key)
    return a


def check_nan_fraction(path: str, arrays: dict[str, np.ndarray]) -> None:
    """Refuse an all-NaN or mostly-NaN array (:data:`MAX_NAN_FRACTION`), naming it (``FILE:FIELD``)."""
    for key, a in arrays.items():
        frac = float(np.isnan(a).mean()) if a.size else 1.0
        if frac > MAX_NAN_FRACTION:
            raise MotionFileError(path, None, f"{100 * frac:.0f} % NaN: not a take with dropouts but garbage "
                                              f"(more than {100 * MAX_NAN_FRACTION:.0f} % refused)", field=key)


def check_imu_values(path: str, acc: np.ndarray, ori: np.ndarray, pose: np.ndarray, keys=("acc", "ori", "gt")) -> None:
    """Refuse finite but absurd IMU / pose values (NaN entries are left to the discard rule)."""
    def bad(name: str, a: np.ndarray, bound: float, unit: str) -> None:
        big = np.abs(a) > bound
        if big.any():
            raise MotionFileError(path, None, f"{np.abs(a[big]).max():.6g} {unit} at frame "
                                              f"{int(np.argmax(big.reshape(len(a), -1).any(axis=1)))} is beyond "
                                              f"the bound of {bound:g} {unit}", field=name)
    bad(keys[0], acc, MAX_ACCELERATION, "m/s^2")
    bad(keys[2], pose, MAX_POSE_RAD, "rad")
    bad(keys[1], ori, 1.0 + MAX_ORTHONORMALITY_ERROR, "(orientation matrix entry)")
    err = np.abs(np.swapaxes(ori, -1, -2) @ ori - np.eye(3))
    if (err > MAX_ORTHONORMALITY_ERROR).any():
        raise MotionFileError(path, None, f"orientations are not rotation matrices (|R^T R - I| up to "
                                          f"{np.nanmax(err):.3g})", field=keys[1])


def imu_take_from_smpl(name: str, pose_aa: np.ndarray, translation: np.ndarray | None, ori: np.ndarray,
                       acc: np.ndarray, *, world: np.ndarray, skeleton: Skeleton, source: str = "",
                       activity: str = "") -> ImuTake:
    """Build an :class:`ImuTake` from SMPL-convention arrays in a dataset world ``world`` (W): poses (N, 72),
    pelvis translation (N, 3) m or None (none), bone orientations (N, 6, 3, 3), free accelerations (N, 6, 3)."""
    local = smpl_pose_to_local_rot(pose_aa, world)
    n = local.shape[0]
    tr = np.zeros((n, 3)) if translation is None else np.asarray(translation, dtype=np.float64) @ np.asarray(world).T
    r_mb = world_orientation_to_ros(rot.project_to_so3(ori), world)  # measured matrices: nearest rotations
    a_m = np.asarray(acc, dtype=np.float64) @ np.asarray(world).T
    local, tr, (a_m,), (r_mb,), _ = normalize_take(local, tr, skeleton, world_vectors=(a_m,),
                                                   world_rotations=(r_mb,))
    seq = MotionSequence(name, local, tr, skeleton, FPS, source, activity)
    return ImuTake(seq, r_mb, a_m)


def load_dip(path: str | Path, *, height_m: float = 1.75) -> ImuTake:
    """Read one raw DIP-IMU pickle (see the module docstring). Raises :class:`MotionFileError` for a malformed
    file and :class:`DiscardedSequence` when NaN remains after filling or nothing is left after trimming."""
    p = str(path)
    d = safe_pickle.load(p)
    if not isinstance(d, dict):
        raise MotionFileError(p, None, f"expected a dict with imu_acc/imu_ori/gt, got {type(d).__name__}")
    acc = _field(d, "imu_acc", p, (17, 3))
    ori = _field(d, "imu_ori", p, (17, 3, 3))
    gt = _field(d, "gt", p, (72,))
    n = min(len(acc), len(ori), len(gt))
    sensors = list(DIP_SENSORS)
    acc, ori, gt = acc[:n, sensors], ori[:n, sensors], gt[:n]
    check_nan_fraction(p, {"imu_acc": acc, "imu_ori": ori, "gt": gt})
    check_imu_values(p, acc, ori, gt, ("imu_acc", "imu_ori", "gt"))
    acc = fill_nan(acc)
    ori = fill_nan(ori)
    acc, ori, gt = (x[TRIM_FRAMES:n - TRIM_FRAMES] for x in (acc, ori, gt))
    if len(gt) < 1:
        raise DiscardedSequence(p, None, f"only {n} frames: nothing left after trimming {TRIM_FRAMES} at each end")
    bad = [k for k, a in (("imu_acc", acc), ("imu_ori", ori), ("gt", gt)) if not np.all(np.isfinite(a))]
    if bad:
        raise DiscardedSequence(p, None, "NaN left after filling; sequence discarded (PIP rule)", field=bad[0])
    name = Path(p).stem
    subject = Path(p).parent.name
    take_name = f"{subject}_{name}" if subject.startswith("s_") else name
    return imu_take_from_smpl(take_name, gt, None, ori, acc, world=W_Y_UP, skeleton=Skeleton(height_m),
                              source=p, activity=name)
