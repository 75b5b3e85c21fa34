"""URDF export and JointState conversion."""
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import JOINT_NAMES
from pip_physics.core.humanoid import Humanoid
from pip_physics.core.urdf import (JOINT_AXIS_ORDER, URDF_JOINT_NAMES, from_joint_state_positions, humanoid_urdf,
                                   to_joint_state)

MAIN_FLEXION = {**{j: "y" for j in (1, 2, 4, 5, 7, 8, 10, 11, 3, 6, 9, 12, 15)},
                **{j: "x" for j in (13, 14, 16, 17, 20, 21, 22, 23)}, 18: "z", 19: "z"}


@pytest.fixture(scope="module")
def humanoid():
    return Humanoid()


def test_axis_table_middle_axis_is_not_the_main_flexion_axis():
    assert sorted(JOINT_AXIS_ORDER) == list(range(1, 24))
    for j, order in JOINT_AXIS_ORDER.items():
        assert sorted(order) == ["x", "y", "z"]
        assert order[1] != MAIN_FLEXION[j], JOINT_NAMES[j]
    # arms hang at ~80 deg about x: x must not be the shoulders' middle axis either
    assert JOINT_AXIS_ORDER[16][1] != "x" and JOINT_AXIS_ORDER[17][1] != "x"


def test_urdf_structure_and_pinocchio_fk(humanoid):
    text = humanoid_urdf(humanoid)
    root = ET.fromstring(text.split("\n", 1)[1])
    joints = root.findall("joint")
    rev = [j.get("name") for j in joints if j.get("type") == "revolute"]
    assert tuple(rev) == URDF_JOINT_NAMES and len(rev) == 69
    links = {l.get("name") for l in root.findall("link")}
    assert {"pelvis", "l_sole", "r_sole"} <= links
    model = pin.buildModelFromXML(text)
    assert model.nq == 69
    assert sum(i.mass for i in model.inertias) == pytest.approx(humanoid.total_mass, abs=1e-4)
    rng = np.random.default_rng(0)
    rot = rotations.axis_angle_to_matrix(rng.normal(size=(24, 3)) * 0.7)
    rot[0] = np.eye(3)
    js = to_joint_state(rot)
    q = np.zeros(model.nq)
    for k, name in enumerate(js.name):
        q[model.joints[model.getJointId(name)].idx_q] = js.position[k]
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    qh = humanoid.pose_to_q(rot, np.zeros(3))
    pin.framesForwardKinematics(humanoid.model, humanoid.data, qh)
    for j in range(1, 24):
        p_urdf = data.oMf[model.getFrameId(JOINT_NAMES[j])].translation
        assert np.abs(p_urdf - humanoid.data.oMi[int(humanoid.joint_id[j])].translation).max() < 1e-7
    for name, fid in zip(("l_sole", "r_sole"), humanoid.sole_frame_id):
        assert np.abs(data.oMf[model.getFrameId(name)].translation
                      - humanoid.data.oMf[fid].translation).max() < 1e-7


def test_joint_state_round_trip_rates_and_efforts():
    rng = np.random.default_rng(1)
    rot = rotations.axis_angle_to_matrix(rng.normal(size=(24, 3)) * 0.7)
    omega = rng.normal(size=(24, 3))
    tau = rng.normal(size=(24, 3))
    js = to_joint_state(rot, omega, tau)
    assert js.position.shape == js.velocity.shape == js.effort.shape == (69,)
    assert np.abs(from_joint_state_positions(js.position, rot[0]) - rot).max() < 1e-12
    # power is preserved: sum tau . omega = sum effort * rate
    assert np.dot(js.effort, js.velocity) == pytest.approx(np.sum(tau[1:] * omega[1:]), rel=1e-6)
    # rates: a small step along the Euler rates reproduces the rotation increment
    dt = 1e-6
    rot2 = rot @ rotations.axis_angle_to_matrix(omega * dt)
    js2 = to_joint_state(rot2)
    assert np.allclose((js2.position - js.position) / dt, js.velocity, atol=1e-3)


def test_gimbal_lock_stays_finite_and_pip_faithful_layout():
    rot = np.broadcast_to(np.eye(3), (24, 3, 3)).copy()
    rot[16] = rotations.rot_y(np.pi / 2)                 # shoulder twist exactly at its middle-axis lock
    js = to_joint_state(rot, np.ones((24, 3)), np.ones((24, 3)))
    assert np.all(np.isfinite(js.velocity)) and np.all(np.isfinite(js.effort))
    text = humanoid_urdf(pip_faithful=True)
    model = pin.buildModelFromXML(text)
    assert model.nq == 69 + 6                             # Euler root (3 prismatic + 3 revolute)
