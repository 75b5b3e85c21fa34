"""The IMU error model (pip_kinematics.core.data.imu_errors, docs/imu_errors.md): each term on its own, the
seeding rule, the presets and the JSON file form."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data.imu_errors import NO_ERRORS, REALISTIC, ImuErrorModel, apply_imu_errors, error_model

N, FPS, G = 3000, 60.0, 9.81


@pytest.fixture(scope="module")
def moving():
    rng = np.random.default_rng(0)
    ori = rot.so3_exp(np.cumsum(rng.normal(0, 0.02, (N, 6, 3)), axis=0))
    acc = rng.normal(0, 2.0, (N, 6, 3))
    return ori, acc


def rest():
    return np.broadcast_to(np.eye(3), (N, 6, 3, 3)).copy(), np.zeros((N, 6, 3))


def world_error(ori_out, ori):
    return rot.so3_log(ori_out @ np.swapaxes(ori, -1, -2))      # E = R' R^T as a rotation vector


def test_no_errors_is_the_identity(moving):
    ori, acc = moving
    o, a = apply_imu_errors(ori, acc, NO_ERRORS, fps=FPS, rng=1)
    np.testing.assert_array_equal(o, ori)
    np.testing.assert_array_equal(a, acc)
    assert NO_ERRORS.is_zero and not REALISTIC.is_zero


def test_tilt_is_a_world_frame_error_that_leaks_gravity_into_the_free_acceleration():
    ori, acc = rest()
    model = ImuErrorModel(tilt_std_deg=1.0, tilt_tau_s=2.0)
    o, a = apply_imu_errors(ori, acc, model, fps=FPS, rng=2)
    e = world_error(o, ori)
    assert np.abs(e[..., 2]).max() < 1e-12                       # about world x and y only
    assert np.degrees(e[..., :2].std()) == pytest.approx(1.0, rel=0.25)
    # at rest the measured free acceleration is E g e_z - g e_z: |a| = 2 g sin(angle / 2)
    angle = np.linalg.norm(e, axis=-1)
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 2 * G * np.sin(angle / 2), atol=1e-9)
    lag = int(FPS * 2.0)                                         # Gauss-Markov: correlation exp(-1) at tau
    x = e[:, 0, 0]
    corr = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert 0.15 < corr < 0.6


def test_heading_error_is_about_world_z_and_drifts():
    ori, acc = rest()
    model = ImuErrorModel(heading_drift_std_deg_per_min=30.0)
    o, _ = apply_imu_errors(ori, acc, model, fps=FPS, rng=3)
    e = world_error(o, ori)
    assert np.abs(e[..., :2]).max() < 1e-12
    yaw = e[..., 2]
    t = np.arange(N) / FPS
    for s in range(6):
        np.testing.assert_allclose(yaw[:, s], yaw[-1, s] * t / t[-1], atol=1e-9)   # linear in time


def test_mounting_error_is_constant_in_the_bone_frame(moving):
    ori, acc = moving
    o, a = apply_imu_errors(ori, acc, ImuErrorModel(mounting_std_deg=3.0), fps=FPS, rng=4)
    m = np.swapaxes(ori, -1, -2) @ o
    np.testing.assert_allclose(m, np.broadcast_to(m[:1], m.shape), atol=1e-9)
    np.testing.assert_allclose(a, acc, atol=1e-12)               # the filter still knows the sensor's orientation


def test_slip_needs_acceleration(moving):
    model = ImuErrorModel(slip_deg_per_g=2.0)
    ori, acc = rest()
    o, _ = apply_imu_errors(ori, acc, model, fps=FPS, rng=5)
    np.testing.assert_allclose(o, ori, atol=1e-12)
    ori, acc = moving
    o, _ = apply_imu_errors(ori, acc, model, fps=FPS, rng=5)
    assert np.degrees(rot.geodesic_angle(o, ori)).mean() > 0.2


def test_accelerometer_bias_and_noise_in_the_sensor_frame(moving):
    ori, acc = moving
    o, a = apply_imu_errors(ori, acc, ImuErrorModel(acc_bias_std=0.3), fps=FPS, rng=6)
    bias = np.einsum("nsji,nsj->nsi", o, a - acc)
    np.testing.assert_allclose(bias, np.broadcast_to(bias[:1], bias.shape), atol=1e-9)
    _, a = apply_imu_errors(ori, acc, ImuErrorModel(acc_noise_std=0.5), fps=FPS, rng=6)
    assert np.std(a - acc) == pytest.approx(0.5, rel=0.05)


def test_a_draw_is_seeded_and_one_added_term_leaves_the_others(moving):
    ori, acc = moving
    o1, a1 = apply_imu_errors(ori, acc, REALISTIC, fps=FPS, rng=7)
    o2, a2 = apply_imu_errors(ori, acc, REALISTIC, fps=FPS, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(a1, a2)
    tilt = ImuErrorModel(tilt_std_deg=1.0)
    both = ImuErrorModel(tilt_std_deg=1.0, acc_noise_std=0.1)
    np.testing.assert_array_equal(apply_imu_errors(ori, acc, tilt, fps=FPS, rng=8)[0],
                                  apply_imu_errors(ori, acc, both, fps=FPS, rng=8)[0])


def test_realistic_size():
    """The preset's overall size: a few degrees of orientation error, a few tenths of m/s^2 at rest."""
    ori, acc = rest()
    o, a = apply_imu_errors(ori, acc, REALISTIC, fps=FPS, rng=9)
    ang = np.degrees(rot.geodesic_angle(o, ori))
    assert 2.0 < np.median(ang) < 8.0
    assert 0.1 < np.median(np.linalg.norm(a, axis=-1)) < 0.6


def test_presets_files_and_bad_models(tmp_path):
    assert error_model("none") is NO_ERRORS and error_model(None) is NO_ERRORS
    assert error_model("realistic") is REALISTIC
    f = tmp_path / "m.json"
    f.write_text(json.dumps({"tilt_std_deg": 2.0, "mounting_std_deg": 5.0}))
    m = error_model(str(f))
    assert m.tilt_std_deg == 2.0 and m.mounting_std_deg == 5.0 and m.acc_noise_std == 0.0
    assert ImuErrorModel.from_dict(REALISTIC.to_dict()) == REALISTIC
    for text, match in (('{"tilt": 1}', "unknown"), ('{"tilt_std_deg": -1}', ">= 0"), ("[1]", "JSON object"),
                        ("{", "not valid JSON"), ('{"tilt_tau_s": 0}', "> 0"), ('{"jitter_std_deg": "x"}', "number"),
                        ('{"acc_noise_std": NaN}', "finite")):
        f.write_text(text)
        with pytest.raises(ValueError, match=match):
            error_model(str(f))
    with pytest.raises(ValueError, match="not 'none', 'realistic'"):
        error_model(str(tmp_path / "missing.json"))
    f.write_bytes(b" " * (65 * 1024))
    with pytest.raises(ValueError, match="larger than"):
        error_model(str(f))
    with pytest.raises(ValueError, match="expected"):
        apply_imu_errors(np.zeros((3, 6, 3)), np.zeros((3, 6, 3)), REALISTIC, fps=FPS, rng=0)
