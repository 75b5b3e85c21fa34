"""Resampling of takes to the project rate (60 Hz): slerp for rotations, linear interpolation for positions.

Output frame k is at time k / dst_fps from the first input frame (the 60 Hz grid); the last output frame is the
last grid time not after the last input frame. Rotations are interpolated per joint along the shortest arc
(quaternion slerp, batched over any number of joints); at grid times that coincide with input frames (120 -> 60 Hz)
the input rotation comes back exactly (to rounding), so exact decimation is a special case.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pip_kinematics.core.body.rotations import quat_slerp

__all__ = ["resample_times", "resample_rotations", "resample_linear", "slerp_quat"]


def resample_times(n_frames: int, src_fps: float, dst_fps: float) -> np.ndarray:
    """Fractional source frame indices (M,) of the output frames (M = floor((n-1) dst/src) + 1)."""
    if n_frames <= 0:
        raise ValueError("no frames to resample")
    if not (src_fps > 0 and dst_fps > 0):
        raise ValueError("frame rates must be positive")
    ratio = src_fps / dst_fps
    m = int(np.floor((n_frames - 1) / ratio + 1e-9)) + 1
    idx = np.arange(m) * ratio
    return np.minimum(idx, n_frames - 1)


def _split(idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    i0 = np.floor(idx + 1e-9).astype(np.int64)
    i0 = np.clip(i0, 0, max(n - 2, 0))
    frac = np.clip(idx - i0, 0.0, 1.0)
    frac[np.abs(frac) < 1e-9] = 0.0
    return i0, frac


def slerp_quat(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Shortest-arc slerp of unit quaternions (..., 4) with weights t broadcast to (...) (:func:`quat_slerp`)."""
    return quat_slerp(q0, q1, t)


def resample_rotations(rot: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Rotation matrices (N, ..., 3, 3) at ``src_fps`` -> (M, ..., 3, 3) at ``dst_fps`` by per-element slerp."""
    rot = np.asarray(rot, dtype=np.float64)
    n = rot.shape[0]
    idx = resample_times(n, src_fps, dst_fps)
    if n == 1:
        return rot.copy()
    if np.allclose(idx, np.round(idx), atol=1e-9):  # exact decimation (or same rate): no interpolation at all
        return rot[np.round(idx).astype(np.int64)].copy()
    lead = rot.shape[1:-2]
    q = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape((n,) + lead + (4,))
    i0, frac = _split(idx, n)
    fr = frac.reshape((-1,) + (1,) * len(lead))
    out = slerp_quat(q[i0], q[i0 + 1], np.broadcast_to(fr, (len(idx),) + lead))
    mats = Rotation.from_quat(out.reshape(-1, 4)).as_matrix().reshape((len(idx),) + lead + (3, 3))
    exact = frac == 0.0
    if np.any(exact):  # keep input frames bit-exact where the grid hits them
        mats[exact] = rot[i0[exact]]
    return mats


def resample_linear(x: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Values (N, ...) at ``src_fps`` -> (M, ...) at ``dst_fps`` by linear interpolation."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    idx = resample_times(n, src_fps, dst_fps)
    if n == 1:
        return x.copy()
    i0, frac = _split(idx, n)
    fr = frac.reshape((-1,) + (1,) * (x.ndim - 1))
    return (1.0 - fr) * x[i0] + fr * x[i0 + 1]
