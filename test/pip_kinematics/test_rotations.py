"""Rotation module: round trips between every representation and known values."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from pip_kinematics.core.body import rotations as R


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def mats(rng):
    return R.quat_to_matrix(R.quat_normalize(rng.normal(size=(4, 5, 4))))


def test_matrices_are_rotations(mats):
    eye = np.broadcast_to(np.eye(3), mats.shape)
    np.testing.assert_allclose(np.swapaxes(mats, -1, -2) @ mats, eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(mats), 1.0, atol=1e-12)


@pytest.mark.parametrize("fwd,inv", [
    (R.matrix_to_quat, R.quat_to_matrix),
    (R.matrix_to_quat_wxyz, R.quat_wxyz_to_matrix),
    (R.matrix_to_axis_angle, R.axis_angle_to_matrix),
    (R.so3_log, R.so3_exp),
    (R.matrix_to_sixd, R.sixd_to_matrix),
    (lambda m: R.matrix_to_euler(m, "XYZ"), lambda e: R.euler_to_matrix(e, "XYZ")),
    (lambda m: R.matrix_to_euler(m, "zyx"), lambda e: R.euler_to_matrix(e, "zyx")),
])
def test_round_trips_preserve_shape_and_value(mats, fwd, inv):
    back = inv(fwd(mats))
    assert back.shape == mats.shape
    np.testing.assert_allclose(back, mats, atol=1e-10)


def test_known_values():
    # 90 degrees about z maps x to y (right-handed, REP 103)
    rz = R.rot_z(np.pi / 2)
    np.testing.assert_allclose(rz @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    # ROS-order quaternion of that rotation
    np.testing.assert_allclose(R.matrix_to_quat(rz), [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(R.matrix_to_quat_wxyz(rz), [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(R.matrix_to_axis_angle(R.rot_x(0.3)), [0.3, 0, 0], atol=1e-12)
    # 6D of identity is the first two columns
    np.testing.assert_allclose(R.matrix_to_sixd(np.eye(3)), [1, 0, 0, 0, 1, 0])
    # intrinsic XYZ equals Rx @ Ry @ Rz
    a = np.array([0.1, -0.4, 0.7])
    np.testing.assert_allclose(R.euler_to_matrix(a, "XYZ"), R.rot_x(a[0]) @ R.rot_y(a[1]) @ R.rot_z(a[2]), atol=1e-12)
    np.testing.assert_allclose(R.skew([1.0, 2.0, 3.0]) @ [4.0, 5.0, 6.0], np.cross([1, 2, 3], [4, 5, 6]))


def test_geodesic_angle_known_and_symmetric(mats):
    np.testing.assert_allclose(R.geodesic_angle(np.eye(3), R.rot_y(2.5)), 2.5, atol=1e-12)
    np.testing.assert_allclose(R.geodesic_angle(np.eye(3), R.rot_y(np.pi)), np.pi, atol=1e-7)
    np.testing.assert_allclose(R.geodesic_angle(mats, mats), 0.0, atol=1e-7)
    np.testing.assert_allclose(R.geodesic_angle(mats, mats[::-1]), R.geodesic_angle(mats[::-1], mats), atol=1e-12)


def test_sixd_gram_schmidt_orthonormalises_noisy_input(mats, rng):
    noisy = R.matrix_to_sixd(mats) + 0.05 * rng.normal(size=mats.shape[:-2] + (6,))
    out = R.sixd_to_matrix(noisy)
    np.testing.assert_allclose(np.swapaxes(out, -1, -2) @ out, np.broadcast_to(np.eye(3), out.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)


def test_quaternion_validation_rejects_zero_and_nan():
    with pytest.raises(ValueError):
        R.quat_normalize([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        R.quat_normalize([np.nan, 0.0, 0.0, 1.0])


def test_torch_side_matches_numpy(mats):
    six = R.matrix_to_sixd(mats)
    t = R.torch_sixd_to_matrix(torch.tensor(six))
    np.testing.assert_allclose(t.numpy(), mats, atol=1e-10)
    np.testing.assert_allclose(R.torch_matrix_to_sixd(torch.tensor(mats)).numpy(), six, atol=1e-12)
    ang = R.torch_geodesic_angle(torch.tensor(mats), torch.tensor(mats[::-1].copy()))
    np.testing.assert_allclose(ang.numpy(), R.geodesic_angle(mats, mats[::-1]), atol=1e-6)


def test_project_to_so3_fixes_scaled_matrix(mats):
    np.testing.assert_allclose(R.project_to_so3(1.3 * mats), mats, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-np.pi + 1e-3, np.pi - 1e-3), min_size=3, max_size=3))
def test_log_exp_is_identity_inside_the_ball(v):
    v = np.asarray(v)
    if np.linalg.norm(v) >= np.pi - 1e-3:
        v = v / np.linalg.norm(v) * (np.pi - 1e-2)
    np.testing.assert_allclose(R.so3_log(R.so3_exp(v)), v, atol=1e-9)


def test_quat_slerp_matches_scipy_and_takes_the_short_way(rng):
    from scipy.spatial.transform import Rotation, Slerp

    q = R.quat_normalize(rng.normal(size=(2, 4)))
    t = np.linspace(0.0, 1.0, 7)
    ref = Slerp([0.0, 1.0], Rotation.from_quat(q))(t).as_matrix()
    out = R.quat_to_matrix(R.quat_slerp(q[0], -q[1], t))  # -q1 is the same rotation: still the short arc
    np.testing.assert_allclose(out, ref, atol=1e-10)
    np.testing.assert_allclose(R.quat_slerp(q[0], q[0], 0.3), q[0], atol=1e-12)


def test_matrix_to_quat_kernel_equals_scipy_and_falls_back_for_non_rotations():
    """The compiled path gives scipy's quaternions (w >= 0) on rotations, the half-turns included; anything that
    is not a rotation within 1e-9 takes scipy's path whole (its projection, its errors)."""
    from scipy.spatial.transform import Rotation

    rs = Rotation.random(2000, random_state=3).as_matrix()
    turns = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
             Rotation.from_rotvec([0.3, -0.2, np.pi - 1e-9]).as_matrix()]
    rs = np.concatenate([rs, turns]).reshape(5, 401, 3, 3)                       # any leading shape
    ref = R.quat_canonical(Rotation.from_matrix(rs.reshape(-1, 3, 3)).as_quat()).reshape(5, 401, 4)
    got = R.matrix_to_quat(rs)
    assert got.shape == (5, 401, 4) and np.all(got[..., 3] >= 0)
    np.testing.assert_allclose(got, ref, rtol=0, atol=5e-16)
    off = rs[0, :20] * (1 + 1e-6)                                                # not orthonormal
    np.testing.assert_array_equal(R.matrix_to_quat(off), R.quat_canonical(Rotation.from_matrix(off).as_quat()))
    mixed = np.concatenate([rs[0, :3], -rs[0, 3:4]])                             # one reflection in the batch
    with pytest.raises(ValueError):
        R.matrix_to_quat(mixed)
    with pytest.raises(np.linalg.LinAlgError), np.errstate(invalid="ignore"):
        R.matrix_to_quat(np.full((1, 3, 3), np.nan))
