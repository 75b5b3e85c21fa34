"""Contact selection with hysteresis."""
import numpy as np
import pytest

from pip_physics.core.contact import NONFOOT_CANDIDATES, ContactConfig, ContactSelector


def test_foot_schmitt_trigger():
    c = ContactSelector().config
    assert (c.foot_prob_on, c.foot_prob_off, c.foot_height_on, c.foot_height_off) == (0.5, 0.15, 0.05, 0.06)
    assert c.start_hold_frames == 12
    sel = ContactSelector(ContactConfig(start_hold_frames=0))
    z = np.zeros(len(NONFOOT_CANDIDATES)) + 0.5
    feet, _ = sel.update([0.5, 0.9], [0.01, 0.01], z)
    assert feet.tolist() == [False, True]                   # on above 0.5 (strictly)
    feet, _ = sel.update([0.5, 0.2], [0.01, 0.01], z)
    assert feet.tolist() == [False, True]                   # stays on down to the off threshold 0.15
    feet, _ = sel.update([0.5, 0.1], [0.01, 0.01], z)
    assert feet.tolist() == [False, False]
    feet, _ = sel.update([0.9, 0.9], [0.055, 0.07], z)
    assert feet.tolist() == [False, False]                  # too high to switch on (5 cm)
    feet, _ = sel.update([0.9, 0.9], [0.02, 0.02], z)
    feet, _ = sel.update([0.9, 0.9], [0.055, 0.065], z)
    assert feet.tolist() == [True, False]                   # off above 6 cm
    feet, _ = sel.update([0.0, 0.0], [-0.001, 0.2], z)
    assert feet.tolist() == [True, False]                   # touching the floor is always contact


def test_pip_thresholds_are_one_config_away():
    sel = ContactSelector(ContactConfig(foot_prob_on=0.55, foot_prob_off=0.45, foot_height_on=0.03,
                                        foot_height_off=0.04, start_hold_frames=0))
    z = np.zeros(len(NONFOOT_CANDIDATES)) + 0.5
    assert sel.update([0.5, 0.9], [0.01, 0.01], z)[0].tolist() == [False, True]
    assert sel.update([0.5, 0.4], [0.01, 0.01], z)[0].tolist() == [False, False]
    assert sel.update([0.9, 0.9], [0.035, 0.01], z)[0].tolist() == [False, True]


def test_a_foot_on_the_floor_at_the_start_leaves_only_by_height_while_the_probabilities_settle():
    sel = ContactSelector(ContactConfig(start_hold_frames=3))
    z = np.zeros(len(NONFOOT_CANDIDATES)) + 0.5
    sel.feet = np.array([True, True])                       # the reset's seed: both feet on the floor
    assert sel.update([0.05, 0.0], [0.01, 0.01], z)[0].tolist() == [True, True]   # low probability: held
    assert sel.update([0.05, 0.0], [0.01, 0.07], z)[0].tolist() == [True, False]  # above 6 cm: released
    assert sel.update([0.05, 0.0], [0.01, 0.01], z)[0].tolist() == [True, False]  # no new contact by the hold
    assert sel.update([0.05, 0.0], [0.01, 0.01], z)[0].tolist() == [False, False]  # settled: the Schmitt trigger
    sel.reset()
    sel.feet = np.array([True, False])
    assert sel.update([0.0, 0.0], [0.01, 0.01], z)[0].tolist() == [True, False]    # a reset starts the hold again
    with pytest.raises(ValueError, match="start_hold_frames"):
        ContactConfig(start_hold_frames=-1)
    with pytest.raises(ValueError, match="start_hold_frames"):
        ContactConfig(start_hold_frames=2.5)


def test_the_last_supporting_foot_hands_over_to_the_next_one():
    """Heel strike seen by C_F before the physics' swing foot is down: the stance foot, whose probability fell,
    keeps the body supported until the other foot is in contact; never while it is lifted above 6 cm, and not
    when both probabilities are at or below 0.5 (a run's flight phase, a jump)."""
    z = np.zeros(len(NONFOOT_CANDIDATES)) + 0.5
    assert ContactConfig().hand_over
    sel = ContactSelector(ContactConfig(start_hold_frames=0))
    sel.feet = np.array([False, True])                                  # right foot in stance
    assert sel.update([0.9, 0.05], [0.08, 0.01], z)[0].tolist() == [False, True]    # left still 8 cm up: held
    assert sel.update([0.9, 0.05], [0.04, 0.01], z)[0].tolist() == [True, False]    # left down: handed over
    sel.feet = np.array([False, True])
    assert sel.update([0.9, 0.05], [0.08, 0.065], z)[0].tolist() == [False, False]  # right lifted: released
    sel.feet = np.array([False, True])
    assert sel.update([0.5, 0.05], [0.08, 0.01], z)[0].tolist() == [False, False]   # nobody expected: released
    off = ContactSelector(ContactConfig(start_hold_frames=0, hand_over=False))
    off.feet = np.array([False, True])
    assert off.update([0.9, 0.05], [0.08, 0.01], z)[0].tolist() == [False, False]   # the plain Schmitt trigger


def test_nonfoot_joints_by_height():
    sel = ContactSelector()
    z = np.full(len(NONFOOT_CANDIDATES), 0.3)
    z[4] = -0.002
    _, j = sel.update([0, 0], [0.2, 0.2], z)
    assert j.sum() == 1 and j[4]
    z[4] = 0.005
    _, j = sel.update([0, 0], [0.2, 0.2], z)
    assert j[4]                                             # hysteresis: leaves above 1 cm
    z[4] = 0.02
    _, j = sel.update([0, 0], [0.2, 0.2], z)
    assert not j.any()
    sel.reset()
    assert not sel.feet.any()


def test_contact_config_validation():
    with pytest.raises(ValueError):
        ContactConfig(foot_prob_on=0.4, foot_prob_off=0.6)
    with pytest.raises(ValueError):
        ContactConfig(foot_height_on=0.05, foot_height_off=0.04)
