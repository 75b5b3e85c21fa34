"""The physics step's compiled kernels (pip_physics.core.kernels / _kernels.c) against Pinocchio and plain numpy."""
import math

import numpy as np
import pinocchio as pin
import pytest

from pip_physics.core import kernels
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
    standing, moving = qps
    for qp in [standing] + moving:
        cq = condense(qp)
        H = cq.H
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
        # BLAS (whatever kernel OpenBLAS picks for this CPU) against numpy: the same float64 sums of <= 135 terms
        # in other orders, |error| <= n eps sum|terms| ~ 3e-14 relative at worst, ~1e-15 typically: 1e-12 holds
        # on any kernel and is 1e4 below a wrong term. Symmetry is exact: the kernel copies one triangle.
        assert np.abs(H - H_ref).max() < 1e-12 * scale and np.array_equal(H, H.T)
        assert np.abs(cq.f - f_ref).max() < 1e-12 * max(1.0, np.abs(f_ref).max())


def test_condensed_hessian_is_exactly_symmetric_by_construction():
    """Random, ill-scaled inputs of awkward sizes (odd, 1, no contact rows, M not symmetric): H == H^T bit for bit
    whatever BLAS kernel runs (the lower triangle is computed, the upper one copied), and H is the formula."""
    rng = np.random.default_rng(3)
    for nv, kt, n3 in ((75, 60, 24), (13, 1, 0), (1, 0, 3), (40, 7, 9)):
        M = rng.normal(size=(nv, nv)) * 10.0 ** rng.uniform(-3, 3, size=(nv, 1))
        sw, dd, wl = rng.uniform(0.01, 10.0, nv), rng.uniform(0, 1, nv), rng.uniform(0, 1, n3)
        T, Jc = rng.normal(size=(kt, nv)), rng.normal(size=(n3, nv))
        h, tb, dl = rng.normal(size=nv), rng.normal(size=kt), rng.normal(size=nv)
        H, f = kernels.condensed_hessian(M, h, sw, T, tb, dd, dl, Jc, wl)
        assert np.array_equal(H, H.T), (nv, kt, n3)
        E = sw[:, None] * np.hstack([M, -Jc.T])
        H_ref = E.T @ E
        H_ref[:nv, :nv] += T.T @ T + np.diag(dd)
        H_ref[nv:, nv:] += np.diag(wl)
        f_ref = E.T @ (sw * h)
        f_ref[:nv] += dl - T.T @ tb
        # float64 sums in other orders (see above): 1e-12 of the largest entry
        assert np.abs(H - H_ref).max() < 1e-12 * np.abs(H_ref).max(), (nv, kt, n3)
        assert np.abs(f - f_ref).max() < 1e-12 * np.abs(f_ref).max(), (nv, kt, n3)


def test_least_distance_form_equals_the_dense_algebra(qps):
    """L L^T = H, y0 = -H^-1 f, B = A L^-T (formed by blocks: velocity rows against the whole factor, friction
    rows against the lambda block), bounds shifted by A y0 and clipped to DAQP's infinity."""
    _, moving = qps
    for qp in moving:
        cq = condense(qp)
        H = cq.H.copy()
        y0, B, lo, hi, feasible = least_distance(cq)
        assert cq.H is None and not feasible
        L = np.tril(cq.L)
        assert cq.A.shape[0] > cq.rows.size                       # both row blocks present
        # LAPACK (any kernel) against numpy. Cholesky's backward error is ~ny eps |H| (2e-14 for ny ~ 100): 1e-10
        # is a wide bound for it; y0 loses cond(H) (~6e6 here, so ~1e-9) on top: rtol 1e-8; B = A L^-T only
        # cond(L) = sqrt(cond(H)) ~ 2.5e3: 1e-9. The shifted bounds add one float64 product A y0 (1e-12 relative).
        assert np.abs(L @ L.T - H).max() < 1e-10 * np.abs(H).max()
        np.testing.assert_allclose(y0, -np.linalg.solve(H, cq.f), rtol=1e-8, atol=1e-10)
        dense = np.linalg.solve(L, cq.A.T).T
        assert np.abs(B - dense).max() < 1e-9 * max(1.0, np.abs(dense).max())
        Ay0 = cq.A @ y0
        np.testing.assert_allclose(lo, np.maximum(cq.lo - Ay0, -_BIG), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(hi, np.minimum(cq.hi - Ay0, _BIG), rtol=1e-12, atol=1e-9)


def test_least_distance_flags_an_unconstrained_optimum_and_refuses_an_indefinite_hessian(qps):
    qp = qps[1][0]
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


def _foot_rows_reference(opt, T, R_ref, prob, corner_z):
    """The foot rows in plain Python (the optimizer's module docstring, step 4): (G rows, lo, hi, cur, the spare
    corner's G rows, its [lo, hi, cur, corner] per foot)."""
    vb, dt, nv = opt.config.velocity, opt.dt, opt.nv
    Jp, Vp = T["Jp"].reshape(-1, nv), T["Vp"]
    anchors = opt.ball_points if vb.foot_anchor == "ball" else opt.sole_centre_points
    G, lo, hi, cur, G_spare, spare = [], [], [], [], [], []
    for f in range(2):
        hip, knee, ankle = opt._leg_chain[f]
        G_ref = R_ref[0] @ R_ref[hip] @ R_ref[knee] @ R_ref[ankle]
        c = min(max(prob[f], vb.foot_probability_floor), vb.foot_probability_cap)
        th = -math.log(c / vb.foot_probability_cap) + vb.foot_lock_speed
        R_cur = T["R"][opt.foot_ankles[f]]
        d_yaw = math.atan2(G_ref[1, 0], G_ref[0, 0]) - math.atan2(R_cur[1, 0], R_cur[0, 0])
        e = min(max(((d_yaw + math.pi) % (2 * math.pi) - math.pi) / vb.foot_pivot_angle, -1.0), 1.0)
        roll = min(max(G_ref[2] @ opt.heel_minus_toe / vb.foot_roll_height, -1.0), 1.0)
        a = anchors[f]
        for axis in range(2):
            G.append(dt * Jp[3 * a + axis]), lo.append(-th), hi.append(th), cur.append(Vp[a, axis])
        G.append(dt * T["Jang"][2] * opt._ankle_mask[f])
        lo.append(-th / opt.yaw_radius - vb.foot_pivot_rate * max(-e, 0.0))
        hi.append(th / opt.yaw_radius + vb.foot_pivot_rate * max(e, 0.0))
        cur.append(T["Vb"][opt.foot_ankles[f], 5])
        corners = opt.foot_corner_points[f]
        pred = [corner_z[f, i] + dt * Vp[corners[i], 2] for i in range(4)]
        drop = max(range(4), key=lambda i: (pred[i], i))
        for i in range(4):
            up = max(roll, 0.0) if i < 2 else max(-roll, 0.0)
            zlo = -corner_z[f, i] / dt
            row, bounds = dt * Jp[3 * corners[i] + 2], (zlo, max(th + vb.foot_roll_speed * up, zlo) + vb.slack)
            if i == drop:
                G_spare.append(row), spare.append((*bounds, Vp[corners[i], 2], i))
            else:
                G.append(row), lo.append(bounds[0]), hi.append(bounds[1]), cur.append(Vp[corners[i], 2])
    return np.array(G), np.array(lo), np.array(hi), np.array(cur), np.array(G_spare), np.array(spare)


def test_foot_rows_match_the_plain_python_rules(opt):
    """Random states and references (feet rolled, turned either way, probabilities from 0 to 1, level soles with
    tied corner predictions): the kernel's rows and bounds equal the rules written out in Python."""
    rng = np.random.default_rng(5)
    R0 = opt.humanoid.standing_pose()
    for trial in range(40):
        q = opt.humanoid.pose_to_q(R0, np.array([0.0, 0.0, 0.9]))
        if trial % 4:                                               # level soles in every 4th trial: ties
            q = pin.integrate(opt.model, q, rng.normal(scale=0.4, size=opt.nv))
        v = rng.normal(scale=1.0, size=opt.nv) if trial % 4 else np.zeros(opt.nv)
        T = opt._terms(q, v)
        R_ref = np.array([pin.exp3(rng.normal(scale=0.6, size=3)) for _ in range(24)])
        prob = rng.uniform(0.0, 1.0, size=2)
        corner_z = T["P"][opt.foot_corner_points, 2]
        G, G_spare = np.empty((12, opt.nv)), np.empty((2, opt.nv))
        lo, hi, cur, spare = kernels.foot_rows(T["Jp"], T["Vp"], T["Vb"], T["Jang"][2], opt._ankle_mask, T["R"],
                                               R_ref, opt._leg_chain, opt.foot_ankles, opt.foot_corner_points,
                                               opt._foot_anchor_points, prob, corner_z, opt.heel_minus_toe,
                                               opt._foot_row_params, G, G_spare)
        G_ref, lo_ref, hi_ref, cur_ref, Gs_ref, spare_ref = _foot_rows_reference(opt, T, R_ref, prob, corner_z)
        np.testing.assert_allclose(G, G_ref, rtol=0, atol=1e-15)
        np.testing.assert_allclose(G_spare, Gs_ref, rtol=0, atol=1e-15)
        for got, want in ((lo, lo_ref), (hi, hi_ref), (cur, cur_ref), (spare, spare_ref)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_rotation_check_measures_orthogonality_and_determinant():
    rng = np.random.default_rng(2)
    R = np.array([pin.exp3(rng.normal(size=3)) for _ in range(24)])
    orth, det = kernels.rotation_check(R)
    assert orth < 1e-14 and abs(det - 1.0) < 1e-14
    bad = R.copy()
    bad[5] *= 1.01
    bad[9] = -bad[9]                                              # a reflection
    orth, det = kernels.rotation_check(bad)
    want = np.abs(np.swapaxes(bad, 1, 2) @ bad - np.eye(3)).max()
    assert orth == pytest.approx(want, rel=1e-12) and det == pytest.approx(np.linalg.det(bad).min(), rel=1e-12)
    for value in (np.inf, -np.inf, np.nan):
        bad = R.copy()
        bad[23, 2, 1] = value
        orth, det = kernels.rotation_check(bad)
        assert orth == np.inf and np.isnan(det)


def test_rotation_log_is_pinocchio_log3_and_flags_rows_near_pi():
    rng = np.random.default_rng(4)
    R = np.array([pin.exp3(rng.normal(size=3)) for _ in range(30)])
    R_ref = np.array([pin.exp3(rng.normal(size=3)) for _ in range(30)])
    axis = np.array([0.0, 0.6, 0.8])
    R_ref[7] = R[7] @ pin.exp3((np.pi - 1e-4) * axis)             # within 1e-3 rad of pi
    R_ref[8] = R[8].copy()                                        # identity: exactly zero
    out, theta, near = kernels.rotation_log(R, R_ref, np.pi - 1e-3)
    assert near == 1 and theta[7] > np.pi - 1e-3 and np.array_equal(out[8], np.zeros(3))
    for k in range(30):
        if k != 7:
            np.testing.assert_allclose(out[k], pin.log3(R[k].T @ R_ref[k]), atol=1e-12)


@pytest.mark.parametrize("pip_faithful", [False, True])
def test_joint_state_matches_scipy_euler_angles_and_the_rate_matrix(pip_faithful):
    """Every axis order of the URDF (and the PIP-faithful one): angles = scipy's intrinsic Euler angles, rates =
    the damped solve with the numpy rate matrix, efforts = E^T tau; at an exact gimbal lock the angles still
    rebuild the rotation."""
    from pip_kinematics.core.body import rotations
    from pip_physics.core import urdf

    rng = np.random.default_rng(8)
    axes = urdf._JOINT_AXES[pip_faithful]
    for _ in range(10):
        rot = rotations.axis_angle_to_matrix(rng.normal(scale=1.2, size=(24, 3)))
        omega, tau = rng.normal(size=(24, 3)), rng.normal(size=(24, 3))
        pos, vel, eff = kernels.joint_state(rot, omega, tau, urdf._URDF_JOINTS, axes, 1e-6, 1e-3)
        for n, j in enumerate(urdf._URDF_JOINTS):
            order = "".join("xyz"[a] for a in axes[n])
            ang = rotations.matrix_to_euler(rot[j], order.upper())
            E = urdf._rate_matrix(order, ang[None])
            np.testing.assert_allclose(pos[n], ang, atol=1e-10)
            np.testing.assert_allclose(vel[n], urdf._damped_solve(E, omega[j][None])[0], atol=1e-8)
            np.testing.assert_allclose(eff[n], E[0].T @ tau[j], atol=1e-10)
    rot = np.broadcast_to(np.eye(3), (24, 3, 3)).copy()
    for n, j in enumerate(urdf._URDF_JOINTS):                     # every joint exactly at its gimbal lock
        i, k2, k3 = axes[n]
        ang = np.zeros(3)
        ang[[0, 1]] = 0.4, np.pi / 2
        rot[j] = rotations.euler_to_matrix(ang, "".join("XYZ"[a] for a in (i, k2, k3)))
    pos, vel, _ = kernels.joint_state(rot, np.ones((24, 3)), np.zeros((24, 3)), urdf._URDF_JOINTS, axes, 1e-6, 1e-3)
    assert np.all(np.isfinite(vel)) and np.all(pos[:, 2] == 0.0)
    for n in range(len(urdf._URDF_JOINTS)):                       # the damped solve at the lock
        E = urdf._rate_matrix("".join("xyz"[a] for a in axes[n]), pos[n][None])
        np.testing.assert_allclose(vel[n], urdf._damped_solve(E, np.ones((1, 3)))[0], rtol=1e-6)
    rebuilt = urdf.from_joint_state_positions(pos.ravel(), np.eye(3), pip_faithful=pip_faithful)
    np.testing.assert_allclose(rebuilt[1:], rot[1:], atol=1e-12)
