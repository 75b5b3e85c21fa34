"""The physics step's compiled kernels (pip_physics.core.kernels / _kernels.c) against Pinocchio and plain numpy."""
import copy

import numpy as np
import pinocchio as pin
import pytest

from pip_physics.core import kernels
from pip_physics.core.benchmark import synthetic_reference
from pip_physics.core.optimizer import PhysicsOptimizer
from pip_physics.core.solvers import _BIG, condense, least_distance


@pytest.fixture(scope="module")
def opt():
    return PhysicsOptimizer()


@pytest.fixture(scope="module")
def state(opt):
    """A random configuration and velocity, and a Pinocchio Data with its placements, Jacobians and velocities."""
    rng = np.random.default_rng(11)
    q = pin.randomConfiguration(opt.model, -np.ones(opt.model.nq), np.ones(opt.model.nq))
    q[3:7] /= np.linalg.norm(q[3:7])
    v = rng.normal(scale=1.5, size=opt.nv)
    data = opt.model.createData()
    pin.forwardKinematics(opt.model, data, q, v)
    pin.computeJointJacobians(opt.model, data, q)
    return q, v, data


@pytest.fixture(scope="module")
def qps(opt):
    """QPs of a contact-rich synthetic reference (weight shifts, squats): both feet active in most."""
    R, vel, c = synthetic_reference(opt, 120, seed=3)
    opt.reset(R[0])
    out = []
    for k in range(1, 120):
        opt.step(R[k], vel[k], c[k])
        if k % 20 == 0:
            qp = copy.deepcopy(opt.qp)                          # the optimizer refills its QP every frame
            cq = condense(qp)
            out.append((qp, cq, cq.H.copy()))
    return out


def test_joint_frames_are_pinocchio_joint_placements(opt, state):
    q, v, data = state
    T = opt._terms(q, v)
    for j, jid in enumerate(opt.humanoid.joint_id):
        M = data.oMi[int(jid)]
        np.testing.assert_allclose(T["R"][j], M.rotation, atol=1e-12)
        np.testing.assert_allclose(T["pos"][j], M.translation, atol=1e-12)
        np.testing.assert_allclose(T["R_local"][j], data.liMi[int(jid)].rotation if j else M.rotation, atol=1e-12)


def test_point_jacobians_and_velocities_are_pinocchio_ones(opt, state):
    """Every tracked point (joint origins, sole corners and centres, toe bases): position, LOCAL_WORLD_ALIGNED
    Jacobian (the joint's, shifted to the point), velocity; body spatial velocities (WORLD)."""
    q, v, data = state
    T = opt._terms(q, v)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for k, (b, local) in enumerate(zip(opt.point_body, opt.point_local)):
        jid = int(opt.humanoid.joint_id[b])
        M = data.oMi[jid]
        p = M.translation + M.rotation @ local
        J = pin.getJointJacobian(opt.model, data, jid, lwa)
        r = p - M.translation
        Jp = J[:3] - np.cross(r, J[3:].T).T                     # v_p = v_o + w x r = v_o - r x w
        np.testing.assert_allclose(T["P"][k], p, atol=1e-12)
        np.testing.assert_allclose(T["Jp"][k], Jp, atol=1e-12)
        np.testing.assert_allclose(T["Vp"][k], Jp @ v, atol=1e-10)
    for j, jid in enumerate(opt.humanoid.joint_id):
        vel = pin.getVelocity(opt.model, data, int(jid), pin.ReferenceFrame.WORLD)
        np.testing.assert_allclose(T["Vb"][j], np.concatenate([vel.linear, vel.angular]), atol=1e-10)


def test_kernels_refuse_bad_arrays(opt, state):
    q, v, data = state
    pin.computeJointJacobiansTimeVariation(opt.model, opt.data, q, v)
    Jt = opt.data.J.T
    idx = opt.humanoid.ang_v_index
    kernels.joint_frames(Jt, idx)                                 # the good call
    with pytest.raises(TypeError, match="C-contiguous"):
        kernels.joint_frames(opt.data.J, idx)                     # Fortran-ordered (6, nv)
    with pytest.raises(ValueError, match="int64"):
        kernels.joint_frames(Jt, idx.astype(np.float64))
    with pytest.raises(IndexError, match="outside"):
        kernels.joint_frames(Jt, idx + opt.nv)
    with pytest.raises(IndexError, match="outside"):
        kernels.joint_frames(Jt[:10], idx)                        # too few DoFs for the indices
    with pytest.raises(ValueError, match=r"\(nv, 6\)"):
        kernels.joint_frames(np.zeros((opt.nv, 5)), idx)          # not 6 rows of J
    args = [Jt, opt.data.dJ.T, v, opt.body_mask, *kernels.joint_frames(Jt, idx), opt._parents, opt.point_body,
            opt.point_local, opt.pd_joints]
    kernels.point_terms(*args)
    bad = list(args)
    bad[3] = opt.body_mask[:, :-1].copy()                         # mask of the wrong width
    with pytest.raises(ValueError, match="body_mask"):
        kernels.point_terms(*bad)
    bad = list(args)
    bad[7] = opt.point_body + 24                                  # a point on a body that does not exist
    with pytest.raises(IndexError, match="point_body"):
        kernels.point_terms(*bad)


def test_condensed_hessian_is_the_eliminated_torque_cost(qps):
    """H, f from the kernel == the numpy formula of the module docstring: E = sqrt(W) [M, -Jc_a^T],
    H = E^T E + blockdiag(task_A^T task_A + diag(ddq_diag), diag(w_lambda)), f = E^T sqrt(W) h + [g_ddq; 0]."""
    for qp, cq, H in qps:
        nv, act = qp.nv, cq.active
        assert act.size > 0 and qp.task_A.shape[0] > 0
        sw = np.sqrt(np.concatenate([qp.w_root, qp.w_tau]))
        E = sw[:, None] * np.hstack([qp.M, -qp.Jc[act].reshape(-1, nv).T])
        H_ref = E.T @ E
        H_ref[:nv, :nv] += qp.task_A.T @ qp.task_A + np.diag(qp.ddq_diag)
        H_ref[nv:, nv:] += np.diag(qp.w_lambda[act].repeat(3))
        f_ref = E.T @ (sw * qp.h)
        f_ref[:nv] += qp.ddq_linear - qp.task_A.T @ qp.task_b
        scale = np.abs(H_ref).max()
        assert np.abs(H - H_ref).max() < 1e-12 * scale and np.array_equal(H, H.T)
        assert np.abs(cq.f - f_ref).max() < 1e-12 * max(1.0, np.abs(f_ref).max())


def test_least_distance_form_equals_the_dense_algebra(qps):
    """L L^T = H, y0 = -H^-1 f, B = A L^-T (formed by blocks: velocity rows against the whole factor, friction
    rows against the lambda block), bounds shifted by A y0 and clipped to DAQP's infinity."""
    for qp, cq, H in qps:
        y0, B, lo, hi, feasible = least_distance(cq)
        assert cq.H is None and not feasible
        L = np.tril(cq.L)
        assert cq.A.shape[0] > cq.rows.size                       # both row blocks present
        assert np.abs(L @ L.T - H).max() < 1e-10 * np.abs(H).max()
        np.testing.assert_allclose(y0, -np.linalg.solve(H, cq.f), rtol=1e-8, atol=1e-10)
        dense = np.linalg.solve(L, cq.A.T).T
        assert np.abs(B - dense).max() < 1e-9 * max(1.0, np.abs(dense).max())
        Ay0 = cq.A @ y0
        np.testing.assert_allclose(lo, np.maximum(cq.lo - Ay0, -_BIG), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(hi, np.minimum(cq.hi - Ay0, _BIG), rtol=1e-12, atol=1e-9)


def test_least_distance_flags_an_unconstrained_optimum_and_refuses_an_indefinite_hessian(qps):
    qp, _, _ = qps[0]
    cq = condense(qp)
    H0, f0 = cq.H.copy(), cq.f.copy()
    y = -np.linalg.solve(H0, f0)
    Ay = cq.A @ y
    cq.lo, cq.hi = Ay - 1.0, Ay + 1.0                             # every row satisfied at the optimum
    y0, _, _, _, feasible = least_distance(cq, tol=1e-9)
    assert feasible
    np.testing.assert_allclose(y0, y, rtol=1e-8, atol=1e-10)
    cq = condense(qp)
    cq.H[0, 0] = -1.0
    with pytest.raises(np.linalg.LinAlgError, match="positive definite"):
        least_distance(cq)
