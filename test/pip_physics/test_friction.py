"""Linearised friction cones as standalone math."""
import numpy as np
import pytest

from pip_physics.core.friction import (FrictionConeConfig, LinearizedFrictionCone, contact_frame, in_true_cone,
                                       normal_force_rows)


def test_pip_pyramid_matrix_z_up_hand_computed():
    cone = LinearizedFrictionCone(FrictionConeConfig(mu=0.6, num_facets=4, inner=True))
    k = 0.6 / np.sqrt(2.0)
    expected = np.array([[1, 0, -k], [0, 1, -k], [-1, 0, -k], [0, -1, -k]], dtype=float)
    assert np.allclose(cone.A, expected, atol=1e-15)
    outer = LinearizedFrictionCone(FrictionConeConfig(mu=0.6, num_facets=4, inner=False))
    assert np.allclose(outer.A[:, 2], -0.6)
    assert cone.mu_effective == pytest.approx(0.6 * np.cos(np.pi / 4))


def test_known_feasible_and_infeasible_forces():
    cone = LinearizedFrictionCone()
    assert cone.contains([0.0, 0.0, 100.0])                  # vertical: inside
    assert cone.contains([20.0, -20.0, 100.0])               # |f_t| = 28 N < 42 N
    assert not cone.contains([50.0, 0.0, 100.0])             # 0.5 > mu/sqrt(2) = 0.424
    assert not cone.contains([0.0, 0.0, -1.0])               # pulling
    assert not cone.contains([1.0, 0.0, 0.0])                # tangential only


@pytest.mark.parametrize("facets", [4, 6, 8, 16])
def test_inner_inside_true_cone_and_outer_contains_it(facets):
    rng = np.random.default_rng(facets)
    f = rng.normal(size=(4000, 3))
    f[:, 2] = np.abs(f[:, 2]) * 2
    inner = LinearizedFrictionCone(FrictionConeConfig(mu=0.6, num_facets=facets, inner=True))
    outer = LinearizedFrictionCone(FrictionConeConfig(mu=0.6, num_facets=facets, inner=False))
    true = in_true_cone(f, 0.6)
    assert np.all(true[inner.contains(f)])                    # inscribed: only truly feasible forces
    assert np.all(outer.contains(f)[true])                    # circumscribed: every truly feasible force
    assert inner.contains(f).sum() < true.sum() <= outer.contains(f).sum()


def test_tilted_normal_and_frame():
    n = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    frame = contact_frame(n)
    assert np.allclose(frame.T @ frame, np.eye(3)) and np.linalg.det(frame) == pytest.approx(1.0)
    assert np.allclose(frame[:, 2], n)
    cone = LinearizedFrictionCone(FrictionConeConfig(normal=tuple(n)))
    assert cone.contains(50.0 * n)
    assert not cone.contains(-50.0 * n)
    assert np.allclose(contact_frame([1.0, 0.0, 0.0])[:, 2], [1, 0, 0])    # fallback tangent axis


def test_block_and_normal_rows_and_validation():
    cone = LinearizedFrictionCone()
    blk = cone.block(3)
    assert blk.shape == (12, 9) and np.allclose(blk[4:8, 3:6], cone.A) and np.all(blk[4:8, :3] == 0)
    row, lo, hi = normal_force_rows()
    assert np.allclose(row, [[0, 0, 1]]) and lo == 0.0 and hi == np.inf
    for bad in (dict(mu=0.0), dict(num_facets=2), dict(normal=(0.0, 0.0, 0.0))):
        with pytest.raises(ValueError):
            FrictionConeConfig(**bad)
