"""Dual PD controller on SO(3)."""
import numpy as np
import pinocchio as pin
import pytest

from pip_kinematics.core.body import rotations
from pip_physics.core.humanoid import Humanoid
from pip_physics.core.pd import (POSITION_PD_JOINTS, PDGains, position_pd, rotation_error, rotation_pd,
                                 rotation_pd_pinocchio)


def test_rotation_error_matches_so3_log_incl_edge_cases():
    rng = np.random.default_rng(0)
    R = rotations.axis_angle_to_matrix(rng.normal(size=(200, 3)))
    rv = rng.normal(size=(200, 3))
    rv /= np.linalg.norm(rv, axis=1, keepdims=True)
    ang = np.concatenate([rng.uniform(0, np.pi - 1e-6, 190), [0.0, 1e-9, 1e-5, 1e-3, np.pi - 1e-2,
                                                              np.pi - 1e-4, np.pi - 1e-7, np.pi, 2.0, 3.0]])
    Rref = R @ rotations.axis_angle_to_matrix(rv * ang[:, None])
    err = rotation_error(R, Rref)
    assert np.allclose(np.linalg.norm(err, axis=1), ang, atol=1e-6)
    # exp(err) reproduces R^T R_ref (robust near pi where the axis sign is ambiguous)
    assert np.abs(rotations.axis_angle_to_matrix(err) - np.swapaxes(R, -1, -2) @ Rref).max() < 1e-6


def test_rotation_pd_equals_pinocchio_difference():
    h = Humanoid()
    rng = np.random.default_rng(1)
    R = rotations.axis_angle_to_matrix(rng.normal(size=(24, 3)))
    Rref = rotations.axis_angle_to_matrix(rng.normal(size=(24, 3)))
    q = h.pose_to_q(R, rng.normal(size=3))
    q_ref = h.pose_to_q(Rref, np.zeros(3))
    v = rng.normal(size=h.nv)
    gains = PDGains()
    ours = rotation_pd(R, v[h.ang_v_index], Rref, gains)
    ref = rotation_pd_pinocchio(h.model, q, v, q_ref, h.ang_v_index, gains)
    assert np.abs(ours - ref).max() < 1e-8
    # and integrating the error for one unit of time lands on the reference
    err = np.zeros(h.nv)
    err[h.ang_v_index.ravel()] = rotation_error(R, Rref).ravel()
    q_end = pin.integrate(h.model, q, err)
    R_end, _ = h.q_to_pose(q_end)
    assert np.abs(R_end - Rref).max() < 1e-9


def test_position_pd_law_and_joint_set():
    gains = PDGains()
    v_ref = np.array([[1.0, 0.0, 0.0]])
    rdot = np.array([[0.5, 0.0, -0.1]])
    dt = 1 / 60
    a = position_pd(rdot, v_ref, dt, gains)
    assert np.allclose(a, 3600 * dt * v_ref - 60 * rdot)
    assert np.allclose(a, 60 * (v_ref - rdot))                 # the shipped gains: one-step velocity matching
    assert POSITION_PD_JOINTS == tuple(j for j in range(22) if j not in (10, 11)) and len(POSITION_PD_JOINTS) == 20


def test_gain_validation():
    with pytest.raises(ValueError):
        PDGains(kp_rot=-1.0)
    with pytest.raises(ValueError):
        PDGains(kd_lin=float("nan"))
