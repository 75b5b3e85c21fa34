"""pip-evaluate end to end on small bags written here: reference vs perturbed estimates, JSON, error paths."""
import json
import subprocess
import sys

import numpy as np
import pytest

from pip_bringup_scripts import bag_io, evaluate
from pip_kinematics.core.learning import metrics
from pip_kinematics.core.body.rotations import rot_x
from pip_kinematics.core.body.skeleton import Skeleton, forward_kinematics, tpose

N = 150                 # 2.5 s at 60 Hz
SPEED = 0.3             # m/s along +x: 5 mm per frame (the feet are in contact by the GT labels)
HEIGHT = 1.70
SK = Skeleton(HEIGHT)
HIP_ERR_DEG = 12.0      # kinematics_pose: left hip off by this -> SIP = 12 / 4 = 3 deg
DRIFT = 1.10            # kinematics_pose: travels 10 % too far
LATENCY_MS = 7.0


def _motion():
    rot = tpose((N,))
    rot[:, 16] = rot_x(np.radians(20.0 * np.sin(np.arange(N) / 15.0)))  # a moving left arm
    trans = np.tile([0.0, 0.0, SK.pelvis_height], (N, 1))
    trans[:, 0] = SPEED * np.arange(N) / 60.0
    return rot, trans


def _types():
    return bag_io.typestore().types


def _header(stamp):
    t = _types()
    sec, ns = divmod(int(stamp), 1_000_000_000)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id="odom")


def _kinematics_msg(stamp, prob):
    t = _types()
    z = [t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0) for _ in range(24)]
    p = [t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0) for _ in range(24)]
    q = [t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0) for _ in range(24)]
    return t["pip_msgs/msg/BodyKinematics"](header=_header(stamp), joint_names=["j"] * 24, local_rotation=q,
                                            joint_velocity=z, joint_position=p,
                                            contact_probability=np.asarray(prob, dtype=np.float32))


MASS_G = 70.0 * 9.81      # N: pip-evaluate's default body weight


def _forces_msg(stamp, zmp, cop, left_in, right_in, force_z=0.0):
    t = _types()
    P, V = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Vector3"]
    contacts = [t["pip_msgs/msg/ContactPoint"](name=f"{side}_{c}", position=P(x=0.0, y=0.0, z=0.0),
                                               force=V(x=0.0, y=0.0, z=0.0), in_contact=flag)
                for side, flag in (("left", left_in), ("right", right_in)) for c in ("heel", "toe")]
    return t["pip_msgs/msg/ContactForces"](header=_header(stamp), contacts=contacts,
                                           total_force=V(x=0.0, y=0.0, z=float(force_z)),
                                           center_of_pressure=P(x=cop[0], y=cop[1], z=0.0),
                                           zero_moment_point=P(x=zmp[0], y=zmp[1], z=0.0), solver_status=0,
                                           solve_time=0.0, fallback_count=0)


def _joint_state_msg(stamp):
    return _types()["sensor_msgs/msg/JointState"](header=_header(stamp), name=[], position=np.zeros(0),
                                                   velocity=np.zeros(0), effort=np.zeros(0))


def _pose(w, topic, stamps, rot, trans):
    pos = forward_kinematics(rot, SK.offsets, trans)[1]
    for k, s in enumerate(stamps):
        w.write(topic, bag_io.BODY_POSE_TYPE, int(s), bag_io.body_pose_message(int(s), rot[k], trans[k], pos[k]))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    rot, trans = _motion()
    stamps = bag_io.grid_stamps(N)
    ref = root / "ref"
    with bag_io.BagWriter(ref) as w:
        w.set_metadata("take", {"name": "t", "height_m": HEIGHT, "fps": 60.0, "num_frames": N})
        _pose(w, bag_io.GROUND_TRUTH_TOPIC, stamps, rot, trans)

    est = root / "est"
    kin_rot = rot.copy()
    kin_rot[:, 1] = rot_x(np.radians(HIP_ERR_DEG))
    kin_trans = trans.copy()
    kin_trans[:, 0] *= DRIFT
    lat_ns = int(LATENCY_MS * 1e6)
    with bag_io.BagWriter(est) as w:
        for k, s in enumerate(stamps):
            w.write("/pip/body_kinematics", "pip_msgs/msg/BodyKinematics", int(s),
                    _kinematics_msg(s, [0.9, 0.2] if k % 2 else [0.9, 0.9]))
            w.write("/pip/contact_forces", "pip_msgs/msg/ContactForces", int(s),
                    _forces_msg(s, zmp=(trans[k, 0] + 0.5, 0.0), cop=(trans[k, 0], 0.0), left_in=k != 20,
                                right_in=False, force_z=MASS_G * (2.0 if k == 30 else 1.0)))
            w.write("/pip/joint_states", "sensor_msgs/msg/JointState", int(s) + lat_ns, _joint_state_msg(s))
        _pose(w, "/pip/kinematics_pose", stamps, kin_rot, kin_trans)
        _pose(w, "/pip/body_pose", stamps[5:], rot[5:], trans[5:])  # physics output starts 5 frames late

    shifted = root / "shifted"  # restamped by 123 s, no side topics
    with bag_io.BagWriter(shifted) as w:
        _pose(w, "/pip/kinematics_pose", stamps + 123_000_000_000, kin_rot, kin_trans)
    return {"ref": ref, "est": est, "shifted": shifted, "root": root}


def test_end_to_end_figures_and_json(bags, capsys):
    out = bags["root"] / "res" / "eval.json"
    assert evaluate.main(["--reference", str(bags["ref"]), "--estimate", str(bags["est"]), "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "/pip/kinematics_pose" in table and "/pip/body_pose" in table and "SIP error" in table
    res = json.loads(out.read_text())
    assert res["estimate"]["pose_topics"] == ["/pip/kinematics_pose", "/pip/body_pose"]
    assert res["reference"]["height_m"] == pytest.approx(HEIGHT) and res["reference"]["height_source"] == "bag metadata"

    kin = res["topics"]["/pip/kinematics_pose"]
    assert kin["frames"] == N and kin["gaps"] == 0
    assert kin["sip_error_deg"] == pytest.approx(HIP_ERR_DEG / 4, abs=1e-6)
    assert kin["angular_error_deg"] == pytest.approx(4 * HIP_ERR_DEG / 24, abs=1e-6)
    assert kin["positional_error_cm"] > 1.0
    d = kin["translation_drift"]
    assert d["path_length_m"] == pytest.approx(SPEED * (N - 1) / 60)
    assert d["longest_window_m"] is None  # 0.745 m of path: shorter than the 1 m window
    assert kin["translation_error_end_m"] == pytest.approx((DRIFT - 1) * SPEED * (N - 1) / 60)
    # skating: left foot always flagged (0.9), right foot on even frames; feet move 1.1 * 5 mm per frame
    assert kin["foot_skating_mm_per_frame"] == pytest.approx(DRIFT * SPEED / 60 * 1000, rel=1e-6)
    assert kin["penetration_max_mm"] == pytest.approx(0.0, abs=1e-6)
    assert kin["reference"]["foot_skating_mm_per_frame"] == pytest.approx(SPEED / 60 * 1000, rel=1e-6)
    # on the ground-truth stance frames (every frame: the truth's feet move 5 mm a frame, under the 8 mm label)
    assert kin["foot_skating_gt_stance_mm_per_frame"] == pytest.approx(DRIFT * SPEED / 60 * 1000, rel=1e-6)
    assert kin["relative_jitter_km_s3"] > 0.0

    phys = res["topics"]["/pip/body_pose"]
    assert phys["frames"] == N - 5 and phys["gaps"] == 1 and phys["frames_estimate"] == N - 5
    assert phys["sip_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert phys["positional_error_cm"] == pytest.approx(0.0, abs=1e-6)
    assert phys["zmp_source"] == "/pip/contact_forces"
    # ZMP 0.5 m ahead of the pelvis; left foot's toe base at x = pelvis + foot_x: distance 0.5 - foot_x - 0.1
    foot_x = SK.rest_positions[10, 0]
    assert phys["zmp_distance_m"] == pytest.approx(0.5 - foot_x - 0.1, abs=1e-6)
    assert phys["cop_distance_m"] == pytest.approx(0.0, abs=1e-9)  # CoP under the pelvis: within 0.1 m of the feet
    assert phys["zmp_cop_distance_m"] == pytest.approx(0.5)
    assert phys["foot_skating_physics_contact_mm_per_frame"] == pytest.approx(SPEED / 60 * 1000, rel=1e-6)
    assert phys["foot_skating_gt_stance_mm_per_frame"] == pytest.approx(SPEED / 60 * 1000, rel=1e-6)
    # frame 20: no physics contact while the truth stands on its feet; frame 30: an impact of 2 m g
    assert phys["flight_in_stance_frames"] == 1
    assert phys["flight_in_stance_percent"] == pytest.approx(100.0 / (N - 5))
    assert phys["grf_peak_mg"] == pytest.approx(2.0)
    assert kin["translation_drift_end_percent"] == pytest.approx((DRIFT - 1) * 100.0)

    lat = res["latency"]["/pip/joint_states"]
    assert lat["median_ms"] == pytest.approx(LATENCY_MS) and lat["p99_ms"] == pytest.approx(LATENCY_MS)
    assert lat["count"] == N
    assert "latency /pip/joint_states: median 7.0 ms" in table


def test_aggregate_of_bag_results(bags):
    res = evaluate.evaluate_bags(bags["ref"], bags["est"], want_latency=False)
    agg = metrics.aggregate([res["topics"]["/pip/kinematics_pose"], res["topics"]["/pip/body_pose"]])
    assert agg["sip_error_deg"] == pytest.approx(HIP_ERR_DEG / 8, abs=1e-6)
    assert res["latency"] == {}


def test_restamped_estimate_needs_an_offset(bags, capsys):
    args = ["--reference", str(bags["ref"]), "--estimate", str(bags["shifted"])]
    assert evaluate.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pip-evaluate: error:") and "--stamp-offset" in err[0]
    assert evaluate.main(args + ["--stamp-offset", "auto"]) == 0
    out = capsys.readouterr().out
    assert "no /pip/body_kinematics" in out and "log time equals header stamp" in out
    res = evaluate.evaluate_bags(bags["ref"], bags["shifted"], stamp_offset=-123_000_000_000)
    kin = res["topics"]["/pip/kinematics_pose"]
    assert kin["frames"] == N and kin["sip_error_deg"] == pytest.approx(HIP_ERR_DEG / 4, abs=1e-6)
    assert kin["foot_skating_mm_per_frame"] is None
    # nearest-stamp matching within a tolerance
    res = evaluate.evaluate_bags(bags["ref"], bags["shifted"], stamp_offset=-123_000_000_000 + 2_000_000,
                                 tolerance_ms=3.0)
    assert res["topics"]["/pip/kinematics_pose"]["frames"] == N


def test_contact_figures_count_stance_frames_without_physics_contact():
    ref = np.array([[1, 0], [1, 1], [0, 1], [0, 0], [0, 1], [1, 0]], dtype=bool)
    phys = np.array([[1, 0], [0, 0], [0, 1], [0, 0], [0, 0], [0, 0]], dtype=bool)
    grf = np.array([686.7, 686.7, 1373.4, 0.0, 0.0, 0.0])
    f = evaluate.contact_figures(phys, ref, grf, mass_kg=70.0)
    assert f["flight_in_stance_frames"] == 3                     # frames 1, 4, 5 (frame 3: no GT contact either)
    assert f["flight_in_stance_percent"] == pytest.approx(60.0)  # of the 5 GT stance frames
    assert f["grf_peak_mg"] == pytest.approx(2.0, rel=1e-3) and f["grf_mean_mg"] == pytest.approx(2 / 3, rel=1e-3)
    nothing = evaluate.contact_figures(phys, np.zeros((6, 2), bool), grf, 70.0)
    assert np.isnan(nothing["flight_in_stance_percent"])


def test_match_stamps():
    ri, ei = evaluate.match_stamps(np.array([10, 20, 30]), np.array([30, 5, 20, 20]))
    assert ri.tolist() == [1, 2] and ei.tolist() == [2, 0]
    ri, ei = evaluate.match_stamps(np.array([10, 20, 30]), np.array([12, 29]), tolerance_ns=2)
    assert ri.tolist() == [0, 2] and ei.tolist() == [0, 1]


def test_height_fitted_to_reference_bones():
    rot, trans = _motion()
    pos = forward_kinematics(rot, SK.offsets, trans)[1]
    assert evaluate.infer_height_m(pos) == pytest.approx(HEIGHT)
    assert evaluate.infer_height_m(np.zeros((3, 24, 3))) is None


@pytest.mark.parametrize("case", ["missing", "no_gt", "no_pose", "garbage"])
def test_error_paths_exit_2(bags, case, capsys):
    ref, est = str(bags["ref"]), str(bags["est"])
    if case == "missing":
        ref = str(bags["root"] / "nope")
    elif case == "no_gt":
        ref = str(bags["est"])
    elif case == "no_pose":
        est = str(bags["ref"])  # only /pip/ground_truth: nothing to evaluate
    else:
        bad = bags["root"] / "garbage"
        bad.mkdir(exist_ok=True)
        (bad / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, bag\n")
        est = str(bad)
    assert evaluate.main(["--reference", ref, "--estimate", est]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pip-evaluate: error:")


def test_console_entry_exit_code(bags, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.evaluate", "--reference",
                           str(tmp_path / "missing"), "--estimate", str(bags["est"])],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("pip-evaluate: error:") and "no such bag" in proc.stderr


def test_recomputed_zmp_of_quiet_standing_is_the_com():
    from pip_physics.core.humanoid import Humanoid, HumanoidConfig

    rot = tpose((6,))
    trans = np.tile([0.2, -0.1, SK.pelvis_height], (6, 1))
    zmp = evaluate.recompute_zmp(rot, trans, SK, 60.0)
    com = Humanoid(HumanoidConfig(height_m=HEIGHT)).anthropometric_com_tpose()
    assert zmp.shape == (6, 3)
    assert np.allclose(zmp[:, :2], com[:2] + [0.2, -0.1], atol=1e-9) and np.allclose(zmp[:, 2], 0.0)
    pos = forward_kinematics(rot, SK.offsets, trans)[1]
    fig = evaluate.physics_figures(pos, zmp, None, None)
    assert fig["zmp_distance_m"] == pytest.approx(0.0, abs=1e-9) and fig["zmp_frames"] == 6


def test_calibration_prefix_frames_are_left_out(bags):
    rot, trans = _motion()
    stamps = bag_io.grid_stamps(N)
    ref = bags["root"] / "ref_cal"
    with bag_io.BagWriter(ref) as w:
        w.set_metadata("take", {"name": "t", "height_m": HEIGHT,
                                "calibration_prefix": {"motion_start": int(stamps[30])}})
        _pose(w, bag_io.GROUND_TRUTH_TOPIC, stamps, rot, trans)
    res = evaluate.evaluate_bags(ref, bags["est"], want_latency=False)
    assert res["reference"]["frames"] == N - 30
    assert res["topics"]["/pip/kinematics_pose"]["frames"] == N - 30
    assert any("calibration-prefix" in n for n in res["notes"])
    res = evaluate.evaluate_bags(ref, bags["est"], want_latency=False, include_calibration=True)
    assert res["topics"]["/pip/kinematics_pose"]["frames"] == N


def test_foot_point_names():
    """One rule for which contact is a sole point of which foot; every name the physics gives its contacts
    follows it (sole corners -> their side, the non-foot joints -> None)."""
    from pip_kinematics.core.body.skeleton import JOINT_NAMES, foot_side
    from pip_physics.core.optimizer import PhysicsOptimizer

    assert [foot_side(n) for n in ("left_heel", "right_toe_2", "l_sole", "r_sole", "left_knee",
                                   "right_hand", "head")] == [0, 1, 0, 1, None, None, None]
    names = PhysicsOptimizer().reset(np.tile(np.eye(3), (24, 1, 1))).contact_names
    sides = [foot_side(n) for n in names]
    assert sides[:8] == [0] * 4 + [1] * 4 and all(s is None for s in sides[8:])
    assert all(n in JOINT_NAMES for n in names[8:])


def test_vectorised_configurations_equal_pose_to_q(monkeypatch):
    from pip_physics.core import zmp as zmp_mod

    rot, trans = _motion()
    rot[:, 0] = rot_x(np.linspace(0.0, 1.0, N))
    seen = {}
    monkeypatch.setattr(zmp_mod, "zmp_from_trajectory", lambda model, data, q, dt: seen.setdefault("q", q))
    evaluate.recompute_zmp(rot[:5], trans[:5], SK, 60.0)
    h = evaluate._humanoid(SK.height_m, evaluate.DEFAULT_MASS_KG, "de_leva")
    assert np.allclose(seen["q"], np.stack([h.pose_to_q(r, t) for r, t in zip(rot[:5], trans[:5])]))
