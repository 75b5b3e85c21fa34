"""Virtual IMU synthesis, labels, augmentation and the network input vector (pip_kinematics.core.data.synthesis)."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.nets.network_io import INPUT_DIM, network_input, split_network_input
from pip_kinematics.core.body.skeleton import (FOOT_JOINTS, FULL_JOINTS, IMU_JOINTS, LEAF_JOINTS, MIRROR_JOINTS,
                                          REDUCED_JOINTS)
from pip_kinematics.core.data.imu_errors import NO_ERRORS, REALISTIC
from pip_kinematics.core.data.synthesis import (STAND_LOCAL, TPOSE_LOCAL, hold_variant, make_labels, mirror,
                                                rotate_heading, second_difference, synthesize_imu, with_hold)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # importlib mode: the helper beside this file
from synthetic_motion import standing_motion, stopping_motion, walking_motion  # noqa: E402
from pip_kinematics.core.paths import mocap_dir  # noqa: E402

DT = 1.0 / 60.0
PELVIS = 5
MOCAP = str(mocap_dir())  # $PIP_MOCAP_DIR, else the shared folder beside the checkout


def integrate_twice(acc: np.ndarray, x: np.ndarray, start: int, frames: int, v0=None) -> np.ndarray:
    """Leapfrog double integral of ``acc`` from x[start]; ``v0`` = velocity over [start, start+1] (default: the
    ground-truth frame difference (x[start+1] - x[start]) / dt). Exact for the n = 1 second difference."""
    out = [x[start]]
    v = (x[start + 1] - x[start]) / DT if v0 is None else v0
    for k in range(1, frames + 1):
        out.append(out[-1] + v * DT)
        v = v + acc[start + k] * DT
    return np.array(out)


def smoothed_velocity(x: np.ndarray, start: int, n: int = 4) -> np.ndarray:
    """Ground-truth velocity over [start, start+1] seen through the n = 4 stencil: the n = 4 second difference is
    the n = 1 one averaged with triangle weights (n - |k|) / n^2, k = -(n-1)..n-1, so the consistent initial
    velocity is the same weighted average of the frame differences."""
    k = np.arange(-(n - 1), n)
    w = (n - np.abs(k)) / n**2
    v = (x[start + 1 + k] - x[start + k]) / DT
    return (w[:, None] * v).sum(axis=0)


# --- accelerations ------------------------------------------------------------------------------

def test_second_difference_stencils_and_boundaries():
    x = np.zeros(20)
    x[10] = 1.0  # interior impulse: only the n = 4 stencil sees it, at t = 6, 10, 14
    a = second_difference(x, DT)
    assert np.flatnonzero(a).tolist() == [6, 10, 14]
    assert a[10] == pytest.approx(-2.0 / (4 * DT) ** 2)
    x = np.zeros(20)
    x[2] = 1.0    # near the start: n = 1 at t = 1, 2, 3, n = 4 at t = 6; frame 0 copies frame 1
    a = second_difference(x, DT)
    assert np.flatnonzero(a).tolist() == [0, 1, 2, 3, 6]
    assert a[0] == a[1] == pytest.approx(1.0 / DT**2)
    assert a[2] == pytest.approx(-2.0 / DT**2)
    # exact on quadratics everywhere, including the copied end frames
    t = np.arange(30) * DT
    np.testing.assert_allclose(second_difference(3.0 * t**2 - t, DT), 6.0, atol=1e-8)
    assert np.all(second_difference(np.ones((2, 3)), DT) == 0.0)


def test_quiet_standing_gives_zero_acceleration_everywhere():
    imu = synthesize_imu(standing_motion(90, yaw=0.7))
    assert np.abs(imu.free_acceleration).max() < 1e-9           # every sensor, every frame (boundaries too)
    sway = synthesize_imu(standing_motion(300, sway_m=0.003))    # 3 mm postural sway at 0.3 Hz
    pelvis = np.linalg.norm(sway.free_acceleration[:, PELVIS], axis=-1)
    assert pelvis.max() < 0.05


@pytest.mark.parametrize("start", [0, 40, 119])
def test_double_integral_of_pelvis_acceleration_follows_mount_path(start):
    seq = walking_motion(180, seed=3)
    imu = synthesize_imu(seq)
    x = imu.mount_position[:, PELVIS]
    path = integrate_twice(imu.free_acceleration[:, PELVIS], x, start, 60)   # 1 s, raw initial velocity
    err = np.linalg.norm(path - x[start:start + 61], axis=-1).max()
    assert err < 0.05, f"max deviation {err:.4f} m over 1 s from frame {start}"
    if start >= 3:
        smooth = integrate_twice(imu.free_acceleration[:, PELVIS], x, start, 60, smoothed_velocity(x, start))
        assert np.linalg.norm(smooth - x[start:start + 61], axis=-1).max() < 0.02


def test_orientation_and_mount_points():
    seq = walking_motion(40, seed=1)
    imu = synthesize_imu(seq)
    assert imu.orientation.shape == (40, 6, 3, 3) and imu.free_acceleration.shape == (40, 6, 3)
    np.testing.assert_allclose(imu.orientation, seq.global_rot[:, list(IMU_JOINTS)])
    off = seq.skeleton.imu_mount_offsets
    expect = seq.root_translation + np.einsum("nij,j->ni", seq.global_rot[:, 0], off[PELVIS])
    np.testing.assert_allclose(imu.mount_position[:, PELVIS], expect, atol=1e-12)
    head = seq.positions[:, 15] + np.einsum("nij,j->ni", seq.global_rot[:, 15], off[4])
    np.testing.assert_allclose(imu.mount_position[:, 4], head, atol=1e-12)


def test_synthesize_imu_with_an_error_model_is_seeded_and_leaves_the_mount_points():
    seq = walking_motion(400, seed=2)
    clean = synthesize_imu(seq)
    same = synthesize_imu(seq, errors=NO_ERRORS, rng=0)
    np.testing.assert_array_equal(same.orientation, clean.orientation)
    noisy = synthesize_imu(seq, errors=REALISTIC, rng=7)
    again = synthesize_imu(seq, errors=REALISTIC, rng=7)
    np.testing.assert_array_equal(again.free_acceleration, noisy.free_acceleration)
    np.testing.assert_array_equal(noisy.mount_position, clean.mount_position)
    ang = np.degrees(rot.geodesic_angle(noisy.orientation, clean.orientation))
    assert 1.0 < np.median(ang) < 10.0


def test_hold_blends_a_still_pose_into_and_out_of_a_take():
    seq = walking_motion(120, seed=4)
    start = with_hold(seq, TPOSE_LOCAL, 60, 30, at="start")
    assert start.num_frames == 210
    np.testing.assert_allclose(start.local_rot[:60], np.broadcast_to(np.eye(3), (60, 24, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(start.root_translation[:60, 2], seq.skeleton.pelvis_height)
    np.testing.assert_array_equal(start.local_rot[90:], seq.local_rot)
    end = with_hold(seq, STAND_LOCAL, 60, 30, at="end", face_take=True)
    np.testing.assert_array_equal(end.local_rot[:120], seq.local_rot)
    np.testing.assert_allclose(end.local_rot[-1, 1:], STAND_LOCAL[1:], atol=1e-12)
    fwd = seq.local_rot[-1, 0][:2, 0]
    np.testing.assert_allclose(end.local_rot[-1, 0][:2, 0], fwd / np.linalg.norm(fwd), atol=1e-9)
    for out, blend in ((start, slice(59, 91)), (end, slice(119, 151))):
        # minimum-jerk blend: no joint turns faster than 1.9x its mean rate over the blend (smootherstep's peak)
        r = out.local_rot[blend]
        step = rot.geodesic_angle(r[1:], r[:-1])
        total = rot.geodesic_angle(r[-1], r[0])
        assert np.all(step <= 1.9 * total / (len(r) - 1) + 1e-9)
        assert np.abs(np.diff(out.root_translation[blend], axis=0)).max() < 0.05
    pos = with_hold(seq, STAND_LOCAL, 5, 0, at="start").positions[0]
    assert pos[20, 2] < pos[16, 2] - 0.4 and pos[21, 2] < pos[17, 2] - 0.4   # the stand's wrists hang down


def test_hold_variant_is_a_function_of_its_generator():
    seq = walking_motion(600, seed=5)
    a, how = hold_variant(seq, np.random.default_rng(3))
    b, how_b = hold_variant(seq, np.random.default_rng(3))
    np.testing.assert_array_equal(a.local_rot, b.local_rot)
    assert how == how_b and how["pose"] in ("tpose", "stand") and how["at"] in ("start", "end")
    assert a.num_frames == how["hold_frames"] + how["blend_frames"] + how["motion_frames"]
    assert how["motion_frames"] == 240   # 4 s of the 10 s take


# --- labels ---------------------------------------------------------------------------------------

def test_label_shapes_and_root_frame_values():
    seq = walking_motion(50, seed=4)
    lab = make_labels(seq)
    assert lab.leaf_pos.shape == (50, 5, 3) and lab.full_pos.shape == (50, 23, 3)
    assert lab.reduced_6d.shape == (50, 15, 6) and lab.velocity.shape == (50, 24, 3)
    assert lab.world_velocity.shape == (50, 24, 3) and lab.contact.shape == (50, 2) and lab.contact.dtype == bool
    r0, p = seq.global_rot[:, 0], seq.positions
    t = 17
    np.testing.assert_allclose(lab.full_pos[t], (p[t, 1:] - p[t, 0]) @ r0[t], atol=1e-12)
    np.testing.assert_allclose(lab.leaf_pos[t], lab.full_pos[t, [j - 1 for j in LEAF_JOINTS]])
    np.testing.assert_allclose(rot.sixd_to_matrix(lab.reduced_6d[t]),
                               r0[t].T @ seq.global_rot[t, list(REDUCED_JOINTS)], atol=1e-12)
    np.testing.assert_allclose(lab.velocity[t], (p[t] - p[t - 1]) / DT @ r0[t], atol=1e-9)
    np.testing.assert_allclose(lab.velocity[0], lab.velocity[1])   # frame 0 copies frame 1
    assert len(FULL_JOINTS) == 23


def test_labels_of_a_turned_tpose_glide():
    seq = stopping_motion(20, stop_frame=20, speed=0.6)
    turned = rotate_heading(seq, np.pi / 2)            # now gliding along +y, body facing +y
    lab = make_labels(turned)
    rest = seq.skeleton.rest_positions
    np.testing.assert_allclose(lab.full_pos[5], make_labels(seq).full_pos[5], atol=1e-12)  # root frame: heading-free
    np.testing.assert_allclose(lab.velocity[3, 0], [0.6, 0.0, 0.0], atol=1e-9)            # forward in the root frame
    np.testing.assert_allclose(lab.world_velocity[3, 0], [0.0, 0.6, 0.0], atol=1e-9)
    assert lab.full_pos[0, 0] == pytest.approx(rest[1] - rest[0])


def test_contact_labels_on_a_foot_that_stops():
    lab = make_labels(stopping_motion(60, stop_frame=30, speed=1.0))   # 1.67 cm/frame > u = 0.8 cm, then 0
    assert not lab.contact[:30].any()
    assert lab.contact[31:].all()
    slow = make_labels(stopping_motion(40, stop_frame=40, speed=0.4))   # 0.67 cm/frame < u
    assert slow.contact.all()
    assert make_labels(stopping_motion(60, stop_frame=30)).contact[0].tolist() == [False, False]  # copies frame 1
    assert FOOT_JOINTS == (10, 11)


# --- augmentation -----------------------------------------------------------------------------------

def test_mirror_twice_is_identity_and_mirrors_positions():
    seq = walking_motion(60, seed=5)
    twice = mirror(mirror(seq))
    np.testing.assert_allclose(twice.local_rot, seq.local_rot, atol=1e-14)
    np.testing.assert_allclose(twice.root_translation, seq.root_translation, atol=1e-14)
    m = mirror(seq)
    flip = np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(m.positions, seq.positions[:, list(MIRROR_JOINTS)] * flip, atol=1e-12)
    # the mirrored left forearm sensor is the reflected right forearm sensor
    mi, si = synthesize_imu(m), synthesize_imu(seq)
    M = np.diag(flip)
    np.testing.assert_allclose(mi.orientation[:, 0], M @ si.orientation[:, 1] @ M, atol=1e-12)
    np.testing.assert_allclose(mi.free_acceleration[:, 0], si.free_acceleration[:, 1] * flip, atol=1e-9)


def test_rotate_heading_is_equivariant():
    seq = walking_motion(80, seed=6)
    yaw = 1.1
    rz = rot.rot_z(yaw)
    turned = rotate_heading(seq, yaw)
    np.testing.assert_allclose(turned.positions, seq.positions @ rz.T, atol=1e-12)
    a0, a1 = synthesize_imu(seq), synthesize_imu(turned)
    np.testing.assert_allclose(a1.free_acceleration, a0.free_acceleration @ rz.T, atol=1e-9)
    l0, l1 = make_labels(seq), make_labels(turned)
    for name in ("leaf_pos", "full_pos", "reduced_6d", "velocity"):
        np.testing.assert_allclose(getattr(l1, name), getattr(l0, name), atol=1e-9, err_msg=name)
    x0 = network_input(a0.orientation, a0.free_acceleration)
    x1 = network_input(a1.orientation, a1.free_acceleration)
    np.testing.assert_allclose(x1[:, :63], x0[:, :63], atol=1e-4)   # all but the global root orientation


# --- network input --------------------------------------------------------------------------------------

def test_network_input_layout_on_hand_made_inputs():
    r_root = rot.rot_z(np.pi / 2)                 # root frame x = world y
    ori = np.tile(np.eye(3), (1, 6, 1, 1))
    ori[0, 5] = r_root
    for i in range(5):
        ori[0, i] = r_root @ rot.rot_x(0.1 * (i + 1))
    acc = np.zeros((1, 6, 3))
    acc[0, 5] = [0.0, 1.0, 0.0]                   # root acc along world y = root x
    for i in range(5):
        acc[0, i] = acc[0, 5] + [0.0, 0.0, float(i + 1)]   # leaf i: +(i+1) up relative to the root
    x = network_input(ori, acc)
    assert x.shape == (1, INPUT_DIM) and x.dtype == np.float32
    for i in range(5):
        np.testing.assert_allclose(x[0, 3 * i:3 * i + 3], [0, 0, i + 1], atol=1e-6)
        np.testing.assert_allclose(x[0, 18 + 9 * i:27 + 9 * i], rot.rot_x(0.1 * (i + 1)).reshape(9), atol=1e-6)
    np.testing.assert_allclose(x[0, 15:18], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(x[0, 63:72], [0, -1, 0, 1, 0, 0, 0, 0, 1], atol=1e-6)   # row-major R_root
    acc_back, ori_back = split_network_input(x)
    np.testing.assert_allclose(ori_back[0, 5], r_root, atol=1e-6)
    np.testing.assert_allclose(acc_back[0, 5], [1, 0, 0], atol=1e-6)
    with pytest.raises(ValueError):
        network_input(ori[:, :5], acc[:, :5])


def test_network_input_torch_matches_numpy():
    import torch

    torch.set_num_threads(1)
    imu = synthesize_imu(walking_motion(30, seed=8))
    x_np = network_input(imu.orientation, imu.free_acceleration)
    x_t = network_input(torch.from_numpy(imu.orientation), torch.from_numpy(imu.free_acceleration))
    assert x_t.dtype == torch.float64 and tuple(x_t.shape) == (30, 72)
    np.testing.assert_allclose(x_t.numpy(), x_np, atol=1e-5)


# --- a real take (needs the readers and the shared data) ------------------------------------------------

def _real_take(name: str):
    from pip_kinematics.core.data import load_motion

    path = os.path.join(MOCAP, name)
    if not os.path.exists(path):
        pytest.fail(f"shared take {path} not found (set PIP_SHARED_DIR)", pytrace=False)
    return load_motion(path)


def test_real_take_double_integral_follows_mount_path():
    seq = _real_take("cmu_bvh/07_10.bvh.gz")
    imu = synthesize_imu(seq)
    x = imu.mount_position[:, PELVIS]
    a = imu.free_acceleration[:, PELVIS]
    # CMU mocap has frame-level jitter (n = 1 pelvis acceleration ~11 m/s^2 rms in this walk, ~4.4 with n = 4), so
    # the raw frame difference is a noisy initial velocity: start from the velocity smoothed like the acceleration.
    errs = []
    for start in range(3, seq.num_frames - 61 - 4, 5):
        path = integrate_twice(a, x, start, 60, smoothed_velocity(x, start))
        errs.append(np.linalg.norm(path - x[start:start + 61], axis=-1).max())
    assert len(errs) >= 10 and max(errs) < 0.05, f"max deviation {max(errs):.4f} m over 1 s windows"
    lab = make_labels(seq)
    assert lab.contact.any(axis=1).mean() > 0.5        # walking: mostly at least one foot down


def test_real_quiet_standing_has_no_acceleration_bias():
    seq = _real_take("cmu_amc/127/127_04.amc.gz")      # "walk to run": starts standing still
    imu = synthesize_imu(seq.slice(0, 60))
    x, a = imu.mount_position[:, PELVIS], imu.free_acceleration[:, PELVIS]
    assert np.linalg.norm(np.diff(x, axis=0), axis=-1).mean() * 60 < 0.02     # quiet: < 2 cm/s
    # the 1 s mean (what would integrate to drift) is ~0; per-frame values are real sway + mocap jitter (~0.15 rms)
    assert np.linalg.norm(a.mean(axis=0)) < 0.05
    assert np.sqrt(np.mean(np.sum(a**2, axis=-1))) < 0.5
