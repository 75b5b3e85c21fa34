"""REP 145 ingest math and calibration solvers (pip_kinematics.core.imu.ingest)."""
from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest
import yaml

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.imu.ingest import (GRAVITY, Calibration, CalibrationSolver, calibrated_orientation,
                                        encode_rep145, free_acceleration, imu_sample_problems, ingest, ingest_quat,
                                        mean_rotation, quaternion_problem, solve_heading, solve_tpose, yaw_only)
from pip_kinematics.core.body.skeleton import IMU_SITES
from pip_kinematics.core.data.synthesis import synthesize_imu

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # importlib mode: the helper beside this file
from synthetic_motion import walking_motion  # noqa: E402


def random_rotations(rng, shape, max_angle=np.pi):
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return rot.so3_exp(axis * rng.uniform(0, max_angle, shape + (1,)))


def small_noise(rng, shape, std_deg):
    return rot.so3_exp(rng.normal(0.0, np.radians(std_deg), shape + (3,)))


@pytest.fixture
def known_cal():
    rng = np.random.default_rng(11)
    return Calibration(rot.rot_z(np.radians(-63.0)), random_rotations(rng, (6,)))


# --- per-frame math --------------------------------------------------------------------------------

def test_specific_force_sign_convention():
    rng = np.random.default_rng(0)
    cal = Calibration(rot.rot_z(0.4), random_rotations(rng, (6,)))
    r_is = random_rotations(rng, (6,))
    at_rest = np.einsum("sji,j->si", r_is, [0.0, 0.0, GRAVITY])   # REP 145: a resting sensor reads +g up
    np.testing.assert_allclose(free_acceleration(r_is, at_rest, cal), 0.0, atol=1e-12)
    np.testing.assert_allclose(free_acceleration(r_is, np.zeros((6, 3)), cal), np.tile([0, 0, -GRAVITY], (6, 1)),
                               atol=1e-12)                           # free fall reads 0: a = g_vec
    # identity calibration, level sensor accelerating forward at 2 m/s^2: f = a - g
    f = np.tile([2.0, 0.0, GRAVITY], (6, 1))
    np.testing.assert_allclose(free_acceleration(np.tile(np.eye(3), (6, 1, 1)), f, Calibration()),
                               np.tile([2.0, 0.0, 0.0], (6, 1)), atol=1e-12)


def test_ingest_inverts_encode_rep145(known_cal):
    rng = np.random.default_rng(1)
    imu = synthesize_imu(walking_motion(120, seed=2))
    for cal in (known_cal, Calibration(random_rotations(rng, ()), random_rotations(rng, (6,)))):  # general R_MI
        r_is, f_s = encode_rep145(imu.orientation, imu.free_acceleration, cal)
        r_mb, a_m = ingest(r_is, f_s, cal)
        assert rot.geodesic_angle(r_mb, imu.orientation).max() < 1e-6
        assert np.abs(a_m - imu.free_acceleration).max() < 1e-6
        # the sensor orientation really differs from the bone orientation (mounting + heading)
        assert rot.geodesic_angle(r_is, imu.orientation).min() > 1e-3
    q_mb, a_m = ingest_quat(rot.matrix_to_quat(r_is), f_s, cal)
    assert rot.geodesic_angle(rot.quat_to_matrix(q_mb), imu.orientation).max() < 1e-6


def test_calibrated_orientation_formula(known_cal):
    rng = np.random.default_rng(2)
    r_is = random_rotations(rng, (4, 6))
    expect = known_cal.heading @ r_is @ known_cal.device_to_bone
    np.testing.assert_allclose(calibrated_orientation(r_is, known_cal), expect, atol=1e-14)


# --- calibration object ------------------------------------------------------------------------------

def test_calibration_persistence_round_trip(known_cal, tmp_path):
    d = known_cal.to_dict()
    assert set(d["device_to_bone_xyzw"]) == set(IMU_SITES)
    path = tmp_path / "calibration.yaml"
    path.write_text(yaml.safe_dump(d))
    back = Calibration.from_dict(yaml.safe_load(path.read_text()))
    h, sb = known_cal.angle_errors(back)
    assert h < 1e-12 and sb.max() < 1e-12
    assert Calibration.from_dict(json.loads(json.dumps(d))).angle_errors(known_cal)[0] < 1e-12


def test_calibration_validation():
    with pytest.raises(ValueError, match="heading"):
        Calibration(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="device_to_bone"):
        Calibration(np.eye(3), np.tile(np.eye(3), (5, 1, 1)))
    d = Calibration().to_dict()
    del d["device_to_bone_xyzw"]["head"]
    with pytest.raises(ValueError, match="head"):
        Calibration.from_dict(d)
    d = Calibration().to_dict()
    d["heading_xyzw"] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(ValueError, match="heading_xyzw.*norm"):
        Calibration.from_dict(d)
    with pytest.raises(ValueError, match="missing field"):
        Calibration.from_dict({})
    cal = Calibration()
    with pytest.raises(ValueError):
        cal.heading[0, 0] = 2.0  # read-only


# --- solvers -----------------------------------------------------------------------------------------

def simulate_calibration_phases(cal, rng, *, seconds=3.0, fps=60.0, noise_deg=2.0, outlier_frac=0.05):
    """R_IS samples of a heading phase (pelvis sensor held aligned with the world) and a T-pose phase."""
    k = int(seconds * fps)
    r_mi_t = cal.heading.T
    # heading phase: the reference sensor's R_MS ~ I (hand-held jitter); others anywhere
    r_ms = small_noise(rng, (k,), noise_deg)
    heading = random_rotations(rng, (k, 6))
    heading[:, 5] = r_mi_t @ r_ms
    # T-pose: bones ~ I (sway), sensors R_IS = R_MI^T R_MB R_SB^T
    r_mb = small_noise(rng, (k, 6), noise_deg)
    tpose = r_mi_t @ r_mb @ np.swapaxes(cal.device_to_bone, -1, -2)
    for arr in (heading[:, 5], tpose):   # views: edited in place
        bad = rng.random(arr.shape[:-2]) < outlier_frac   # glitches: 40 degree spikes
        arr[bad] = arr[bad] @ rot.rot_x(np.full(int(bad.sum()), np.radians(40.0)))
    return heading, tpose


def test_calibration_solved_from_noisy_phases_within_one_degree(known_cal):
    rng = np.random.default_rng(5)
    heading_samples, tpose_samples = simulate_calibration_phases(known_cal, rng)
    stamps = 100.0 + np.arange(len(heading_samples)) / 60.0
    s = CalibrationSolver("heading", 2.9, reference_sensor=5)
    done = [s.add_sample(t, r) for t, r in zip(stamps, heading_samples)]
    assert done[-1] and not done[0]
    res_h = s.finish()
    s = CalibrationSolver("tpose", 2.9)
    for t, r in zip(stamps, tpose_samples):
        s.add_sample(t, r)
    res = s.finish(res_h.calibration)
    h, sb = known_cal.angle_errors(res.calibration)
    assert np.degrees(h) < 1.0 and np.degrees(sb).max() < 1.0, (np.degrees(h), np.degrees(sb))
    assert res.num_rejected > 0 and res.spread_rms_deg < 5.0 and not res.warnings
    # the solved calibration maps the T-pose to identity bones
    r_mb = calibrated_orientation(tpose_samples, res.calibration)
    assert np.degrees(rot.geodesic_angle(mean_rotation(r_mb).mean, np.eye(3))).max() < 1.0
    # heading-only projection on a z-up reference gives the same answer
    h2 = solve_heading(heading_samples[:, 5], heading_only=True)
    assert np.degrees(rot.geodesic_angle(h2, known_cal.heading)) < 1.0
    assert np.degrees(rot.geodesic_angle(solve_tpose(tpose_samples, h2), known_cal.device_to_bone)).max() < 1.0


def test_solver_rejects_bad_samples_and_flags_motion():
    s = CalibrationSolver("tpose", 0.5, min_samples=5)
    rng = np.random.default_rng(3)
    nan = np.full((6, 3, 3), np.nan)
    s.add_sample(0.0, nan)
    assert s.num_rejected == 1 and s.num_samples == 0
    for i in range(40):   # a subject who turns by 60 degrees while "holding" the pose
        s.add_sample(i / 60.0, np.tile(rot.rot_z(np.radians(1.5 * i)), (6, 1, 1)) @ small_noise(rng, (6,), 0.5))
    res = s.finish()
    assert res.warnings and "moved" in res.warnings[0]
    with pytest.raises(ValueError, match="need"):
        CalibrationSolver("heading", 1.0).finish()
    with pytest.raises(ValueError, match="step"):
        CalibrationSolver("zero")


def test_mean_rotation_and_yaw_projection():
    rng = np.random.default_rng(4)
    truth = random_rotations(rng, (2,))
    samples = truth @ small_noise(rng, (200, 2), 1.0)
    samples[:20] = samples[:20] @ rot.rot_y(np.full((20, 2), 1.0))   # 10 % outliers at 57 degrees
    m = mean_rotation(samples)
    assert np.degrees(rot.geodesic_angle(m.mean, truth)).max() < 0.3
    assert not m.inliers[:20].any() and m.inliers[20:].mean() > 0.99
    plain = mean_rotation(samples, outlier_deg=None)
    assert np.degrees(rot.geodesic_angle(plain.mean, truth)).max() > 3.0   # the robust step matters
    tilted = rot.rot_z(0.8) @ rot.rot_x(0.05)
    np.testing.assert_allclose(yaw_only(tilted), rot.rot_z(0.8), atol=2e-3)


# --- validation helpers ------------------------------------------------------------------------------

def test_quaternion_and_sample_checks():
    assert quaternion_problem([0, 0, 0, 1]) is None
    assert "not finite" in quaternion_problem([0, np.nan, 0, 1])
    assert "norm" in quaternion_problem([0, 0, 0, 0.9])
    assert quaternion_problem([0, 0, 0, 1.0005]) is None
    assert "4 components" in quaternion_problem([0, 0, 1])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (6, 1))
    f = np.tile([0.0, 0.0, GRAVITY], (6, 1))
    assert imu_sample_problems(q, f) == []
    q[2] = [0, 0, 0, 0]
    f[4, 0] = np.inf
    f[5] = [0, 0, 400.0]
    problems = imu_sample_problems(q, f)
    assert len(problems) == 3
    assert problems[0].startswith("left_shank: orientation")
    assert problems[1] == "head: linear_acceleration is not finite"
    assert problems[2].startswith("pelvis: |linear_acceleration| 400.0")
    assert "expected" in imu_sample_problems(q[:5], f)[0]
