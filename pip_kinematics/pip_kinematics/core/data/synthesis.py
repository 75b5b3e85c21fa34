"""Virtual IMUs, training labels and augmentation from a :class:`MotionSequence`.

The method: docs/kinematics.md#training-data-synthesis.

Frames and units (docs/frames.md): world is REP 103 (x forward, y left, z up), gravity (0, 0, -9.81), metres,
seconds, radians. Everything here is computed from the ground-truth motion alone; no calibration is involved
(virtual sensors are mounted with identity sensor-to-bone rotation, docs/calibration.md#synthetic-data).

Virtual IMUs (:func:`synthesize_imu`)
-------------------------------------
* ``orientation`` (N, 6, 3, 3): world orientation of the bones of ``IMU_JOINTS`` = [18, 19, 4, 5, 15, 0]
  (the calibrated bone orientation R_MB that the ingest produces from a real sensor).
* ``mount_position`` (N, 6, 3): world position of each mount point, ``p_joint + R_bone @ imu_mount_offsets[i]``
  (:attr:`Skeleton.imu_mount_offsets`, documented fixed offsets on each bone).
* ``free_acceleration`` (N, 6, 3): world acceleration of the mount point with gravity removed (m/s^2), i.e. what
  the ingest returns for a real sensor (``a = R f + g_vec``, see ``ingest.py``). Second difference with
  ``n = 4`` (PIP): ``a(t) = (x(t-n) + x(t+n) - 2 x(t)) / (n dt)^2`` for ``n <= t < N-n``; frames with ``t-n < 0``
  or ``t+n >= N`` use the ``n = 1`` central difference; **the first and last frame copy their neighbour**
  (frame 1 and frame N-2), which equals the first-order one-sided 3-point stencil
  ``(x0 - 2 x1 + x2) / dt^2``. PIP sets them to 0, a spurious jump for any take that starts in motion; copying keeps
  quiet standing at exactly 0 everywhere and a moving start continuous. Takes shorter than 3 frames get zeros.

Labels (:func:`make_labels`), all from FK on the sequence's skeleton
---------------------------------------------------------------------
* ``leaf_pos`` (N, 5, 3) of ``LEAF_JOINTS`` and ``full_pos`` (N, 23, 3) of joints 1..23: root-relative positions
  IN THE ROOT FRAME, ``p = R_root^T (p_j - p_0)`` (m).
* ``reduced_6d`` (N, 15, 6): root-relative global rotations ``R_root^T R_global(j)`` of ``REDUCED_JOINTS``,
  6D = first two columns (:func:`rotations.matrix_to_sixd`).
* ``velocity`` (N, 24, 3): joint velocities in the root frame (supplementary Eq. 14),
  ``v(t) = R_root(t)^T (r(t) - r(t-1)) / dt`` in m/s (NOT divided by vel_scale = 3: that is the network's
  business); ``world_velocity`` (N, 24, 3) the same without the rotation. Frame 0 copies frame 1.
* ``contact`` (N, 2) bool for ``FOOT_JOINTS`` (left, right): ``|x(t) - x(t-1)| < u`` with
  ``u = 0.008 m per 60 Hz frame`` (0.48 m/s, scaled by 60/fps for other rates). Frame 0 copies frame 1.

Augmentation
------------
:func:`mirror` reflects a take about the sagittal x-z plane (M = diag(1, -1, 1)): joints are swapped with
``MIRROR_JOINTS``, every local rotation becomes ``M R M``, the root translation's y flips; applying it twice is
the identity. :func:`rotate_heading` turns a whole take about the world z axis through the origin.
:func:`time_warp` replays a take faster or slower (IMUs and labels are then synthesised from the warped take);
:func:`with_body` puts it on another body (:mod:`pip_kinematics.core.data.body_variants`), whose IMUs are paired
with the labels of our skeleton.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data.imu_errors import ImuErrorModel, apply_imu_errors
from pip_kinematics.core.data.motion import MotionSequence
from pip_kinematics.core.data.resample import resample_linear, resample_rotations
from pip_kinematics.core.nets.network_io import network_input  # re-exported; the one definition lives in network_io
from pip_kinematics.core.body.skeleton import (FOOT_JOINTS, FULL_JOINTS, IMU_JOINTS, LEAF_JOINTS, MIRROR_JOINTS,
                                               REDUCED_JOINTS, Skeleton)

__all__ = [
    "ACC_SMOOTHING_N", "CONTACT_THRESHOLD_M", "VirtualImu", "Labels",
    "second_difference", "synthesize_imu", "make_labels", "mirror", "rotate_heading", "TIME_WARP_RANGE",
    "time_warp", "draw_time_warp", "with_body",
    "network_input", "TPOSE_LOCAL", "STAND_LOCAL", "smootherstep", "with_hold", "hold_variant",
]

#: Frame offset n of the acceleration second difference (PIP / TransPose, docs/kinematics.md#training-data-synthesis).
ACC_SMOOTHING_N = 4
#: Foot contact threshold u: displacement per 60 Hz frame (m) below which a foot is in contact.
CONTACT_THRESHOLD_M = 0.008
_CONTACT_REFERENCE_FPS = 60.0
_MIRROR = np.diag([1.0, -1.0, 1.0])


def _rt_vec(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R^T v for R (N, 3, 3) and v (N, K, 3) -> (N, K, 3)."""
    return np.einsum("nji,nkj->nki", r, v)


# --- virtual IMUs -----------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class VirtualImu:
    """Synthetic calibrated IMU stream of one take; sites in ``IMU_SITES`` order, world frame (REP 103).

    ``orientation`` (N, 6, 3, 3) bone orientation R_MB; ``mount_position`` (N, 6, 3) m;
    ``free_acceleration`` (N, 6, 3) m/s^2, gravity removed; ``fps`` Hz.
    """

    orientation: np.ndarray
    mount_position: np.ndarray
    free_acceleration: np.ndarray
    fps: float

    def __post_init__(self) -> None:
        n = np.shape(self.orientation)[0]
        if (np.shape(self.orientation) != (n, 6, 3, 3) or np.shape(self.mount_position) != (n, 6, 3)
                or np.shape(self.free_acceleration) != (n, 6, 3)):
            raise ValueError("VirtualImu: expected orientation (N,6,3,3), mount_position and free_acceleration (N,6,3)")

    @property
    def num_frames(self) -> int:
        return int(self.orientation.shape[0])


def second_difference(x: np.ndarray, dt: float, n: int = ACC_SMOOTHING_N) -> np.ndarray:
    """Acceleration of positions ``x`` (N, ...) sampled every ``dt`` s, by the PIP second difference.

    ``a(t) = (x(t-n) + x(t+n) - 2 x(t)) / (n dt)^2`` where ``t-n >= 0`` and ``t+n < N``; the ``n = 1`` central
    difference on the other interior frames; frame 0 and frame N-1 copy frame 1 and frame N-2. Zeros if N < 3.
    """
    x = np.asarray(x, dtype=np.float64)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    num = x.shape[0]
    a = np.zeros_like(x)
    if num < 3:
        return a
    a[1:-1] = (x[:-2] + x[2:] - 2.0 * x[1:-1]) / dt**2
    if num > 2 * n:
        a[n:num - n] = (x[:num - 2 * n] + x[2 * n:] - 2.0 * x[n:num - n]) / (n * dt) ** 2
    a[0] = a[1]
    a[-1] = a[-2]
    return a


def synthesize_imu(seq: MotionSequence, *, errors: ImuErrorModel | None = None, rng=None,
                   n: int = ACC_SMOOTHING_N) -> VirtualImu:
    """Virtual IMUs of ``seq`` (see the module docstring); with ``errors``, one draw of that sensor error model
    (:mod:`pip_kinematics.core.data.imu_errors`) from ``rng`` (a Generator or a seed)."""
    glob = seq.global_rot[:, list(IMU_JOINTS)]                      # (N, 6, 3, 3)
    joint_pos = seq.positions[:, list(IMU_JOINTS)]                  # (N, 6, 3)
    mount = joint_pos + np.einsum("nsij,sj->nsi", glob, seq.skeleton.imu_mount_offsets)
    acc = second_difference(mount, 1.0 / seq.fps, n)
    imu = VirtualImu(glob.copy(), mount, acc, float(seq.fps))
    if errors is not None and not errors.is_zero:
        ori, acc = apply_imu_errors(imu.orientation, imu.free_acceleration, errors, fps=imu.fps, rng=rng)
        imu = VirtualImu(ori, mount, acc, imu.fps)
    return imu


# --- labels ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Labels:
    """Training targets of one take (see the module docstring for frames and formulas).

    ``leaf_pos`` (N, 5, 3) m, ``full_pos`` (N, 23, 3) m (root frame, root-relative); ``reduced_6d`` (N, 15, 6);
    ``velocity`` (N, 24, 3) m/s in the root frame; ``world_velocity`` (N, 24, 3) m/s in world;
    ``contact`` (N, 2) bool (left, right foot).
    """

    leaf_pos: np.ndarray
    full_pos: np.ndarray
    reduced_6d: np.ndarray
    velocity: np.ndarray
    world_velocity: np.ndarray
    contact: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.leaf_pos.shape[0])


def make_labels(seq: MotionSequence, *, contact_threshold: float = CONTACT_THRESHOLD_M) -> Labels:
    """Labels of ``seq``; ``contact_threshold`` is u in m per 60 Hz frame (scaled by 60/fps for other rates)."""
    pos = seq.positions                               # (N, 24, 3) world
    glob = seq.global_rot                             # (N, 24, 3, 3)
    root = glob[:, 0]
    num = seq.num_frames
    rel = pos - pos[:, :1]
    leaf = _rt_vec(root, rel[:, list(LEAF_JOINTS)])
    full = _rt_vec(root, rel[:, list(FULL_JOINTS)])
    red = np.einsum("nji,nkjl->nkil", root, glob[:, list(REDUCED_JOINTS)])
    red6 = rot.matrix_to_sixd(red)

    world_vel = np.zeros_like(pos)
    contact = np.ones((num, len(FOOT_JOINTS)), dtype=bool)
    if num >= 2:
        step = pos[1:] - pos[:-1]
        world_vel[1:] = step * seq.fps
        world_vel[0] = world_vel[1]
        u = contact_threshold * _CONTACT_REFERENCE_FPS / seq.fps
        contact[1:] = np.linalg.norm(step[:, list(FOOT_JOINTS)], axis=-1) < u
        contact[0] = contact[1]
    vel = _rt_vec(root, world_vel)
    vel[0] = vel[1] if num >= 2 else 0.0  # frame 0 copies frame 1 (in the root frame, like world_velocity)
    return Labels(leaf, full, red6, vel, world_vel, contact)


# --- augmentation ---------------------------------------------------------------------------------

def mirror(seq: MotionSequence) -> MotionSequence:
    """Left/right mirror of ``seq`` about the world x-z plane (an involution; the skeleton is symmetric).

    Local rotations: ``R'(j) = M R(mirror(j)) M``, M = diag(1, -1, 1) (valid for local rotations because the
    mirror permutation maps each joint's parent to its mirror's parent); root translation ``(x, -y, z)``.
    """
    perm = list(MIRROR_JOINTS)
    local = _MIRROR @ seq.local_rot[:, perm] @ _MIRROR
    trans = seq.root_translation * np.array([1.0, -1.0, 1.0])
    return replace(seq, local_rot=local, root_translation=trans)


def rotate_heading(seq: MotionSequence, yaw: float) -> MotionSequence:
    """``seq`` turned by ``yaw`` rad about the world z axis through the origin (floor stays at z = 0)."""
    rz = rot.rot_z(float(yaw))
    local = seq.local_rot.copy()
    local[:, 0] = rz @ local[:, 0]
    trans = seq.root_translation @ rz.T
    return replace(seq, local_rot=local, root_translation=trans)


#: Playback speed range of the time-warp augmentation (the issue's 0.8-1.25x; log-symmetric about 1).
TIME_WARP_RANGE = (0.8, 1.25)


def time_warp(seq: MotionSequence, speed: float) -> MotionSequence:
    """``seq`` played ``speed`` times as fast, on the same frame rate (rotations by slerp, the root linearly):
    output frame k is the input at time ``k * speed / fps``; the take lasts 1 / ``speed`` as long."""
    if not (np.isfinite(speed) and 0.25 <= speed <= 4.0):
        raise ValueError(f"speed must be in [0.25, 4], got {speed}")
    local = resample_rotations(seq.local_rot, seq.fps * speed, seq.fps)
    trans = resample_linear(seq.root_translation, seq.fps * speed, seq.fps)
    return replace(seq, local_rot=local, root_translation=trans)


def with_body(seq: MotionSequence, skeleton: Skeleton) -> MotionSequence:
    """The motion of ``seq`` (same local rotations) performed by ``skeleton``: the root translation scaled by the
    ratio of the pelvis heights, so that the soles meet the floor as they did and strides scale with the legs.
    Its :func:`synthesize_imu` is what sensors on that body would read (the body augmentation)."""
    ratio = skeleton.pelvis_height / seq.skeleton.pelvis_height
    return replace(seq, skeleton=skeleton, root_translation=seq.root_translation * ratio)


def draw_time_warp(rng: np.random.Generator) -> float:
    """A playback speed log-uniform in :data:`TIME_WARP_RANGE`, at least 5 % away from 1 (a copy that differs)."""
    lo, hi = np.log(TIME_WARP_RANGE[0]), np.log(TIME_WARP_RANGE[1])
    while True:
        s = float(np.exp(rng.uniform(lo, hi)))
        if abs(np.log(s)) >= np.log(1.05):
            return round(s, 6)


# --- still holds (the calibration T-pose, quiet standing) ---------------------------------------------------

#: Held poses as local rotations (24, 3, 3): the calibration T-pose (every joint at rest) and a straight stand with
#: the arms down (the shoulders turned 77 deg about the world x axis, wrists 0.27 m beside the hips).
TPOSE_LOCAL = np.tile(np.eye(3), (24, 1, 1))
STAND_LOCAL = TPOSE_LOCAL.copy()
STAND_LOCAL[16] = rot.rot_x(-1.35)
STAND_LOCAL[17] = rot.rot_x(1.35)


def smootherstep(x: np.ndarray) -> np.ndarray:
    """Quintic ease 0 -> 1 with zero first and second derivatives at both ends (no acceleration step)."""
    return x**3 * (x * (6.0 * x - 15.0) + 10.0)


def with_hold(seq: MotionSequence, pose: np.ndarray, hold_frames: int, blend_frames: int, *, at: str = "start",
              face_take: bool = False) -> MotionSequence:
    """``seq`` with a still ``pose`` held for ``hold_frames`` and blended into (``at="start"``) or out of
    (``at="end"``) the take's boundary frame over ``blend_frames`` (minimum-jerk timing, :func:`smootherstep`).

    The held body stands on the floor (pelvis at the skeleton's standing height) above the boundary frame's root;
    it faces world x (``pose``'s root rotation, the calibration convention) or, with ``face_take``, the boundary
    frame's heading. The blend interpolates every joint on SO(3) from the held rotation to the take's."""
    if at not in ("start", "end"):
        raise ValueError(f"at must be 'start' or 'end', got {at!r}")
    if hold_frames < 0 or blend_frames < 0:
        raise ValueError("hold_frames and blend_frames must be >= 0")
    edge = 0 if at == "start" else seq.num_frames - 1
    held = np.array(pose, dtype=np.float64)
    if face_take:
        fwd = seq.local_rot[edge, 0][:, 0]
        held[0] = rot.rot_z(float(np.arctan2(fwd[1], fwd[0]))) @ held[0]
    end = seq.root_translation[edge]
    stand = np.array([end[0], end[1], seq.skeleton.pelvis_height])
    local = np.empty((hold_frames + blend_frames, len(held), 3, 3))
    tr = np.empty((len(local), 3))
    local[:hold_frames] = held
    tr[:hold_frames] = stand
    if blend_frames:
        s = smootherstep(np.arange(1, blend_frames + 1) / (blend_frames + 1.0))    # (b,) in (0, 1)
        log = rot.so3_log(np.swapaxes(held, -1, -2) @ seq.local_rot[edge])          # (24, 3)
        local[hold_frames:] = held[None] @ rot.so3_exp(s[:, None, None] * log[None])
        tr[hold_frames:] = stand + s[:, None] * (end - stand)
    if at == "start":
        local, tr = np.concatenate([local, seq.local_rot]), np.concatenate([tr, seq.root_translation])
    else:
        local, tr = (np.concatenate([seq.local_rot, local[::-1]]),
                     np.concatenate([seq.root_translation, tr[::-1]]))
    return replace(seq, local_rot=local, root_translation=tr)


def hold_variant(seq: MotionSequence, rng: np.random.Generator, *, motion_s: float = 4.0
                 ) -> tuple[MotionSequence, dict]:
    """A training copy of ``seq`` with a still pose held into or out of it (augmentation, docs/kinematics.md).

    Drawn from ``rng``: the T-pose (70 %) or the straight stand; held 1-3 s; blended over 0.5-1.5 s into the
    first (60 %) or out of the last ``motion_s`` seconds of the take; facing world x (as in a calibration) or the
    take's heading (50 %). Returns the copy and the draw (plain data for the cache index)."""
    fps = seq.fps
    tpose = bool(rng.random() < 0.7)
    hold = int(round(rng.uniform(1.0, 3.0) * fps))
    blend = int(round(rng.uniform(0.5, 1.5) * fps))
    at = "start" if rng.random() < 0.6 else "end"
    face_take = bool(rng.random() < 0.5)
    k = min(seq.num_frames, int(round(motion_s * fps)))
    part = seq.slice(0, k) if at == "start" else seq.slice(seq.num_frames - k, seq.num_frames)
    out = with_hold(part, TPOSE_LOCAL if tpose else STAND_LOCAL, hold, blend, at=at, face_take=face_take)
    return out, {"pose": "tpose" if tpose else "stand", "hold_frames": hold, "blend_frames": blend, "at": at,
                 "face_take": face_take, "motion_frames": k}
