"""The PIP-faithful Euler-angle body model (pip_physics.core.pip_euler) and the physics running on it."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import NUM_JOINTS, forward_kinematics
from pip_physics.core.config import PhysicsConfig, QPWeights
from pip_physics.core.humanoid import Humanoid, HumanoidConfig, make_humanoid
from pip_physics.core.optimizer import PhysicsOptimizer, SolverStatus, run_reference, stack_outputs
from pip_physics.core.pd import PDGains
from pip_physics.core.pip_euler import PIP_DOF_BODY, PipEulerHumanoid, wrap_angle
from pip_physics.core.urdf import PIP_AXIS_ORDER

EULER = HumanoidConfig(joint_model="pip_euler")


@pytest.fixture(scope="module")
def euler() -> PipEulerHumanoid:
    return make_humanoid(EULER)


def _random_pose(rng, scale=0.5):
    return rotations.so3_exp(rng.normal(scale=scale, size=(NUM_JOINTS, 3)))


def test_make_humanoid_picks_the_coordinates():
    assert type(make_humanoid()) is Humanoid
    assert type(make_humanoid(EULER)) is PipEulerHumanoid
    with pytest.raises(ValueError):
        HumanoidConfig(joint_model="euler")


def test_euler_model_layout_and_masses(euler):
    """75 coordinates = 75 velocities (translation + 3 root angles + 23 x 3); same bodies and masses as the
    default model; the original's mass model adds its 1e-5 kg on each intermediate DoF body."""
    assert euler.nq == euler.nv == 75
    assert euler.total_mass == pytest.approx(Humanoid().total_mass, abs=1e-9)
    pip = make_humanoid(HumanoidConfig(joint_model="pip_euler", mass_model="pip"))
    assert pip.total_mass == pytest.approx(Humanoid(HumanoidConfig(mass_model="pip")).total_mass
                                           + 46 * PIP_DOF_BODY[0], abs=1e-9)
    kinds = [euler.model.joints[i].shortname() for i in range(1, euler.model.njoints)]
    assert kinds[:4] == ["JointModelTranslation", "JointModelRY", "JointModelRZ", "JointModelRX"]
    assert kinds[4:] == [f"JointModelR{a.upper()}" for a in PIP_AXIS_ORDER] * 23
    assert list(euler.ang_v_index[0]) == [3, 4, 5]


def test_pose_and_velocity_conversions_round_trip_and_match_the_skeleton(euler):
    rng = np.random.default_rng(0)
    for _ in range(3):
        R = _random_pose(rng)
        t = rng.normal(size=3)
        q = euler.pose_to_q(R, t)
        R2, t2 = euler.q_to_pose(q)
        assert np.abs(R2 - R).max() < 1e-12 and np.allclose(t2, t)
        pin.forwardKinematics(euler.model, euler.data, q)
        glob, pos = forward_kinematics(R, euler.skeleton.offsets, t)
        frames_R, frames_p = euler.joint_frames(None, euler.data)
        assert np.abs(frames_R - glob).max() < 1e-12 and np.abs(frames_p - pos).max() < 1e-12
        w = rng.normal(size=(NUM_JOINTS, 3))
        v = euler.velocity_to_v(q, np.array([1.0, 0.5, 0.0]), w)
        assert np.abs(euler.angular_velocity(q, v) - w).max() < 1e-9
        assert np.allclose(euler.root_velocity_world(R[0], v), [1.0, 0.5, 0.0])


def test_euler_mass_matrix_equals_column_wise_rnea(euler):
    model, data = euler.model, euler.data
    rng = np.random.default_rng(1)
    q = euler.pose_to_q(_random_pose(rng), np.array([0.0, 0.0, 1.0]))
    v0 = np.zeros(model.nv)
    M = np.array(pin.crba(model, data, q))
    g = pin.rnea(model, data, q, v0, v0).copy()
    cols = np.stack([pin.rnea(model, data, q, v0, e) - g for e in np.eye(model.nv)], axis=1)
    assert np.abs(M - cols).max() < 1e-9


def test_rotation_targets_are_the_wrapped_euler_pd(euler):
    """kp * wrap(theta_ref - theta) - kd * theta_dot: a reference across the +-pi seam is reached the short way."""
    gains = PDGains()
    R = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    R_ref = R.copy()
    R[3] = rotations.rot_y(np.pi - 0.05)          # spine1 flexion (the first, "y", angle)
    R_ref[3] = rotations.rot_y(-np.pi + 0.05)
    q = euler.pose_to_q(R)
    v = np.zeros(euler.nv)
    v[euler.ang_v_index[5, 1]] = 2.0
    acc = euler.rotation_targets(q, v, R, R_ref, gains)
    expected = gains.kp_rot * wrap_angle(euler.euler(R_ref) - euler.euler(R)) - gains.kd_rot * v[euler.ang_v_index]
    assert np.allclose(acc, expected)
    assert acc[3, 0] == pytest.approx(gains.kp_rot * 0.1, rel=1e-9)     # +0.1 rad, not -2 pi + 0.1
    assert acc[5, 1] == pytest.approx(-gains.kd_rot * 2.0)


def test_physics_on_the_euler_model_stands_quietly():
    """The same QP on the Euler coordinates: 10 s of quiet standing keeps the weight on the feet and the root."""
    opt = PhysicsOptimizer(PhysicsConfig(humanoid=EULER))
    n = 600
    R = np.repeat(opt.humanoid.standing_pose()[None], n, 0)
    S = stack_outputs(run_reference(R, np.zeros((n, NUM_JOINTS, 3)), np.ones((n, 2)), optimizer=opt))
    assert np.all(S["status"] == int(SolverStatus.OK))
    mg = opt.humanoid.total_mass * 9.81
    assert np.abs(S["ground_reaction_force"][30:, 2] - mg).max() < 0.02 * mg
    assert np.linalg.norm(S["root_residual"][30:, :3], axis=1).max() < 0.01 * mg
    assert np.linalg.norm(S["root_translation"][-1] - S["root_translation"][0]) < 1e-3
    glob, pos = forward_kinematics(S["local_rotation"], opt.humanoid.skeleton.offsets, S["root_translation"])
    assert np.abs(pos - S["joint_positions"]).max() < 1e-9


def test_a_turn_through_90_deg_of_heading_locks_the_euler_root_but_not_the_default_model():
    """A reference turning the standing body 120 deg about the vertical. The default (free-flyer) model follows it;
    the original's Euler root (middle angle = heading) stays finite and OK but cannot pass its lock at 90 deg: the
    middle angle creeps towards 90 while the first and last wind up against each other
    (docs/physics.md#the-originals-euler-angle-model). Every joint's rotation is tracked alike here (the ankles'
    too, as the original does): with the default light ankle weight the held feet let the Euler root creep on to
    96 deg."""
    n = 240
    headings = {}
    for cfg in (HumanoidConfig(), EULER):
        opt = PhysicsOptimizer(PhysicsConfig(humanoid=cfg, weights=QPWeights(rotation_ankles=QPWeights().rotation)))
        yaw = np.radians(120.0) * np.clip(np.arange(n) / 120.0, 0.0, 1.0)
        R = np.repeat(opt.humanoid.standing_pose()[None], n, 0)
        R[:, 0] = rotations.rot_z(yaw)
        _, p = forward_kinematics(R, opt.humanoid.skeleton.offsets)
        S = stack_outputs(run_reference(R, np.gradient(p, opt.dt, axis=0), np.ones((n, 2)), optimizer=opt))
        assert np.all(S["status"] == int(SolverStatus.OK)), cfg.joint_model
        assert np.isfinite(S["q"]).all() and np.isfinite(S["joint_torque"]).all()
        headings[cfg.joint_model] = np.degrees(np.arctan2(S["local_rotation"][:, 0, 1, 0],
                                                          S["local_rotation"][:, 0, 0, 0]))
    assert abs(headings["spherical"][-1] - 120.0) < 5.0
    # the lock: at most a hair past 90 deg (90.45 with the deadbeat rotation gain), then back below it
    assert 80.0 < headings["pip_euler"][-1] < 90.0 and headings["pip_euler"].max() < 91.0
