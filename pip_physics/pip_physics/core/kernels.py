"""The physics step's compiled fixed-size kernels (``_kernels.c``, built in place by ``make setup``).

Each takes the arrays it reads, allocates its outputs (fresh arrays, never shared between calls) and fills them in
one C call; the arithmetic is plain loops over the DoFs, compared with numpy in test/pip_physics/test_kernels.py.
Frames and units: Pinocchio WORLD frame (REP 103, z up), metres, seconds.

Code paths per CPU. The loops have ONE path: portable C compiled for baseline x86-64 (``-O3``, no ``-march``, no
SIMD dispatch of their own), so there is no lower path to force and "the plain-C path" is the only one. What does
depend on the CPU is scipy's OpenBLAS, called by :func:`condensed_hessian` (dsyrk, dgemm, dgemv) and
:func:`least_distance` (dpotrf, dpotrs, dgemv, dtrsm): it picks its kernel per CPU when it loads and honours
``OPENBLAS_CORETYPE`` (e.g. ``Haswell`` for an AVX2 kernel, ``Prescott`` for SSE3) to run another CPU's kernel.
Results that feed a solver do not depend on that choice in their structure: H is exactly symmetric by
construction (lower triangle computed, upper copied) and dpotrf reads only that triangle; their values differ
between kernels by summation order only (~1e-16 relative), which the tests allow for.
"""
from __future__ import annotations

import numpy as np

try:
    from . import _kernels
except ImportError as exc:  # pragma: no cover - a build problem, reported with its remedy
    raise ImportError("pip_physics.core._kernels is not built: run `make setup` (or `pip install -e pip_physics` "
                      "with a C compiler and the Python headers)") from exc

__all__ = ["joint_frames", "point_terms", "rotation_log", "rotation_check", "foot_rows", "joint_state",
           "condensed_hessian", "least_distance"]


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def joint_frames(Jt: np.ndarray, ang_v_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (nb, 3, 3) and origins (nb, 3) of spherical / free-flyer joint frames from the transposed
    WORLD joint Jacobian ``Jt`` (nv, 6) (``data.J.T``): joint j's angular columns ``ang_v_index[j]`` are
    [p x R; R], so R is read off directly and p from [p]x = J_lin R^T."""
    nb = ang_v_index.shape[0]
    R = np.empty((nb, 3, 3))
    pos = np.empty((nb, 3))
    _kernels.joint_frames(Jt, ang_v_index, R, pos)
    return R, pos


def point_terms(Jt: np.ndarray, dJt: np.ndarray, v: np.ndarray, body_mask: np.ndarray, R: np.ndarray,
                pos: np.ndarray, parents: np.ndarray, point_body: np.ndarray, point_local: np.ndarray,
                pd_joints: np.ndarray) -> tuple[np.ndarray, ...]:
    """The kinematic terms at (q, v, ddq = 0) (see ``_kernels.point_terms.__doc__`` for every array).

    ``Jt``, ``dJt`` (nv, 6): ``data.J.T``, ``data.dJ.T`` after ``computeJointJacobiansTimeVariation``; ``body_mask``
    (nb, nv) 1.0 on each body's support; ``R``, ``pos`` the joint frames; ``parents`` (nb - 1,) of bodies 1..;
    ``point_body`` (k,), ``point_local`` (k, 3) the tracked points (points 0..nb-1 are the joint origins);
    ``pd_joints`` (n,). Returns ``R_local`` (nb, 3, 3), ``P`` (k, 3), ``Jp`` (k, 3, nv) point Jacobians
    (LOCAL_WORLD_ALIGNED), ``Vp`` (k, 3) point velocities, ``Vb`` (nb, 6) body spatial velocities [v_O; w] and
    ``Ap`` (n, 3) classical accelerations of the ``pd_joints`` origins at ddq = 0."""
    nb, k, nv = R.shape[0], point_body.shape[0], v.shape[0]
    R_local, P, Jp = np.empty((nb, 3, 3)), np.empty((k, 3)), np.empty((k, 3, nv))
    Vp, Vb, Ap = np.empty((k, 3)), np.empty((nb, 6)), np.empty((pd_joints.shape[0], 3))
    _kernels.point_terms(Jt, dJt, v, body_mask, R, pos, parents, point_body, point_local, pd_joints,
                         R_local, P, Jp, Vp, Vb, Ap)
    return R_local, P, Jp, Vp, Vb, Ap


def rotation_log(R: np.ndarray, R_ref: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray, int]:
    """log(R^T R_ref) (k, 3) of (k, 3, 3) pairs in closed form, the angles theta (k,) (rad) and how many rows have
    theta > ``near`` (where the closed form loses accuracy: the caller recomputes them)."""
    R, R_ref = _f64(R), _f64(R_ref)
    k = R.shape[0]
    out, theta = np.empty((k, 3)), np.empty(k)
    count = _kernels.rotation_log(R, R_ref, float(near), out, theta)
    return out, theta, count


def rotation_check(R: np.ndarray) -> tuple[float, float]:
    """(max |R^T R - I|, min det R) over (k, 3, 3) matrices; (inf, nan) if an entry is not finite."""
    return _kernels.rotation_check(_f64(R))


def foot_rows(Jp, Vp, Vb, Jang_z, ankle_mask, R, R_ref, leg_chain, ankles, corners, anchors, prob, corner_z,
              heel_minus_toe, params, G, G_spare) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 12 foot velocity rows of the physics QP (see ``_kernels.foot_rows.__doc__`` for every argument):
    writes dt * J of each row into ``G`` (12, nv) (C-contiguous, e.g. the first rows of ``ContactQP.G``) and
    returns the raw bounds ``lo``, ``hi`` and the rows' current velocities ``cur`` (12,): the QP rows are
    lo - cur <= G ddq <= hi - cur. The row of each foot's fourth (unbounded) sole corner goes to ``G_spare``
    (2, nv); ``spare`` (2, 4), returned last, holds its [lo, hi, cur, corner index]."""
    lo, hi, cur, spare = np.empty(12), np.empty(12), np.empty(12), np.empty((2, 4))
    _kernels.foot_rows(Jp, Vp, Vb, _f64(Jang_z), ankle_mask, R, _f64(R_ref), leg_chain, ankles, corners, anchors,
                       _f64(prob), _f64(corner_z), heel_minus_toe, params, G, lo, hi, cur, G_spare, spare)
    return lo, hi, cur, spare


def joint_state(local_rot, angular_velocity, joint_torque, joints: np.ndarray, axes: np.ndarray, damping: float,
                min_det: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spherical joints ``joints`` (m,) as three intrinsic revolutes about ``axes`` (m, 3) (0 = x, 1 = y, 2 = z):
    Euler angles, joint rates and efforts (m, 3) each (see ``_kernels.joint_state.__doc__``) from the local
    rotations (nb, 3, 3), child-frame angular velocities and joint-frame torques (nb, 3)."""
    m = joints.shape[0]
    pos, vel, eff = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    _kernels.joint_state(_f64(local_rot), _f64(angular_velocity), _f64(joint_torque), joints, axes, float(damping),
                         float(min_det), pos, vel, eff)
    return pos, vel, eff


def condensed_hessian(M, h, sw, task_A, task_b, ddq_diag, ddq_linear, Jc, w_lambda) -> tuple[np.ndarray, np.ndarray]:
    """H (ny, ny) and f (ny,) of the condensed physics QP in y = [ddq (nv); lambda (n3)], ny = nv + n3
    (``solvers.condense``): with Y = diag(sw) M, Z = [Y; task_A], E = Jc diag(sw),
    H = [[Z^T Z + diag(ddq_diag), -(E Y)^T], [-E Y, E E^T + diag(w_lambda)]] (both triangles) and
    f = [Y^T (sw h) + ddq_linear - task_A^T task_b; -E (sw h)]. ``M`` (nv, nv) symmetric, ``sw`` (nv,) the square
    roots of the eliminated torques' weights, ``task_A`` (kt, nv), ``Jc`` (n3, nv) active contact rows."""
    Jc, w_lambda = _f64(Jc), _f64(w_lambda)
    ny = h.shape[0] + w_lambda.shape[0]
    H, f = np.empty((ny, ny)), np.empty(ny)
    _kernels.condensed_hessian(_f64(M), _f64(h), _f64(sw), _f64(task_A), _f64(task_b), _f64(ddq_diag),
                               _f64(ddq_linear), Jc, w_lambda, H, f)
    return H, f


def least_distance(H: np.ndarray, f: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray, nv: int, mg: int,
                   tol: float, big: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Least-distance form of min 1/2 y^T H y + f^T y s.t. lo <= A y <= hi: factorises ``H`` (C-contiguous float64,
    symmetric positive definite) IN PLACE (afterwards ``H.T`` holds L, H = L L^T, in its lower triangle) and
    returns y0 = -H^-1 f, B = A L^-T, lo - A y0 and hi - A y0 (clipped to +-``big``) and ``feasible``: y0 satisfies
    every row within ``tol`` (B is then left unwritten). Rows ``mg``.. of A must be zero in the first ``nv``
    columns. Raises numpy.linalg.LinAlgError if H is not positive definite."""
    ny, m = f.shape[0], A.shape[0]
    y0, B, lo_s, hi_s = np.empty(ny), np.empty((m, ny)), np.empty(m), np.empty(m)
    info, feasible = _kernels.least_distance(H, _f64(f), _f64(A), _f64(lo), _f64(hi), int(nv), int(mg),
                                             float(tol), float(big), y0, B, lo_s, hi_s)
    if info != 0:
        raise np.linalg.LinAlgError(f"Hessian not positive definite (dpotrf info {info})")
    return y0, B, lo_s, hi_s, feasible
