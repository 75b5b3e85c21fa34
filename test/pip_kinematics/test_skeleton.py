"""Body model core: topology, depth-first map, parametric skeleton, forward kinematics."""
import numpy as np
import pytest
import torch

from pip_kinematics.core.body import rotations as R
from pip_kinematics.core.body import skeleton as S


def test_topology_tables_agree():
    assert len(S.JOINT_NAMES) == len(S.PARENTS) == S.NUM_JOINTS == 24
    assert S.PARENTS[0] == -1 and all(0 <= p < j for j, p in enumerate(S.PARENTS) if j > 0)
    assert len(S.IMU_SITES) == len(S.IMU_JOINTS) == 6 and S.IMU_SITES[S.ROOT_SITE] == "pelvis"
    assert [S.JOINT_NAMES[j] for j in S.IMU_JOINTS] == [
        "left_elbow", "right_elbow", "left_knee", "right_knee", "head", "pelvis"]
    assert sorted(set(S.REDUCED_JOINTS) | set(S.IGNORED_JOINTS)) == list(range(24))
    assert not set(S.REDUCED_JOINTS) & set(S.IGNORED_JOINTS)


def test_depth_first_map_is_a_permutation_consistent_with_parents():
    order = S.DEPTH_FIRST_ORDER
    assert sorted(order) == list(range(24))
    pos = {j: k for k, j in enumerate(order)}
    for j in range(1, 24):
        assert pos[S.PARENTS[j]] < pos[j], "a parent must come before its child"
    # pre-order: each subtree is contiguous
    for j in range(24):
        sub = {j} | {c for c in range(24) if _is_ancestor(j, c)}
        idx = sorted(pos[c] for c in sub)
        assert idx == list(range(idx[0], idx[0] + len(idx)))
    assert [S.SMPL_TO_DEPTH_FIRST[j] for j in order] == list(range(24))


def _is_ancestor(a, c):
    while c > 0:
        c = S.PARENTS[c]
        if c == a:
            return True
    return False


def test_depth_first_order_of_other_tree():
    assert S.depth_first_order((-1, 0, 0, 1, 2, 1)) == (0, 1, 3, 5, 2, 4)


def test_mirror_map_is_an_involution_that_swaps_sides():
    m = S.MIRROR_JOINTS
    assert all(m[m[j]] == j for j in range(24))
    assert S.JOINT_NAMES[m[S.JOINT_INDEX["left_knee"]]] == "right_knee"
    assert m[0] == 0 and m[15] == 15


def test_tpose_fk_gives_the_skeleton_offsets():
    sk = S.Skeleton(1.75)
    glob, pos = S.forward_kinematics(S.tpose(), sk.offsets)
    np.testing.assert_allclose(glob, S.tpose())
    for j in range(1, 24):
        np.testing.assert_allclose(pos[j] - pos[S.PARENTS[j]], sk.offsets[j], atol=1e-12)
    np.testing.assert_allclose(pos + [0, 0, sk.pelvis_height], sk.rest_positions, atol=1e-12)


def test_rest_pose_is_zup_facing_x_with_soles_on_the_floor():
    sk = S.Skeleton(1.75)
    rp = sk.rest_positions
    assert rp[15, 2] > rp[0, 2] > rp[4, 2] > rp[7, 2] > 0           # head above pelvis above knee above ankle
    assert rp[1, 1] > 0 > rp[2, 1] and rp[16, 1] > 0 > rp[17, 1]    # left is +y
    assert rp[10, 0] > rp[7, 0]                                      # toes point forward (+x)
    soles = np.concatenate([rp[a] + sk.foot_contact_points[a] for a in (7, 8)])
    np.testing.assert_allclose(soles[:, 2], 0.0, atol=1e-12)
    top = rp[15, 2] + S.HEAD_TOP_ABOVE_HEAD * sk.scale
    assert top == pytest.approx(1.75)
    np.testing.assert_allclose(rp[list(S.MIRROR_JOINTS)] * [1, -1, 1], rp, atol=1e-12)  # left/right symmetric


@pytest.mark.parametrize("h", [1.5, 1.62, 1.9])
def test_skeleton_scales_with_height(h):
    ref, sk = S.Skeleton(1.75), S.Skeleton(h)
    np.testing.assert_allclose(sk.offsets, ref.offsets * h / 1.75, atol=1e-12)
    np.testing.assert_allclose(sk.rest_positions, ref.rest_positions * h / 1.75, atol=1e-12)
    assert sk.leg_length == pytest.approx(ref.leg_length * h / 1.75)
    np.testing.assert_allclose(sk.imu_mount_offsets, ref.imu_mount_offsets * h / 1.75, atol=1e-12)


@pytest.mark.parametrize("bad", [0.3, 3.0, float("nan")])
def test_skeleton_rejects_implausible_heights(bad):
    with pytest.raises(ValueError):
        S.Skeleton(bad)


def test_fk_known_pose_and_batching():
    sk = S.Skeleton(1.75)
    local = S.tpose()
    local[4] = R.rot_y(np.pi / 2)  # left knee flexed 90 deg about its lateral axis: shank points backwards
    _, pos = S.forward_kinematics(local, sk.offsets)
    shank = sk.offsets[7]
    np.testing.assert_allclose(pos[7] - pos[4], R.rot_y(np.pi / 2) @ shank, atol=1e-12)
    assert pos[7, 0] < pos[4, 0] - 0.3  # the ankle is behind the knee
    rng = np.random.default_rng(7)
    batch = R.axis_angle_to_matrix(0.4 * rng.normal(size=(3, 5, 24, 3)))
    trans = rng.normal(size=(3, 5, 3))
    g, p = S.forward_kinematics(batch, sk.offsets, trans)
    g1, p1 = S.forward_kinematics(batch[1, 2], sk.offsets, trans[1, 2])
    np.testing.assert_allclose(p[1, 2], p1)
    np.testing.assert_allclose(g[1, 2], g1)
    # bone lengths are preserved by any pose
    for j in range(1, 24):
        np.testing.assert_allclose(np.linalg.norm(p[..., j, :] - p[..., S.PARENTS[j], :], axis=-1),
                                   np.linalg.norm(sk.offsets[j]), atol=1e-12)


def test_fk_broadcasts_the_root_and_refuses_bad_shapes():
    sk = S.Skeleton(1.75)
    rng = np.random.default_rng(9)
    local = R.axis_angle_to_matrix(0.4 * rng.normal(size=(6, 24, 3)))
    _, p = S.forward_kinematics(local, sk.offsets, np.array([1.0, -2.0, 0.5]))
    _, p0 = S.forward_kinematics(local, sk.offsets)
    np.testing.assert_allclose(p - p0, np.broadcast_to([1.0, -2.0, 0.5], p.shape), atol=1e-12)
    g, p = S.forward_kinematics(local[:0], sk.offsets)
    assert g.shape == (0, 24, 3, 3) and p.shape == (0, 24, 3)
    with pytest.raises(ValueError, match="local_rot"):
        S.forward_kinematics(local[:, :23], sk.offsets)
    with pytest.raises(ValueError, match="offsets"):
        S.forward_kinematics(local, sk.offsets[:23])
    from pip_kinematics.core import _kernels

    glob, pos = np.empty((1, 24, 3, 3)), np.empty((1, 24, 3))
    bad_parents = np.array(S.PARENTS[1:], dtype=np.int64)
    bad_parents[4] = 7                                            # joint 5's parent after it: not a tree order
    with pytest.raises(ValueError, match="parent of joint 5"):
        _kernels.forward_kinematics(local[:1], sk.offsets, bad_parents, np.zeros((1, 3)), glob, pos)


def test_torch_fk_and_inverse_kinematics_match_numpy():
    sk = S.Skeleton(1.8)
    rng = np.random.default_rng(3)
    local = R.axis_angle_to_matrix(0.5 * rng.normal(size=(4, 24, 3)))
    trans = rng.normal(size=(4, 3))
    g, p = S.forward_kinematics(local, sk.offsets, trans)
    gt, pt = S.forward_kinematics_torch(torch.tensor(local), sk.offsets, torch.tensor(trans))
    np.testing.assert_allclose(pt.numpy(), p, atol=1e-12)
    np.testing.assert_allclose(gt.numpy(), g, atol=1e-12)
    np.testing.assert_allclose(S.global_to_local(g), local, atol=1e-12)
    np.testing.assert_allclose(S.global_to_local(gt).numpy(), local, atol=1e-12)
