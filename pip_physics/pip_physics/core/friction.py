"""Linearised Coulomb friction cones (standalone math, no model or solver knowledge).

A contact force f (N, world frame) at a point with unit normal n satisfies Coulomb friction when
``||f - (f.n) n|| <= mu (f.n)``. The cone is replaced by a pyramid of ``num_facets`` planes through the origin,
returned as ``A f <= 0`` (``A`` is (num_facets, 3), the right-hand side is zero):

    (cos(phi_k) t1 + sin(phi_k) t2) . f - mu_eff n . f <= 0,   phi_k = 2 pi k / num_facets + facet_offset

with (t1, t2, n) a right-handed contact frame. ``inner=True`` (DEFAULT) gives the INSCRIBED pyramid
(mu_eff = mu cos(pi / num_facets)): every force it accepts satisfies the true cone, so the optimiser never uses
friction the real contact lacks. ``inner=False`` gives the circumscribed (outer) pyramid (mu_eff = mu), which also
accepts some forces outside the cone. With 4 facets, mu = 0.6 and the inner flag this is exactly PIP's cone
(|f_x|, |f_y| <= mu/sqrt(2) f_z, docs/physics.md#friction-cone-linearisation; PIP is y-up) written for our z-up
normal. For ``num_facets >= 3`` the rows imply ``n . f >= 0`` (unilateral contact). Optional bounds on the normal
force are separate rows (``normal_force_rows``). Parameters:

===============  ==========  ====================================================
parameter        default     meaning
===============  ==========  ====================================================
mu               0.6         Coulomb coefficient (PIP's value)
num_facets       4           pyramid facets (>= 3)
inner            True        inscribed (True) or circumscribed (False) pyramid
normal           (0, 0, 1)   contact normal (REP 103 floor: +z)
facet_offset     0.0         rotation of the facet normals about n (rad)
===============  ==========  ====================================================
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FrictionConeConfig", "LinearizedFrictionCone", "contact_frame", "normal_force_rows", "in_true_cone"]


@dataclass(frozen=True)
class FrictionConeConfig:
    mu: float = 0.6
    num_facets: int = 4
    inner: bool = True
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    facet_offset: float = 0.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.mu) or self.mu <= 0.0:
            raise ValueError(f"mu must be > 0, got {self.mu}")
        if int(self.num_facets) != self.num_facets or self.num_facets < 3:
            raise ValueError(f"num_facets must be an integer >= 3, got {self.num_facets}")
        n = np.asarray(self.normal, dtype=float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise ValueError(f"normal must be a finite non-zero 3-vector, got {self.normal}")


def contact_frame(normal) -> np.ndarray:
    """Right-handed frame [t1, t2, n] (columns) for a contact normal; t1 is x projected on the tangent plane,
    falling back to y when the normal is (nearly) parallel to x."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = ref - np.dot(ref, n) * n
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    return np.column_stack([t1, t2, n])


@dataclass(frozen=True)
class LinearizedFrictionCone:
    """Pyramid ``A f <= 0`` for one contact point; see the module docstring."""

    config: FrictionConeConfig = field(default_factory=FrictionConeConfig)

    @property
    def mu_effective(self) -> float:
        c = self.config
        return c.mu * np.cos(np.pi / c.num_facets) if c.inner else c.mu

    @property
    def A(self) -> np.ndarray:
        """Facet matrix (num_facets, 3) in the world frame."""
        c = self.config
        frame = contact_frame(c.normal)
        phi = 2.0 * np.pi * np.arange(c.num_facets) / c.num_facets + c.facet_offset
        tang = np.cos(phi)[:, None] * frame[:, 0] + np.sin(phi)[:, None] * frame[:, 1]
        return tang - self.mu_effective * frame[:, 2]

    @property
    def num_rows(self) -> int:
        return self.config.num_facets

    def contains(self, force, tol: float = 1e-9) -> bool | np.ndarray:
        """True where force(s) (..., 3) satisfy all facets (A f <= tol)."""
        f = np.asarray(force, dtype=float)
        return np.all(f @ self.A.T <= tol, axis=-1)

    def block(self, num_points: int) -> np.ndarray:
        """Block-diagonal facet matrix (num_points * num_facets, 3 * num_points) for stacked point forces."""
        return np.kron(np.eye(num_points), self.A)


def in_true_cone(force, mu: float, normal=(0.0, 0.0, 1.0), tol: float = 1e-9):
    """Exact Coulomb test ``||f_t|| <= mu f_n`` (reference for tests)."""
    f = np.asarray(force, dtype=float)
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    fn = f @ n
    ft = f - fn[..., None] * n
    return np.linalg.norm(ft, axis=-1) <= mu * fn + tol


def normal_force_rows(normal=(0.0, 0.0, 1.0), f_min: float = 0.0, f_max: float = np.inf):
    """Row ``n^T`` (1, 3) with bounds (f_min, f_max) on the normal force (optional extra constraint)."""
    n = np.asarray(normal, dtype=float)
    return (n / np.linalg.norm(n))[None, :], float(f_min), float(f_max)
