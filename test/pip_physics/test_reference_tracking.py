"""Physics driven by ground-truth references of the CMU test takes (issue 5 acceptance; docs/physics.md).

Each take is loaded with ``load_motion`` (never from the dataset cache: CI has none) and run ONCE through
``run_reference`` in a module-scoped fixture, with

* the take's local rotations as the reference pose,
* ``make_labels(seq).world_velocity`` (world m/s) as the reference joint velocities,
* the ground-truth contact labels as probabilities 1 / 0 (0.9 / 0.1 is NOT used: PIP's bound
  th(c) = -ln(c / 0.85) caps a c = 0.1 foot at 2.1 m/s, below a walking swing foot's speed),
* ``initial_velocity=True``: the takes are cut in mid-stride (GT pelvis at ~1.5 m/s in frame 0); starting at rest
  costs the physics a 10-20 cm start transient that says nothing about tracking.

Definitions (the figures are printed as a table with ``pytest -s``):

* root-aligned joint-position error (cm): mean over frames and the 24 joints of
  |(p_phys - p_phys_root) - (p_gt - p_gt_root)|, world joint positions, each frame's root position subtracted
  (the root ORIENTATION is not aligned: heading errors count);
* root translation error at the end (cm): |(t_phys(N-1) - t_phys(0)) - (t_gt(N-1) - t_gt(0))|, both starts mapped
  onto each other (the physics starts with the lowest sole on z = 0 at x = y = 0). Asserted on the HORIZONTAL
  components: on a flat floor the physics cannot follow the ground truth's vertical drift (in the cmu_bvh walks the
  GT toe bases stand 37-61 mm higher in the last third of the take than in the first: the take's floor is not
  flat); the 3D figure is reported next to it;
* a foot the physics HOLDS: ``foot_in_contact`` and contact probability >= ``foot_probability_cap`` (the velocity
  bound then locks it). Its slide is the horizontal displacement per frame of its toe base (SMPL 10/11: the
  point the foot rows anchor, PIP's contact joint, and the project's foot-skating point,
  docs/kinematics.md#our-metrics).
  The sole corners on the floor are reported too (the rigid foot rolls about its toe base: see the xfail test);
* penetration: depth below z = 0 of the 8 sole contact points (``metrics.contact_point_positions``) per frame;
* absolute jitter: ``metrics.absolute_jitter`` of the physics pose vs that of the reference (GT) pose.
"""
from __future__ import annotations

import numpy as np
import pytest

from pip_kinematics.core.learning import metrics

from pip_kinematics.core.body import rotations
from pip_kinematics.core.data import load_motion
from pip_kinematics.core.paths import mocap_dir
from pip_kinematics.core.body.skeleton import forward_kinematics
from pip_kinematics.core.data.synthesis import make_labels
from pip_physics.core.optimizer import PhysicsOptimizer, SolverStatus, run_reference, stack_outputs
from pip_physics.core.pd import rotation_error

WALKS = {"07_09": "cmu_bvh/07_09.bvh.gz", "07_10": "cmu_bvh/07_10.bvh.gz", "07_11": "cmu_bvh/07_11.bvh.gz",
         "02_01": "cmu_bvh/02_01.bvh.gz", "35_05": "cmu_amc/35/35_05.amc.gz", "39_03": "cmu_amc/39/39_03.amc.gz"}
TURNS = {"16_17": "cmu_amc/16/16_17.amc.gz", "16_19": "cmu_amc/16/16_19.amc.gz",
         "06_11": "cmu_bvh_31joint/06_11.bvh.gz"}
TAKES = {**WALKS, **TURNS}

#: GT root angular speed (rad/s) above which a frame is a capture glitch (16_17 frames 237-238: 32 rad/s, one
#: frame out and back); the root-orientation and torque-peak checks skip such frames and the next GLITCH_SETTLE
#: frames (the glitch itself gives 16_17 its largest torque, 8.8x the median; both figures are in the table).
GLITCH_SPEED = 10.0
GLITCH_SETTLE = 3


def _figures(seq, contact, opt, S) -> dict:
    sk = opt.humanoid.skeleton
    glob, pos = forward_kinematics(S["local_rotation"], sk.offsets, S["root_translation"])
    gt = seq.positions
    err = np.linalg.norm((pos - pos[:, :1]) - (gt - gt[:, :1]), axis=-1)
    d_end = ((S["root_translation"][-1] - S["root_translation"][0])
             - (seq.root_translation[-1] - seq.root_translation[0]))
    corners = metrics.contact_point_positions(glob, pos, sk).reshape(-1, 2, 4, 3)
    held = S["foot_in_contact"][1:] & (contact[1:] >= opt.config.velocity.foot_probability_cap)   # per step
    ball = np.linalg.norm(np.diff(pos[:, [10, 11], :2], axis=0), axis=-1) * 1e3                  # mm per step
    on_floor = corners[:-1, ..., 2] <= 0.002
    corner_slide = np.where(on_floor, np.linalg.norm(np.diff(corners[..., :2], axis=0), axis=-1) * 1e3, 0.0)
    corner_slide = corner_slide.max(axis=-1)
    depth = np.maximum(0.0, -corners[..., 2].min(axis=(1, 2))) * 1e3
    root_err = np.degrees(rotations.geodesic_angle(S["local_rotation"][:, 0], seq.local_rot[:, 0]))
    w_gt = np.r_[0.0, np.linalg.norm(rotation_error(seq.local_rot[:-1, 0], seq.local_rot[1:, 0]), axis=1) * seq.fps]
    glitch = np.zeros(len(w_gt), bool)
    for t in np.flatnonzero(w_gt > GLITCH_SPEED):
        glitch[t:t + GLITCH_SETTLE + 1] = True
    torque = np.linalg.norm(S["joint_torque"][1:], axis=-1).max(axis=-1)      # largest joint torque per frame, N*m
    mg = opt.humanoid.total_mass * 9.81
    return {
        "frames": len(gt),
        "pos_err_cm": float(err.mean() * 100), "pos_err_max_cm": float(err.max() * 100),
        "trans_end_xy_cm": float(np.linalg.norm(d_end[:2]) * 100), "trans_end_3d_cm": float(np.linalg.norm(d_end) * 100),
        "trans_end_z_cm": float(d_end[2] * 100),
        "held_steps": int(held.sum()),
        "ball_slide_max_mm": float(ball[held].max()) if held.any() else 0.0,
        "ball_slide_mean_mm": float(ball[held].mean()) if held.any() else 0.0,
        "corner_slide_max_mm": float(corner_slide[held].max()) if held.any() else 0.0,
        "corner_slide_mean_mm": float(corner_slide[held].mean()) if held.any() else 0.0,
        "penetration_max_mm": float(depth.max()),
        "jitter": metrics.absolute_jitter(S["local_rotation"], S["root_translation"], sk),
        "jitter_ref": metrics.absolute_jitter(seq.local_rot, seq.root_translation, sk),
        "root_err_max_deg": float(root_err[~glitch].max()), "root_err_raw_max_deg": float(root_err.max()),
        "glitch_frames": int(glitch.sum()),
        "torque_max_over_median": float(torque[~glitch[1:]].max() / np.median(torque)),
        "torque_raw_max_over_median": float(torque.max() / np.median(torque)),
        "residual_mean_pct_mg": float(np.linalg.norm(S["root_residual"][1:, :3], axis=1).mean() / mg * 100),
        "not_ok": int(np.sum(S["status"] != int(SolverStatus.OK))),
        "step_ms_median": float(np.median(S["step_time"][1:]) * 1e3),
    }


@pytest.fixture(scope="module")
def tracked() -> dict:
    root = mocap_dir()
    missing = [p for p in TAKES.values() if not (root / p).is_file()]
    if missing:
        pytest.fail(f"CMU test takes not found under {root}: {missing} (set PIP_SHARED_DIR)", pytrace=False)
    opt = PhysicsOptimizer()
    out = {}
    for name, rel in TAKES.items():
        seq = load_motion(root / rel)
        lab = make_labels(seq)
        contact = lab.contact.astype(float)
        S = stack_outputs(run_reference(seq.local_rot, lab.world_velocity, contact, optimizer=opt,
                                        initial_velocity=True))
        out[name] = {"seq": seq, "contact": contact, "S": S, "fig": _figures(seq, contact, opt, S)}
    _print_table(out)
    return out


def _print_table(results: dict) -> None:
    cols = [("pos_err_cm", "pos cm", 6, 2), ("trans_end_xy_cm", "tr xy cm", 8, 1), ("trans_end_3d_cm", "tr 3D", 6, 1),
            ("ball_slide_max_mm", "ball mm", 7, 2), ("corner_slide_max_mm", "corner mm", 9, 1),
            ("penetration_max_mm", "pen mm", 6, 2), ("jitter", "jit", 5, 2), ("jitter_ref", "jitGT", 5, 2),
            ("root_err_max_deg", "root deg", 8, 1), ("torque_max_over_median", "tq/med", 6, 1),
            ("torque_raw_max_over_median", "tq raw", 6, 1),
            ("residual_mean_pct_mg", "res %mg", 7, 2), ("not_ok", "!OK", 3, 0)]
    print("\nGT-driven physics (default config; contacts 1/0; initial velocity from the reference)")
    print("take   frames " + " ".join(f"{h:>{w}}" for _, h, w, _ in cols))
    for name, r in results.items():
        f = r["fig"]
        print(f"{name:6s} {f['frames']:6d} " + " ".join(f"{f[k]:>{w}.{p}f}" for k, _, w, p in cols))


# --- walking ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("take", list(WALKS))
def test_walking_tracks_the_reference(tracked, take):
    f = tracked[take]["fig"]
    assert f["not_ok"] == 0
    assert f["pos_err_cm"] < 3.0
    assert f["jitter"] <= 1.2 * f["jitter_ref"]


@pytest.mark.parametrize("take", list(TAKES))
def test_held_feet_do_not_slide_and_no_sole_point_enters_the_floor(tracked, take):
    f = tracked[take]["fig"]
    assert f["held_steps"] > 0.2 * f["frames"]
    # the velocity bound holds the toe base's LINEAR velocity; the step integrates on the manifold, so a turning
    # foot's point moves a little more (deadbeat rotation gain: up to 2.3 mm in one frame of 07_11, 0.2 mm mean)
    assert f["ball_slide_max_mm"] < 2.5
    assert f["ball_slide_mean_mm"] < 0.5
    # the fourth sole corner's re-solve (optimizer.py, step 5): before it, 2.3 mm on 06_11; 0.07 mm since
    assert f["penetration_max_mm"] < 0.5


@pytest.mark.parametrize("take", list(WALKS))
def test_walking_root_translation_at_the_end(tracked, take):
    assert tracked[take]["fig"]["trans_end_xy_cm"] < 10.0


@pytest.mark.xfail(strict=True, reason=(
    "the foot is one rigid body (toe bases at identity) with its sole corners at the toe tips: in toe-off it rolls "
    "on the toe tips while the held toe base stays put, so the tips slide back ~5-11 mm per frame (a toe segment "
    "would remove this; velocity.foot_anchor='edge' keeps the corners at 0.9-2.0 mm but lets the toe base slide "
    "4-11 mm a frame, since the GT's rigid toe tips themselves slide back 5-21 cm a take)"))
def test_held_feet_sole_corners_on_the_floor_do_not_slide(tracked):
    assert max(tracked[t]["fig"]["corner_slide_max_mm"] for t in WALKS) < 2.0


# --- turns ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("take", list(TURNS))
def test_turns_track_without_singularity_artefacts(tracked, take):
    """Quarter turns (16_17 left, 16_19 right) and about one full turn (06_11, ~370 deg of heading): the
    root orientation error stays small (capture glitches excluded, see GLITCH_SPEED), the pose is tracked, and
    no joint-torque spike stands out of the take's median."""
    r = tracked[take]
    f = r["fig"]
    assert f["not_ok"] == 0
    assert f["root_err_max_deg"] < 10.0
    assert f["pos_err_cm"] < 3.0
    assert f["torque_max_over_median"] < 8.0
    S, seq = r["S"], r["seq"]
    heading = np.unwrap(np.arctan2(S["local_rotation"][:, 0, 1, 0], S["local_rotation"][:, 0, 0, 0]))
    heading_gt = np.unwrap(np.arctan2(seq.local_rot[:, 0, 1, 0], seq.local_rot[:, 0, 0, 0]))
    assert np.degrees(np.abs(heading - heading_gt)).max() < 10.0          # no 2 pi slips over the whole turn
    if take == "06_11":
        assert np.degrees(heading_gt.max() - heading_gt.min()) > 350.0


def test_the_glitch_filter_only_removes_the_known_capture_glitch(tracked):
    assert {t: r["fig"]["glitch_frames"] for t, r in tracked.items() if r["fig"]["glitch_frames"]} == {
        "16_17": 2 + GLITCH_SETTLE}


# --- the core features these checks rely on ------------------------------------------------------------------

@pytest.mark.parametrize("roll_height, ankle_weight", [(0.01, 3.0), (0.0, 3.0), (0.01, None)])
def test_a_held_foot_rolls_onto_its_toes_only_when_rolling_is_enabled(roll_height, ankle_weight):
    """Both feet held (c = 1); the reference pitches the left foot 25 deg heel-up over 0.75 s, by its ankle alone.
    With the ankle tracked as any joint (``rotation_ankles`` = ``rotation``) and rolling, the heel leaves the floor
    while the toe corners and the toe base stay put; without rolling the foot stays flat. With the default ankle
    weight (the networks never estimate the ankle) the ankle alone does not lift a held heel either: the foot
    stays on the floor (a real toe-off also raises the ankle joint, which the position PD follows)."""
    from pip_kinematics.core.body import rotations as rot
    from pip_physics.core.config import PhysicsConfig, QPWeights, VelocityBounds

    weights = QPWeights() if ankle_weight is None else QPWeights(rotation_ankles=ankle_weight)
    opt = PhysicsOptimizer(PhysicsConfig(velocity=VelocityBounds(foot_roll_height=roll_height), weights=weights))
    n = 90
    R = np.repeat(opt.humanoid.standing_pose()[None], n, 0)
    R[:, 7] = rot.rot_y(np.radians(25.0) * np.clip(np.arange(n) / 45.0, 0.0, 1.0))
    S = stack_outputs(run_reference(R, np.zeros((n, 24, 3)), np.ones((n, 2)), optimizer=opt))
    assert np.all(S["status"] == int(SolverStatus.OK))
    sk = opt.humanoid.skeleton
    glob, pos = forward_kinematics(S["local_rotation"], sk.offsets, S["root_translation"])
    corners = metrics.contact_point_positions(glob, pos, sk)
    heel_z, toe_z = corners[-1, :2, 2].mean(), corners[-1, 2:4, 2].mean()
    assert abs(toe_z) < 1e-3 and corners[..., 2].min() > -1e-3
    assert np.linalg.norm(np.diff(pos[:, 10, :2], axis=0), axis=1).max() < 1e-4
    if roll_height > 0.0 and ankle_weight is not None:
        assert heel_z > 0.015
    else:
        assert heel_z < 5e-3


def test_reset_with_the_reference_velocity():
    opt = PhysicsOptimizer()
    rng = np.random.default_rng(3)
    R0 = rotations.so3_exp(rng.normal(scale=0.3, size=(24, 3)))
    R1 = R0 @ rotations.so3_exp(rng.normal(scale=0.02, size=(24, 3)))
    v = opt.reference_velocity(R0, R1, np.array([1.2, -0.1, 0.05]))
    opt.reset(R0, velocity=v)
    assert np.array_equal(opt.v, v)
    # one step of v from pose 0 lands on pose 1 (local rotations); the pelvis moves by v_world dt to first order
    # (the free-flyer integrates the body twist on SE(3): exactly R0 exp6(v[:6] dt).translation)
    import pinocchio as pin

    q1 = pin.integrate(opt.model, opt.q, v * opt.dt)
    R_end, t_end = opt.humanoid.q_to_pose(q1)
    assert np.abs(R_end - R1).max() < 1e-9
    step = R0[0] @ pin.exp6(pin.Motion(v[:6] * opt.dt)).translation
    assert np.allclose(t_end - opt.q[:3], step, atol=1e-12)
    assert np.allclose(step, np.array([1.2, -0.1, 0.05]) * opt.dt, atol=5e-4)
    with pytest.raises(ValueError):
        opt.reset(R0, velocity=np.zeros(3))


def test_velocity_bound_options_are_validated():
    from pip_physics.core.config import VelocityBounds

    for bad in ({"foot_anchor": "heel"}, {"foot_roll_height": -0.01}, {"foot_roll_speed": -1.0},
                {"foot_edge_height": 0.0}, {"foot_pivot_rate": -1.0}, {"foot_pivot_angle": 0.0}):
        with pytest.raises(ValueError):
            VelocityBounds(**bad)
    for anchor in ("ball", "sole_centre", "edge"):
        assert VelocityBounds(foot_anchor=anchor).foot_anchor == anchor


def test_zmp_from_the_root_rows_equals_the_centroidal_momentum_zmp():
    """The optimizer's per-frame ZMP (free-flyer rows of M a + h) == zmp_from_state (centroidal momentum rate)."""
    import pinocchio as pin

    from pip_physics.core.zmp import zmp_from_root_wrench, zmp_from_state

    h = PhysicsOptimizer().humanoid
    model, data = h.model, h.model.createData()
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        q[2] += 1.0
        v, a = rng.normal(size=model.nv), 3.0 * rng.normal(size=model.nv)
        expected = zmp_from_state(model, data, q, v, a, h.total_mass)
        tau = pin.crba(model, data, q) @ a + pin.nonLinearEffects(model, data, q, v)
        got = zmp_from_root_wrench(rotations.quat_to_matrix(q[3:7]), q[:3], tau[:6])
        assert np.abs(got - expected).max() < 1e-9


@pytest.mark.parametrize("pivot_rate", [5.0, 0.0])
def test_held_feet_pivot_towards_the_reference_heading_only_when_pivoting_is_enabled(pivot_rate):
    """Both feet held (c = 1); the reference turns the whole body 40 deg about the vertical in 1 s. A held foot
    may pivot on its ball (toe base fixed) towards the reference heading; with pivoting off its yaw is locked."""
    from pip_kinematics.core.body import rotations as rot
    from pip_physics.core.config import PhysicsConfig, VelocityBounds

    opt = PhysicsOptimizer(PhysicsConfig(velocity=VelocityBounds(foot_pivot_rate=pivot_rate)))
    n = 90
    yaw = np.radians(40.0) * np.clip(np.arange(n) / 60.0, 0.0, 1.0)
    R = np.repeat(opt.humanoid.standing_pose()[None], n, 0)
    R[:, 0] = rot.rot_z(yaw)
    _, p = forward_kinematics(R, opt.humanoid.skeleton.offsets)
    vel = np.gradient(p, opt.dt, axis=0)
    S = stack_outputs(run_reference(R, vel, np.ones((n, 2)), optimizer=opt))
    assert np.all(S["status"] == int(SolverStatus.OK))
    sk = opt.humanoid.skeleton
    glob, pos = forward_kinematics(S["local_rotation"], sk.offsets, S["root_translation"])
    foot_yaw = np.degrees(np.arctan2(glob[-1, [7, 8], 1, 0], glob[-1, [7, 8], 0, 0]))
    assert np.linalg.norm(np.diff(pos[:, [10, 11], :2], axis=0), axis=-1).max() < 2e-3     # balls stay put
    if pivot_rate > 0.0:
        assert np.all(foot_yaw > 30.0)
    else:
        assert np.all(np.abs(foot_yaw) < 1.0)
