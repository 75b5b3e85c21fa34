"""pip-convert imu (issue 18 item 3): real IMU recordings -> REP 145 bags without ground truth.

Readings are synthesised from a short synthetic walk (``synthesis.synthesize_imu``), written in each input format
with its conventions, converted with the CLI, and read back: (a) calibrated .npz / .pt recordings must come back
through the ingest with the bag's calibration (identity) as the readings in our z-up world; (b) raw per-sensor
logs in NED/FRD/wxyz/g (the README's worked example) and ENU/xyzw/free m/s^2 must give the REP 145 readings they
were made from, at each sensor's own stamps. Malformed input: one line ``pip-convert: error: FILE...``, exit 2,
no bag. A bag without ground truth: pip-process works, pip-evaluate says in one line that there is no truth.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "pip_kinematics"))
from synthetic_motion import walking_motion  # noqa: E402

from pip_bringup_scripts import bag_io  # noqa: E402
from pip_bringup_scripts.convert import main, random_calibration  # noqa: E402
from pip_kinematics.core.body import rotations as rot  # noqa: E402
from pip_kinematics.core.body.skeleton import IMU_SITES  # noqa: E402
from pip_kinematics.core.data import imu_recording as rec  # noqa: E402
from pip_kinematics.core.data.smpl import C_SMPL  # noqa: E402
from pip_kinematics.core.data.synthesis import synthesize_imu  # noqa: E402
from pip_kinematics.core.imu import ingest  # noqa: E402
from pip_kinematics.core.imu.calibration_store import CalibrationState, save_calibration_file  # noqa: E402

torch.set_num_threads(1)
FRAMES = 150           # 2.5 s at 60 Hz: longer than the gravity check's 1 s
# Written out here (README "Wiring real IMUs"), not taken from the module under test.
NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])   # (north, east, down) -> (east, north, up)
FRD = np.diag([1.0, -1.0, -1.0])                                        # (fwd, right, down) -> (fwd, left, up)
STANDARD_G = 9.80665


@pytest.fixture(scope="module")
def readings():
    """Calibrated readings in our world (R_MB (N, 6, 3, 3), a_M (N, 6, 3)) of a synthetic walk."""
    imu = synthesize_imu(walking_motion(FRAMES, name="walk"))
    return imu.orientation.copy(), imu.free_acceleration.copy()


def _to_smpl_world(r_mb, a_m):
    """Ours -> the y-up SMPL-axes convention of the PIP/TransPose files (inverse of docs/frames.md, W = C)."""
    return C_SMPL.T @ r_mb @ C_SMPL, a_m @ C_SMPL


def _convert(args, capsys) -> tuple[int, str]:
    code = main(["imu", *map(str, args), "--quiet"])
    return code, capsys.readouterr().err


def _ingested(bag):
    stamps, r_is, f_s = bag_io.read_imu_arrays(bag)
    return stamps, ingest.ingest(r_is, f_s, bag_io.read_calibration(bag))


# --- (a) calibrated recordings --------------------------------------------------------------------------

def test_npz_round_trip(readings, tmp_path, capsys):
    r_mb, a_m = readings
    ori, acc = _to_smpl_world(r_mb, a_m)
    np.savez(tmp_path / "take1.npz", ori=ori, acc=acc)
    code, err = _convert([tmp_path / "take1.npz", "--out", tmp_path / "out"], capsys)
    assert code == 0, err
    bag = tmp_path / "out" / "take1"
    assert bag_io.GROUND_TRUTH_TOPIC not in bag_io.bag_topics(bag)
    cal = bag_io.read_calibration(bag)
    assert np.allclose(cal.heading, np.eye(3)) and np.allclose(cal.device_to_bone, np.eye(3))
    stamps, (r_back, a_back) = _ingested(bag)
    np.testing.assert_array_equal(stamps, bag_io.grid_stamps(FRAMES))
    assert np.abs(r_back - r_mb).max() < 1e-6
    assert np.abs(a_back - a_m).max() < 1e-6
    info = bag_io.read_take_info(bag)
    assert info["ground_truth"] is False and info["format"] == "imu-calibrated" and info["num_frames"] == FRAMES


def test_pt_dict_and_tuple_of_takes(readings, tmp_path, capsys):
    r_mb, a_m = readings
    ori, acc = _to_smpl_world(r_mb, a_m)
    torch.save({"ori": torch.from_numpy(ori), "acc": torch.from_numpy(acc)}, tmp_path / "one.pt")
    # a tuple of lists of float32 (N, 6, 9) takes, as the originals' preprocessed sets store several sequences
    half = FRAMES // 2
    many = ([torch.from_numpy(ori[:half].reshape(half, 6, 9)).float(), torch.from_numpy(ori).float()],
            [torch.from_numpy(acc[:half]).float(), torch.from_numpy(acc).float()])
    torch.save(many, tmp_path / "many.pt")
    code, err = _convert([tmp_path / "one.pt", tmp_path / "many.pt", "--out", tmp_path / "out", "--fps", "100"],
                         capsys)
    assert code == 0, err
    stamps, (r_back, a_back) = _ingested(tmp_path / "out" / "one")
    np.testing.assert_array_equal(stamps, bag_io.grid_stamps(FRAMES, fps=100.0))
    assert np.abs(r_back - r_mb).max() < 1e-6 and np.abs(a_back - a_m).max() < 1e-6
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["many_000", "many_001", "one"]
    _, (r0, a0) = _ingested(tmp_path / "out" / "many_000")
    assert r0.shape[0] == half
    assert np.abs(r0 - r_mb[:half]).max() < 1e-5 and np.abs(a0 - a_m[:half]).max() < 1e-4   # float32 input


def test_calibrated_bag_processes_but_cannot_be_evaluated(readings, tmp_path, capsys):
    """No ground truth: pip-process runs every stage; pip-evaluate (and pip-pipeline's evaluation) says why not
    in one line."""
    from pip_bringup_scripts.evaluate import main as evaluate_main
    from pip_bringup_scripts.pipeline import evaluate_out
    from pip_bringup_scripts.process import ProcessOptions, process_bag

    ori, acc = _to_smpl_world(*readings)
    np.savez(tmp_path / "walk.npz", ori=ori[:90], acc=acc[:90])
    assert _convert([tmp_path / "walk.npz", "--out", tmp_path / "bags"], capsys)[0] == 0
    bag = tmp_path / "bags" / "walk"
    summary = process_bag(bag, tmp_path / "processed", ProcessOptions(calibration="known"))
    out = Path(summary["out"])
    assert summary["frames"] == 90 and "no ground truth" in summary["notes"]
    topics = bag_io.bag_topics(out)
    assert topics["/pip/joint_states"][1] == 90 and bag_io.GROUND_TRUTH_TOPIC not in topics
    capsys.readouterr()
    assert evaluate_main(["--reference", str(bag), "--estimate", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip-evaluate: error:" in err and "no ground truth" in err, err
    result: dict = {}
    text = evaluate_out(argparse.Namespace(no_evaluate=False, bag=bag, out=out), result)
    assert text.startswith("skipped:") and "no ground truth" in result["evaluation"]["skipped"]


# --- (b) raw per-sensor logs ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rep145(readings):
    """REP 145 readings (R_IS, f_S, omega_S) of the walk under a random calibration, and per-sensor stamps (s):
    a 1000 s clock, each sensor 0.7 ms later than the previous one and with its own 0.2 ms jitter."""
    cal = random_calibration(5)
    r_is, f_s = ingest.encode_rep145(*readings, cal)
    omega = bag_io.body_rates(r_is, 60.0)
    rng = np.random.default_rng(1)
    t = 1000.0 + np.arange(FRAMES)[:, None] / 60.0 + 7e-4 * np.arange(6) + rng.uniform(0, 2e-4, (FRAMES, 6))
    return {"cal": cal, "r_is": r_is, "f_s": f_s, "omega": omega, "t": t}


def _write_csv(path: Path, t, q, a, g=None) -> None:
    cols = [t[:, None], q, a] + ([g] if g is not None else [])
    header = "time,qw,qx,qy,qz,ax,ay,az" + (",gx,gy,gz" if g is not None else "")
    np.savetxt(path, np.hstack(cols), delimiter=",", fmt="%.17g", header=header, comments="")


def _ned_frd_logs(rep, folder: Path, *, gyro: bool = True) -> list[str]:
    """The readings as an NED-world / FRD-body sensor reports them: wxyz quaternions, specific force in g."""
    folder.mkdir(parents=True, exist_ok=True)
    args = []
    for i, site in enumerate(IMU_SITES):
        r_raw = NED.T @ rep["r_is"][:, i] @ FRD          # R_IS = W R_raw B^T
        q = rot.matrix_to_quat_wxyz(r_raw)
        acc_g = rep["f_s"][:, i] @ FRD / STANDARD_G   # FRD^T f_S (FRD symmetric), g
        path = folder / f"{site}.csv"
        _write_csv(path, rep["t"][:, i], q, acc_g, rep["omega"][:, i] @ FRD if gyro else None)
        args += ["--sensor", f"{site}={path}"]
    return args


NED_FRD = ["--world", "ned", "--body", "frd", "--quat-order", "wxyz", "--acc-unit", "g", "--acc-kind", "specific"]


def _per_topic(bag):
    """{site: (header stamps ns, R_IS, f_S, omega_S, angular_velocity_covariance[0])} of a bag."""
    out = {}
    for site in IMU_SITES:
        rows = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, stamp,
                 (m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w),
                 (m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z),
                 (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z), m.angular_velocity_covariance[0])
                for _, _, stamp, m in bag_io.read_bag(bag, [bag_io.imu_topic(site)])]
        head = np.array([r[0] for r in rows], dtype=np.int64)
        assert np.array_equal(head, [r[1] for r in rows])          # header stamp == bag time
        out[site] = (head, rot.quat_to_matrix(np.array([r[2] for r in rows])), np.array([r[3] for r in rows]),
                     np.array([r[4] for r in rows]), np.array([r[5] for r in rows]))
    return out


def _expected_stamps(t_s: np.ndarray) -> np.ndarray:
    """--time-offset first: the earliest sample of the six at bag_io.STAMP0_NS, spacing kept (ns)."""
    return bag_io.STAMP0_NS + np.round((t_s - t_s.min()) * 1e9).astype(np.int64)


def test_ned_frd_csv_gives_the_rep145_readings(rep145, tmp_path, capsys):
    args = _ned_frd_logs(rep145, tmp_path / "logs")
    code, err = _convert([*args, *NED_FRD, "--out", tmp_path / "out", "--name", "session"], capsys)
    assert code == 0, err
    bag = tmp_path / "out" / "session"
    assert bag_io.GROUND_TRUTH_TOPIC not in bag_io.bag_topics(bag)
    with pytest.raises(bag_io.BagError, match="no known calibration"):
        bag_io.read_calibration(bag)
    got = _per_topic(bag)
    want_stamps = _expected_stamps(rep145["t"])
    for i, site in enumerate(IMU_SITES):
        head, r_is, f_s, w, cov0 = got[site]
        assert np.abs(head - want_stamps[:, i]).max() <= 1, site          # each sensor's own stamps, to 1 ns
        assert np.abs(r_is - rep145["r_is"][:, i]).max() < 1e-9, site
        assert np.abs(f_s - rep145["f_s"][:, i]).max() < 1e-9, site
        assert np.abs(w - rep145["omega"][:, i]).max() < 1e-9 and np.all(cov0 == 0.0), site
    info = bag_io.read_take_info(bag)
    assert info["format"] == "imu-raw" and abs(info["fps"] - 60.0) < 1.0 and info["calibration_prefix"] is None
    # the readings come back through the ingest with the calibration they were made with
    r_mb, a_m = ingest.ingest(np.stack([got[s][1] for s in IMU_SITES], 1), np.stack([got[s][2] for s in IMU_SITES],
                                                                                     1), rep145["cal"])
    r_true, a_true = ingest.ingest(rep145["r_is"], rep145["f_s"], rep145["cal"])
    assert np.abs(r_mb - r_true).max() < 1e-9 and np.abs(a_m - a_true).max() < 1e-9


def test_readme_check_level_sensor_facing_north(tmp_path, capsys):
    """README: lying level facing north, NED identity and (0, 0, -1) g -> orientation = +90 deg about z,
    linear_acceleration = (0, 0, +9.80665); a gyro reading about FRD z (down) is a rate about FLU -z."""
    t = np.arange(150) / 60.0
    args = []
    for site in IMU_SITES:
        path = tmp_path / f"{site}.csv"
        n = len(t)
        _write_csv(path, t, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), np.tile([0.0, 0.0, -1.0], (n, 1)),
                   np.tile([0.0, 0.0, 0.5], (n, 1)))
        args += ["--sensor", f"{site}={path}"]
    assert _convert([*args, *NED_FRD, "--out", tmp_path / "out", "--name", "level"], capsys)[0] == 0
    _, r_is, f_s, w, _ = _per_topic(tmp_path / "out" / "level")["head"]
    np.testing.assert_allclose(r_is, np.broadcast_to(rot.rot_z(np.pi / 2), r_is.shape), atol=1e-12)
    np.testing.assert_allclose(f_s, np.broadcast_to([0.0, 0.0, 9.80665], f_s.shape), atol=1e-12)
    np.testing.assert_allclose(w, np.broadcast_to([0.0, 0.0, -0.5], w.shape), atol=1e-12)


def test_enu_xyzw_free_acceleration_npz_without_gyro(rep145, tmp_path, capsys):
    """ENU world, FLU body, xyzw, world FREE acceleration in m/s^2, integer ns stamps on a 60 Hz grid, no gyro."""
    t_ns = 5_000_000_000 + np.round(np.arange(FRAMES) * 1e9 / 60.0).astype(np.int64)
    args = []
    for i, site in enumerate(IMU_SITES):
        r_is, f_s = rep145["r_is"][:, i], rep145["f_s"][:, i]
        a_world = np.einsum("nij,nj->ni", r_is, f_s) - (0.0, 0.0, ingest.GRAVITY)   # gravity removed, ENU
        path = tmp_path / f"{site}.npz"
        np.savez(path, time=t_ns + i, quat=rot.matrix_to_quat(r_is), acc=a_world)
        args += ["--sensor", f"{site}={path}"]
    conv = ["--quat-order", "xyzw", "--acc-kind", "free-world", "--time-unit", "ns", "--time-offset", "none"]
    assert _convert([*args, *conv, "--out", tmp_path / "out", "--name", "enu"], capsys)[0] == 0
    got = _per_topic(tmp_path / "out" / "enu")
    for i, site in enumerate(IMU_SITES):
        head, r_is, f_s, w, cov0 = got[site]
        np.testing.assert_array_equal(head, t_ns + i)                         # kept as recorded
        assert np.abs(r_is - rep145["r_is"][:, i]).max() < 1e-9
        assert np.abs(f_s - rep145["f_s"][:, i]).max() < 1e-9
        assert np.abs(w - rep145["omega"][:, i]).max() < 1e-5                # from orientation differences
        assert np.all(cov0 == 0.0)
    # the same logs with the rates left unknown: zeros, REP 145 "not provided"
    assert _convert([*args, *conv, "--missing-gyro", "unknown", "--out", tmp_path / "out2", "--name", "enu"],
                    capsys)[0] == 0
    head, _, _, w, cov0 = _per_topic(tmp_path / "out2" / "enu")["pelvis"]
    assert np.all(w == 0.0) and np.all(cov0 == -1.0)


def test_raw_bag_with_calibration_file_and_windows(rep145, tmp_path, capsys):
    """--calibration stores the known calibration (pip-process --calibration known works); --heading-window /
    --tpose-window become the bag's calibration prefix (bag-time ns)."""
    from pip_bringup_scripts.process import ProcessOptions, process_bag

    cal_file = save_calibration_file(tmp_path / "cal.yaml", CalibrationState(rep145["cal"], True, True))
    args = _ned_frd_logs(rep145, tmp_path / "logs", gyro=False)
    code, err = _convert([*args, *NED_FRD, "--out", tmp_path / "out", "--calibration", cal_file,
                          "--heading-window", "0.1:0.6", "--tpose-window", "0.8:1.5"], capsys)
    assert code == 0, err
    bag = tmp_path / "out" / "logs"                                   # named after the pelvis log's folder
    cal = bag_io.read_calibration(bag)
    assert np.allclose(cal.heading, rep145["cal"].heading, atol=1e-12)
    prefix = bag_io.read_take_info(bag)["calibration_prefix"]
    s0 = bag_io.STAMP0_NS
    assert prefix["heading"] == [s0 + 100_000_000, s0 + 600_000_000] and prefix["motion_start"] == s0 + 1_500_000_000
    summary = process_bag(bag, tmp_path / "processed", ProcessOptions(calibration="known", stages=("ingest",)))
    frames = bag_io.read_imu_frame_topic(Path(summary["out"]))
    assert frames["calibrated"].all() and len(frames["stamps"]) > 100
    r_true, _ = ingest.ingest(rep145["r_is"], rep145["f_s"], rep145["cal"])
    k = len(frames["stamps"]) // 2                      # passes through at 60 Hz: one frame per input frame
    assert np.abs(frames["orientation"][k] - r_true[k]).max() < 1e-6
    # the live procedure on the marked windows: uncalibrated frames first, calibrated from the T-pose window on
    summary = process_bag(bag, tmp_path / "prefix", ProcessOptions(calibration="prefix", stages=("ingest",)))
    frames = bag_io.read_imu_frame_topic(Path(summary["out"]))
    assert summary["calibration"] == "prefix" and not frames["calibrated"][0] and frames["calibrated"][-1]
    assert frames["stamps"][np.argmax(frames["calibrated"])] >= prefix["tpose"][0]


# --- errors ---------------------------------------------------------------------------------------------

def _one_error_line(code: int, err: str, *fragments: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("pip-convert: error: "), err
    for f in fragments:
        assert f in err, (f, err)


def _logs_with(rep, folder: Path, site: str, edit) -> list[str]:
    """The NED/FRD CSV logs with ``edit(lines)`` applied to ``site``'s file (lines[0] is the header)."""
    args = _ned_frd_logs(rep, folder)
    path = folder / f"{site}.csv"
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n")
    return args


@pytest.mark.parametrize("case, edit, fragments", [
    ("nan", lambda ls: ls.__setitem__(5, ls[5].replace(ls[5].split(",")[2], "nan", 1)), (":6:", "non-finite")),
    ("backwards", lambda ls: ls.__setitem__(8, ls[6]), (":9:", "time goes backwards")),
    ("repeat", lambda ls: ls.__setitem__(8, ls[7]), (":9:", "time repeats")),
    ("norm", lambda ls: ls.__setitem__(3, ",".join([ls[3].split(",")[0], "0.5", "0.5", "0.5", "0.1",
                                                      *ls[3].split(",")[5:]])), (":4:", "quaternion norm")),
    ("columns", lambda ls: ls.__setitem__(4, ",".join(ls[4].split(",")[:7])), (":5:", "7 columns")),
    ("text", lambda ls: ls.__setitem__(4, ls[4].replace(ls[4].split(",")[6], "abc", 1)), (":5:", "not a number")),
])
def test_raw_log_errors(rep145, tmp_path, capsys, case, edit, fragments):
    args = _logs_with(rep145, tmp_path / "logs", "head", edit)
    code, err = _convert([*args, *NED_FRD, "--out", tmp_path / "out"], capsys)
    _one_error_line(code, err, str(tmp_path / "logs" / "head.csv"), *fragments)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_wrong_conventions_are_caught_by_the_gravity_check(rep145, tmp_path, capsys):
    """NED/FRD logs read as ENU/FLU: the vertical specific force comes out about -g, refused."""
    args = _ned_frd_logs(rep145, tmp_path / "logs")
    code, err = _convert([*args, "--acc-unit", "g", "--out", tmp_path / "out"], capsys)
    _one_error_line(code, err, "left_forearm.csv", "mean vertical specific force")
    code, err = _convert([*args, "--acc-unit", "g", "--no-gravity-check", "--out", tmp_path / "out"], capsys)
    assert code == 0, err


def test_missing_or_repeated_sensor(rep145, tmp_path, capsys):
    args = _ned_frd_logs(rep145, tmp_path / "logs")
    code, err = _convert([*args[:-2], *NED_FRD, "--out", tmp_path / "out"], capsys)
    _one_error_line(code, err, "missing --sensor for pelvis")
    code, err = _convert([*args, "--sensor", args[1], *NED_FRD, "--out", tmp_path / "out"], capsys)
    _one_error_line(code, err, "given twice")
    code, err = _convert(["--sensor", "knee=x.csv", *args, "--out", tmp_path / "out"], capsys)
    _one_error_line(code, err, "unknown site 'knee'")


def test_logs_that_do_not_overlap(rep145, tmp_path, capsys):
    shifted = dict(rep145, t=rep145["t"] + np.where(np.arange(6) == 4, 100.0, 0.0))   # head 100 s later
    args = _ned_frd_logs(shifted, tmp_path / "logs")
    code, err = _convert([*args, *NED_FRD, "--out", tmp_path / "out"], capsys)
    _one_error_line(code, err, "head.csv", "overlap")


def test_hostile_raw_inputs(rep145, tmp_path, capsys):
    args = _ned_frd_logs(rep145, tmp_path / "logs")
    fifo = tmp_path / "fifo.csv"
    import os

    os.mkfifo(fifo)
    bad = [a if not a.startswith("head=") else f"head={fifo}" for a in args]
    _one_error_line(*_convert([*bad, *NED_FRD, "--out", tmp_path / "out"], capsys), "fifo.csv", "not a regular file")
    bad = [a if not a.startswith("head=") else "head=/dev/zero" for a in args]
    _one_error_line(*_convert([*bad, *NED_FRD, "--out", tmp_path / "out"], capsys), "/dev/zero")
    np.savez(tmp_path / "obj.npz", time=np.array([object()], dtype=object))
    bad = [a if not a.startswith("head=") else f"head={tmp_path / 'obj.npz'}" for a in args]
    _one_error_line(*_convert([*bad, *NED_FRD, "--out", tmp_path / "out"], capsys), "obj.npz")


@pytest.mark.parametrize("case", ["shape", "nan", "not_rotation", "reflection", "missing_key", "gravity"])
def test_calibrated_errors(readings, tmp_path, capsys, case):
    ori, acc = _to_smpl_world(*readings)
    ori, acc = ori.copy(), acc.copy()
    fragments = {"shape": ("acc", "(N, 6, 3)"), "nan": ("ori", "non-finite value at frame 7"),
                 "not_rotation": ("ori", "not a rotation matrix at frame 3, sensor 2"),
                 "reflection": ("ori", "not a rotation matrix at frame 4"), "missing_key": ("missing 'acc'",),
                 "gravity": ("acc", "mean vertical free acceleration")}[case]
    arrays = {"ori": ori, "acc": acc}
    if case == "shape":
        arrays["acc"] = acc[:, :5]
    elif case == "nan":
        ori[7, 1, 0, 0] = np.nan
    elif case == "not_rotation":
        ori[3, 2] *= 1.5
    elif case == "reflection":
        ori[4, 0] = -ori[4, 0]
    elif case == "missing_key":
        arrays = {"ori": ori, "accel": acc}
    elif case == "gravity":
        arrays["acc"] = acc + (0.0, -ingest.GRAVITY, 0.0)       # gravity left in (y-up world)
    np.savez(tmp_path / "bad.npz", **arrays)
    code, err = _convert([tmp_path / "bad.npz", "--out", tmp_path / "out"], capsys)
    _one_error_line(code, err, str(tmp_path / "bad.npz"), *fragments)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_hostile_pt_and_argument_errors(readings, tmp_path, capsys):
    import io
    import zipfile

    ori, acc = _to_smpl_world(*readings)
    buf = io.BytesIO()
    torch.save({"ori": torch.from_numpy(ori), "acc": torch.from_numpy(acc)}, buf)
    with zipfile.ZipFile(io.BytesIO(buf.getvalue())) as src, \
            zipfile.ZipFile(tmp_path / "deflated.pt", "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
    _one_error_line(*_convert([tmp_path / "deflated.pt", "--out", tmp_path / "out"], capsys), "deflated.pt",
                    "compressed")
    (tmp_path / "junk.pt").write_bytes(b"PK\x03\x04" + b"\0" * 100)
    _one_error_line(*_convert([tmp_path / "junk.pt", "--out", tmp_path / "out"], capsys), "junk.pt")
    torch.save({"ori": torch.from_numpy(ori), "acc": [torch.from_numpy(acc)]}, tmp_path / "mixed.pt")
    _one_error_line(*_convert([tmp_path / "mixed.pt", "--out", tmp_path / "out"], capsys), "mixed.pt", "both")
    _one_error_line(*_convert(["--out", tmp_path / "out"], capsys), "--sensor")
    np.savez(tmp_path / "ok.npz", ori=ori, acc=acc)
    _one_error_line(*_convert([tmp_path / "ok.npz", "--out", tmp_path / "out", "--heading-window", "0:1"], capsys),
                    "--heading-window applies to --sensor logs only")
