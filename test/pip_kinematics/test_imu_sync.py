"""ImuSynchronizer (pip_kinematics.core.imu.imu_sync): grouping, every bad-input case, timeouts, rates, resampling."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.imu.imu_sync import DROP_CAUSES, EVENTS, ImuSyncConfig, ImuSynchronizer, slerp, site_index

N = 6
P60 = 1e9 / 60.0
T0 = 5_000_000_000  # 5 s: any positive stamp


def stamps60(k: int) -> int:
    return T0 + int(round(k * P60))


def quats(k: int, rate: float = 60.0) -> np.ndarray:
    """Distinct unit quaternions per sensor, rotating about z at 1 rad/s (sensor i offset by 0.1 i rad)."""
    t = k / rate
    ang = t + 0.1 * np.arange(N)
    return rot.matrix_to_quat(rot.rot_z(ang))


def forces(k: int, rate: float = 60.0) -> np.ndarray:
    t = k / rate
    f = np.zeros((N, 3))
    f[:, 2] = 9.81 + 0.5 * t
    f[:, 0] = np.arange(N) * 0.1 + t
    return f


def feed(sync: ImuSynchronizer, k: int, stamp: int | None = None, *, rate: float = 60.0, skew_ns=None,
         order=None, skip=()) -> list:
    """All sensors' samples of frame k (optionally skewed per sensor, in a given arrival order)."""
    stamp = stamps60(k) if stamp is None else stamp
    q, f = quats(k, rate), forces(k, rate)
    out = []
    for i in (range(N) if order is None else order):
        if i in skip:
            continue
        s = stamp + (0 if skew_ns is None else int(skew_ns[i]))
        out += sync.add(i, s, q[i], f[i])
    return out


def run60(sync: ImuSynchronizer, ks, **kw) -> list:
    out = []
    for k in ks:
        out += feed(sync, k, **kw)
    return out


def assert_no_drops(sync: ImuSynchronizer) -> None:
    assert sync.total_drops == 0, sync.drops


# --- config ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kw", [
    {"tolerance_s": 0.0}, {"tolerance_s": float("nan")}, {"quaternion_norm_tolerance": 0.0},
    {"sensor_timeout_s": -1.0}, {"output_rate_hz": 0.0}, {"input_rate_hz": 0.5}, {"stamp_sensor": 6},
    {"rate_min_intervals": 20}, {"max_queue": 1}, {"num_sensors": 0}, {"sensor_timeout_s": 0.005},
    {"max_specific_force": -1.0}, {"rate_tolerance": 0.9},
])
def test_config_rejects_invalid_values(kw):
    with pytest.raises(ValueError):
        ImuSyncConfig(**kw)


def test_site_index():
    assert site_index("pelvis") == 5
    with pytest.raises(ValueError, match="unknown IMU site"):
        site_index("tail")


# --- grouping ----------------------------------------------------------------------------------------------

def test_identical_stamps_pass_through_exactly_after_a_short_hold():
    sync = ImuSynchronizer()
    hold = sync.config.rate_min_intervals
    out = run60(sync, range(hold))
    assert out == [], "the first frames are held until the rate is known"
    out = feed(sync, hold)
    assert [f.stamp_ns for f in out] == [stamps60(k) for k in range(hold + 1)]
    out += run60(sync, range(hold + 1, 60))
    assert [f.stamp_ns for f in out] == [stamps60(k) for k in range(60)]
    for k, fr in enumerate(out):
        assert not fr.resampled
        np.testing.assert_array_equal(fr.quat_xyzw, quats(k))   # bit-exact: unit inputs are not renormalised
        np.testing.assert_array_equal(fr.specific_force, forces(k))
        np.testing.assert_allclose(fr.r_is, rot.quat_to_matrix(quats(k)))
    assert sync.input_rate_hz == pytest.approx(60.0, rel=1e-6)
    assert sync.resampling is False
    assert_no_drops(sync)
    assert sync.frames_in == sync.frames_out == 60
    assert sync.events["frame_gap"] == 0


def test_five_ms_inter_sensor_skew_and_jitter_still_group():
    rng = np.random.default_rng(0)
    sync = ImuSynchronizer()
    skew = np.linspace(0.0, 5e6, N)  # sensor i late by up to 5 ms; the pelvis (stamp sensor) is the latest
    out = []
    for k in range(120):
        jitter = rng.uniform(-1e6, 1e6, N)
        jitter[5] = 0.0
        out += feed(sync, k, skew_ns=skew + jitter, order=rng.permutation(N))
    assert_no_drops(sync)
    assert len(out) == 120
    assert [f.stamp_ns for f in out] == [stamps60(k) + int(skew[5]) for k in range(120)]
    np.testing.assert_array_equal(out[10].sensor_stamps_ns[5], out[10].stamp_ns)


def test_sensors_arriving_frames_apart_still_group():
    """A sensor whose messages arrive late (but with correct stamps) is matched by stamp, not arrival."""
    sync = ImuSynchronizer()
    out = []
    q = {k: quats(k) for k in range(40)}
    for k in range(40):
        for i in range(5):
            out += sync.add(i, stamps60(k), q[k][i], forces(k)[i])
        if k >= 6:                          # the pelvis lags six frames behind
            j = k - 6
            out += sync.add(5, stamps60(j), q[j][5], forces(j)[5])
    assert_no_drops(sync)
    assert [f.stamp_ns for f in out] == [stamps60(k) for k in range(34)]


# --- bad input ---------------------------------------------------------------------------------------------

def test_nan_sample_is_dropped_and_output_resumes():
    sync = ImuSynchronizer()
    out = run60(sync, range(10))
    q, f = quats(10), forces(10).copy()
    f[2, 1] = np.nan
    for i in range(N):
        out += sync.add(i, stamps60(10), q[i], f[i])
    assert sync.drops["nan"] == 1
    out += run60(sync, range(11, 20))
    assert sync.drops["nan"] == 1
    assert sync.drops["unmatched"] == 5          # the five good samples of frame 10 find no partner
    stamps = [fr.stamp_ns for fr in out]
    assert stamps60(10) not in stamps and stamps[-1] == stamps60(19) and len(stamps) == 19
    assert sync.events["frame_gap"] == 1 and sync.events["missing_frames"] == 1


def test_nan_quaternion_and_last_drops():
    sync = ImuSynchronizer()
    sync.add(0, T0, [np.nan, 0, 0, 1], [0, 0, 9.81])
    assert sync.drops["nan"] == 1 and sync.drops_by_sensor[0] == 1
    assert [(d.sensor, d.cause) for d in sync.last_drops] == [(0, "nan")]


def test_non_unit_quaternion_dropped_small_error_renormalised():
    sync = ImuSynchronizer()
    run60(sync, range(12))
    bad = np.array([0.0, 0.0, 0.0, 1.5])
    assert sync.add(3, stamps60(12), bad, forces(12)[3]) == []
    assert sync.drops["bad_quaternion"] == 1
    assert "norm 1.5" in sync.last_drops[0].detail
    # 0.2% off: within the 1% tolerance -> renormalised and used
    out = []
    for i in range(N):
        out += sync.add(i, stamps60(13), quats(13)[i] * (1.002 if i == 3 else 1.0), forces(13)[i])
    assert len(out) == 1
    assert np.linalg.norm(out[0].quat_xyzw[3]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(out[0].quat_xyzw[3], quats(13)[3], atol=1e-12)
    assert sync.drops["bad_quaternion"] == 1


def test_zero_stamp_and_out_of_range_force():
    sync = ImuSynchronizer()
    sync.add(1, 0, quats(0)[1], forces(0)[1])
    sync.add(1, T0, quats(0)[1], [200.0, 0.0, 0.0])
    assert sync.drops["zero_stamp"] == 1 and sync.drops["out_of_range"] == 1
    sync = ImuSynchronizer(ImuSyncConfig(max_specific_force=0.0))  # check disabled
    sync.add(1, T0, quats(0)[1], [1e4, 0.0, 0.0])
    assert sync.total_drops == 0


def test_duplicated_messages_are_counted_and_ignored():
    sync = ImuSynchronizer()
    out = []
    for k in range(30):
        out += feed(sync, k)
        if k % 5 == 0:
            out += feed(sync, k)                        # the whole frame re-sent
    assert sync.drops["duplicate"] == 6 * 6
    assert [f.stamp_ns for f in out] == [stamps60(k) for k in range(30)]
    assert sync.drops["unmatched"] == 0


def test_stamp_going_backwards_is_dropped_and_output_resumes():
    sync = ImuSynchronizer()
    out = run60(sync, range(10))
    out += sync.add(4, stamps60(8), quats(8)[4], forces(8)[4])   # 2 frames in the past
    assert sync.drops["stamp_backwards"] == 1
    assert "ms before" in sync.last_drops[0].detail
    out += run60(sync, range(10, 20))
    assert [f.stamp_ns for f in out] == [stamps60(k) for k in range(20)]
    assert sync.drops["stamp_backwards"] == 1 and sync.total_drops == 1


def test_clock_restart_resets_after_consecutive_far_backward_samples():
    sync = ImuSynchronizer()
    out = run60(sync, range(180))                       # 3 s
    restart = run60(sync, range(0, 30))                 # the same stamps again (a replay restarted)
    assert sync.events["time_reset"] == 1
    # every sensor's first two far-back samples are dropped (frames 0 and 1), the third resets the stream
    assert sync.drops["stamp_backwards"] == 2 * N
    assert [f.stamp_ns for f in restart] == [stamps60(k) for k in range(2, 30)], "output resumes after the reset"
    assert len(out) == 180


def test_reject_counts_caller_side_causes():
    sync = ImuSynchronizer()
    sync.reject(2, "no_orientation", T0, "orientation_covariance[0] == -1")
    assert sync.drops["no_orientation"] == 1 and sync.drops_by_sensor[2] == 1
    with pytest.raises(ValueError):
        sync.reject(2, "bogus")


def test_programming_errors_raise():
    sync = ImuSynchronizer()
    with pytest.raises(ValueError):
        sync.add(6, T0, [0, 0, 0, 1], [0, 0, 9.81])
    with pytest.raises(ValueError):
        sync.add(0, T0, [0, 0, 1], [0, 0, 9.81])


def test_counters_have_every_cause_and_event():
    c = ImuSynchronizer().counters()
    assert all(f"drop:{k}" in c for k in DROP_CAUSES) and all(f"event:{k}" in c for k in EVENTS)
    assert {"frames_in", "frames_out", "samples_accepted"} <= set(c)


# --- silent sensors -----------------------------------------------------------------------------------------

def test_sensor_silent_for_one_second_times_out_then_output_resumes():
    sync = ImuSynchronizer(ImuSyncConfig(sensor_timeout_s=0.5))
    out = run60(sync, range(60))
    silent_from, back_at = 60, 120                      # sensor 2 silent for 1 s
    during = []
    states = []
    for k in range(silent_from, back_at):
        during += feed(sync, k, skip=(2,))
        states.append(2 in sync.timed_out)
    assert during == [], "no frame without all six sensors"
    assert sync.events["sensor_timeout"] == 1
    assert not states[0] and states[-1] and sum(states) >= 25  # timed out after 0.5 s of silence
    assert sync.drops["incomplete"] > 0
    after = run60(sync, range(back_at, 150))
    assert 2 not in sync.timed_out and sync.events["sensor_resumed"] == 1
    assert [f.stamp_ns for f in after] == [stamps60(k) for k in range(back_at, 150)]
    assert sync.events["missing_frames"] == back_at - silent_from
    assert sync.events["frame_gap"] == 1
    # every sample of the five other sensors during the silence was discarded, none emitted
    assert sync.drops["incomplete"] + sync.drops["unmatched"] == 5 * (back_at - silent_from)


def test_sensor_never_seen_times_out():
    sync = ImuSynchronizer(ImuSyncConfig(sensor_timeout_s=0.2))
    for k in range(30):
        assert feed(sync, k, skip=(0,)) == []
    assert sync.timed_out == {0}


def test_late_delivery_within_timeout_is_not_lost():
    sync = ImuSynchronizer(ImuSyncConfig(sensor_timeout_s=0.5))
    out = run60(sync, range(10))
    for k in range(10, 22):                             # 0.2 s without sensor 1 ...
        out += feed(sync, k, skip=(1,))
    for k in range(10, 22):                             # ... then its samples arrive late, in one burst
        out += sync.add(1, stamps60(k), quats(k)[1], forces(k)[1])
    assert_no_drops(sync)
    assert [f.stamp_ns for f in out] == [stamps60(k) for k in range(22)]


def test_queue_overflow_is_bounded_and_counted():
    sync = ImuSynchronizer(ImuSyncConfig(max_queue=10, sensor_timeout_s=10.0))
    for k in range(30):
        feed(sync, k, skip=(5,))
    assert sync.drops["overflow"] == 5 * 20
    assert max(len(q) for q in sync._queues) == 10


# --- rates and resampling -----------------------------------------------------------------------------------

def stream(sync: ImuSynchronizer, rate: float, seconds: float, t0: int = T0, start_k: int = 0) -> list:
    out = []
    for k in range(start_k, start_k + int(round(seconds * rate))):
        out += feed(sync, k, stamp=t0 + int(round(k * 1e9 / rate)), rate=rate)
    return out


@pytest.mark.parametrize("rate", [100.0, 120.0, 30.0, 200.0])
def test_other_rates_are_resampled_onto_the_60hz_grid(rate):
    sync = ImuSynchronizer()
    out = stream(sync, rate, 2.0)
    assert sync.resampling is True and sync.input_rate_hz == pytest.approx(rate, rel=1e-3)
    assert all(f.resampled for f in out)
    stamps = np.array([f.stamp_ns for f in out])
    assert stamps[0] == T0
    np.testing.assert_array_equal(stamps, T0 + np.round(np.arange(len(out)) * P60).astype(np.int64))
    last_input = T0 + int(round((int(round(2.0 * rate)) - 1) * 1e9 / rate))
    assert stamps[-1] <= last_input < stamps[-1] + P60
    for fr in out:                                     # slerp of a constant-rate rotation is exact
        t = (fr.stamp_ns - T0) * 1e-9
        expect_q = rot.matrix_to_quat(rot.rot_z(t + 0.1 * np.arange(N)))
        assert np.abs(np.abs(np.sum(fr.quat_xyzw * expect_q, axis=1)) - 1.0).max() < 1e-9
        np.testing.assert_allclose(fr.specific_force[:, 2], 9.81 + 0.5 * t, atol=1e-9)  # linear: exact
        np.testing.assert_allclose(fr.specific_force[:, 0], np.arange(N) * 0.1 + t, atol=1e-9)
    assert_no_drops(sync)
    assert sync.events["frame_gap"] == 0


def test_jittery_start_and_bursts_do_not_flip_the_mode():
    """Stamps taken on receive: a late start (two short intervals), then jitter and a burst mid-stream."""
    rng = np.random.default_rng(1)
    t = [stamps60(k) + int(rng.uniform(-2e6, 2e6)) for k in range(300)]
    t[0] -= 14_000_000                                 # frames 0..2 arrived in a burst
    t[1] -= 8_000_000
    t[150] += 12_000_000                               # one late frame mid-stream, then catch-up
    sync = ImuSynchronizer()
    out = []
    for k, stamp in enumerate(t):
        out += feed(sync, k, stamp=stamp)
    assert sync.resampling is False
    assert len(out) == 300 and not any(f.resampled for f in out)
    assert_no_drops(sync)


def test_rate_near_60_passes_through():
    sync = ImuSynchronizer()
    out = stream(sync, 58.0, 1.0)
    assert sync.resampling is False and not any(f.resampled for f in out)
    assert len(out) == 58


def test_fixed_input_rate_emits_from_the_first_frame():
    sync = ImuSynchronizer(ImuSyncConfig(input_rate_hz=60.0))
    assert len(feed(sync, 0)) == 1
    sync = ImuSynchronizer(ImuSyncConfig(input_rate_hz=100.0))
    out = feed(sync, 0, rate=100.0)
    assert len(out) == 1 and out[0].resampled


def test_resampling_skips_gaps_instead_of_interpolating_across_them():
    sync = ImuSynchronizer(ImuSyncConfig(sensor_timeout_s=2.0))
    out = stream(sync, 100.0, 1.0)                                   # 0 .. 0.99 s
    out += stream(sync, 100.0, 1.0, start_k=150)                     # 1.5 .. 2.49 s: a 0.5 s gap
    stamps = np.array([f.stamp_ns for f in out])
    assert np.all(np.diff(stamps) > 0)
    in_gap = (stamps > T0 + 0.99e9) & (stamps < T0 + 1.5e9)
    assert not in_gap.any(), "no frame interpolated across the gap"
    assert sync.events["frame_gap"] == 1 and sync.events["missing_frames"] >= 29
    on_grid = (stamps - T0) / P60
    np.testing.assert_allclose(on_grid, np.round(on_grid), atol=1e-6)


def test_hundred_hz_with_skew_resamples():
    sync = ImuSynchronizer()
    out = []
    skew = np.linspace(0.0, 3e6, N)
    for k in range(200):
        out += feed(sync, k, stamp=T0 + k * 10_000_000, rate=100.0, skew_ns=skew)
    assert_no_drops(sync)
    assert sync.resampling and len(out) >= 118


def test_configure_keeps_the_stream():
    sync = ImuSynchronizer()
    run60(sync, range(10))
    sync.configure(ImuSyncConfig(tolerance_s=0.004))
    assert len(run60(sync, range(10, 20))) >= 9
    assert sync.config.tolerance_s == 0.004


# --- slerp ---------------------------------------------------------------------------------------------------

def test_slerp_endpoints_midpoint_and_short_path():
    q0 = rot.matrix_to_quat(rot.rot_z(0.0))
    q1 = rot.matrix_to_quat(rot.rot_z(1.0))
    np.testing.assert_allclose(slerp(q0, q1, 0.0), q0, atol=1e-12)
    np.testing.assert_allclose(slerp(q0, q1, 1.0), q1, atol=1e-12)
    mid = slerp(q0, q1, 0.5)
    assert rot.geodesic_angle(rot.quat_to_matrix(mid), rot.rot_z(0.5)) < 1e-12
    mid_neg = slerp(q0, -q1, 0.5)                    # -q1 is the same rotation: still the short way
    assert rot.geodesic_angle(rot.quat_to_matrix(mid_neg), rot.rot_z(0.5)) < 1e-12
    same = slerp(q0, q0, 0.3)
    np.testing.assert_allclose(same, q0, atol=1e-12)
    batch = slerp(np.stack([q0, q0]), np.stack([q1, q1]), np.array([0.25, 0.75]))
    assert rot.geodesic_angle(rot.quat_to_matrix(batch[1]), rot.rot_z(0.75)) < 1e-12
    assert math.isclose(float(np.linalg.norm(batch[0])), 1.0)
