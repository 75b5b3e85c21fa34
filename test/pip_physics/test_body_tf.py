"""The physics stage's TF (docs/frames.md#tf): /tf composed from odom down every URDF chain gives the simulated
body's joint positions, /tf_static the sole frames, robot_description the URDF whose links the tree covers."""
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.body.skeleton import JOINT_NAMES, PARENTS
from pip_kinematics.ros import msg_conversions as mc
from pip_physics.core.benchmark import synthetic_reference
from pip_physics.core.humanoid import FOOT_ANKLES
from pip_physics.runtime.physics_stage import all_parameters, physics_cdr, stage_from_params


def _stage(**overrides):
    values = {s.name: s.default for s in all_parameters()}
    values.update(warmup_frames=0, **overrides)
    return stage_from_params(values)


def _global_rotations(local_rot: np.ndarray) -> np.ndarray:
    glob = np.empty_like(local_rot)
    for j in range(len(JOINT_NAMES)):
        glob[j] = local_rot[j] if PARENTS[j] < 0 else glob[PARENTS[j]] @ local_rot[j]
    return glob


def _world_poses(tf_bytes: list[bytes]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{frame: (R, p)} in the tree's root, from serialized TF messages."""
    return mc.tf_tree_poses([deserialize_message(data, TFMessage) for data in tf_bytes])


@pytest.mark.parametrize("prefix", ["", "alice/"])
def test_tf_tree_is_the_simulated_body(prefix):
    stage = _stage(frame_prefix=prefix)
    opt = stage.optimizer
    R, vel, c = synthetic_reference(opt, 40, seed=3)
    latched = stage.latched_cdr()
    worst = 0.0
    for k in range(40):
        out = stage.step(R[k], vel[k], c[k], 10**9 + k * 16_666_667)
        msgs = physics_cdr(10**9 + k * 16_666_667, out, 0, stage.frames, stage.tf)
        poses = _world_poses([msgs["/tf"], latched["/tf_static"]])
        assert set(poses) >= {prefix + "odom", prefix + "l_sole", prefix + "r_sole"}
        got = np.array([poses[prefix + name][1] for name in JOINT_NAMES])
        worst = max(worst, float(np.abs(got - out.joint_positions).max()))
        np.testing.assert_allclose(poses[prefix + "pelvis"][0], out.local_rotation[0], atol=1e-9)
        glob = _global_rotations(out.local_rotation)
        for side, ankle in zip("lr", FOOT_ANKLES):   # the sole frame: the centre of the foot's contact points
            sole = out.joint_positions[ankle] + glob[ankle] @ opt.humanoid.foot_points[ankle].mean(axis=0)
            np.testing.assert_allclose(poses[f"{prefix}{side}_sole"][1], sole, atol=1e-9)
            np.testing.assert_allclose(poses[f"{prefix}{side}_sole"][0], glob[ankle], atol=1e-9)
        stamps = mc.tf_message_to_arrays(deserialize_message(msgs["/tf"], TFMessage))[0]
        assert np.all(stamps == 10**9 + k * 16_666_667)
    assert worst < 1e-6, worst
    # the URDF: every link is a frame of the tree (plain names: the prefix is TF's only, as in
    # robot_state_publisher), every body link has a visual
    urdf = deserialize_message(latched["robot_description"], String).data
    root = ET.fromstring(urdf.split("\n", 1)[1])
    links = {link.get("name"): link for link in root.findall("link")}
    assert {prefix + name for name in links} == set(poses) - {prefix + "odom"}
    assert all(links[name].find("visual") is not None for name in JOINT_NAMES)


def test_tf_off_and_frame_names_follow_the_parameters():
    stage = _stage(publish_tf=False)
    assert stage.tf is None and set(stage.latched_cdr()) == {"robot_description"}
    stage = _stage(base_frame="base_link", left_sole_frame="left_sole_link")
    pose = stage.optimizer.humanoid.standing_pose()
    out = stage.step(pose, np.zeros((24, 3)), np.ones(2), 10**9)
    msgs = physics_cdr(10**9, out, 0, stage.frames, stage.tf)
    poses = _world_poses([msgs["/tf"], stage.latched_cdr()["/tf_static"]])
    assert {"base_link", "left_sole_link", "r_sole"} <= set(poses) and "pelvis" not in poses
    urdf = deserialize_message(stage.latched_cdr()["robot_description"], String).data
    assert '<link name="base_link">' in urdf and '<link name="left_sole_link"' in urdf
    prefix_spec = {spec.name: spec for spec in all_parameters()}["frame_prefix"]
    assert "frame_prefix" in prefix_spec.validate("/alice/") and prefix_spec.validate("alice/") is None
    for clash in ({"left_sole_frame": "left_foot"}, {"base_frame": "odom"}, {"right_sole_frame": "l_sole"}):
        with pytest.raises(ValueError, match="frame"):   # one TF frame would have two parents
            _stage(**clash)
