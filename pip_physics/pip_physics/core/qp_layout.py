"""Named blocks of the physics QP: variables and constraint rows by NAME, never by hand-computed offsets.

The physics QP (optimizer.py; docs/physics.md#the-qp) over x = [ddq (nv) | lambda (3 * slots) | tau (nv - 6) |
tau_root (6)]:

    minimise   1/2 |task_A ddq - task_b|^2 + 1/2 ddq^T diag(ddq_diag) ddq + ddq_linear^T ddq
               + 1/2 sum_c w_lambda_c |lambda_c|^2 + 1/2 tau^T diag(w_tau) tau + 1/2 tau_root^T diag(w_root) tau_root
    subject to M ddq + h = S^T tau + [tau_root; 0] + sum_c Jc_c^T lambda_c      (eq rows "dynamics", nv)
               cone_A lambda_c <= 0                  for active slots c          (rows "friction", nf per slot)
               lambda_c = 0                          for inactive slots c        (variable bounds)
               l <= G ddq <= u                                                   (rows "foot_velocity",
                                                                                  "contact_velocity")

The ddq cost is kept in least-squares form (task rows, pre-scaled by the square roots of their weights, TSID's
tasks): the condensed DAQP form stacks them under sqrt(W) M and forms its ddq Hessian block in one product;
``P_ddq`` = task_A^T task_A + diag(ddq_diag) and ``g_ddq`` = ddq_linear - task_A^T task_b give the usual form
(the constant 1/2 |task_b|^2 is dropped).

:class:`ContactQP` holds exactly these BLOCKS with fixed shapes (contact slots are reserved up front, so sparse
solvers keep one sparsity pattern); solvers build their own form from them (condensed dense for DAQP, fixed
sparse pattern for OSQP). :meth:`ContactQP.to_dense` gives the generic dense :class:`QPProblem` (quadprog, tests).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

__all__ = ["BlockLayout", "QPProblem", "ContactQP"]


class BlockLayout:
    """Ordered named blocks mapped to contiguous slices (BLF's VariablesHandler idea).

    >>> lay = BlockLayout([("ddq", 75), ("lambda", 66)])
    >>> lay["lambda"]
    slice(75, 141, None)
    """

    def __init__(self, blocks: Sequence[tuple[str, int]]):
        self._slices: dict[str, slice] = {}
        off = 0
        for name, size in blocks:
            if name in self._slices:
                raise ValueError(f"duplicate block name {name!r}")
            if int(size) != size or size < 0:
                raise ValueError(f"block {name!r} has invalid size {size}")
            self._slices[name] = slice(off, off + int(size))
            off += int(size)
        self.size = off

    def __getitem__(self, name: str) -> slice:
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f"no block {name!r}; blocks are {list(self._slices)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._slices

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._slices)

    def offset(self, name: str) -> int:
        return self[name].start

    def block_size(self, name: str) -> int:
        s = self[name]
        return s.stop - s.start

    def indices(self, name: str) -> np.ndarray:
        s = self[name]
        return np.arange(s.start, s.stop)

    def split(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Views of ``x`` per block name."""
        if x.shape[0] != self.size:
            raise ValueError(f"vector of size {x.shape[0]} does not match layout size {self.size}")
        return {n: x[s] for n, s in self._slices.items()}

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}[{s.start}:{s.stop}]" for n, s in self._slices.items())
        return f"BlockLayout({inner})"


@dataclass
class QPProblem:
    """Generic dense QP: min 1/2 x^T P x + g^T x s.t. A_eq x = b_eq, l <= G x <= u, lb <= x <= ub.

    ``slack_of_eq_row[i]`` (optional) is the column of a free variable that enters equality row i with
    coefficient -1 and appears nowhere else; dense solvers may eliminate it exactly (condensing).
    """

    variables: BlockLayout
    eq_rows: BlockLayout
    ineq_rows: BlockLayout
    P: np.ndarray
    g: np.ndarray
    A_eq: np.ndarray
    b_eq: np.ndarray
    G: np.ndarray
    l: np.ndarray
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    slack_of_eq_row: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.variables.size

    def objective(self, x: np.ndarray) -> float:
        return float(0.5 * x @ self.P @ x + self.g @ x)

    def equality_residual(self, x: np.ndarray) -> float:
        if self.A_eq.shape[0] == 0:
            return 0.0
        return float(np.max(np.abs(self.A_eq @ x - self.b_eq)))

    def inequality_violation(self, x: np.ndarray) -> dict[str, float]:
        """Largest violation per inequality row block and of the variable bounds (0 when satisfied)."""
        out: dict[str, float] = {}
        gx = self.G @ x
        viol = np.maximum(np.maximum(self.l - gx, gx - self.u), 0.0)
        for name in self.ineq_rows.names:
            s = self.ineq_rows[name]
            out[name] = float(viol[s].max()) if s.stop > s.start else 0.0
        vb = np.maximum(np.maximum(self.lb - x, x - self.ub), 0.0)
        out["bounds"] = float(vb.max()) if vb.size else 0.0
        return out


@dataclass
class ContactQP:
    """The physics QP as named blocks (see the module docstring). Shapes are fixed at construction; the builder
    refills the arrays in place every frame. Forces are world-frame (N), Jc rows are LOCAL_WORLD_ALIGNED point
    Jacobians, G rows are next-step velocity rows (dt * J, m/s per unit ddq)."""

    nv: int
    num_slots: int
    cone_A: np.ndarray                       # (nf, 3) friction pyramid, A f <= 0
    velocity_rows: BlockLayout               # rows of G
    task_A: np.ndarray = field(init=False)    # (k, nv) weighted task rows on ddq
    task_b: np.ndarray = field(init=False)    # (k,)
    ddq_diag: np.ndarray = field(init=False)  # (nv,) diagonal ddq cost
    ddq_linear: np.ndarray = field(init=False)  # (nv,) linear ddq cost
    w_lambda: np.ndarray = field(init=False)  # (slots,) isotropic weight per slot
    w_tau: np.ndarray = field(init=False)     # (nv - 6,)
    w_root: np.ndarray = field(init=False)    # (6,)
    M: np.ndarray = field(init=False)
    h: np.ndarray = field(init=False)
    Jc: np.ndarray = field(init=False)        # (slots, 3, nv)
    G: np.ndarray = field(init=False)
    l: np.ndarray = field(init=False)
    u: np.ndarray = field(init=False)
    slot_active: np.ndarray = field(init=False)
    # structural non-zeros (bool) for fixed-pattern sparse solvers
    P_pattern: np.ndarray | None = None       # (nv, nv) of P_ddq
    M_pattern: np.ndarray | None = None       # (nv, nv)
    Jc_pattern: np.ndarray | None = None      # (slots, nv): columns each slot's Jacobian may use
    G_pattern: np.ndarray | None = None       # (rows, nv)

    def __post_init__(self) -> None:
        nv, ns, mv = self.nv, self.num_slots, self.velocity_rows.size
        self.variables = BlockLayout([("ddq", nv), ("lambda", 3 * ns), ("tau", nv - 6), ("tau_root", 6)])
        self.task_A = np.zeros((0, nv))
        self.task_b = np.zeros(0)
        self.ddq_diag = np.zeros(nv)
        self.ddq_linear = np.zeros(nv)
        self.w_lambda = np.ones(ns)
        self.w_tau = np.ones(nv - 6)
        self.w_root = np.ones(6)
        self.M = np.eye(nv)
        self.h = np.zeros(nv)
        self.Jc = np.zeros((ns, 3, nv))
        self.G = np.zeros((mv, nv))
        self.l = np.full(mv, -np.inf)
        self.u = np.full(mv, np.inf)
        self.slot_active = np.zeros(ns, dtype=bool)

    @property
    def n(self) -> int:
        return self.variables.size

    @property
    def P_ddq(self) -> np.ndarray:
        """Hessian (nv, nv) of the ddq cost."""
        P = self.task_A.T @ self.task_A
        P[np.diag_indices(self.nv)] += self.ddq_diag
        return P

    @property
    def g_ddq(self) -> np.ndarray:
        """Linear term (nv,) of the ddq cost."""
        return self.ddq_linear - self.task_A.T @ self.task_b

    @property
    def num_facets(self) -> int:
        return self.cone_A.shape[0]

    # --- checks ---------------------------------------------------------------------------------------

    def dynamics_residual(self, x: np.ndarray) -> np.ndarray:
        """M ddq + h - S^T tau - [tau_root; 0] - Jc^T lambda (nv,), N or N*m."""
        V = self.variables
        ddq, lam = x[V["ddq"]], x[V["lambda"]]
        r = self.M @ ddq + self.h - self.Jc.reshape(-1, self.nv).T @ lam
        r[:6] -= x[V["tau_root"]]
        r[6:] -= x[V["tau"]]
        return r

    def violations(self, x: np.ndarray) -> dict[str, float]:
        """Largest violation: 'dynamics' (|residual|), 'friction' (N), each velocity row block (m/s), 'bounds'
        (|lambda| of inactive slots, N)."""
        V = self.variables
        lam = x[V["lambda"]].reshape(self.num_slots, 3)
        out = {"dynamics": float(np.abs(self.dynamics_residual(x)).max())}
        act = self.slot_active
        out["friction"] = float(max(0.0, (lam[act] @ self.cone_A.T).max())) if act.any() else 0.0
        gx = self.G @ x[V["ddq"]]
        viol = np.maximum(np.maximum(self.l - gx, gx - self.u), 0.0)
        for name in self.velocity_rows.names:
            s = self.velocity_rows[name]
            out[name] = float(viol[s].max()) if s.stop > s.start else 0.0
        out["bounds"] = float(np.abs(lam[~act]).max()) if (~act).any() else 0.0
        return out

    def objective(self, x: np.ndarray) -> float:
        V = self.variables
        ddq, lam = x[V["ddq"]], x[V["lambda"]].reshape(self.num_slots, 3)
        return float(0.5 * ddq @ self.P_ddq @ ddq + self.g_ddq @ ddq
                     + 0.5 * (self.w_lambda * (lam * lam).sum(1)).sum()
                     + 0.5 * (self.w_tau * x[V["tau"]] ** 2).sum() + 0.5 * (self.w_root * x[V["tau_root"]] ** 2).sum())

    # --- generic dense form ------------------------------------------------------------------------------

    def write_hessian(self, P: np.ndarray) -> None:
        """Write the cost's block-diagonal Hessian (ddq block, lambda, tau, tau_root weights) into ``P`` in place."""
        V = self.variables
        P[V["ddq"], V["ddq"]] = self.P_ddq
        li = V.indices("lambda")
        P[li, li] = np.repeat(self.w_lambda, 3)
        ti, ri = V.indices("tau"), V.indices("tau_root")
        P[ti, ti] = self.w_tau
        P[ri, ri] = self.w_root

    def to_dense(self) -> QPProblem:
        """The same QP as a generic dense :class:`QPProblem` (all slots; inactive ones fixed by bounds)."""
        nv, ns, nf = self.nv, self.num_slots, self.num_facets
        V = self.variables
        eq_rows = BlockLayout([("dynamics", nv)])
        ineq = BlockLayout([("friction", nf * ns)] + [(n, self.velocity_rows.block_size(n))
                                                       for n in self.velocity_rows.names])
        n = V.size
        P = np.zeros((n, n))
        self.write_hessian(P)
        g = np.zeros(n)
        g[V["ddq"]] = self.g_ddq
        A_eq = np.zeros((nv, n))
        A_eq[:, V["ddq"]] = self.M
        A_eq[:, V["lambda"]] = -self.Jc.reshape(-1, nv).T
        A_eq[6:, V["tau"]] = -np.eye(nv - 6)
        A_eq[:6, V["tau_root"]] = -np.eye(6)
        G = np.zeros((ineq.size, n))
        G[ineq["friction"], V["lambda"]] = np.kron(np.eye(ns), self.cone_A)
        l = np.full(ineq.size, -np.inf)
        u = np.full(ineq.size, np.inf)
        u[ineq["friction"]] = 0.0
        for name in self.velocity_rows.names:
            G[ineq[name], V["ddq"]] = self.G[self.velocity_rows[name]]
            l[ineq[name]] = self.l[self.velocity_rows[name]]
            u[ineq[name]] = self.u[self.velocity_rows[name]]
        act3 = np.repeat(self.slot_active, 3)
        lb = np.full(n, -np.inf)
        ub = np.full(n, np.inf)
        lb[V["lambda"]] = np.where(act3, -np.inf, 0.0)
        ub[V["lambda"]] = np.where(act3, np.inf, 0.0)
        slack = np.concatenate([V.indices("tau_root"), V.indices("tau")])
        return QPProblem(V, eq_rows, ineq, P, g, A_eq, -self.h.copy(), G, l, u, lb, ub, slack)
