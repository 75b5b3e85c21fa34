"""de Leva segment model on our skeleton, and the PIP point-mass model."""
import numpy as np
import pytest

from pip_kinematics.core.body.skeleton import Skeleton
from pip_physics.core import anthropometry as an


def test_table_loads_and_fractions_sum_to_one():
    rows = an.load_de_leva("male")
    whole = ("head_alt", "trunk", "upper_arm", "forearm", "hand", "thigh", "shank", "foot")
    total = rows["head_alt"].mass_fraction + rows["trunk"].mass_fraction + 2 * sum(
        rows[n].mass_fraction for n in whole[2:])
    assert total == pytest.approx(1.0, abs=1e-4)
    sub = sum(rows[n].mass_fraction for n in ("upper_trunk", "mid_trunk", "lower_trunk"))
    assert sub == pytest.approx(rows["trunk"].mass_fraction, abs=1e-4)


def test_de_leva_segments_total_mass_and_positive_inertia():
    sk = Skeleton(1.75)
    segs = an.de_leva_segments(sk, 70.0)
    assert sum(s.mass for s in segs) == pytest.approx(70.0, rel=1e-3)
    for s in segs:
        ev = np.linalg.eigvalsh(s.inertia)
        assert np.all(ev > 0), s.name
        assert np.allclose(s.inertia, s.inertia.T)


def test_segment_geometry_uses_our_bone_lengths():
    sk = Skeleton(1.9)
    segs = {s.name: s for s in an.de_leva_segments(sk, 80.0)}
    p = sk.rest_positions
    thigh = segs["left_thigh"]
    row = an.load_de_leva()["thigh"]
    assert np.allclose(thigh.com, p[1] + row.com_fraction * (p[4] - p[1]))
    length = np.linalg.norm(p[4] - p[1])
    # longitudinal principal moment = m (r_long L)^2 about the bone axis
    axis = (p[4] - p[1]) / length
    assert axis @ thigh.inertia @ axis == pytest.approx(thigh.mass * (row.r_long * length) ** 2, rel=1e-9)


def test_pip_point_masses_total_40kg():
    segs = an.pip_segments(Skeleton(1.75))
    assert sum(s.mass for s in segs) == pytest.approx(40.0, abs=1e-3)


def test_missing_table_raises_with_hint(tmp_path, monkeypatch):
    monkeypatch.setenv(an.ANTHROPOMETRY_ENV, str(tmp_path / "nope.csv"))
    with pytest.raises(FileNotFoundError, match=an.ANTHROPOMETRY_ENV):
        an.load_de_leva()
    with pytest.raises(ValueError):
        an.load_de_leva("other")
