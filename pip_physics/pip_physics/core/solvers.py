"""QP solvers behind one small interface: ``solver.solve(problem) -> (x or None, status)``, picked by name.

Status strings: ``"solved"``, ``"inaccurate"`` (solver says solved to a lower accuracy), ``"infeasible"``,
``"max_iter"``, ``"failed"`` (anything else, incl. exceptions). ``solver.last_info`` holds iterations and the
solver's own time. Backends:

* ``daqp``     -- DAQP dual active-set (dense). The problem is first CONDENSED: tau and tau_root enter only the
  equation of motion, each with coefficient -1 and a diagonal cost, so they are eliminated exactly
  (tau = M ddq + h - J^T lambda); variables fixed by lb = ub (inactive contact slots) and rows with no finite
  bound are dropped. What remains is [ddq; active lambda] with inequalities only. Warm start: the previous
  active set is not reusable across changing reduced shapes, so every frame is a cold (but small) solve.
* ``osqp``     -- OSQP ADMM through its own API on the FULL problem with a FIXED sparsity pattern (from the
  problem's structural masks): ``setup()`` once, then ``update(q, l, u, Px, Ax)`` and a warm-started ``solve()``
  every frame. Tolerances eps_abs = eps_rel (default 1e-6, polishing on); see the benchmark for the trade-off.
* ``quadprog`` -- Goldfarb-Idnani (dense), the original PIP's solver, as the reference: full problem (tau kept),
  fixed variables and free rows dropped.

Register another backend with :func:`register_solver` (tests use this to inject failures).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from .qp_layout import QPProblem

__all__ = ["QPSolver", "DaqpSolver", "OsqpSolver", "QuadprogSolver", "make_solver", "register_solver",
           "available_solvers", "DenseReduction", "reduce_dense"]

_BIG = 1e30  # DAQP's infinity


class QPSolver:
    """Base class: subclasses implement ``_solve`` and set ``name``."""

    name = "base"

    def __init__(self, **options) -> None:
        self.options = options
        self.last_info: dict = {}

    def solve(self, problem: QPProblem) -> tuple[np.ndarray | None, str]:
        t0 = time.perf_counter()
        try:
            x, status = self._solve(problem)
        except Exception as exc:  # a solver exception is a failed solve, reported, never raised into the loop
            x, status = None, "failed"
            self.last_info = {"error": f"{type(exc).__name__}: {exc}"}
        self.last_info["wall_time"] = time.perf_counter() - t0
        if x is not None and not np.all(np.isfinite(x)):
            status = "failed"
        return x, status

    def reset(self) -> None:
        """Forget warm-start data (new sequence)."""

    def _solve(self, problem: QPProblem) -> tuple[np.ndarray | None, str]:  # pragma: no cover - abstract
        raise NotImplementedError


# --- dense reduction (condensing + fixed variables + free rows) --------------------------------------------

@dataclass
class DenseReduction:
    """Reduced dense QP  min 1/2 y^T H y + f^T y  s.t.  lo <= A y <= hi (first ``n_eq`` rows equalities)."""

    H: np.ndarray
    f: np.ndarray
    A: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_eq: int
    keep: np.ndarray          # columns of x that y holds
    fixed: np.ndarray         # columns fixed by lb == ub
    x_fixed: np.ndarray
    slack: np.ndarray | None  # eliminated slack columns (condensed) or None
    problem: QPProblem
    trivially_infeasible: bool = False

    def expand(self, y: np.ndarray) -> np.ndarray:
        p = self.problem
        x = np.zeros(p.n)
        x[self.keep] = y
        x[self.fixed] = self.x_fixed
        if self.slack is not None:
            x[self.slack] = 0.0
            x[self.slack] = p.A_eq @ x - p.b_eq  # slack enters with coefficient -1
        return x


def reduce_dense(problem: QPProblem, condense: bool) -> DenseReduction:
    p = problem
    fixed_mask = np.isfinite(p.lb) & (p.lb == p.ub)
    fixed = np.flatnonzero(fixed_mask)
    x_fixed = p.lb[fixed]
    slack = None
    keep_mask = ~fixed_mask
    if condense:
        if p.slack_of_eq_row is None:
            raise ValueError("problem has no slack_of_eq_row: cannot condense")
        slack = np.asarray(p.slack_of_eq_row)
        keep_mask[slack] = False
    keep = np.flatnonzero(keep_mask)
    Pk = p.P[np.ix_(keep, keep)]
    f = p.g[keep] + (p.P[np.ix_(keep, fixed)] @ x_fixed if fixed.size else 0.0)
    if condense:
        w = p.P[slack, slack]
        A_y = p.A_eq[:, keep]
        c_eq = p.b_eq - (p.A_eq[:, fixed] @ x_fixed if fixed.size else 0.0)
        WA = w[:, None] * A_y
        H = Pk + A_y.T @ WA
        f = f - WA.T @ c_eq
        A_rows, lo_rows, hi_rows, n_eq = [], [], [], 0
    else:
        H = Pk
        c_eq = p.b_eq - (p.A_eq[:, fixed] @ x_fixed if fixed.size else 0.0)
        A_rows, lo_rows, hi_rows, n_eq = [p.A_eq[:, keep]], [c_eq], [c_eq], p.A_eq.shape[0]
    shift = p.G[:, fixed] @ x_fixed if fixed.size else 0.0
    lo = p.l - shift
    hi = p.u - shift
    Gk = p.G[:, keep]
    bounded = np.isfinite(lo) | np.isfinite(hi)
    nonzero = np.any(Gk != 0.0, axis=1)
    zero_rows = bounded & ~nonzero
    infeasible = bool(np.any((lo[zero_rows] > 1e-9) | (hi[zero_rows] < -1e-9)))
    rows = bounded & nonzero
    A_rows.append(Gk[rows])
    lo_rows.append(lo[rows])
    hi_rows.append(hi[rows])
    # variable bounds that are finite but not fixed
    lbk, ubk = p.lb[keep], p.ub[keep]
    vb = np.isfinite(lbk) | np.isfinite(ubk)
    if np.any(vb):
        A_rows.append(np.eye(keep.size)[vb])
        lo_rows.append(lbk[vb])
        hi_rows.append(ubk[vb])
    H = 0.5 * (H + H.T)
    return DenseReduction(H, f, np.vstack(A_rows), np.concatenate(lo_rows), np.concatenate(hi_rows), n_eq, keep,
                          fixed, x_fixed, slack, p, infeasible)


# --- DAQP ------------------------------------------------------------------------------------------------

class DaqpSolver(QPSolver):
    """Options: ``primal_tol`` (1e-6), ``iter_limit`` (1000), ``condense`` (True)."""

    name = "daqp"

    def __init__(self, primal_tol: float = 1e-6, iter_limit: int = 1000, condense: bool = True, **options):
        super().__init__(**options)
        import daqp  # noqa: F401  (fail early if missing)

        self.primal_tol = primal_tol
        self.iter_limit = iter_limit
        self.condense = condense

    def _solve(self, problem):
        import daqp

        red = reduce_dense(problem, self.condense)
        if red.trivially_infeasible:
            self.last_info = {"iterations": 0}
            return None, "infeasible"
        sense = np.zeros(red.A.shape[0], dtype=np.int32)
        sense[:red.n_eq] = 5
        hi = np.minimum(red.hi, _BIG)
        lo = np.maximum(red.lo, -_BIG)
        x, _fval, flag, info = daqp.solve(red.H, red.f, red.A, hi, lo, sense, primal_tol=self.primal_tol,
                                          iter_limit=self.iter_limit)
        self.last_info = {"iterations": int(info.get("iterations", -1)), "exitflag": int(flag),
                          "solver_time": float(info.get("solve_time", np.nan)) + float(info.get("setup_time", 0.0))}
        if flag == 1:
            return red.expand(np.asarray(x)), "solved"
        if flag == 2:
            return red.expand(np.asarray(x)), "inaccurate"
        if flag == -1:
            return None, "infeasible"
        if flag == -4:
            return None, "max_iter"
        return None, "failed"


# --- quadprog -------------------------------------------------------------------------------------------

class QuadprogSolver(QPSolver):
    """Dense Goldfarb-Idnani (PIP's solver). Options: ``condense`` (False: the reference solves the full QP)."""

    name = "quadprog"

    def __init__(self, condense: bool = False, **options):
        super().__init__(**options)
        import quadprog  # noqa: F401

        self.condense = condense

    def _solve(self, problem):
        import quadprog

        red = reduce_dense(problem, self.condense)
        if red.trivially_infeasible:
            return None, "infeasible"
        A, lo, hi, ne = red.A, red.lo, red.hi, red.n_eq
        ineq_lo = np.isfinite(lo[ne:])
        ineq_hi = np.isfinite(hi[ne:])
        Ai = A[ne:]
        C = np.vstack([A[:ne], Ai[ineq_lo], -Ai[ineq_hi]])
        b = np.concatenate([lo[:ne], lo[ne:][ineq_lo], -hi[ne:][ineq_hi]])
        try:
            sol = quadprog.solve_qp(red.H, -red.f, C.T.copy(), b, ne)
        except ValueError as exc:
            msg = str(exc)
            self.last_info = {"error": msg}
            return None, "infeasible" if "constraints are inconsistent" in msg else "failed"
        self.last_info = {"iterations": int(sol[3][0])}
        return red.expand(sol[0]), "solved"


# --- OSQP -----------------------------------------------------------------------------------------------

class OsqpSolver(QPSolver):
    """OSQP direct API, fixed pattern, warm start. Options: ``eps_abs``, ``eps_rel`` (1e-6), ``polish`` (True),
    ``max_iter`` (4000), ``rho`` (0.1), ``adaptive_rho`` (True)."""

    name = "osqp"

    def __init__(self, eps_abs: float = 1e-6, eps_rel: float = 1e-6, polish: bool = True, max_iter: int = 4000,
                 rho: float = 0.1, adaptive_rho: bool = True, **options):
        super().__init__(**options)
        import osqp  # noqa: F401

        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, polishing=polish, max_iter=max_iter, rho=rho,
                             adaptive_rho=adaptive_rho, verbose=False, warm_starting=True)
        self._solver = None
        self._key = None

    def reset(self) -> None:
        self._solver = None
        self._key = None

    def _setup(self, problem: QPProblem):
        import osqp

        n = problem.n
        Ppat = problem.P_pattern if problem.P_pattern is not None else np.ones((n, n), bool)
        Ppat = np.triu(Ppat | np.eye(n, dtype=bool))
        m = problem.A_eq.shape[0] + problem.G.shape[0] + n
        Apat = problem.A_pattern if problem.A_pattern is not None else np.ones((m, n), bool)
        # CSC order: column-major traversal of the masks
        pr, pc = np.nonzero(Ppat.T)   # (col, row) pairs in column-major order
        self._P_rows, self._P_cols = pc, pr
        ar, ac = np.nonzero(Apat.T)
        self._A_rows, self._A_cols = ac, ar
        P0 = sp.csc_matrix((np.ones(pr.size), (self._P_rows, self._P_cols)), shape=(n, n))
        A0 = sp.csc_matrix((np.ones(ar.size), (self._A_rows, self._A_cols)), shape=(m, n))
        # csc_matrix from COO sorts by (col, row), the same order as our column-major nonzero() traversal
        self._solver = osqp.OSQP()
        C, lo, hi = problem.stacked_constraints()
        P0.data[:] = problem.P[self._P_rows, self._P_cols]
        A0.data[:] = C[self._A_rows, self._A_cols]
        self._solver.setup(P=P0, q=problem.g, A=A0, l=np.maximum(lo, -1e30), u=np.minimum(hi, 1e30),
                           **self.settings)
        self._key = (n, m)

    def _solve(self, problem):
        n = problem.n
        m = problem.A_eq.shape[0] + problem.G.shape[0] + n
        if self._solver is None or self._key != (n, m):
            self._setup(problem)
        else:
            C, lo, hi = problem.stacked_constraints()
            self._solver.update(q=problem.g, l=np.maximum(lo, -1e30), u=np.minimum(hi, 1e30),
                                Px=problem.P[self._P_rows, self._P_cols], Ax=C[self._A_rows, self._A_cols])
        res = self._solver.solve()
        info = res.info
        st = str(info.status).lower()
        self.last_info = {"iterations": int(info.iter), "status": info.status,
                          "solver_time": float(info.run_time)}
        if st == "solved":
            return np.array(res.x), "solved"
        if "inaccurate" in st and "infeasible" not in st:
            return np.array(res.x), "inaccurate"
        if "infeasible" in st:
            return None, "infeasible"
        if "maximum iterations" in st or "max_iter" in st:
            return None, "max_iter"
        return None, "failed"


# --- registry -------------------------------------------------------------------------------------------

_REGISTRY: dict[str, Callable[..., QPSolver]] = {
    "daqp": DaqpSolver,
    "osqp": OsqpSolver,
    "quadprog": QuadprogSolver,
}


def register_solver(name: str, factory: Callable[..., QPSolver]) -> None:
    _REGISTRY[name] = factory


def available_solvers() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def make_solver(name: str, **options) -> QPSolver:
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown QP solver {name!r}; available: {available_solvers()}") from None
    return factory(**options)
