"""Named QP blocks: layout, dense/block consistency, exact condensing, full-rank constraint rows."""
import numpy as np
import pytest

from pip_physics.core.qp_layout import BlockLayout
from pip_physics.core.solvers import condense, reduce_dense, solve_equality_only


def test_block_layout():
    lay = BlockLayout([("ddq", 75), ("lambda", 66), ("tau", 69), ("tau_root", 6)])
    assert lay.size == 216 and lay["tau"] == slice(141, 210) and lay.offset("tau_root") == 210
    assert lay.names == ("ddq", "lambda", "tau", "tau_root") and "tau" in lay and "x" not in lay
    x = np.arange(216.0)
    parts = lay.split(x)
    assert parts["tau_root"][0] == 210.0 and parts["lambda"].size == 66
    with pytest.raises(KeyError, match="blocks are"):
        lay["nope"]
    with pytest.raises(ValueError):
        BlockLayout([("a", 1), ("a", 2)])
    with pytest.raises(ValueError):
        lay.split(np.zeros(3))


def test_dense_form_matches_blocks(standing_opt):
    qp = standing_opt.qp
    dense = qp.to_dense()
    rng = np.random.default_rng(0)
    x = rng.normal(size=qp.n) * 10
    assert dense.objective(x) == pytest.approx(qp.objective(x), rel=1e-12)
    assert np.allclose(dense.A_eq @ x - dense.b_eq, qp.dynamics_residual(x))
    dv, bv = dense.inequality_violation(x), qp.violations(x)
    for name in ("foot_velocity", "contact_velocity"):
        assert dv[name] == pytest.approx(bv[name])


def test_condensing_is_exact(standing_opt):
    """Equality-only optimum from the condensed (tau eliminated) form == KKT solve of the full dense problem."""
    qp = standing_opt.qp
    x_c = solve_equality_only(qp)
    red = reduce_dense(qp.to_dense())
    n, ne = red.H.shape[0], red.n_eq
    A = red.A[:ne]
    K = np.block([[red.H, A.T], [A, np.zeros((ne, ne))]])
    sol = np.linalg.solve(K, np.concatenate([-red.f, red.lo[:ne]]))
    x_full = red.expand(sol[:n])
    assert np.abs(x_c - x_full).max() < 1e-6 * max(1.0, np.abs(x_full).max())
    assert np.abs(qp.dynamics_residual(x_c)).max() < 1e-8
    cq = condense(qp)
    assert cq.H.shape[0] == qp.nv + 3 * int(qp.slot_active.sum())
    assert np.allclose(cq.H, cq.H.T) and np.linalg.eigvalsh(cq.H)[0] > 0


def test_constraint_rows_full_rank(standing_opt):
    opt = standing_opt
    qp = opt.qp
    dense = qp.to_dense()
    assert np.linalg.matrix_rank(dense.A_eq) == qp.nv                       # equation of motion
    foot = qp.G[qp.velocity_rows["foot_velocity"]]
    assert np.linalg.matrix_rank(foot) == 12                                  # 6 independent rows per foot
    rows = np.vstack([dense.A_eq, dense.G[dense.ineq_rows["foot_velocity"]]])
    assert np.linalg.matrix_rank(rows) == qp.nv + 12
    # what the 6-row form avoids: 4 corner points x 3 axes on one rigid foot are 12 rows of rank 6
    T = opt._terms(opt.q, opt.v)
    naive = T["Jp"][opt.foot_corner_points.ravel()].reshape(-1, qp.nv)
    assert naive.shape[0] == 24 and np.linalg.matrix_rank(naive) == 12
