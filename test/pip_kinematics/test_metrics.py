"""Each metric of pip_kinematics.core.learning.metrics on hand-computable cases."""
import json
import math

import numpy as np
import pytest

from pip_kinematics.core.learning import metrics as M
from pip_kinematics.core.body.rotations import rot_x, rot_z
from pip_kinematics.core.body.skeleton import Skeleton, forward_kinematics, tpose

SK = Skeleton(1.75)
N = 30


def standing(n=N, x_speed=0.0):
    """T-pose with the soles on the floor, optionally moving along +x at x_speed m/s."""
    rot = tpose((n,))
    trans = np.tile([0.0, 0.0, SK.pelvis_height], (n, 1))
    trans[:, 0] = x_speed * np.arange(n) / M.FPS
    return rot, trans


# --- pose errors -----------------------------------------------------------------------------------------

def test_single_hip_rotation_gives_known_sip_and_angular_error():
    gt, _ = standing()
    pred = gt.copy()
    pred[:, 1] = rot_x(np.radians(30.0))  # left hip: its global and those of 4, 7, 10 are off by 30 deg
    sip, sip_sd = M.sip_error(pred, gt)
    ang, ang_sd = M.angular_error(pred, gt)
    assert sip == pytest.approx(30.0 / 4, abs=1e-9)
    assert ang == pytest.approx(4 * 30.0 / 24, abs=1e-9)
    assert sip_sd == pytest.approx(0.0, abs=1e-9) and ang_sd == pytest.approx(0.0, abs=1e-9)


def test_ignored_joints_and_root_do_not_count():
    gt, _ = standing()
    pred = gt.copy()
    pred[:, 0] = rot_z(np.radians(90.0))   # root: aligned away
    pred[:, 7] = rot_x(np.radians(40.0))   # ankle: ignored
    pred[:, 20] = rot_x(np.radians(40.0))  # wrist: ignored
    for f in (M.sip_error, M.angular_error):
        assert f(pred, gt)[0] == pytest.approx(0.0, abs=1e-9)
    assert M.positional_error(pred, gt, SK)[0] == pytest.approx(0.0, abs=1e-9)


def test_std_is_mean_over_joints_of_std_over_frames():
    gt, _ = standing(n=2)
    pred = gt.copy()
    pred[1, 16] = rot_x(np.radians(20.0))  # left shoulder off by 20 deg on frame 1 only (children: 18, 20, 22)
    sip, sd = M.sip_error(pred, gt)
    assert sip == pytest.approx(20.0 / 8)              # one of 4 joints x 2 frames
    assert sd == pytest.approx(10.0 / 4)               # std over {0, 20} = 10, on one of 4 joints


def test_positional_error_of_a_rotated_hip_matches_rigid_rotation_of_the_leg():
    gt, _ = standing()
    pred = gt.copy()
    r = rot_x(np.radians(30.0))
    pred[:, 1] = r
    rest = SK.rest_positions
    expected = sum(np.linalg.norm(r @ (rest[j] - rest[1]) - (rest[j] - rest[1])) for j in (4, 7, 10)) / 24 * 100
    pos, sd = M.positional_error(pred, gt, SK)
    assert pos == pytest.approx(expected, rel=1e-9)
    assert expected > 3.0 and sd == pytest.approx(0.0, abs=1e-9)


# --- jitter --------------------------------------------------------------------------------------------

def test_constant_jerk_trajectory_gives_known_jitter():
    jerk = 2000.0  # m/s^3 -> 2 km/s^3
    rot, trans = standing(n=20)
    t = np.arange(20) / M.FPS
    trans[:, 0] = jerk * t ** 3 / 6.0 + 0.3 * t ** 2 - t
    assert M.absolute_jitter(rot, trans, SK) == pytest.approx(2.0, rel=1e-6)
    assert M.relative_jitter(rot, SK) == pytest.approx(0.0, abs=1e-9)  # root aligned: translation dropped
    assert math.isnan(M.jitter(np.zeros((3, 24, 3))))


def test_relative_jitter_of_an_impulse():
    # one joint displaced by d at one interior frame: |third differences| are d, 3d, 3d, d over 4 of N-3 windows
    p = np.zeros((10, 1, 3))
    p[5, 0, 2] = 0.001
    assert M.jitter(p) == pytest.approx(0.001 * 8 / 7 * 60 ** 3 / 1000)


# --- translation --------------------------------------------------------------------------------------------

def test_linear_drift_gives_known_percent():
    n = 60 * 5 + 1  # 5 s at 1 m/s: 5 m of path
    gt = np.zeros((n, 3))
    gt[:, 0] = np.arange(n) / M.FPS
    pred = gt * 1.05
    d = M.translation_drift(gt, pred)
    assert d["path_length_m"] == pytest.approx(5.0)
    assert sorted(d["per_window"]) == ["1", "2", "3", "4", "5"]
    for w, win in d["per_window"].items():
        assert win["error_m"] == pytest.approx(0.05 * float(w))
        assert win["error_percent"] == pytest.approx(5.0)
    assert d["longest_window_m"] == 5.0 and d["longest_window_percent"] == pytest.approx(5.0)
    assert d["per_window"]["5"]["pairs"] == 1 and d["per_window"]["1"]["pairs"] == n - 60


def test_drift_pairs_keep_unique_ends_with_latest_start():
    # stand still 30 frames, then walk 1 m in 60 frames: every start in the stand maps to the same end
    gt = np.zeros((91, 3))
    gt[30:, 0] = np.arange(61) / 60.0
    pred = gt.copy()
    pred[:30] = [0.5, 0.0, 0.0]   # a wrong position only while standing: ignored by the kept pair (start 30)
    pred[30:, 0] = 0.5 + np.arange(61) / 60.0
    pred[30, 0] = 0.0
    d = M.translation_drift(gt, pred, windows_m=[1.0])
    assert d["per_window"]["1"]["pairs"] == 1
    assert d["per_window"]["1"]["error_m"] == pytest.approx(0.5)
    assert M.translation_drift(gt, pred, windows_m=[2.0])["longest_window_m"] is None


def test_translation_error_end():
    gt = np.zeros((10, 3))
    pred = np.zeros((10, 3))
    pred[:, 1] = 0.01 * np.arange(10) + 3.0  # constant offset is aligned away
    e = M.translation_error(gt, pred)
    assert e["end_m"] == pytest.approx(0.09) and e["mean_m"] == pytest.approx(0.045)


# --- feet -----------------------------------------------------------------------------------------------

def test_foot_sliding_at_known_speed_while_in_contact():
    rot, trans = standing(x_speed=0.6)  # 10 mm per frame
    trans[:, 2] += 0.002 * np.sin(np.arange(N))  # vertical motion does not count
    pos = forward_kinematics(rot, SK.offsets, trans)[1]
    contact = np.ones((N, 2), dtype=bool)
    assert M.foot_skating(pos, contact) == pytest.approx(10.0)
    contact[:, 1] = False
    contact[5:, 0] = False
    assert M.foot_skating(pos, contact) == pytest.approx(10.0)  # frames 1..4 of the left foot
    assert math.isnan(M.foot_skating(pos, np.zeros((N, 2), dtype=bool)))


def test_contact_labels_threshold():
    rot, trans = standing(x_speed=0.3)  # 5 mm/frame < 8 mm
    pos = forward_kinematics(rot, SK.offsets, trans)[1]
    assert M.foot_contact_labels(pos).all()
    rot, trans = standing(x_speed=0.6)  # 10 mm/frame
    pos = forward_kinematics(rot, SK.offsets, trans)[1]
    assert not M.foot_contact_labels(pos).any()


def test_contact_labels_equal_the_training_labels():
    from pip_kinematics.core.data.motion import MotionSequence
    from pip_kinematics.core.data.synthesis import CONTACT_THRESHOLD_M, make_labels

    rng = np.random.default_rng(0)
    rot, trans = standing(n=40)
    trans += np.cumsum(rng.normal(0.0, 0.006, size=(40, 3)), axis=0)
    seq = MotionSequence("t", rot, trans, SK)
    assert CONTACT_THRESHOLD_M == M.CONTACT_LABEL_THRESHOLD_M
    lab = M.foot_contact_labels(seq.positions)
    assert np.array_equal(lab, make_labels(seq).contact) and lab.any() and not lab.all()


def test_tpose_on_floor_has_no_penetration_and_lowered_by_1cm_has_10mm():
    rot, trans = standing()
    gr, pos = forward_kinematics(rot, SK.offsets, trans)
    pts = M.contact_point_positions(gr, pos, SK)
    assert pts.shape == (N, 8, 3) and np.allclose(pts[..., 2], 0.0, atol=1e-12)
    assert M.penetration(gr, pos, SK)["max_mm"] == pytest.approx(0.0, abs=1e-9)
    trans[:10, 2] -= 0.01
    pen = M.penetration(*forward_kinematics(rot, SK.offsets, trans), SK)
    assert pen["max_mm"] == pytest.approx(10.0)
    assert pen["mean_mm"] == pytest.approx(10.0 * 10 / N)
    assert pen["frames_fraction"] == pytest.approx(10 / N)


def test_penetration_uses_the_ankle_rotation():
    rot, trans = standing(n=1)
    rot[0, 7] = rot_x(np.radians(90.0))  # left foot rolled 90 deg: its sole points swing to the side
    gr, pos = forward_kinematics(rot, SK.offsets, trans)
    pts = M.contact_point_positions(gr, pos, SK)
    half_w = 0.045 * SK.scale
    assert pts[0, :4, 2].min() == pytest.approx(SK.ankle_height - half_w)
    assert M.penetration(gr, pos, SK)["max_mm"] == pytest.approx(0.0, abs=1e-9)


# --- latency and support ---------------------------------------------------------------------------------

def test_latency_percentiles():
    stamps = np.arange(100, dtype=np.int64) * 16_666_667
    recv = stamps + (np.arange(100) + 1) * 1_000_000  # 1..100 ms
    lat = M.latency(stamps, recv)
    assert lat["median_ms"] == pytest.approx(50.5) and lat["max_ms"] == pytest.approx(100.0)
    assert lat["p99_ms"] == pytest.approx(99.01) and lat["count"] == 100
    assert M.latency([], [])["count"] == 0


def test_point_to_support_distance_cases():
    left = np.array([[0.0, 0.2]] * 4)
    right = np.array([[0.0, -0.2]] * 4)
    q = np.array([[0.5, 0.0], [0.0, 0.1], [0.0, 0.9], [0.0, 0.9]])
    c = np.array([[True, True], [True, True], [True, False], [False, False]])
    d = M.point_to_support_distance(q, left, right, c)
    assert d[0] == pytest.approx(0.4)            # 0.5 from the segment - 0.1
    assert d[1] == pytest.approx(0.0)            # on the segment, clamped
    assert d[2] == pytest.approx(0.6)            # 0.7 from the left foot - 0.1
    assert math.isnan(d[3])                      # no support: not counted
    # beyond the segment's end: distance to the end point
    d = M.point_to_support_distance(np.array([[0.3, 0.6]]), left[:1], right[:1], np.array([[True, True]]))
    assert d[0] == pytest.approx(0.5 - 0.1)


def test_support_distance_and_floor_contact():
    rot, trans = standing(n=40)
    trans[35:, 2] += 0.05  # jump: both feet up on the last frames
    pos = forward_kinematics(rot, SK.offsets, trans)[1]
    down = M.zmp_floor_contact(pos)
    assert down[:35].all() and not down[35:].any()
    zmp = pos[:, 0, :2] + [0.3, 0.0]  # 30 cm in front of the pelvis; the support segment joins the toe bases
    foot_x = pos[0, 10, 0]
    s = M.support_distance(zmp, pos, down)
    assert s["frames"] == 35
    assert s["mean_m"] == pytest.approx(0.3 - foot_x - 0.1)


# --- assembly -------------------------------------------------------------------------------------------

def test_evaluate_motion_and_aggregate():
    rot, trans = standing(n=200, x_speed=1.0)
    est_rot = rot.copy()
    est_rot[:, 1] = rot_x(np.radians(30.0))
    est_trans = trans.copy()
    est_trans[:, 0] *= 1.1
    contact = np.zeros((200, 2), dtype=bool)
    res = M.evaluate_motion((rot, trans), (est_rot, est_trans), None, contact, SK)
    assert res["frames"] == 200
    assert res["sip_error_deg"] == pytest.approx(7.5) and res["angular_error_deg"] == pytest.approx(5.0)
    assert res["relative_jitter_km_s3"] == pytest.approx(0.0, abs=1e-9)
    assert res["translation_drift"]["per_window"]["1"]["error_percent"] == pytest.approx(10.0)
    assert res["translation_drift"]["longest_window_m"] == 3.0
    assert res["translation_error_end_m"] == pytest.approx(0.1 * 199 / 60)
    assert res["translation_drift_end_percent"] == pytest.approx(10.0)      # 10 % too far, end error / path
    assert math.isnan(res["foot_skating_mm_per_frame"])
    assert math.isnan(res["foot_skating_gt_stance_mm_per_frame"]), "the truth moves 16.7 mm a frame: no stance"
    assert res["reference"]["absolute_jitter_km_s3"] == pytest.approx(0.0, abs=1e-9)
    stance = np.zeros((200, 2), dtype=bool)
    stance[:100, 0] = True                      # the truth says: left foot down; C_F (contact) says: never
    both = M.evaluate_motion((rot, trans), (est_rot, est_trans), stance, contact, SK)
    assert math.isnan(both["foot_skating_mm_per_frame"])
    assert both["foot_skating_gt_stance_mm_per_frame"] == pytest.approx(1.1 * 1000 / 60)   # the estimate's feet
    assert both["reference"]["foot_skating_mm_per_frame"] == pytest.approx(1000 / 60)
    json.dumps(res)
    other = dict(res, sip_error_deg=2.5, translation_drift={"per_window": {"1": {"error_percent": 20.0}}})
    agg = M.aggregate([res, other])
    assert agg["num_sequences"] == 2 and agg["sip_error_deg"] == pytest.approx(5.0)
    assert agg["translation_drift"]["per_window"]["1"]["error_percent"] == pytest.approx(15.0)
    assert agg["translation_drift"]["per_window"]["3"]["error_percent"] == pytest.approx(10.0)  # only one has it
    with pytest.raises(ValueError, match="length"):
        M.evaluate_motion((rot, trans), (est_rot[:10], est_trans[:10]), None, None, SK)
