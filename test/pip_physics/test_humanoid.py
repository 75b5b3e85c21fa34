"""Pinocchio humanoid: mass matrix vs RNEA, mass properties, index maps, conversions."""
import numpy as np
import pinocchio as pin
import pytest

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import DEPTH_FIRST_ORDER, JOINT_NAMES, Skeleton, forward_kinematics
from pip_physics.core.humanoid import FOOT_ANKLES, Humanoid, HumanoidConfig


@pytest.fixture(scope="module")
def humanoid():
    return Humanoid()


def _random_q(h, rng):
    rot = rotations.axis_angle_to_matrix(rng.normal(size=(24, 3)) * 0.8)
    return h.pose_to_q(rot, rng.normal(size=3))


def test_dimensions_and_depth_first_index_map(humanoid):
    m = humanoid.model
    assert (m.nq, m.nv) == (99, 75)
    assert m.joints[int(humanoid.joint_id[0])].shortname() == "JointModelFreeFlyer"
    # joint ids follow the depth-first order; names are the SMPL names
    assert [int(humanoid.joint_id[j]) for j in DEPTH_FIRST_ORDER] == list(range(1, 25))
    for j in range(24):
        assert m.names[int(humanoid.joint_id[j])] == JOINT_NAMES[j]
        assert humanoid.smpl_of_joint_id[humanoid.joint_id[j]] == j
    assert humanoid.v_slice[0] == slice(0, 6) and humanoid.q_slice[0] == slice(0, 7)
    covered = np.concatenate([np.arange(s.start, s.stop) for s in humanoid.v_slice])
    assert np.array_equal(np.sort(covered), np.arange(75))


def test_mass_matrix_equals_columnwise_rnea(humanoid):
    m, d = humanoid.model, humanoid.data
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = _random_q(humanoid, rng)
        M = np.array(pin.crba(m, d, q))
        zero = np.zeros(m.nv)
        g = np.array(pin.rnea(m, d, q, zero, zero))
        cols = np.column_stack([np.array(pin.rnea(m, d, q, zero, e)) - g for e in np.eye(m.nv)])
        assert np.abs(M - cols).max() < 1e-9
        assert np.abs(M - M.T).max() < 1e-12          # the optimizer uses crba's output as is
        assert np.linalg.eigvalsh(M)[0] > 0.0


def test_total_mass_and_tpose_com_match_anthropometry(humanoid):
    assert humanoid.total_mass == pytest.approx(70.0, abs=1e-9)
    com = pin.centerOfMass(humanoid.model, humanoid.data, humanoid.neutral())
    assert np.abs(com - humanoid.anthropometric_com_tpose()).max() < 1e-12
    # a plausible adult CoM: ~55-58 % of height, behind the pelvis joint by a few cm
    assert 0.54 * 1.75 < com[2] < 0.59 * 1.75
    assert abs(com[1]) < 1e-12


def test_mass_scales_and_pip_model():
    h = Humanoid(HumanoidConfig(mass_kg=90.0, height_m=1.9))
    assert h.total_mass == pytest.approx(90.0)
    pip_model = Humanoid(HumanoidConfig(mass_model="pip"))
    assert pip_model.total_mass == pytest.approx(40.0, abs=1e-3)
    assert pip_model.body_inertia[0].mass == pytest.approx(15.0 + 2.0 + 1e-4)     # root + spine_2_limb + base
    head = pip_model.body_inertia[15]           # only its three DoF links: 3 x (1e-5 kg, 0.1 kg m^2)
    assert head.mass == pytest.approx(3e-5) and np.allclose(head.inertia, 0.3 * np.eye(3))


def test_config_validation():
    with pytest.raises(ValueError):
        HumanoidConfig(mass_model="rbdl")
    with pytest.raises(ValueError):
        HumanoidConfig(mass_kg=-1.0)
    with pytest.raises(ValueError):
        HumanoidConfig(regularising_inertia=0.0)


def test_forward_kinematics_matches_skeleton(humanoid):
    rng = np.random.default_rng(1)
    rot = rotations.axis_angle_to_matrix(rng.normal(size=(24, 3)) * 0.6)
    t = np.array([0.3, -0.2, 0.9])
    q = humanoid.pose_to_q(rot, t)
    pin.forwardKinematics(humanoid.model, humanoid.data, q)
    _, pos = forward_kinematics(rot, humanoid.skeleton.offsets, t)
    assert np.abs(humanoid.joint_positions() - pos).max() < 1e-12


def test_pose_and_velocity_round_trips(humanoid):
    rng = np.random.default_rng(2)
    rot = rotations.axis_angle_to_matrix(rng.normal(size=(24, 3)))
    t = rng.normal(size=3)
    q = humanoid.pose_to_q(rot, t)
    rot2, t2 = humanoid.q_to_pose(q)
    assert np.abs(rot2 - rot).max() < 1e-12 and np.allclose(t2, t)
    lin, ang = rng.normal(size=3), rng.normal(size=(24, 3))
    v = humanoid.velocity_to_v(q, lin, ang)
    lin2, ang2 = humanoid.v_to_velocity(q, v)
    assert np.allclose(lin2, lin) and np.allclose(ang2, ang)
    # the free-flyer's linear velocity is the pelvis velocity in world once rotated
    pin.forwardKinematics(humanoid.model, humanoid.data, q, v)
    vel = pin.getVelocity(humanoid.model, humanoid.data, int(humanoid.joint_id[0]), pin.LOCAL_WORLD_ALIGNED)
    assert np.allclose(vel.linear, lin)


def test_sole_frames_and_contact_points(humanoid):
    sk = Skeleton(1.75)
    q = humanoid.neutral()
    pin.framesForwardKinematics(humanoid.model, humanoid.data, q)
    for fid, a in zip(humanoid.sole_frame_id, FOOT_ANKLES):
        p = humanoid.data.oMf[fid].translation
        assert p[2] == pytest.approx(0.0, abs=1e-12)              # sole on the floor in the T-pose
        assert np.allclose(p, sk.rest_positions[a] + sk.foot_contact_points[a].mean(axis=0))
