"""Centre of pressure (from contact forces) and zero-moment point (from the motion) on the floor z = 0.

ZMP from the centroidal momentum rate (Pinocchio has no ZMP routine). With m the total mass, c the CoM,
dh = (dp, dL) the rate of centroidal momentum (linear, angular about c; world axes;
``pinocchio.computeCentroidalMomentumTimeVariation``), the contact wrench that the motion requires is
f = dp - m g (force) and n_c = dL (moment about c; gravity has none). Its moment about a floor point p = (x, y, 0) is
n_p = n_c + (c - p) x f; the ZMP is where the horizontal components vanish:

    x_zmp = c_x - (n_y + c_z f_x) / f_z,     y_zmp = c_y + (n_x - c_z f_y) / f_z

(static case: x_zmp = c_x, y_zmp = c_y). Undefined (NaN) when f_z <= ``min_normal_force`` (flight).

Centre of pressure of point forces f_i at p_i on the plane z = 0 (same formula with n = sum p_i x f_i):

    x_cop = sum(x_i f_iz - z_i f_ix) / sum f_iz,   y_cop = sum(y_i f_iz - z_i f_iy) / sum f_iz
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

__all__ = ["centre_of_pressure", "zmp_from_wrench", "zmp_from_state", "zmp_from_root_wrench", "zmp_from_trajectory"]

GRAVITY = np.array([0.0, 0.0, -9.81])


def centre_of_pressure(points: np.ndarray, forces: np.ndarray, min_normal_force: float = 1e-6) -> np.ndarray:
    """CoP (3,) on z = 0 of forces (k, 3) N at points (k, 3) m (world); NaN if the total normal force is ~0."""
    p = np.asarray(points, float)
    f = np.asarray(forces, float)
    fz = f[:, 2].sum()
    if not fz > min_normal_force:
        return np.full(3, np.nan)
    x = (p[:, 0] * f[:, 2] - p[:, 2] * f[:, 0]).sum() / fz
    y = (p[:, 1] * f[:, 2] - p[:, 2] * f[:, 1]).sum() / fz
    return np.array([x, y, 0.0])


def zmp_from_wrench(com: np.ndarray, force: np.ndarray, moment_about_com: np.ndarray,
                    min_normal_force: float = 1e-6) -> np.ndarray:
    """ZMP (3,) on z = 0 of a contact wrench (force (3,), moment about the CoM (3,)) acting on a body at ``com``."""
    c, f, n = (np.asarray(a, float) for a in (com, force, moment_about_com))
    if not f[2] > min_normal_force:
        return np.full(3, np.nan)
    return np.array([c[0] - (n[1] + c[2] * f[0]) / f[2], c[1] + (n[0] - c[2] * f[1]) / f[2], 0.0])


def zmp_from_state(model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, a: np.ndarray,
                   mass: float | None = None) -> np.ndarray:
    """ZMP (3,) of the motion (q, v, a) (overwrites ``data``'s kinematics)."""
    dh = pin.computeCentroidalMomentumTimeVariation(model, data, q, v, a)
    m = float(data.mass[0]) if mass is None else float(mass)
    com = np.array(data.com[0])
    g = np.asarray(model.gravity.linear)
    force = np.asarray(dh.linear) - m * g
    return zmp_from_wrench(com, force, np.asarray(dh.angular))


def zmp_from_root_wrench(root_rotation: np.ndarray, root_position: np.ndarray, root_generalised_force: np.ndarray,
                         min_normal_force: float = 1e-6) -> np.ndarray:
    """ZMP (3,) on z = 0 from the free-flyer rows of the equation of motion, (M a + h)[0:6] = [f; n]: the external
    (contact) wrench the motion (q, v, a) requires, as a spatial force in the PELVIS frame about the pelvis origin
    (gravity is in h). The same quantity as :func:`zmp_from_state` (dh - m g about the CoM, transported) without a
    second kinematics pass; equality is tested."""
    Rr = np.asarray(root_rotation, float)
    o = np.asarray(root_position, float)
    w = np.asarray(root_generalised_force, float)
    f = Rr @ w[:3]
    n = Rr @ w[3:6]                       # moment about the pelvis origin o, world axes
    if not f[2] > min_normal_force:
        return np.full(3, np.nan)
    return np.array([o[0] - (n[1] + o[2] * f[0]) / f[2], o[1] + (n[0] - o[2] * f[1]) / f[2], 0.0])


def zmp_from_trajectory(model: pin.Model, data: pin.Data, q_seq: np.ndarray, dt: float) -> np.ndarray:
    """ZMP (N, 3) of a configuration sequence (N, nq) sampled every ``dt`` s. Velocities and accelerations are
    backward finite differences on the manifold (v_t = difference(q_{t-1}, q_t) / dt, a_t = (v_t - v_{t-1}) / dt);
    the first sample copies the second (PIP's evaluation does the same)."""
    q_seq = np.asarray(q_seq, float)
    n = q_seq.shape[0]
    if n < 3:
        raise ValueError("need at least 3 configurations")
    # backward-difference velocities at each frame: v_t = diff(q_{t-1}, q_t) / dt (v_0 = v_1)
    vel = np.zeros((n, model.nv))
    for t in range(1, n):
        vel[t] = pin.difference(model, q_seq[t - 1], q_seq[t]) / dt
    vel[0] = vel[1]
    acc = np.zeros_like(vel)
    acc[1:] = (vel[1:] - vel[:-1]) / dt
    acc[0] = acc[1]
    out = np.empty((n, 3))
    for t in range(n):
        out[t] = zmp_from_state(model, data, q_seq[t], vel[t], acc[t])
    return out
