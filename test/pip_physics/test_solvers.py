"""Solver backends agree; registry; failures are statuses, never exceptions."""
import numpy as np
import pytest

from pip_physics.core.solvers import QPSolver, available_solvers, make_solver, register_solver


def _check_close(x, ref, V, lam_tol, ddq_tol):
    assert np.abs(x[V["lambda"]] - ref[V["lambda"]]).max() < lam_tol
    assert np.abs(x[V["ddq"]] - ref[V["ddq"]]).max() < ddq_tol


def test_daqp_matches_quadprog_reference(qps):
    standing, moving = qps
    daqp, qpr = make_solver("daqp"), make_solver("quadprog")
    for qp in [standing] + moving:
        x, st = daqp.solve(qp)
        ref, st_ref = qpr.solve(qp)
        assert st == "solved" and st_ref == "solved"
        _check_close(x, ref, qp.variables, lam_tol=0.05, ddq_tol=1e-3)
        assert np.abs(qp.dynamics_residual(x)).max() < 1e-6


def test_condensed_violations_equal_the_full_problem_check(qps):
    """DAQP's solution is checked on the condensed rows (A y); that must equal ContactQP.violations of the expanded
    solution, also for a perturbed (infeasible) y."""
    from pip_physics.core.solvers import condense

    standing, moving = qps
    daqp = make_solver("daqp")
    rng = np.random.default_rng(2)
    for qp in [standing] + moving:
        x, st = daqp.solve(qp)
        assert st == "solved"
        fast, full = daqp.violations(qp, x), qp.violations(x)
        assert fast.keys() == full.keys()
        for k in fast:
            assert fast[k] == pytest.approx(full[k], abs=1e-7), k
        cq = condense(qp)
        y = np.concatenate([x[:qp.nv], x[qp.variables["lambda"]].reshape(-1, 3)[cq.active].ravel()])
        y_bad = y + rng.normal(scale=0.5, size=y.size)
        fast, full = cq.violations(y_bad), qp.violations(cq.expand(y_bad))
        for k in fast:
            assert fast[k] == pytest.approx(full[k], rel=1e-9, abs=1e-7), k
        assert max(fast.values()) > 1e-3
    assert daqp.violations(standing, x.copy()) == standing.violations(x)       # not its own solution: full check


def test_osqp_fixed_pattern_and_standing_accuracy(qps):
    standing, moving = qps
    osqp = make_solver("osqp", eps_abs=1e-6, eps_rel=1e-6)
    ref, _ = make_solver("quadprog").solve(standing)
    for _ in range(3):
        x, st = osqp.solve(standing)
    assert st in ("solved", "inaccurate")
    _check_close(x, ref, standing.variables, lam_tol=1.0, ddq_tol=0.05)
    for qp in moving:
        osqp.solve(qp)                                  # update() path with a different contact set
        mask = np.zeros(osqp._C.size, bool)
        mask[osqp._A_flat] = True
        assert not np.any(osqp._C.ravel()[~mask])      # every non-zero lies in the fixed pattern
        pmask = np.zeros(osqp._Pd.size, bool)
        pmask[osqp._P_flat] = True
        assert not np.any(np.triu(osqp._Pd).ravel()[~pmask])


def test_registry_and_failures(qps):
    standing, _ = qps
    assert {"daqp", "osqp", "quadprog"} <= set(available_solvers())
    with pytest.raises(ValueError, match="unknown QP solver"):
        make_solver("gurobi")

    class Exploding(QPSolver):
        name = "exploding"

        def _solve(self, qp):
            raise RuntimeError("boom")

    register_solver("exploding", Exploding)
    x, st = make_solver("exploding").solve(standing)
    assert x is None and st == "failed"


def test_bench_physics_smoke():
    from pip_physics.core.benchmark import bench_physics, format_bench

    r = bench_physics(n_frames=6, solvers=("daqp", "quadprog"), compare_every=2)
    assert set(r["runs"]) == {"daqp", "quadprog"} and r["default_solver"] == "daqp"
    assert 0 < r["runs"]["daqp"]["core_median_ms"] < r["runs"]["daqp"]["step_median_ms"]
    assert r["same_problem"]["quadprog"]["max_force_diff_N"] == 0.0
    assert "QP median" in format_bench(r)


def test_daqp_warm_start_gives_the_cold_solution_and_resets(qps):
    standing, moving = qps
    warm, cold = make_solver("daqp"), make_solver("daqp")
    for qp in moving:
        x_w, st_w = warm.solve(qp)
        warm.solve(qp)                                   # same rows: starts from its own active set
        x_w2, _ = warm.solve(qp)
        cold.reset()
        x_c, st_c = cold.solve(qp)
        assert st_w == st_c == "solved"
        assert np.abs(x_w - x_c).max() < 1e-6 and np.abs(x_w2 - x_c).max() < 1e-6
    assert warm._warm is not None and (warm._warm[1] != 0).any()
    warm.reset()
    assert warm._warm is None


def test_max_violation_is_the_largest_block_violation(qps):
    from pip_physics.core.solvers import condense

    standing, moving = qps
    daqp = make_solver("daqp")
    rng = np.random.default_rng(3)
    for qp in [standing] + moving:
        x, _ = daqp.solve(qp)
        assert daqp.max_violation(qp, x) == pytest.approx(max(daqp.violations(qp, x).values()), abs=1e-12)
        cq = condense(qp)
        y_bad = rng.normal(scale=0.5, size=cq.H.shape[0])
        assert cq.max_violation(y_bad) == pytest.approx(max(cq.violations(y_bad).values()), rel=1e-12)
