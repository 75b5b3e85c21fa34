"""QP solvers behind one small interface: ``solver.solve(qp) -> (x or None, status)``, picked by name.

``qp`` is a :class:`~pip_physics.core.qp_layout.ContactQP` (named blocks); ``x`` is the full variable vector in
``qp.variables`` order ([ddq | lambda | tau | tau_root]). Status strings: ``"solved"``, ``"inaccurate"``
(solved to a lower accuracy), ``"infeasible"``, ``"max_iter"``, ``"failed"`` (anything else, exceptions
included: a solver never raises into the control loop). ``solver.last_info`` has iterations and times.

Backends (the default is chosen by measurement: ``pip_physics.core.benchmark.bench_physics``):

* ``daqp``     -- DAQP (dual active set) on the CONDENSED problem. tau and tau_root enter only the equation of motion,
  each with coefficient -1 and a diagonal cost, so they are eliminated exactly (tau_full = M ddq + h - Jc^T lambda);
  inactive contact slots are dropped. The remaining dense QP in y = [ddq; active lambda] (min 1/2 y^T H y + f^T y,
  lo <= A y <= hi) is turned into a least-distance problem with LAPACK: H = L L^T, y = y0 + L^-T w with y0 = -H^-1 f, so
  DAQP solves min 1/2 |w|^2 s.t. lo - A y0 <= (A L^-T) w <= hi - A y0 in its least-distance mode (H = None: faster
  than DAQP's own factorisation of the dense ~100-variable H or an explicit identity Hessian; figures in
  docs/physics.md#measurements). H, f, the factorisation and A L^-T (by blocks) are the compiled kernels of
  kernels.py (:func:`condense`, :func:`least_distance`): BLAS/LAPACK calls and copies, without numpy's per-call cost.
  If y0 already satisfies every row, DAQP is not called. Each solve is warm-started with the previous solve's duals
  when the rows mean the same constraints (:meth:`DaqpSolver._dual_start`; ``reset()`` forgets them).
* ``osqp``     -- OSQP (ADMM) through its own API on the FULL problem with a FIXED sparsity pattern (from the
  ContactQP's structural masks): ``setup()`` once, then ``update(q, l, u, Px, Ax)`` and a warm-started ``solve()``
  every frame. eps_abs = eps_rel = 1e-6 by default, polishing on.
* ``quadprog`` -- Goldfarb-Idnani (dense), the original PIP's solver, as the REFERENCE: the full dense problem
  (tau kept as variables), inactive slots dropped.

Register another backend with :func:`register_solver` (the tests inject failing solvers this way).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from . import kernels
from .qp_layout import ContactQP, QPProblem

__all__ = ["QPSolver", "DaqpSolver", "OsqpSolver", "QuadprogSolver", "make_solver", "register_solver",
           "available_solvers", "CondensedQP", "condense", "least_distance", "reduce_dense", "solve_equality_only"]

_BIG = 1e30  # DAQP's infinity


class QPSolver:
    """Base class: subclasses implement ``_solve`` and set ``name``."""

    name = "base"

    def __init__(self, **options) -> None:
        self.options = options
        self.last_info: dict = {}

    def solve(self, qp: ContactQP) -> tuple[np.ndarray | None, str]:
        t0 = time.perf_counter()
        self.last_info = {}
        try:
            x, status = self._solve(qp)
        except Exception as exc:  # a solver exception is a failed solve, reported, never raised into the loop
            x, status = None, "failed"
            self.last_info["error"] = f"{type(exc).__name__}: {exc}"
        self.last_info["wall_time"] = time.perf_counter() - t0
        if x is not None and not np.isfinite(x).all():
            x, status = None, "failed"
        return x, status

    def reset(self) -> None:
        """Forget warm-start data (new sequence)."""

    def violations(self, qp: ContactQP, x: np.ndarray) -> dict[str, float]:
        """Constraint violations of this solver's solution ``x`` of ``qp`` (``ContactQP.violations``)."""
        return qp.violations(x)

    def max_violation(self, qp: ContactQP, x: np.ndarray) -> float:
        """The largest entry of :meth:`violations` (a cheaper single figure where a solver has one)."""
        return max(self.violations(qp, x).values())

    def _solve(self, qp: ContactQP) -> tuple[np.ndarray | None, str]:  # pragma: no cover - abstract
        raise NotImplementedError


# --- condensed dense form -------------------------------------------------------------------------------

@dataclass
class CondensedQP:
    """min 1/2 y^T H y + f^T y s.t. lo <= A y <= hi, y = [ddq; lambda of active slots]; ``expand(y)`` -> x."""

    H: np.ndarray | None                # None once factorised in place (least_distance)
    f: np.ndarray
    A: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    active: np.ndarray
    qp: ContactQP
    rows: np.ndarray                    # the ContactQP velocity rows kept as A's first rows (finite bounds)
    Jc_active: np.ndarray               # (3 na, nv) contact Jacobian rows of the active slots
    L: np.ndarray | None = None         # lower Cholesky factor of H (F order) once factorised (least_distance)

    def violations(self, y: np.ndarray) -> dict[str, float]:
        """``ContactQP.violations`` of ``expand(y)``, computed on A y: the velocity rows per block and the friction
        rows. The equation of motion holds by construction (``expand`` takes tau from it) and inactive slots get
        no force, so those two entries are 0."""
        qp = self.qp
        out = {"dynamics": 0.0, "friction": 0.0, "bounds": 0.0}
        for name in qp.velocity_rows.names:
            out[name] = 0.0
        if self.A.shape[0] == 0:
            return out
        Ay = self.A @ y
        viol = np.maximum(np.maximum(self.lo - Ay, Ay - self.hi), 0.0)
        mg = self.rows.size
        if mg < viol.size:
            out["friction"] = float(viol[mg:].max())
        for name in qp.velocity_rows.names:
            s = qp.velocity_rows[name]
            sel = viol[:mg][(self.rows >= s.start) & (self.rows < s.stop)]
            if sel.size:
                out[name] = float(sel.max())
        return out

    def max_violation(self, y: np.ndarray) -> float:
        """The largest entry of :meth:`violations` (one pass over A y)."""
        if self.A.shape[0] == 0:
            return 0.0
        Ay = self.A @ y
        return max(float((self.lo - Ay).max()), float((Ay - self.hi).max()), 0.0)

    def expand(self, y: np.ndarray) -> np.ndarray:
        qp, nv = self.qp, self.qp.nv
        V = qp.variables
        x = np.zeros(V.size)
        ddq = y[:nv]
        lam_a = y[nv:]
        x[V["ddq"]] = ddq
        lam = x[V["lambda"]].reshape(qp.num_slots, 3)
        lam[self.active] = lam_a.reshape(-1, 3)
        tau_full = qp.M @ ddq + qp.h - self.Jc_active.T @ lam_a
        x[V["tau_root"]] = tau_full[:6]
        x[V["tau"]] = tau_full[6:]
        return x


_KRON_CACHE: dict = {}


def _friction_block(cone_A: np.ndarray, na: int) -> np.ndarray:
    key = (cone_A.tobytes(), na)
    blk = _KRON_CACHE.get(key)
    if blk is None:
        blk = np.kron(np.eye(na), cone_A)
        if len(_KRON_CACHE) > 64:
            _KRON_CACHE.clear()
        _KRON_CACHE[key] = blk
    return blk


def condense(qp: ContactQP, inequalities: bool = True) -> CondensedQP:
    """Eliminate tau, tau_root and inactive slots exactly (see the module docstring).

    With E = sqrt(W) [M, -Jc_a^T] (W = diag(w_root, w_tau), one weight per equation-of-motion row) the eliminated
    torque cost is |E y + sqrt(W) h|^2, so H = E^T E + blockdiag(task_A^T task_A + diag(ddq_diag), diag(w_lambda))
    and f = E^T sqrt(W) h + [ddq_linear - task_A^T task_b; 0]: the compiled ``kernels.condensed_hessian`` (the ddq
    block as one product of [sqrt(W) M; task_A] with itself, the ddq-lambda block once, the lambda block)."""
    nv = qp.nv
    act = np.flatnonzero(qp.slot_active)
    na = act.size
    Jc_a = qp.Jc[act].reshape(-1, nv)
    sw = np.sqrt(np.concatenate([qp.w_root, qp.w_tau]))   # per equation-of-motion row
    H, f = kernels.condensed_hessian(qp.M, qp.h, sw, qp.task_A, qp.task_b, qp.ddq_diag, qp.ddq_linear, Jc_a,
                                     qp.w_lambda[act].repeat(3))
    ny = f.size
    if inequalities:
        rows = np.flatnonzero(np.isfinite(qp.l) | np.isfinite(qp.u))
        mg = rows.size
        m = mg + qp.num_facets * na
        A = np.zeros((m, ny))
        A[:mg, :nv] = qp.G[rows]
        lo, hi = np.empty(m), np.empty(m)
        lo[:mg], lo[mg:] = qp.l[rows], -np.inf
        hi[:mg], hi[mg:] = qp.u[rows], 0.0
        if na:
            A[mg:, nv:] = _friction_block(qp.cone_A, na)
    else:
        A, lo, hi = np.zeros((0, ny)), np.zeros(0), np.zeros(0)
        rows = np.zeros(0, dtype=int)
    return CondensedQP(H, f, A, lo, hi, act, qp, rows, Jc_a)


def least_distance(cq: CondensedQP, tol: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """The least-distance form of ``cq`` (the compiled ``kernels.least_distance``): H = L L^T in place (``cq.H`` is
    consumed and set to None; ``cq.L`` is the factor, lower triangle), y0 = -H^-1 f, and unless y0 satisfies every
    row within ``tol`` (``feasible``), B = A L^-T and the shifted bounds ``lo - A y0``, ``hi - A y0`` (clipped to
    DAQP's infinity), so y = y0 + L^-T w for min 1/2 |w|^2 s.t. lo <= B w <= hi. B is formed by blocks: the friction
    rows [0, F] touch only the lambda columns and, L^-T being block upper triangular, need only the lambda block of
    L. Raises numpy.linalg.LinAlgError if H is not positive definite."""
    H = cq.H
    cq.H = None
    y0, B, lo, hi, feasible = kernels.least_distance(H, cq.f, cq.A, cq.lo, cq.hi, cq.qp.nv, cq.rows.size, tol,
                                                     _BIG)
    cq.L = H.T
    return y0, B, lo, hi, feasible


def solve_equality_only(qp: ContactQP) -> np.ndarray:
    """Minimiser of the QP with the equation of motion only (no friction, velocity boxes): a linear solve.
    Raises numpy.linalg.LinAlgError if H is not positive definite."""
    cq = condense(qp, inequalities=False)
    return cq.expand(least_distance(cq)[0])


# --- DAQP ----------------------------------------------------------------------------------------------------

class DaqpSolver(QPSolver):
    """Options: ``primal_tol`` (1e-6), ``iter_limit`` (1000). See the module docstring."""

    name = "daqp"

    def __init__(self, primal_tol: float = 1e-6, iter_limit: int = 1000, **options):
        super().__init__(**options)
        import daqp  # noqa: F401  (fail early if missing)

        self.primal_tol = primal_tol
        self.iter_limit = iter_limit
        self._warm = None      # (row key, duals) of the last solve: DAQP's warm start
        self._last = None      # (x, condensed QP, y) of the last solution, for the violation checks

    def reset(self) -> None:
        self._warm = None

    @staticmethod
    def _row_key(cq: CondensedQP) -> tuple[bytes, bytes]:
        """What the rows of the condensed QP mean: its finite velocity rows and its active contact slots."""
        return cq.rows.tobytes(), cq.active.tobytes()

    def _dual_start(self, key: tuple[bytes, bytes]) -> np.ndarray | None:
        """The last solve's duals (DAQP's ``dual_start``: its active set) when this QP has the same rows (``key``,
        :meth:`_row_key`), else None (a cold start). Only a starting guess: fewer iterations, the same solutions
        (docs/physics.md#measurements)."""
        w = self._warm
        return w[1] if w is not None and w[0] == key else None

    def _solve(self, qp):
        import daqp

        self._last = None
        cq = condense(qp)
        y0, B, lo, hi, feasible = least_distance(cq, self.primal_tol)
        info = {"iterations": 0, "rows": cq.A.shape[0]}
        if feasible:                                     # y0 satisfies every row (or there is none)
            self.last_info.update(info)
            return self._expand(cq, y0), "solved"
        key = self._row_key(cq)
        w, _fval, flag, dinfo = daqp.solve(None, None, B, hi, lo, dual_start=self._dual_start(key),
                                           primal_tol=self.primal_tol, iter_limit=self.iter_limit)
        info.update(iterations=int(dinfo.get("iterations", -1)), exitflag=int(flag))
        self.last_info.update(info)
        if flag not in (1, 2):
            self._warm = None
            return None, {-1: "infeasible", -4: "max_iter"}.get(int(flag), "failed")
        self._warm = (key, np.asarray(dinfo["lam"]))
        dy, _ = lapack.dtrtrs(cq.L, np.asarray(w), lower=1, trans=1)                  # L^-T w
        return self._expand(cq, y0 + dy), "solved" if flag == 1 else "inaccurate"

    def _expand(self, cq: CondensedQP, y: np.ndarray) -> np.ndarray:
        x = cq.expand(y)
        self._last = (x, cq, y)
        return x

    def violations(self, qp: ContactQP, x: np.ndarray) -> dict[str, float]:
        """On the condensed problem's rows (A y) when ``x`` is this solver's last solution (same constraints)."""
        last = self._condensed_of(qp, x)
        return qp.violations(x) if last is None else last[1].violations(last[2])

    def max_violation(self, qp: ContactQP, x: np.ndarray) -> float:
        last = self._condensed_of(qp, x)
        return super().max_violation(qp, x) if last is None else last[1].max_violation(last[2])

    def _condensed_of(self, qp: ContactQP, x: np.ndarray):
        last = self._last
        return last if last is not None and last[0] is x and last[1].qp is qp else None


# --- quadprog (reference) ----------------------------------------------------------------------------------

@dataclass
class DenseReduction:
    """Dense QP  min 1/2 y^T H y + f^T y  s.t.  A[:n_eq] y = lo[:n_eq],  lo <= A y <= hi  (rest)."""

    H: np.ndarray
    f: np.ndarray
    A: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_eq: int
    keep: np.ndarray
    fixed: np.ndarray
    x_fixed: np.ndarray
    problem: QPProblem
    trivially_infeasible: bool = False

    def expand(self, y: np.ndarray) -> np.ndarray:
        x = np.zeros(self.problem.n)
        x[self.keep] = y
        x[self.fixed] = self.x_fixed
        return x


def reduce_dense(p: QPProblem) -> DenseReduction:
    """Drop variables fixed by lb == ub and rows without a finite bound (generic dense reduction)."""
    fixed_mask = np.isfinite(p.lb) & (p.lb == p.ub)
    fixed = np.flatnonzero(fixed_mask)
    keep = np.flatnonzero(~fixed_mask)
    x_fixed = p.lb[fixed]
    H = p.P[np.ix_(keep, keep)]
    f = p.g[keep] + p.P[np.ix_(keep, fixed)] @ x_fixed
    c_eq = p.b_eq - p.A_eq[:, fixed] @ x_fixed
    shift = p.G[:, fixed] @ x_fixed
    lo, hi = p.l - shift, p.u - shift
    Gk = p.G[:, keep]
    bounded = np.isfinite(lo) | np.isfinite(hi)
    nonzero = np.any(Gk != 0.0, axis=1)
    zero_rows = bounded & ~nonzero
    infeasible = bool(np.any((lo[zero_rows] > 1e-9) | (hi[zero_rows] < -1e-9)))
    rows = bounded & nonzero
    lbk, ubk = p.lb[keep], p.ub[keep]
    vb = np.isfinite(lbk) | np.isfinite(ubk)
    A = np.vstack([p.A_eq[:, keep], Gk[rows], np.eye(keep.size)[vb]])
    lo_all = np.concatenate([c_eq, lo[rows], lbk[vb]])
    hi_all = np.concatenate([c_eq, hi[rows], ubk[vb]])
    return DenseReduction(0.5 * (H + H.T), f, A, lo_all, hi_all, p.A_eq.shape[0], keep, fixed, x_fixed, p, infeasible)


class QuadprogSolver(QPSolver):
    """Dense Goldfarb-Idnani on the full problem (PIP's solver): the reference."""

    name = "quadprog"

    def __init__(self, **options):
        super().__init__(**options)
        import quadprog  # noqa: F401

    def _solve(self, qp):
        import quadprog

        red = reduce_dense(qp.to_dense())
        if red.trivially_infeasible:
            return None, "infeasible"
        A, lo, hi, ne = red.A, red.lo, red.hi, red.n_eq
        has_lo, has_hi = np.isfinite(lo[ne:]), np.isfinite(hi[ne:])
        Ai = A[ne:]
        C = np.vstack([A[:ne], Ai[has_lo], -Ai[has_hi]])
        b = np.concatenate([lo[:ne], lo[ne:][has_lo], -hi[ne:][has_hi]])
        try:
            sol = quadprog.solve_qp(red.H, -red.f, np.ascontiguousarray(C.T), b, ne)
        except ValueError as exc:
            msg = str(exc)
            self.last_info["error"] = msg
            return None, "infeasible" if "inconsistent" in msg else "failed"
        self.last_info["iterations"] = int(sol[3][0])
        return red.expand(sol[0]), "solved"


# --- OSQP ------------------------------------------------------------------------------------------------------

class OsqpSolver(QPSolver):
    """OSQP direct API, fixed pattern, warm start. Options: ``eps_abs``, ``eps_rel`` (1e-6), ``polish`` (True),
    ``max_iter`` (4000), ``rho`` (0.1), ``adaptive_rho`` (True).

    Rows of the OSQP matrix: [dynamics (nv); friction (nf per slot); velocity rows; lambda bounds (3 per slot)]."""

    name = "osqp"

    def __init__(self, eps_abs: float = 1e-6, eps_rel: float = 1e-6, polish: bool = True, max_iter: int = 4000,
                 rho: float = 0.1, adaptive_rho: bool = True, **options):
        super().__init__(**options)
        import osqp  # noqa: F401

        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, polishing=polish, max_iter=max_iter, rho=rho,
                             adaptive_rho=adaptive_rho, verbose=False, warm_starting=True)
        self._solver = None

    def reset(self) -> None:
        self._solver = None

    @staticmethod
    def _csc_order(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, indptr) of a bool mask's non-zeros in CSC (column-major, rows ascending) order."""
        cols, rows = np.nonzero(mask.T)
        indptr = np.concatenate([[0], np.cumsum(mask.sum(axis=0))])
        return rows, cols, indptr

    def _setup(self, qp: ContactQP) -> None:
        import osqp

        nv, ns, nf = qp.nv, qp.num_slots, qp.num_facets
        V = qp.variables
        n = V.size
        mv = qp.G.shape[0]
        r_dyn, r_fr = slice(0, nv), slice(nv, nv + nf * ns)
        r_vel = slice(r_fr.stop, r_fr.stop + mv)
        r_bnd = slice(r_vel.stop, r_vel.stop + 3 * ns)
        m = r_bnd.stop
        self._rows = (r_dyn, r_fr, r_vel, r_bnd)
        # structural patterns
        Pp = np.zeros((n, n), bool)
        Pp[V["ddq"], V["ddq"]] = qp.P_pattern if qp.P_pattern is not None else True
        Pp |= np.eye(n, dtype=bool)
        Pp = np.triu(Pp)
        Ap = np.zeros((m, n), bool)
        Ap[r_dyn, V["ddq"]] = qp.M_pattern if qp.M_pattern is not None else True
        jcp = qp.Jc_pattern if qp.Jc_pattern is not None else np.ones((ns, nv), bool)
        Ap[r_dyn, V["lambda"]] = np.repeat(jcp, 3, axis=0).T
        Ap[6:nv, V["tau"]] = np.eye(nv - 6, dtype=bool)
        Ap[0:6, V["tau_root"]] = np.eye(6, dtype=bool)
        Ap[r_fr, V["lambda"]] = np.kron(np.eye(ns), np.ones((nf, 3))) > 0
        Ap[r_vel, V["ddq"]] = qp.G_pattern if qp.G_pattern is not None else True
        Ap[r_bnd, V["lambda"]] = np.eye(3 * ns, dtype=bool)
        # dense scratch with the constant blocks
        self._C = np.zeros((m, n))
        self._C[6:nv, V["tau"]] = -np.eye(nv - 6)
        self._C[0:6, V["tau_root"]] = -np.eye(6)
        self._C[r_fr, V["lambda"]] = np.kron(np.eye(ns), qp.cone_A)
        self._C[r_bnd, V["lambda"]] = np.eye(3 * ns)
        self._Pd = np.zeros((n, n))
        pr, pc, pptr = self._csc_order(Pp)
        ar, ac, aptr = self._csc_order(Ap)
        self._P_flat = pr * n + pc
        self._A_flat = ar * n + ac
        self._lo = np.empty(m)
        self._hi = np.empty(m)
        self._lo[r_fr], self._hi[r_fr] = -_BIG, 0.0
        self._fill(qp)
        P0 = sp.csc_matrix((self._Pd.ravel()[self._P_flat], pr, pptr), shape=(n, n))
        A0 = sp.csc_matrix((self._C.ravel()[self._A_flat], ar, aptr), shape=(m, n))
        self._q = np.zeros(n)
        self._q[V["ddq"]] = qp.g_ddq
        self._solver = osqp.OSQP()
        self._solver.setup(P=P0, q=self._q, A=A0, l=self._lo, u=self._hi, **self.settings)
        self._key = (n, m)

    def _fill(self, qp: ContactQP) -> None:
        V, nv = qp.variables, qp.nv
        r_dyn, r_fr, r_vel, r_bnd = self._rows
        C, Pd = self._C, self._Pd
        C[r_dyn, V["ddq"]] = qp.M
        C[r_dyn, V["lambda"]] = -qp.Jc.reshape(-1, nv).T
        C[r_vel, V["ddq"]] = qp.G
        qp.write_hessian(Pd)
        self._lo[r_dyn] = self._hi[r_dyn] = -qp.h
        self._lo[r_vel] = np.maximum(qp.l, -_BIG)
        self._hi[r_vel] = np.minimum(qp.u, _BIG)
        act3 = np.repeat(qp.slot_active, 3)
        self._lo[r_bnd] = np.where(act3, -_BIG, 0.0)
        self._hi[r_bnd] = np.where(act3, _BIG, 0.0)

    def _solve(self, qp):
        n = qp.variables.size
        if self._solver is None or self._key[0] != n:
            self._setup(qp)
        else:
            self._fill(qp)
            self._q[qp.variables["ddq"]] = qp.g_ddq
            self._solver.update(q=self._q, l=self._lo, u=self._hi, Px=self._Pd.ravel()[self._P_flat],
                                Ax=self._C.ravel()[self._A_flat])
        res = self._solver.solve(raise_error=False)
        info = res.info
        st = str(info.status).lower()
        self.last_info.update(iterations=int(info.iter), status=str(info.status), solver_time=float(info.run_time))
        if st == "solved":
            return np.array(res.x), "solved"
        if "infeasible" in st:
            return None, "infeasible"
        if "inaccurate" in st:
            return np.array(res.x), "inaccurate"
        if "maximum iterations" in st:
            return None, "max_iter"
        return None, "failed"


# --- registry ------------------------------------------------------------------------------------------------

_REGISTRY: dict[str, Callable[..., QPSolver]] = {
    "daqp": DaqpSolver,
    "osqp": OsqpSolver,
    "quadprog": QuadprogSolver,
}


def register_solver(name: str, factory: Callable[..., QPSolver]) -> None:
    """Make ``factory(**options)`` available as solver ``name``."""
    _REGISTRY[name] = factory


def available_solvers() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def make_solver(name: str, **options) -> QPSolver:
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown QP solver {name!r}; available: {available_solvers()}") from None
    return factory(**options)
