"""The root translation rule (core/body/root_translation.py): networks' velocity corrected by the supporting feet."""
from __future__ import annotations

import numpy as np
import pytest

from pip_kinematics.core.body.root_translation import DT, FootFusion, RootIntegrator, grid_stamps, integrate

N = 120
STAMPS = grid_stamps(N, 60.0)


def _walk(speed: float = 1.2):
    """A pelvis moving at ``speed`` m/s along x over a left foot planted at x = 0.3 m: root-relative feet (N, 2, 3)
    (the right foot swings), the true pelvis track (N, 3)."""
    t = np.arange(N) * DT
    root = np.stack([speed * t, np.zeros(N), np.full(N, 0.9)], axis=1)
    left = np.array([0.3, 0.1, 0.0]) - root
    right = np.stack([2.0 * speed * t, np.full(N, -0.1), np.full(N, 0.05)], axis=1) - root
    return np.stack([left, right], axis=1), root


def test_a_planted_foot_gives_the_true_translation_whatever_the_networks_velocity():
    feet, root = _walk()
    prob = np.tile([1.0, 0.0], (N, 1))
    short = np.tile([0.6, 0.0, 0.0], (N, 1))        # the networks' velocity, half the truth
    track = integrate(STAMPS, short, root[0], 0.5, feet, prob, FootFusion(time_constant=0.0))
    np.testing.assert_allclose(track, root, atol=1e-9)
    # without fusion (or without feet) the same velocity integrates to half the distance
    alone = integrate(STAMPS, short, root[0], 0.5)
    assert alone[-1, 0] == pytest.approx(root[-1, 0] / 2, rel=1e-9)


def test_the_low_pass_converges_to_the_feet_and_low_probabilities_leave_the_networks_alone():
    feet, root = _walk()
    short = np.tile([0.6, 0.0, 0.0], (N, 1))
    ri = RootIntegrator(root[0], 0.5, FootFusion(time_constant=0.1))
    corrections = []
    for k in range(N):
        ri.step(short[k], STAMPS[k], feet[k], np.array([1.0, 0.0]))
        corrections.append(ri.correction[0])
    assert corrections[0] == 0.0                             # first frame: no foot displacement yet
    assert 0.0 < corrections[1] < 0.6 / 2                    # one step of the low-pass (a = dt / (tau + dt))
    assert corrections[-1] == pytest.approx(0.6, abs=1e-6)   # converged to the planted foot's velocity
    # below the band (max probability <= low) the track is the networks' integral
    low = integrate(STAMPS, short, root[0], 0.5, feet, np.full((N, 2), 0.5), FootFusion())
    np.testing.assert_allclose(low, integrate(STAMPS, short, root[0], 0.5), atol=1e-12)


def test_both_feet_are_weighted_by_their_probability():
    feet, root = _walk()
    f = FootFusion(time_constant=0.0)
    v = np.zeros(3)
    # the planted left foot alone: the pelvis moves at +1.2 m/s; the swinging right foot alone: at -1.2 m/s
    left = f.raw_correction(v, feet[10], feet[11], np.array([1.0, 0.0]), DT)
    right = f.raw_correction(v, feet[10], feet[11], np.array([0.0, 1.0]), DT)
    both = f.raw_correction(v, feet[10], feet[11], np.array([1.0, 1.0]), DT)
    assert left[0] == pytest.approx(1.2) and right[0] == pytest.approx(-1.2)
    assert both[0] == pytest.approx(0.0, abs=1e-9)
    # half-way up the band the correction is half of the feet's velocity difference
    half = f.raw_correction(v, feet[10], feet[11], np.array([0.7, 0.0]), DT)
    assert half[0] == pytest.approx(0.6)


def test_gaps_and_backward_stamps_restart_the_correction():
    feet, root = _walk()
    ri = RootIntegrator(root[0], 0.5, FootFusion(time_constant=0.0))
    for k in range(5):
        ri.step(np.zeros(3), STAMPS[k], feet[k], np.array([1.0, 0.0]))
    assert ri.correction[0] == pytest.approx(1.2)
    before = ri.position.copy()
    ri.step(np.zeros(3), STAMPS[4] + 2_000_000_000, feet[60], np.array([1.0, 0.0]))    # 2 s gap
    assert not ri.correction.any()
    np.testing.assert_array_equal(ri.position, before)     # nothing integrated across the gap
    ri.step(np.zeros(3), STAMPS[4] + 1_000_000_000, feet[61], np.array([1.0, 0.0]))    # stamp went back
    assert not ri.correction.any()
    ri.reset()
    np.testing.assert_array_equal(ri.position, root[0])
    assert ri.last_ns is None and not ri.correction.any()


@pytest.mark.parametrize("kwargs", [dict(low=0.9, high=0.5), dict(low=-0.1), dict(high=1.5),
                                    dict(time_constant=-1.0), dict(time_constant=float("nan"))])
def test_fusion_parameters_are_validated(kwargs):
    with pytest.raises(ValueError):
        FootFusion(**kwargs)
