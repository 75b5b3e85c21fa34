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
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data.motion import MotionSequence
from pip_kinematics.core.nets.network_io import network_input  # re-exported; the one definition lives in network_io
from pip_kinematics.core.body.skeleton import FOOT_JOINTS, FULL_JOINTS, IMU_JOINTS, LEAF_JOINTS, MIRROR_JOINTS, REDUCED_JOINTS

__all__ = [
    "ACC_SMOOTHING_N", "CONTACT_THRESHOLD_M", "VirtualImu", "ImuNoiseModel", "Labels",
    "second_difference", "synthesize_imu", "apply_noise", "make_labels", "mirror", "rotate_heading",
    "network_input",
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


@dataclass(frozen=True)
class ImuNoiseModel:
    """Optional sensor error model applied on top of the ideal virtual IMUs (all standard deviations, >= 0).

    ``orientation_std`` (rad): per-frame white rotation noise, a rotation vector with this std per axis, applied in
    the bone frame (R' = R exp(w)). ``orientation_bias_std`` (rad): per-take, per-sensor constant misalignment
    (imperfect device-to-bone calibration), same form. ``acceleration_std`` (m/s^2): per-frame, per-axis white noise
    in world. ``acceleration_bias_std`` (m/s^2): per-take, per-sensor constant bias in the sensor (bone) frame,
    rotated into world with the true bone orientation (a residual the gravity removal leaves).
    """

    orientation_std: float = 0.0
    orientation_bias_std: float = 0.0
    acceleration_std: float = 0.0
    acceleration_bias_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("orientation_std", "orientation_bias_std", "acceleration_std", "acceleration_bias_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuNoiseModel.{name} must be finite and >= 0, got {v}")


def apply_noise(imu: VirtualImu, noise: ImuNoiseModel, rng=None) -> VirtualImu:
    """A copy of ``imu`` with :class:`ImuNoiseModel` errors drawn from ``rng`` (Generator or seed)."""
    rng = np.random.default_rng(rng)
    n = imu.num_frames
    ori = imu.orientation
    acc = imu.free_acceleration
    if noise.orientation_bias_std > 0.0:
        ori = ori @ rot.so3_exp(rng.normal(0.0, noise.orientation_bias_std, (6, 3)))
    if noise.orientation_std > 0.0:
        ori = ori @ rot.so3_exp(rng.normal(0.0, noise.orientation_std, (n, 6, 3)))
    if noise.acceleration_bias_std > 0.0:
        bias = rng.normal(0.0, noise.acceleration_bias_std, (6, 3))
        acc = acc + np.einsum("nsij,sj->nsi", imu.orientation, bias)
    if noise.acceleration_std > 0.0:
        acc = acc + rng.normal(0.0, noise.acceleration_std, acc.shape)
    return VirtualImu(ori, imu.mount_position, acc, imu.fps)


def synthesize_imu(seq: MotionSequence, *, noise: ImuNoiseModel | None = None, rng=None,
                   n: int = ACC_SMOOTHING_N) -> VirtualImu:
    """Virtual IMUs of ``seq`` (see the module docstring); ``noise`` (optional) drawn from ``rng``."""
    glob = seq.global_rot[:, list(IMU_JOINTS)]                      # (N, 6, 3, 3)
    joint_pos = seq.positions[:, list(IMU_JOINTS)]                  # (N, 6, 3)
    mount = joint_pos + np.einsum("nsij,sj->nsi", glob, seq.skeleton.imu_mount_offsets)
    acc = second_difference(mount, 1.0 / seq.fps, n)
    imu = VirtualImu(glob.copy(), mount, acc, float(seq.fps))
    if noise is not None:
        imu = apply_noise(imu, noise, rng)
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

