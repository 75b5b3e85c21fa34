"""AMASS ``.npz`` + a user-supplied SMPL model -> :class:`MotionSequence` on our skeleton (60 Hz).

AMASS files hold ``poses`` (N, 156) SMPL-H axis-angle (52 joints: 22 body, 15 left hand, 15 right hand; N x 72
plain SMPL is accepted too), ``trans`` (N, 3) m, ``betas`` (16 or 10), ``mocap_framerate`` (Hz) and ``gender``;
the world is z-up (W = I, heading arbitrary). Read without pickle support.

Steps (docs/kinematics.md#training-data-synthesis, docs/frames.md#dataset-conventions):

1. SMPL-H 52 -> SMPL 24 joints: body joints 0..21, L_Hand (22) = SMPL-H joint 22 (left index 0), R_Hand (23) =
   SMPL-H joint 37 (right index 0).
2. Local rotations ``C R C^T``, root ``W R_root C^T`` (:mod:`smpl`).
3. Pelvis position = ``trans + J_0`` (SMPL adds the rest pelvis joint unrotated), scaled by the leg-length ratio
   ``our hip-to-ankle length / the SMPL subject's`` (thigh + shank of the rest joints
   ``J_regressor @ (v_template + shapedirs @ betas)``, the same measure the BVH/AMC retargeting uses), so the
   ground truth does not skate on our shorter or longer legs.
4. Resampling to 60 Hz: integer multiples of 60 Hz (120, 240, ...) are subsampled, 60 Hz is kept, any other rate is
   resampled by slerp (rotations) and linear interpolation (translation) on the 60 Hz grid (PIP discards
   100 Hz takes; we keep them).
5. Face +x at frame 0, floor at z = 0 (:func:`smpl.normalize_take`).
6. Sequences of <= 12 frames (after resampling) are discarded (:class:`dip.DiscardedSequence`).

Garbage is refused with :class:`MotionFileError`: a frame rate outside [1, 2000] Hz, poses beyond
``dip.MAX_POSE_RAD``, translations beyond 10 km, betas beyond :data:`MAX_BETA`, a model leg shorter than 0.1 m.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pip_kinematics.core.body.skeleton import Skeleton
from pip_kinematics.core.data.dip import MAX_POSE_RAD, DiscardedSequence
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.motion import FPS, MotionSequence
from pip_kinematics.core.data.resample import resample_linear, resample_rotations
from pip_kinematics.core.data.source import MAX_FRAME_TIME_S, MIN_FRAME_TIME_S, check_translation_m
from pip_kinematics.core.data.smpl import W_Z_UP, SmplModel, hip_to_ankle, load_smpl_model, normalize_take, read_npz, smpl_pose_to_local_rot

__all__ = ["SMPLH_TO_SMPL", "MIN_FRAMES", "smplh_to_smpl_pose", "resample_to_60", "load_amass"]

#: SMPL-H joint taken for each of the 24 SMPL joints.
SMPLH_TO_SMPL: tuple[int, ...] = tuple(range(22)) + (22, 37)
#: Takes with this many frames or fewer (at 60 Hz) are discarded.
MIN_FRAMES = 12
#: |beta| bound: shape coefficients are in standard deviations of the SMPL shape space (real ones within +-5).
MAX_BETA = 100.0


def smplh_to_smpl_pose(poses: np.ndarray) -> np.ndarray:
    """(N, 156) SMPL-H (or (N, 72) SMPL) axis-angle -> (N, 72) SMPL."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape[1] == 72:
        return poses.copy()
    j = poses.reshape(len(poses), -1, 3)
    return j[:, list(SMPLH_TO_SMPL)].reshape(len(poses), 72)


def resample_to_60(local_rot: np.ndarray, translation: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (N, J, 3, 3) and translation (N, 3) at ``fps`` -> 60 Hz with :mod:`resample` (slerp / linear;
    exact decimation for integer multiples of 60 Hz)."""
    return resample_rotations(local_rot, fps, FPS), resample_linear(translation, fps, FPS)


def _scalar(d: dict, key: str, path: str) -> float:
    if key not in d:
        raise MotionFileError(path, None, f"missing {key!r}", field=key)
    try:
        v = float(np.asarray(d[key], dtype=np.float64).ravel()[0])
    except (TypeError, ValueError, IndexError) as exc:
        raise MotionFileError(path, None, f"not a number ({exc})", field=key) from None
    if not (np.isfinite(v) and v > 0):
        raise MotionFileError(path, None, f"must be a positive frame rate, got {v}", field=key)
    if not 1.0 / MAX_FRAME_TIME_S <= v <= 1.0 / MIN_FRAME_TIME_S:
        raise MotionFileError(path, None, f"frame rate {v:g} Hz is outside [1, 2000] Hz", field=key)
    return v


def load_amass(path: str | Path, smpl: SmplModel | str | Path, *, height_m: float = 1.75) -> MotionSequence:
    """Read one AMASS take with the SMPL model ``smpl`` (a :class:`SmplModel` or a model file path)."""
    p = str(path)
    model = smpl if isinstance(smpl, SmplModel) else load_smpl_model(smpl)
    d = read_npz(p)
    if "poses" not in d:
        raise MotionFileError(p, None, "missing 'poses' (not an AMASS motion file?)", field="poses")
    poses = np.asarray(d["poses"])
    if poses.ndim != 2 or poses.shape[1] not in (156, 72) or poses.shape[0] < 1:
        raise MotionFileError(p, None, f"expected (N, 156) SMPL-H or (N, 72) SMPL, got {poses.shape}", field="poses")
    if "trans" not in d:
        raise MotionFileError(p, None, "missing 'trans'", field="trans")
    trans = np.asarray(d["trans"])
    if trans.shape != (poses.shape[0], 3):
        raise MotionFileError(p, None, f"expected ({poses.shape[0]}, 3), got {trans.shape}", field="trans")
    betas = np.asarray(d.get("betas", np.zeros(10)), dtype=np.float64).ravel()
    fps = _scalar(d, "mocap_framerate", p)
    for key, a in (("poses", poses), ("trans", trans), ("betas", betas)):
        if not np.issubdtype(a.dtype, np.number) or not np.all(np.isfinite(a)):
            raise MotionFileError(p, None, "non-numeric or non-finite values", field=key)
    for key, a, bound in (("poses", poses, MAX_POSE_RAD), ("betas", betas, MAX_BETA)):
        if a.size and np.abs(a).max() > bound:
            raise MotionFileError(p, None, f"{np.abs(a).max():.6g} is beyond the bound of {bound:g}", field=key)
    check_translation_m(trans, "trans", p)
    skeleton = Skeleton(height_m)
    local = smpl_pose_to_local_rot(smplh_to_smpl_pose(poses), W_Z_UP)
    joints = model.rest_joints(betas)
    if not hip_to_ankle(joints) >= 0.1:
        raise MotionFileError(model.path or p, None, f"the SMPL model's rest leg is {hip_to_ankle(joints):.3g} m "
                                                     "(< 0.1 m): not a body model", field="J_regressor")
    pelvis = (trans.astype(np.float64) + joints[0]) @ W_Z_UP.T
    pelvis *= hip_to_ankle(skeleton.rest_positions) / hip_to_ankle(joints)
    local, pelvis = resample_to_60(local, pelvis, fps)
    if len(local) <= MIN_FRAMES:
        raise DiscardedSequence(p, None, f"{len(local)} frames at 60 Hz (<= {MIN_FRAMES}): discarded",
                                field="poses")
    local, pelvis, _, _, _ = normalize_take(local, pelvis, skeleton)
    return MotionSequence(Path(p).stem, local, pelvis, skeleton, FPS, p, activity=Path(p).parent.name)
