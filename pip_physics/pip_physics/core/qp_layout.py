"""Named blocks of the physics QP: variables and constraint rows by NAME, never by hand-computed offsets.

The physics QP (PIP_REFERENCE.md §3.7, our variant in optimizer.py) is

    minimise    1/2 x^T P x + g^T x
    subject to  A_eq x = b_eq                 (rows: layout ``eq_rows``)
                l <= G x <= u                 (rows: layout ``ineq_rows``)
                lb <= x <= ub                 (variables: layout ``variables``)

with x = [ddq (nv) | lambda (3 * contact slots) | tau (nv - 6) | tau_root (6)]. Every array has a FIXED shape
for a given model (contact slots are reserved up front; inactive ones are fixed to zero by lb = ub = 0 and their
rows get infinite bounds), so sparse solvers keep one sparsity pattern and can be warm-started.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

__all__ = ["BlockLayout", "QPProblem"]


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
    """Dense, fixed-shape QP data (see module docstring). Arrays are owned by the builder and refilled in place.

    ``slack_of_eq_row[i]`` is the column of the free variable that enters equality row i with coefficient -1
    and appears nowhere else (tau / tau_root); it lets dense solvers eliminate those blocks exactly (condense).
    ``P_pattern`` / ``A_pattern`` are the structural non-zeros (bool masks) of P (upper triangle) and of the
    stacked constraint matrix [A_eq; G; I]; sparse solvers build their fixed pattern from them.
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
    P_pattern: np.ndarray | None = None
    A_pattern: np.ndarray | None = None
    x_scale: float = 1.0
    meta: dict = field(default_factory=dict)

    @classmethod
    def allocate(cls, variables: BlockLayout, eq_rows: BlockLayout, ineq_rows: BlockLayout) -> "QPProblem":
        n, me, mi = variables.size, eq_rows.size, ineq_rows.size
        return cls(variables, eq_rows, ineq_rows, P=np.zeros((n, n)), g=np.zeros(n), A_eq=np.zeros((me, n)),
                   b_eq=np.zeros(me), G=np.zeros((mi, n)), l=np.full(mi, -np.inf), u=np.full(mi, np.inf),
                   lb=np.full(n, -np.inf), ub=np.full(n, np.inf))

    @property
    def n(self) -> int:
        return self.variables.size

    def objective(self, x: np.ndarray) -> float:
        return float(0.5 * x @ self.P @ x + self.g @ x)

    def equality_residual(self, x: np.ndarray) -> float:
        """max |A_eq x - b_eq| (units of the rows: N or N*m for the equation of motion)."""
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

    def stacked_constraints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """[A_eq; G; I] with bounds [b_eq; l; lb] and [b_eq; u; ub] (the OSQP form l <= C x <= u)."""
        C = np.vstack([self.A_eq, self.G, np.eye(self.n)])
        lo = np.concatenate([self.b_eq, self.l, self.lb])
        hi = np.concatenate([self.b_eq, self.u, self.ub])
        return C, lo, hi


def union_pattern(masks: Iterable[np.ndarray]) -> np.ndarray:
    out = None
    for m in masks:
        out = m.copy() if out is None else (out | m)
    return out
