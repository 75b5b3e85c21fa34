"""Physics optimizer acceptance: quiet standing, fallbacks, a full turn, the reference driver."""
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import Delaunay

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import forward_kinematics
from pip_physics.core.config import PhysicsConfig, QPWeights, SolverConfig
from pip_physics.core.optimizer import PhysicsOptimizer, SolverStatus, run_reference, stack_outputs
from pip_physics.core.solvers import QPSolver, register_solver

G = 9.81


@pytest.fixture(scope="module")
def standing_run():
    """10 s of quiet standing (arms down, both feet in contact, zero reference velocities)."""
    opt = PhysicsOptimizer()
    pose = opt.humanoid.standing_pose(arm_down_deg=80.0)
    n = 601
    outs = run_reference(np.repeat(pose[None], n, 0), np.zeros((n, 24, 3)), np.ones((n, 2)), optimizer=opt)
    return opt, pose, stack_outputs(outs), outs


def test_standing_pose_has_arms_down(standing_run):
    opt, pose, S, _ = standing_run
    _, p = forward_kinematics(pose, opt.humanoid.skeleton.offsets)
    for sh, wr in ((16, 20), (17, 21)):
        assert p[wr, 2] < p[sh, 2] - 0.4                       # wrists well below the shoulders


def test_quiet_standing_acceptance(standing_run):
    opt, pose, S, _ = standing_run
    mg = opt.humanoid.total_mass * G
    after = slice(31, None)                                   # every frame after 0.5 s
    assert np.all(S["status"] == int(SolverStatus.OK))
    grf_err = np.abs(S["ground_reaction_force"][after, 2] / mg - 1.0)
    assert grf_err.max() < 0.02
    residual = np.linalg.norm(S["root_residual"][after, :3], axis=1)
    assert residual.max() < 0.01 * mg
    drift = np.linalg.norm(S["root_translation"] - S["root_translation"][0], axis=1)
    assert drift.max() < 1e-3
    hull = Delaunay(S["contact_points"][-1, :8, :2])            # support polygon of the 8 sole points
    assert np.all(hull.find_simplex(S["centre_of_pressure"][after, :2]) >= 0)
    # the motion-based ZMP agrees with the force-based CoP when the residual is tiny
    assert np.abs(S["zmp"][after, :2] - S["centre_of_pressure"][after, :2]).max() < 0.01
    # feet stay put and on the floor
    assert np.abs(S["contact_points"][:, :8] - S["contact_points"][0, :8]).max() < 1e-3


def test_standing_outputs_are_consistent(standing_run):
    opt, pose, S, outs = standing_run
    o = outs[-1]
    assert o.local_rotation.shape == (24, 3, 3) and o.joint_torque.shape == (24, 3)
    assert np.all(o.joint_torque[0] == 0.0)
    assert np.allclose(o.foot_force.sum(0) + o.contact_forces[8:].sum(0), o.ground_reaction_force)
    assert o.foot_in_contact.all() and o.in_contact[:8].all() and not o.in_contact[8:].any()
    for f in range(2):                                         # sole-frame wrench = rotated world force
        assert np.allclose(o.sole_pose[f, :3, :3] @ o.foot_wrench_sole[f, :3], o.foot_force[f])
    assert len(o.contact_names) == 22 and o.contact_names[0].startswith("left_heel")
    assert 0 < o.solve_time <= o.core_time <= o.step_time


def test_feet_on_the_floor_start_in_contact(standing_run):
    opt, pose, S, _ = standing_run
    assert S["foot_in_contact"][0].all() and S["in_contact"][0, :8].all()     # the reset frame itself
    lifted = pose.copy()
    lifted[4] = rotations.rot_x(np.radians(-60.0))                  # left knee bent: the left foot in the air
    lifted[1] = rotations.rot_x(np.radians(-30.0))
    out = opt.reset(lifted)
    assert out.foot_in_contact.tolist() == [False, True]
    assert opt.selector.feet.tolist() == [False, True]              # the hysteresis starts from it


def _swing_toe_speeds(bound_swing_feet: bool, p_left: float) -> np.ndarray:
    """Left foot in the air (knee bent), right foot on the floor; the reference swings the left shank and foot
    forward at 6 m/s. Position tracking made dominant so that the foot rows are what limits the foot. Returns the
    left toe base's horizontal speed (m/s) over 3 steps."""
    from pip_physics.core.config import VelocityBounds

    cfg = PhysicsConfig(velocity=VelocityBounds(bound_swing_feet=bound_swing_feet),
                        weights=QPWeights(rotation=0.01, position=100.0))
    opt = PhysicsOptimizer(cfg)
    pose = opt.humanoid.standing_pose(arm_down_deg=80.0)
    pose[4] = rotations.rot_x(np.radians(-60.0))
    pose[1] = rotations.rot_x(np.radians(-30.0))
    opt.reset(pose)
    vel = np.zeros((24, 3))
    vel[[4, 7, 10], 0] = 6.0
    toe = []
    for _ in range(4):
        out = opt.step(pose, vel, np.array([p_left, 1.0]))
        assert out.status == SolverStatus.OK and out.foot_in_contact.tolist() == [False, True]
        toe.append(out.joint_positions[10, :2].copy())
    return np.linalg.norm(np.diff(toe, axis=0), axis=1) / opt.dt


def test_a_swing_foot_is_not_held_back_by_its_contact_probability():
    """PIP bounds every foot by th(c) = -ln(c / cap): a swing foot at c = 0.01 to 4.3 m/s, below a running swing
    foot's 6-7 m/s (it slowed the physics' runs by a quarter: docs/physics.md#measurements). By default a foot not
    in contact whose probability is at most foot_prob_on is only kept above the floor; one that C_F calls
    supporting before it is down keeps PIP's bound, as does every foot with ``bound_swing_feet``."""
    free = _swing_toe_speeds(False, 0.01)
    held = _swing_toe_speeds(True, 0.01)
    th = -np.log(0.01 / 0.75)                                        # 4.32 m/s
    assert free[0] > 5.5 and held[0] < th + 0.1, (free, held)
    np.testing.assert_array_equal(_swing_toe_speeds(False, 0.9), _swing_toe_speeds(True, 0.9))


def _landing_step(swap: bool, monkeypatch) -> tuple[np.ndarray, PhysicsOptimizer]:
    """One recorded frame (data/landing_on_one_sole_edge.npz: the physics state and the networks' reference of
    CMU 13_40, a jump, at the landing frame 102 of the test split's bag): the left foot lands on its toe edge and
    rolls. Recorded with the ankles tracked as every joint (``rotation_ankles`` 3, the default then): the
    reference's ankle pitches the landing foot onto that edge. Returns the sole corners' heights (2, 4) after the
    step (m) and the optimizer."""
    if not swap:
        monkeypatch.setattr(PhysicsOptimizer, "_swap_in_fourth_corners", lambda self, x: False)
    d = np.load(Path(__file__).parent / "data" / "landing_on_one_sole_edge.npz")
    opt = PhysicsOptimizer(PhysicsConfig(weights=QPWeights(rotation_ankles=3.0)))
    pose, root = opt.humanoid.q_to_pose(d["q"])
    opt.reset(pose, root, d["v"])
    out = opt.step(d["local_rotation"], d["joint_velocity_world"], d["contact_probability"])
    assert out.status == SolverStatus.OK
    return opt._terms(opt.q, opt.v)["P"][opt.foot_corner_points, 2], opt


def test_no_sole_corner_goes_below_the_floor_on_a_rolling_landing(monkeypatch):
    """Three vertical rows per foot (the corners predicted lowest) fix a rigid sole but not its fourth corner
    (z0 + z3 = z1 + z2): without the re-solve that swaps the fourth corner's row in, this landing puts a toe
    corner 4.3 mm into the floor (the penetration maximum of the test split, docs/physics.md#measurements)."""
    z, opt = _landing_step(True, monkeypatch)
    assert z.min() > -1e-4 and opt.counters["fourth_corner"] == 1, z
    z_three_rows, _ = _landing_step(False, monkeypatch)
    assert z_three_rows.min() < -4e-3, z_three_rows


def test_the_stage_starts_with_the_reference_root_velocity():
    from pip_physics.runtime.physics_stage import PhysicsStage

    opt = PhysicsOptimizer()
    stage = PhysicsStage(opt)
    pose = opt.humanoid.standing_pose()
    vel = np.zeros((24, 3))
    vel[:, 0] = 1.5                                                  # moving forward at 1.5 m/s
    out = stage.step(pose, vel, np.ones(2), 0)
    np.testing.assert_allclose(out.root_linear_velocity, [1.5, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(out.v[6:], 0.0)                       # joints at rest
    still = stage.step(pose, np.zeros((24, 3)), np.ones(2), 10 ** 9)  # a 1 s gap: reset, at rest this time
    assert stage.resets == 2 and not still.v.any()
    wild = stage.step(pose, np.full((24, 3), 1e6), np.ones(2), 3 * 10 ** 9)   # an absurd velocity is not taken
    assert stage.resets == 3 and not wild.v.any()


def test_the_stage_counts_the_optimizer_outcomes_across_restarts():
    """``PhysicsStage.solver_counts`` sums the optimizer's counters (which each reset zeroes) from the warm-up on."""
    from pip_physics.runtime.physics_stage import PhysicsStage

    stage = PhysicsStage(PhysicsOptimizer())
    stage.warm_up(5)
    assert set(stage.solver_counts().values()) == {0}, "warm-up frames are not counted"
    pose = stage.optimizer.humanoid.standing_pose()
    still, bad = np.zeros((24, 3)), np.full((24, 3), np.nan)
    dt = 10 ** 9 // 60
    for k, vel in enumerate([still, still, bad, still]):           # frame 0 starts the simulation (no QP)
        stage.step(pose, vel, np.ones(2), k * dt)
    stage.step(pose, still, np.ones(2), 2 * 10 ** 9)                 # a gap: the simulation restarts
    stage.step(pose, bad, np.ones(2), 2 * 10 ** 9 + dt)
    counts = stage.solver_counts()
    assert stage.resets == 2 and stage.optimizer.counters["frames"] == 1
    assert (counts["frames"], counts["ok"], counts["invalid_input"]) == (4, 2, 2), counts
    assert counts["fallback"] + counts["failed"] == 2 == stage.not_ok, counts


def test_original_weights_leave_about_three_percent_on_the_residual():
    """PIP's effective weights (d_min 5 mm, w_res 0.01) with 8 sole points: r = m g / 33 (reported figure)."""
    opt = PhysicsOptimizer(PhysicsConfig(weights=QPWeights.pip_original()))
    pose = opt.humanoid.standing_pose()
    opt.reset(pose)
    for _ in range(60):
        o = opt.step(pose, np.zeros((24, 3)), np.ones(2))
    ratio = abs(o.root_residual[2]) / (opt.humanoid.total_mass * G)
    assert 0.02 < ratio < 0.04


def test_position_weights_split_arms_from_the_rest():
    """QPWeights.position weighs the root, trunk and legs, position_arms the arm joints (both validated >= 0)."""
    from pip_physics.core.pd import ARM_JOINTS

    opt = PhysicsOptimizer(PhysicsConfig(weights=QPWeights(position=8.0, position_arms=1.0)))
    w = opt._position_sqrt_w.reshape(-1, 3)[:, 0] ** 2
    arms = np.isin(opt.pd_joints, ARM_JOINTS)
    assert arms.sum() == 8 and np.allclose(w[arms], 1.0) and np.allclose(w[~arms], 8.0)
    assert 0 in opt.pd_joints[~arms]                                   # the root is driven by the heavy weight
    for bad in ({"position": -1.0}, {"position_arms": float("nan")}):
        with pytest.raises(ValueError):
            QPWeights(**bad)
    off = PhysicsOptimizer(PhysicsConfig(weights=QPWeights(position=0.0, position_arms=0.0)))
    assert not off._position_sqrt_w.any()


def test_the_ankles_have_their_own_rotation_weight():
    """QPWeights.rotation_ankles weighs the rotation tracking of the ankles (SMPL 7, 8), rotation every other
    joint's, in both the linear term and the diagonal of the cost (validated > 0)."""
    opt = PhysicsOptimizer(PhysicsConfig(weights=QPWeights(rotation=3.0, rotation_ankles=0.1)))
    h = opt.humanoid
    diag = opt._P_diag_add - opt.config.weights.acceleration_regulariser
    for j in range(24):
        assert np.allclose(diag[h.ang_v_index[j]], 0.1 if j in (7, 8) else 3.0), j
    assert np.allclose(np.delete(diag, h.ang_v_index.ravel()), 0.0)       # the root position rows: none
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError):
            QPWeights(rotation_ankles=bad)
    assert QPWeights.pip_original().rotation_ankles == QPWeights.pip_original().rotation == 1.0


def test_nan_frame_falls_back_and_recovers():
    opt = PhysicsOptimizer()
    pose = opt.humanoid.standing_pose()
    opt.reset(pose)
    bad = pose.copy()
    bad[5, 1, 1] = np.nan
    vel = np.zeros((24, 3))
    statuses = []
    for k in range(12):
        o = opt.step(bad if k == 3 else pose, vel, np.ones(2) if k != 6 else np.array([np.inf, 1.0]))
        statuses.append(o.status)
        assert np.isfinite(o.q).all() and np.isfinite(o.contact_forces).all()
    assert statuses[3] == SolverStatus.FALLBACK and statuses[6] == SolverStatus.FALLBACK
    assert all(s == SolverStatus.OK for k, s in enumerate(statuses) if k not in (3, 6))
    assert opt.counters["invalid_input"] == 2 and opt.counters["fallback"] == 2
    assert "invalid input" in opt.step(pose, np.full((24, 3), 1e3), np.ones(2)).status_detail   # > 50 m/s


def test_infeasible_frame_is_reported_with_a_finite_state():
    """Buried 2 m deep: the non-foot joints need > 100 m/s upwards (their bound): infeasible QP."""
    opt = PhysicsOptimizer()
    pose = opt.humanoid.standing_pose()
    opt.reset(pose, root_translation=np.array([0.0, 0.0, -2.0]))
    o = opt.step(pose, np.zeros((24, 3)), np.ones(2))
    assert o.status == SolverStatus.FALLBACK
    assert "infeasible" in o.solver_status and "equality-only" in o.status_detail
    assert np.isfinite(o.q).all() and np.isfinite(o.joint_torque).all()
    assert opt.counters["equality_only"] == 1


class _AlwaysFail(QPSolver):
    name = "always_fail"

    def _solve(self, qp):
        return None, "max_iter"


register_solver("always_fail", _AlwaysFail)


def test_failed_solves_fall_back_then_fail_safely_then_recover(monkeypatch):
    pose = PhysicsOptimizer().humanoid.standing_pose()
    vel = np.zeros((24, 3))
    # primary fails, quadprog rescues
    opt = PhysicsOptimizer(PhysicsConfig(solver=SolverConfig(name="always_fail", fallback_solver="quadprog")))
    opt.reset(pose)
    o = opt.step(pose, vel, np.ones(2))
    assert o.status == SolverStatus.FALLBACK and "fallback solver quadprog" in o.status_detail
    # no fallback solver: the equality-only solve
    opt = PhysicsOptimizer(PhysicsConfig(solver=SolverConfig(name="always_fail", fallback_solver=None)))
    opt.reset(pose)
    o = opt.step(pose, vel, np.ones(2))
    assert o.status == SolverStatus.FALLBACK and "equality-only" in o.status_detail
    # everything fails: FAILED, kinematic step with zero forces and a finite state
    import pip_physics.core.optimizer as optmod

    def broken(qp):
        raise np.linalg.LinAlgError("forced")

    monkeypatch.setattr(optmod, "solve_equality_only", broken)
    o = opt.step(pose, vel, np.ones(2))
    assert o.status == SolverStatus.FAILED and "kinematic step" in o.status_detail
    assert np.all(o.contact_forces == 0) and np.isfinite(o.q).all() and np.all(o.v == 0)
    assert opt.counters["failed"] == 1 and opt.counters["kinematic"] == 1
    # recovery with a working solver
    monkeypatch.undo()
    opt.solver = optmod.make_solver("daqp")
    outs = [opt.step(pose, vel, np.ones(2)) for _ in range(5)]
    assert all(o.status == SolverStatus.OK for o in outs)


def test_full_turn_of_the_root_has_no_singularity_artefacts():
    """Yaw 0 -> 2 pi in 4 s, feet allowed to pivot (contact probability 0.6: in contact, |v| <= 0.35 m/s)."""
    opt = PhysicsOptimizer()
    h = opt.humanoid
    n = 241
    yaw = np.linspace(0.0, 2 * np.pi, n)
    rate = 2 * np.pi / 4.0
    R = np.repeat(h.standing_pose()[None], n, 0)
    R[:, 0] = rotations.rot_z(yaw)
    _, p = forward_kinematics(R, h.skeleton.offsets)
    vel = np.cross(np.array([0.0, 0.0, rate]), p)
    S = stack_outputs(run_reference(R, vel, np.full((n, 2), 0.6), optimizer=opt))
    assert np.all(S["status"] == int(SolverStatus.OK))
    root_err = np.degrees(rotations.geodesic_angle(S["local_rotation"][:, 0], R[:, 0]))
    assert root_err.max() < 3.0
    joint_err = np.degrees(rotations.geodesic_angle(S["local_rotation"], R))
    assert joint_err.max() < 3.0
    tq = np.abs(S["joint_torque"][10:]).max(axis=(1, 2))
    assert np.abs(np.diff(tq)).max() < 0.1 * tq.max()          # no spikes (e.g. at +-90 deg or 180 deg)
    assert np.abs(S["root_residual"][10:, :3]).max() < 0.02 * h.total_mass * G
    final_heading = np.arctan2(S["local_rotation"][-1, 0, 1, 0], S["local_rotation"][-1, 0, 0, 0])
    assert abs(np.angle(np.exp(1j * final_heading))) < np.radians(3.0)


def test_run_reference_lengths():
    opt = PhysicsOptimizer()
    pose = opt.humanoid.standing_pose()
    n = 4
    outs = run_reference(np.repeat(pose[None], n, 0), np.zeros((n, 24, 3)), np.ones((n, 2)))
    assert len(outs) == n and outs[0].status_detail == "reset"
    with pytest.raises(ValueError):
        run_reference(np.repeat(pose[None], n, 0), np.zeros((n - 1, 24, 3)), np.ones((n, 2)))


def test_terms_of_two_states_do_not_share_arrays():
    """The previous step's terms are reused after Pinocchio has run again: its arrays must be new ones."""
    opt = PhysicsOptimizer()
    q0 = opt.humanoid.neutral()
    T0 = opt._terms(q0, np.zeros(opt.nv))
    saved = {k: np.array(T0[k]) for k in ("M", "h", "Jp", "R", "P", "Ap")}
    q1 = q0.copy()
    q1[7:11] = [np.sin(0.2), 0.0, 0.0, np.cos(0.2)]          # bend the first spherical joint
    T1 = opt._terms(q1, np.full(opt.nv, 0.3))
    for k, a in saved.items():
        assert np.array_equal(T0[k], a), k
        assert not np.array_equal(T1[k], a), k


def test_position_pd_bias_accelerations_are_pinocchio_classical_accelerations():
    """T["Ap"] (the ddq = 0 classical accelerations of the position-PD joint origins, world frame, built from one
    contraction with a Levi-Civita table) equals Pinocchio's classical acceleration at a = 0."""
    import pinocchio as pin

    opt = PhysicsOptimizer()
    rng = np.random.default_rng(7)
    q = pin.randomConfiguration(opt.model, -np.ones(opt.model.nq), np.ones(opt.model.nq))
    q[3:7] /= np.linalg.norm(q[3:7])
    v = rng.normal(scale=1.5, size=opt.nv)
    T = opt._terms(q, v)
    data = opt.model.createData()
    pin.forwardKinematics(opt.model, data, q, v, np.zeros(opt.nv))
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    expected = np.array([pin.getClassicalAcceleration(opt.model, data, int(opt.humanoid.joint_id[j]), frame).linear
                         for j in opt.pd_joints])
    assert np.abs(expected).max() > 1.0                       # a non-trivial case
    np.testing.assert_allclose(T["Ap"], expected, atol=1e-9)
