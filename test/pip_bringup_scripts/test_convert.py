"""pip-convert acceptance (issue 3): shared takes of every folder convert; the bags hold what the readers and the
synthesis give; the known calibration is exact and recoverable from a --calibration-prefix bag; bad input gives
one line, exit 2 and no partial bag. DIP / TotalCapture / AMASS on fabricated files in their real formats."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pip_bringup_scripts import bag_io
from pip_bringup_scripts.convert import main, with_calibration_prefix
from pip_kinematics.core.imu import ingest
from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data import load_motion
from pip_kinematics.core.body.skeleton import IMU_SITES
from pip_kinematics.core.data.synthesis import synthesize_imu

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "pip_kinematics"))
import foreign_fixtures as ff  # noqa: E402
from pip_kinematics.core.paths import mocap_dir  # noqa: E402

MOCAP = mocap_dir()  # $PIP_MOCAP_DIR, else the shared folder beside the checkout
needs_mocap = pytest.mark.shared_data(MOCAP / "cmu_bvh" / "07_10.bvh.gz")  # missing: fails, naming PIP_SHARED_DIR

BVH_TAKES = {"07_10": "cmu_bvh/07_10.bvh.gz", "06_09": "cmu_bvh_31joint/06_09.bvh.gz",
             "131_01": "cmu_bvh_3dsmax/131_01.bvh.gz"}
AMC_TAKES = {"14_21": "cmu_amc/14/14_21.amc.gz", "14_27": "cmu_amc/14/14_27.amc.gz"}
ASF = "cmu_amc/14/14.asf"
PREFIX_S = 2.0


def _reader(name: str):
    if name in BVH_TAKES:
        return load_motion(MOCAP / BVH_TAKES[name])
    return load_motion(MOCAP / AMC_TAKES[name], asf=MOCAP / ASF)


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """Convert the shared takes once (plain bags in ``out``, one prefixed sqlite3 bag of 07_10 in ``prefix``)."""
    out = tmp_path_factory.mktemp("bags")
    assert main(["bvh", *[str(MOCAP / p) for p in BVH_TAKES.values()], "--out", str(out), "--quiet"]) == 0
    assert main(["amc", "--asf", str(MOCAP / ASF), *[str(MOCAP / p) for p in AMC_TAKES.values()],
                 "--out", str(out), "--quiet"]) == 0
    prefix = tmp_path_factory.mktemp("prefix")
    assert main(["bvh", str(MOCAP / BVH_TAKES["07_10"]), "--out", str(prefix), "--calibration-prefix",
                 str(PREFIX_S), "--storage", "sqlite3", "--seed", "7", "--quiet"]) == 0
    readers = {name: _reader(name) for name in (*BVH_TAKES, *AMC_TAKES)}
    return out, prefix / "07_10", readers


@needs_mocap
def test_every_shared_folder_converts(converted):
    out, _, readers = converted
    assert sorted(p.name for p in out.iterdir()) == sorted(readers)   # nothing else (no temporary folders)
    for name, seq in readers.items():
        topics = bag_io.bag_topics(out / name)
        assert topics[bag_io.GROUND_TRUTH_TOPIC] == (bag_io.BODY_POSE_TYPE, seq.num_frames)
        for site in IMU_SITES:
            assert topics[bag_io.imu_topic(site)] == (bag_io.IMU_TYPE, seq.num_frames)
        assert (out / name / f"{name}.mcap").is_file()


@needs_mocap
def test_07_10_bag_read_back(converted):
    out, _, readers = converted
    n = readers["07_10"].num_frames
    assert n > 100
    per_topic: dict[str, list[int]] = {}
    frame_ids = {}
    for topic, msgtype, stamp, msg in bag_io.read_bag(out / "07_10"):
        header = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert header == stamp
        per_topic.setdefault(topic, []).append(stamp)
        frame_ids[topic] = msg.header.frame_id
    imu_topics = [bag_io.imu_topic(s) for s in IMU_SITES]
    assert sorted(per_topic) == sorted(imu_topics + [bag_io.GROUND_TRUTH_TOPIC])
    assert sum(len(per_topic[t]) for t in imu_topics) == 6 * n and len(per_topic[bag_io.GROUND_TRUTH_TOPIC]) == n
    for t in per_topic:
        s = np.array(per_topic[t])
        assert s[0] == bag_io.STAMP0_NS
        assert np.all(np.abs(np.diff(s) - 1e9 / 60.0) <= 1.0)      # monotonic, 60 Hz (integer ns)
        np.testing.assert_array_equal(s, per_topic[bag_io.GROUND_TRUTH_TOPIC])
    assert frame_ids["/pip/imu/left_forearm"] == "imu_left_forearm" and frame_ids["/pip/ground_truth"] == "odom"


@needs_mocap
@pytest.mark.parametrize("name", [*BVH_TAKES, *AMC_TAKES])
def test_body_pose_equals_reader_output(converted, name):
    out, _, readers = converted
    seq = readers[name]
    p = bag_io.read_pose_topic(out / name)
    assert rot.geodesic_angle(p.local_rot, seq.local_rot).max() < 1e-12
    np.testing.assert_allclose(p.root_translation, seq.root_translation, atol=1e-12)
    np.testing.assert_allclose(p.positions, seq.positions, atol=1e-12)
    info = bag_io.read_take_info(out / name)
    assert info["name"] == name and info["num_frames"] == seq.num_frames and info["imu_source"] == "synthetic"


@needs_mocap
@pytest.mark.parametrize("name", ["07_10", "14_27"])
def test_ingest_with_known_calibration_gives_the_synthesis_back(converted, name):
    out, _, readers = converted
    imu = synthesize_imu(readers[name])
    _, r_is, f_s = bag_io.read_imu_arrays(out / name)
    cal = bag_io.read_calibration(out / name)
    assert rot.geodesic_angle(cal.heading, np.eye(3)) > 0.01              # a real, non-trivial calibration
    r_mb, a_m = ingest.ingest(r_is, f_s, cal)
    assert rot.geodesic_angle(r_mb, imu.orientation).max() < 1e-6          # rad
    assert np.abs(a_m - imu.free_acceleration).max() < 1e-6                # m/s^2


@needs_mocap
def test_calibration_solved_from_prefix_bag(converted):
    _, bag, readers = converted
    info = bag_io.read_take_info(bag)
    phases = info["calibration_prefix"]
    assert phases["reference_sensor"] == "pelvis" and bag.joinpath("07_10.db3").is_file()
    stamps, r_is, f_s = bag_io.read_imu_arrays(bag)
    heading = (stamps >= phases["heading"][0]) & (stamps < phases["heading"][1])
    tpose = (stamps >= phases["tpose"][0]) & (stamps < phases["tpose"][1])
    assert heading.sum() == 180 and tpose.sum() == round(PREFIX_S * 60)
    r_mi = ingest.solve_heading(r_is[heading, IMU_SITES.index("pelvis")])
    r_sb = ingest.solve_tpose(r_is[tpose], r_mi)
    known = bag_io.read_calibration(bag)
    err_heading, err_sb = known.angle_errors(ingest.Calibration(r_mi, r_sb))
    assert np.degrees(err_heading) < 1.0 and np.degrees(err_sb).max() < 1.0
    # the take itself follows the prefix unchanged
    seq = readers["07_10"]
    k0 = info["motion_start_index"]
    assert stamps[k0] == phases["motion_start"] and len(stamps) == k0 + seq.num_frames
    p = bag_io.read_pose_topic(bag)
    assert rot.geodesic_angle(p.local_rot[k0:], seq.local_rot).max() < 1e-12
    assert rot.geodesic_angle(p.local_rot[:k0 - 60], np.eye(3)).max() < 1e-12   # T-pose until the blend
    r_mb, a_m = ingest.ingest(r_is, f_s, known)
    assert rot.geodesic_angle(r_mb[k0:], synthesize_imu(seq).orientation).max() < 1e-6
    full = synthesize_imu(with_calibration_prefix(seq, PREFIX_S)[0])
    np.testing.assert_allclose(a_m[tpose.argmax():], full.free_acceleration[tpose.argmax():], atol=1e-6)
    assert np.abs(a_m[tpose][:-4]).max() < 1e-9          # standing still in the T-pose


# --- errors ---------------------------------------------------------------------------------------------

BAD_INPUTS = ["truncated.bvh", "garbage.bvh", "binary.bvh", "truncated.amc", "garbage.amc", "truncated.pkl",
              "evil.pkl", "garbage.npz", "no_poses.npz"]


def _bad_input(name: str, tmp: Path) -> tuple[list[str], str]:
    """(argv without --out, regex of the expected ``FILE:LINE`` / ``FILE:FIELD`` location) for one bad input."""
    import gzip

    p = tmp / name
    loc = re.escape(str(p))
    if name.endswith(".bvh") or name.endswith(".amc"):
        if not (MOCAP / BVH_TAKES["07_10"]).is_file():
            pytest.fail(f"shared mocap data not found at {MOCAP} (set PIP_SHARED_DIR)", pytrace=False)
    if name == "truncated.bvh":
        text = gzip.decompress((MOCAP / BVH_TAKES["07_10"]).read_bytes()).decode()
        p.write_text(text[: len(text) // 2])
        return ["bvh", str(p)], rf"{loc}:\d+"
    if name == "garbage.bvh":
        p.write_text("HIERARCHY\nROOT hip\n{\n  OFFSET 0 zero 0\n")
        return ["bvh", str(p)], rf"{loc}:\d+"
    if name == "binary.bvh":
        p.write_bytes(np.random.default_rng(0).bytes(2000))
        return ["bvh", str(p)], rf"{loc}:\d+"
    asf = ["amc", "--asf", str(MOCAP / ASF)]
    if name == "truncated.amc":
        lines = gzip.decompress((MOCAP / AMC_TAKES["14_21"]).read_bytes()).decode().splitlines()
        p.write_text("\n".join(lines[:300]) + "\n" + lines[300].split()[0] + " 1.0")
        return asf + [str(p)], rf"{loc}:\d+"
    if name == "garbage.amc":
        p.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2 3 x y z\n")
        return asf + [str(p)], rf"{loc}:\d+"
    if name.endswith(".pkl"):
        seq = ff.demo_motion(40)
        imu = synthesize_imu(seq)
        good = ff.write_dip_pickle(tmp / "good.pkl", seq, imu.orientation, imu.free_acceleration)
        if name == "truncated.pkl":
            p.write_bytes(good.read_bytes()[:3000])
            return ["dip", str(p)], rf"{loc}:pickle"
        p.write_bytes(ff.malicious_pickle_bytes(f"touch {tmp / 'pwned'}"))
        return ["dip", str(p)], rf"{loc}:posix\.system"
    model = ff.write_smpl_npz(tmp / "smpl.npz", ff.fake_smpl_arrays(1.6))
    if name == "garbage.npz":
        p.write_bytes(b"PK\x03\x04" + np.random.default_rng(1).bytes(300))
        return ["amass", str(p), "--smpl", str(model)], loc
    np.savez(p, trans=np.zeros((5, 3)))
    return ["amass", str(p), "--smpl", str(model)], rf"{loc}:poses"


@pytest.mark.parametrize("name", BAD_INPUTS)
def test_bad_input_one_line_exit_2_no_partial_bag(tmp_path, capsys, name):
    argv, where = _bad_input(name, tmp_path)
    out = tmp_path / "out"
    assert main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert re.match(rf"^pip-convert: error: {where}: \S.*$", err.strip()), err
    assert not out.exists() or list(out.iterdir()) == []
    assert not (tmp_path / "pwned").exists()


def test_console_script_error_is_one_line(tmp_path):
    p = tmp_path / "garbage.bvh"
    p.write_text("not a bvh file\n")
    r = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.convert", "bvh", str(p), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert re.match(rf"^pip-convert: error: {re.escape(str(p))}:1: \S.*\n$", r.stderr), r.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_existing_bag_is_not_overwritten(tmp_path, capsys):
    seq = ff.demo_motion(40)
    imu = synthesize_imu(seq)
    f = ff.write_dip_pickle(tmp_path / "t.pkl", seq, imu.orientation, imu.free_acceleration)
    assert main(["dip", str(f), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    before = (tmp_path / "out" / "t" / "t.mcap").read_bytes()
    assert main(["dip", str(f), "--out", str(tmp_path / "out"), "--seed", "3"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert (tmp_path / "out" / "t" / "t.mcap").read_bytes() == before
    assert main(["dip", str(f), "--out", str(tmp_path / "out"), "--seed", "3", "--overwrite", "--quiet"]) == 0
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["t"]


@needs_mocap
def test_imu_noise_changes_the_imus_only_seeded_and_recorded(converted, tmp_path, capsys):
    from pip_kinematics.core.data.imu_errors import REALISTIC

    plain_dir, _, _ = converted
    src = str(MOCAP / BVH_TAKES["07_10"])
    for out in ("a", "b"):
        assert main(["bvh", src, "--out", str(tmp_path / out), "--imu-noise", "realistic", "--quiet"]) == 0
    plain, a, b = plain_dir / "07_10", tmp_path / "a" / "07_10", tmp_path / "b" / "07_10"
    cal = bag_io.read_calibration(a)
    (_, r_p, f_p), (_, r_a, f_a), (_, r_b, f_b) = (bag_io.read_imu_arrays(x) for x in (plain, a, b))
    np.testing.assert_array_equal(r_a, r_b)                          # seeded: --seed and the take name
    np.testing.assert_array_equal(f_a, f_b)
    clean, noisy = ingest.ingest(r_p, f_p, cal), ingest.ingest(r_a, f_a, cal)
    ang = np.degrees(rot.geodesic_angle(noisy[0], clean[0]))
    assert 1.0 < np.median(ang) < 10.0
    assert 0.05 < np.median(np.linalg.norm(noisy[1] - clean[1], axis=-1)) < 1.0
    gt_plain, gt_noisy = bag_io.read_pose_topic(plain), bag_io.read_pose_topic(a)
    np.testing.assert_array_equal(gt_noisy.local_rot, gt_plain.local_rot)   # the ground truth is untouched
    info = bag_io.read_take_info(a)["imu_errors"]
    assert info["seed"] == 0 and info["model"] == REALISTIC.to_dict()
    assert bag_io.read_take_info(plain)["imu_errors"] is None
    assert main(["bvh", src, "--out", str(tmp_path / "c"), "--imu-noise", "nonsense"]) == 2
    assert "not 'none', 'realistic' or a JSON file" in capsys.readouterr().err


# --- measured datasets and AMASS on fabricated files -------------------------------------------------------

def _check_measured_bag(bag: Path, take):
    _, r_is, f_s = bag_io.read_imu_arrays(bag)
    r_mb, a_m = ingest.ingest(r_is, f_s, bag_io.read_calibration(bag))
    assert rot.geodesic_angle(r_mb, take.orientation).max() < 1e-9
    assert np.abs(a_m - take.free_acceleration).max() < 1e-9
    p = bag_io.read_pose_topic(bag)
    assert rot.geodesic_angle(p.local_rot, take.motion.local_rot).max() < 1e-12
    np.testing.assert_allclose(p.root_translation, take.motion.root_translation, atol=1e-12)
    assert bag_io.read_take_info(bag)["imu_source"] == "measured"


def test_dip_conversion(tmp_path):
    from pip_kinematics.core.data.dip import load_dip

    seq = ff.demo_motion(70, walk=False)
    imu = synthesize_imu(seq)
    (tmp_path / "s_10").mkdir()
    good = ff.write_dip_pickle(tmp_path / "s_10" / "05.pkl", seq, imu.orientation, imu.free_acceleration)
    gap = ff.write_dip_pickle(tmp_path / "s_10" / "06.pkl", seq, imu.orientation, imu.free_acceleration,
                              nan_frames={0: list(range(20, 40))})
    out = tmp_path / "out"
    assert main(["dip", str(good), str(gap), "--out", str(out), "--quiet"]) == 0      # NaN take skipped
    assert sorted(p.name for p in out.iterdir()) == ["s_10_05"]
    _check_measured_bag(out / "s_10_05", load_dip(good))
    assert main(["dip", str(good), "--out", str(tmp_path / "noisy"), "--imu-noise", "realistic", "--quiet"]) == 2


def test_totalcapture_conversion_with_prefix(tmp_path):
    from pip_kinematics.core.data import totalcapture as tc

    seq = ff.demo_motion(80)
    imu = synthesize_imu(seq)
    pk = tmp_path / "pk"
    pk.mkdir()
    for s, m in (("S1", "acting1"), ("S2", "freestyle3")):
        ff.write_tc_pickle(pk / f"{s.lower()}_{m}.pkl", seq, imu.orientation, imu.free_acceleration + 0.3)
        ff.write_gt_skel(tmp_path / "gt" / s / m / "gt_skel_gbl_pos.txt", seq)
    out = tmp_path / "out"
    assert main(["totalcapture", "--pickles", str(pk), "--gt", str(tmp_path / "gt"), "--out", str(out),
                 "--calibration-prefix", "1", "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["s1_acting1", "s2_freestyle3"]
    bag = out / "s2_freestyle3"
    take = tc.load_totalcapture_take(pk / "s2_freestyle3.pkl", tmp_path / "gt" / "S2" / "freestyle3" /
                                     "gt_skel_gbl_pos.txt")
    k0 = bag_io.read_take_info(bag)["motion_start_index"]
    _, r_is, f_s = bag_io.read_imu_arrays(bag)
    r_mb, a_m = ingest.ingest(r_is, f_s, bag_io.read_calibration(bag))
    assert rot.geodesic_angle(r_mb[k0:], take.orientation).max() < 1e-9
    assert np.abs(a_m[k0:] - take.free_acceleration).max() < 1e-9


@pytest.mark.parametrize("model_format", ["npz", "pkl"])
def test_amass_conversion(tmp_path, model_format):
    from pip_kinematics.core.data.amass import load_amass

    arrays = ff.fake_smpl_arrays(1.6)
    model = (ff.write_smpl_npz if model_format == "npz" else ff.write_smpl_pkl)(tmp_path / f"m.{model_format}", arrays)
    seq = ff.demo_motion(60)
    take = tmp_path / "B3_walk_poses.npz"
    np.savez(take, **ff.motion_to_amass(seq, arrays, np.full(10, 0.5)))
    out = tmp_path / "out"
    assert main(["amass", str(take), "--smpl", str(model), "--out", str(out), "--height", "1.8", "--quiet"]) == 0
    bag = out / "B3_walk_poses"
    ref = load_amass(take, model, height_m=1.8)
    p = bag_io.read_pose_topic(bag)
    assert rot.geodesic_angle(p.local_rot, ref.local_rot).max() < 1e-12
    np.testing.assert_allclose(p.positions, ref.positions, atol=1e-12)
    _, r_is, f_s = bag_io.read_imu_arrays(bag)
    r_mb, a_m = ingest.ingest(r_is, f_s, bag_io.read_calibration(bag))
    assert np.abs(a_m - synthesize_imu(ref).free_acceleration).max() < 1e-6
