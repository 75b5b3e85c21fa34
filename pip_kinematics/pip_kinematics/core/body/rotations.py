"""Rotation conversions, vectorised over any leading batch shape.

One module for every representation the project uses (docs/frames.md#rotations-and-quaternions):

* rotation matrices ``(..., 3, 3)`` -- the core's working form;
* quaternions in ROS order ``xyzw`` (``quat_*``) and in ``wxyz`` order (``quat_wxyz_*``);
* axis-angle / rotation vectors ``(..., 3)`` in radians (``axis_angle_*``; also the SO(3) log/exp);
* the networks' 6D form: the first two COLUMNS of R stacked ``[R00, R10, R20, R01, R11, R21]``
  (PIP's and TransPose's), decoded with Gram-Schmidt;
* Euler triples for any axis sequence scipy understands (``"XYZ"`` intrinsic, ``"xyz"`` extrinsic).

The numpy side is a thin shape-preserving wrapper over :mod:`scipy.spatial.transform` (matrix -> quaternion of
rotations runs scipy's formula in the compiled ``_kernels``); the torch side (training) uses :mod:`roma`. Nothing here knows about frames: callers name them.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pip_kinematics.core.native import _kernels

__all__ = [
    "quat_to_matrix", "matrix_to_quat", "quat_wxyz_to_matrix", "matrix_to_quat_wxyz",
    "xyzw_to_wxyz", "wxyz_to_xyzw", "quat_normalize", "quat_canonical",
    "axis_angle_to_matrix", "matrix_to_axis_angle", "so3_exp", "so3_log",
    "euler_to_matrix", "matrix_to_euler", "sixd_to_matrix", "matrix_to_sixd",
    "geodesic_angle", "project_to_so3", "rot_x", "rot_y", "rot_z", "skew", "quat_slerp",
    "torch_sixd_to_matrix", "torch_matrix_to_sixd", "torch_geodesic_angle",
]


def _flat(x: np.ndarray, tail: int) -> tuple[np.ndarray, tuple[int, ...]]:
    x = np.asarray(x, dtype=np.float64)
    lead = x.shape[: x.ndim - tail]
    return x.reshape((-1,) + x.shape[x.ndim - tail:]), lead


def _from_rotation(rot: Rotation, lead: tuple[int, ...], kind: str) -> np.ndarray:
    if kind == "matrix":
        out = rot.as_matrix()
        return out.reshape(lead + (3, 3))
    if kind == "quat":
        return rot.as_quat().reshape(lead + (4,))
    if kind == "rotvec":
        return rot.as_rotvec().reshape(lead + (3,))
    raise ValueError(kind)


# --- quaternions --------------------------------------------------------------------------------------

def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) of ``q`` (any order). Raises ValueError on a zero or non-finite quaternion."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(n < 1e-12):
        raise ValueError("quaternion is zero or not finite")
    return q / n


def quat_canonical(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternion(s) with w >= 0 (the same rotation; q and -q are equal)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_slerp(q0: np.ndarray, q1: np.ndarray, t) -> np.ndarray:
    """Shortest-arc spherical linear interpolation of unit quaternions ``(..., 4)`` (any component order) at
    fraction ``t`` (scalar or broadcast to ``(...)``); normalised lerp where the two are nearly equal."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    theta = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-9
    safe = np.where(small, 1.0, s)
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(small, t, np.sin(t * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """ROS-order quaternions ``(..., 4)`` (x, y, z, w) -> rotation matrices ``(..., 3, 3)``.

    Non-unit quaternions are normalised (scipy semantics); validate first where that matters."""
    flat, lead = _flat(q_xyzw, 1)
    return _from_rotation(Rotation.from_quat(flat), lead, "matrix")


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> ROS-order quaternions ``(..., 4)`` with w >= 0.

    Rotations (orthonormal within 1e-9, det > 0) go through the compiled ``_kernels.matrix_to_quat`` (scipy's
    formula, ~50x faster on one pose); any other batch through scipy, which projects onto the rotations."""
    flat, lead = _flat(r, 2)
    flat = np.ascontiguousarray(flat)
    q = np.empty((len(flat), 4))
    if _kernels.matrix_to_quat(flat, q):
        return q.reshape(lead + (4,))
    return quat_canonical(_from_rotation(Rotation.from_matrix(flat), lead, "quat"))


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_wxyz_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    return quat_to_matrix(wxyz_to_xyzw(q_wxyz))


def matrix_to_quat_wxyz(r: np.ndarray) -> np.ndarray:
    return xyzw_to_wxyz(matrix_to_quat(r))


# --- axis-angle / SO(3) log-exp ---------------------------------------------------------------------

def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (axis * angle, rad) -> matrices ``(..., 3, 3)``."""
    flat, lead = _flat(rotvec, 1)
    return _from_rotation(Rotation.from_rotvec(flat), lead, "matrix")


def matrix_to_axis_angle(r: np.ndarray) -> np.ndarray:
    """Matrices ``(..., 3, 3)`` -> rotation vectors ``(..., 3)`` with angle in [0, pi]."""
    flat, lead = _flat(r, 2)
    return _from_rotation(Rotation.from_matrix(flat), lead, "rotvec")


so3_exp = axis_angle_to_matrix
so3_log = matrix_to_axis_angle


# --- Euler ------------------------------------------------------------------------------------------

def euler_to_matrix(angles: np.ndarray, seq: str = "XYZ") -> np.ndarray:
    """Euler triples ``(..., 3)`` in rad -> matrices. Upper-case ``seq`` is intrinsic, lower-case extrinsic."""
    flat, lead = _flat(angles, 1)
    return _from_rotation(Rotation.from_euler(seq, flat), lead, "matrix")


def matrix_to_euler(r: np.ndarray, seq: str = "XYZ") -> np.ndarray:
    """Matrices -> Euler triples ``(..., 3)`` in rad (scipy's ranges; the middle angle is the singular one)."""
    flat, lead = _flat(r, 2)
    import warnings

    with warnings.catch_warnings():  # gimbal lock is reported by the caller's choice of sequence, not here
        warnings.simplefilter("ignore", UserWarning)
        out = Rotation.from_matrix(flat).as_euler(seq)
    return out.reshape(lead + (3,))


# --- 6D (networks) -----------------------------------------------------------------------------------

def matrix_to_sixd(r: np.ndarray) -> np.ndarray:
    """Matrices ``(..., 3, 3)`` -> 6D ``(..., 6)``: first column then second column of R."""
    r = np.asarray(r, dtype=np.float64)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def sixd_to_matrix(d6: np.ndarray) -> np.ndarray:
    """6D ``(..., 6)`` -> rotation matrices by Gram-Schmidt (c0 = a/|a|, c1 = b - (c0.b)c0 normalised, c2 = c0 x c1)."""
    d6 = np.asarray(d6, dtype=np.float64)
    a, b = d6[..., 0:3], d6[..., 3:6]
    c0 = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b - np.sum(c0 * b, axis=-1, keepdims=True) * c0
    c1 = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    c2 = np.cross(c0, c1)
    return np.stack([c0, c1, c2], axis=-1)


# --- metrics and helpers -----------------------------------------------------------------------------

def geodesic_angle(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) of ``r1^T r2``, batched; numerically safe near 0 and pi."""
    r1 = np.asarray(r1, dtype=np.float64)
    r2 = np.asarray(r2, dtype=np.float64)
    rel = np.swapaxes(r1, -1, -2) @ r2
    return np.linalg.norm(matrix_to_axis_angle(rel), axis=-1)


def project_to_so3(m: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD) to each ``(..., 3, 3)`` matrix."""
    u, _, vt = np.linalg.svd(np.asarray(m, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= d[..., None]
    return u @ vt


def _axis_rot(angle: np.ndarray, axis: int) -> np.ndarray:
    angle = np.asarray(angle, dtype=np.float64)
    rv = np.zeros(angle.shape + (3,))
    rv[..., axis] = angle
    return axis_angle_to_matrix(rv)


def rot_x(angle):
    """Rotation(s) about x by ``angle`` rad."""
    return _axis_rot(angle, 0)


def rot_y(angle):
    return _axis_rot(angle, 1)


def rot_z(angle):
    return _axis_rot(angle, 2)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]x`` of ``(..., 3)`` vectors."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack([
        np.stack([z, -v[..., 2], v[..., 1]], -1),
        np.stack([v[..., 2], z, -v[..., 0]], -1),
        np.stack([-v[..., 1], v[..., 0], z], -1),
    ], -2)


# --- torch (training / inference) -------------------------------------------------------------------

def torch_sixd_to_matrix(d6):
    """torch 6D ``(..., 6)`` (column-stacked as above) -> ``(..., 3, 3)`` via :func:`roma.special_gramschmidt`."""
    import roma

    m = d6.reshape(d6.shape[:-1] + (2, 3)).transpose(-1, -2)  # (..., 3, 2): columns a, b
    return roma.special_gramschmidt(m)


def torch_matrix_to_sixd(r):
    """torch ``(..., 3, 3)`` -> 6D ``(..., 6)``."""
    import torch

    return torch.cat([r[..., :, 0], r[..., :, 1]], dim=-1)


def torch_geodesic_angle(r1, r2):
    """torch geodesic angle (rad) between rotation batches."""
    import roma

    return roma.rotmat_geodesic_distance(r1, r2)
