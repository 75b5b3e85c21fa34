"""Dual PD controller on SO(3) (docs/physics.md#dual-pd-controller; paper Eqs. 3-6), singularity-free.

Rotation PD (all 24 joints, the root orientation included):

    dw_des_j = kp_rot * log(R_j^T R_ref_j) - kd_rot * w_j            (rad/s^2)

where R_j is joint j's LOCAL rotation (root: pelvis in world), ``log`` the SO(3) logarithm (a rotation vector in
joint j's own frame) and w_j the joint's angular velocity in Pinocchio's convention (spherical joint: relative to
the parent, in the child frame; free-flyer: pelvis angular velocity in the pelvis frame). These are exactly the
angular components of ``pinocchio.difference(q, q_ref)`` and of v, so the desired accelerations are in the same
coordinates as the QP's ddq. PIP's wrapped Euler-angle error is replaced by the log map: no gimbal lock.

Position PD (joints 0..21 except the toe bases 10/11: 20 joints):

    r_ddot_des_j = kp_lin * (r_ref_j - r_j) - kd_lin * r_dot_j = kp_lin * dt * v_ref_j - kd_lin * r_dot_j   (m/s^2)

with r_ref = r + v_ref dt (paper Eq. 4), v_ref the estimated WORLD joint velocity (m/s) and r_dot the model's
joint-origin velocity (world). Gains: kp_rot 3600 (1/s^2), kd_rot 60 (1/s), kp_lin 3600, kd_lin 60 (supp. A:
kp = 1/dt^2, kd = 1/dt at 60 Hz: with the semi-implicit step the PD then closes the whole error in one frame;
PIP's 2400 closes 2/3 of it and the state lags the reference, measured: docs/physics.md#measurements).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pip_kinematics.core.body import rotations

from . import kernels

__all__ = ["PDGains", "POSITION_PD_JOINTS", "ARM_JOINTS", "rotation_error", "rotation_pd", "rotation_pd_pinocchio", "position_pd"]

#: SMPL joints driven by the position PD (0..21 without the toe bases 10, 11).
POSITION_PD_JOINTS: tuple[int, ...] = tuple(j for j in range(22) if j not in (10, 11))
#: Of those, the arm joints (collars, shoulders, elbows, wrists): ``QPWeights.position_arms`` weighs them.
ARM_JOINTS: tuple[int, ...] = (13, 14, 16, 17, 18, 19, 20, 21)


@dataclass(frozen=True)
class PDGains:
    """Dual PD gains (PIP defaults). ``dual=False`` switches the position PD off (the paper's single-PD ablation)."""

    kp_rot: float = 3600.0   # 1/s^2
    kd_rot: float = 60.0     # 1/s
    kp_lin: float = 3600.0   # 1/s^2
    kd_lin: float = 60.0     # 1/s
    dual: bool = True

    def __post_init__(self) -> None:
        for name in ("kp_rot", "kd_rot", "kp_lin", "kd_lin"):
            val = getattr(self, name)
            if not np.isfinite(val) or val < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {val}")


_NEAR_PI = np.pi - 1e-3


def rotation_error(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """log(R^T R_ref) (k, 3): the rotation vector taking R to R_ref, in R's own frame (rad), batched.

    Closed form theta = arccos((tr E - 1) / 2), axis * theta = theta / (2 sin theta) * vee(E - E^T) (exactly 1/2 at
    theta = 0; the compiled ``kernels.rotation_log``); the (rare) rows within 1e-3 rad of pi go through
    ``rotations.so3_log`` (robust there). Equals the angular part of ``pinocchio.difference`` (tested).
    """
    R, R_ref = np.asarray(R, dtype=float), np.asarray(R_ref, dtype=float)
    if R.shape != R_ref.shape:
        R, R_ref = np.broadcast_arrays(R, R_ref)
    R, R_ref = R.reshape(-1, 3, 3), R_ref.reshape(-1, 3, 3)
    out, theta, near = kernels.rotation_log(R, R_ref, _NEAR_PI)
    if near:
        rows = theta > _NEAR_PI
        out[rows] = rotations.so3_log(np.matmul(np.swapaxes(R[rows], -1, -2), R_ref[rows]))
    return out



def rotation_pd(R_local: np.ndarray, omega: np.ndarray, R_ref: np.ndarray, gains: PDGains) -> np.ndarray:
    """Desired angular accelerations (24, 3) rad/s^2 in ddq coordinates (see module docstring).

    ``R_local`` (24, 3, 3) current local rotations (root: pelvis in world), ``omega`` (24, 3) Pinocchio angular
    velocities (``v[Humanoid.ang_v_index]``), ``R_ref`` (24, 3, 3) reference local rotations.
    """
    return gains.kp_rot * rotation_error(R_local, R_ref) - gains.kd_rot * omega


def rotation_pd_pinocchio(model: pin.Model, q: np.ndarray, v: np.ndarray, q_ref: np.ndarray,
                          ang_v_index: np.ndarray, gains: PDGains) -> np.ndarray:
    """The same law through ``pinocchio.difference(q, q_ref)`` (reference implementation for tests)."""
    err = pin.difference(model, q, q_ref)[ang_v_index]
    return gains.kp_rot * err - gains.kd_rot * v[ang_v_index]


def position_pd(joint_velocity: np.ndarray, reference_velocity: np.ndarray, dt: float,
                gains: PDGains) -> np.ndarray:
    """Desired joint-origin accelerations (k, 3) m/s^2, world, from model velocities and reference velocities."""
    return gains.kp_lin * dt * reference_velocity - gains.kd_lin * joint_velocity
