"""Centre of pressure and ZMP on the floor."""
import numpy as np
import pinocchio as pin
import pytest

from pip_physics.core.humanoid import Humanoid
from pip_physics.core.zmp import centre_of_pressure, zmp_from_state, zmp_from_trajectory, zmp_from_wrench


def test_cop_hand_example():
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    f = np.array([[0, 0, 10.0], [0, 0, 30.0], [0, 0, 10.0]])
    assert np.allclose(centre_of_pressure(pts, f), [0.6, 0.4, 0.0])
    # a point above the floor pushing sideways shifts the CoP like a moment
    pts2 = np.array([[0.0, 0.0, 0.1]])
    assert np.allclose(centre_of_pressure(pts2, np.array([[5.0, 0.0, 10.0]])), [-0.05, 0.0, 0.0])
    assert np.all(np.isnan(centre_of_pressure(pts, np.zeros((3, 3)))))


def test_static_zmp_is_com_projection_and_accelerating_shifts_it():
    h = Humanoid()
    q = h.neutral()
    zero = np.zeros(h.nv)
    z = zmp_from_state(h.model, h.data, q, zero, zero)
    com = pin.centerOfMass(h.model, h.data, q)
    assert np.allclose(z[:2], com[:2], atol=1e-12) and z[2] == 0.0
    a = zero.copy()
    a[0] = 1.0                                     # pelvis accelerating forward at 1 m/s^2 (T-pose: local = world)
    z2 = zmp_from_state(h.model, h.data, q, zero, a)
    # the whole body translating: x_zmp = c_x - c_z * a / g
    assert z2[0] == pytest.approx(com[0] - com[2] * 1.0 / 9.81, rel=1e-9)
    assert np.all(np.isnan(zmp_from_wrench(com, np.array([0, 0, -1.0]), np.zeros(3))))


def test_zmp_from_trajectory_static():
    h = Humanoid()
    q = np.repeat(h.neutral()[None], 5, axis=0)
    z = zmp_from_trajectory(h.model, h.data, q, 1 / 60)
    com = pin.centerOfMass(h.model, h.data, h.neutral())
    assert np.allclose(z[:, :2], com[:2], atol=1e-9)
