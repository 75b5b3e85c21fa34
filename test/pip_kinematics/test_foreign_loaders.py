"""The restricted unpickler and the DIP-IMU, TotalCapture and AMASS loaders, on fabricated files in the real
formats (``foreign_fixtures``: Python 2 protocol-2 pickles, chumpy SMPL pkl, AMASS npz)."""
from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_fixtures as ff  # noqa: E402

from pip_kinematics.core.body import rotations as rot  # noqa: E402
from pip_kinematics.core.data import amass, dip, safe_pickle, smpl  # noqa: E402
from pip_kinematics.core.data import totalcapture as tc  # noqa: E402
from pip_kinematics.core.data.errors import MotionFileError  # noqa: E402
from pip_kinematics.core.data.synthesis import synthesize_imu  # noqa: E402


# --- safe_pickle --------------------------------------------------------------------------------------

def _sample_obj():
    rng = np.random.default_rng(0)
    return {"f64": rng.normal(size=(4, 3)), "f32": rng.normal(size=5).astype(np.float32),
            "i64": np.arange(6).reshape(2, 3), "bool": np.array([True, False]), "u8": np.arange(3, dtype=np.uint8),
            "fortran": np.asfortranarray(rng.normal(size=(3, 2))), "scalar": np.float64(2.5),
            "nested": [1, (2.0, "x"), {"s": {1, 2}}], "text": "lrotmin", "none": None}


def _assert_same(a, b):
    assert type(a) is type(b) or (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)), (a, b)
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    else:
        assert a == b


def test_python2_pickle_with_old_numpy_names_loads():
    obj = _sample_obj()
    data = ff.py2_pickle_bytes(obj)
    assert b"cnumpy.core.multiarray\n_reconstruct\n" in data and b"c__builtin__\nset\n" in data
    assert b"X" not in data[:3]  # protocol 2 header, no unicode strings: Python 2 str everywhere
    _assert_same(safe_pickle.loads(data), obj)


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_python3_pickles_with_new_numpy_names_load(protocol):
    obj = _sample_obj()
    _assert_same(safe_pickle.loads(pickle.dumps(obj, protocol=protocol)), obj)


class _Payload:
    def __init__(self, func, args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


@pytest.mark.parametrize("make, refused", [
    (lambda marker: ff.malicious_pickle_bytes(f"touch {marker}"), "posix.system"),
    (lambda marker: pickle.dumps(_Payload(__import__("os").system, (f"touch {marker}",)), 2), "system"),
    (lambda marker: pickle.dumps(_Payload(eval, (f"open({str(marker)!r}, 'w')",))), "builtins.eval"),
    (lambda marker: pickle.dumps(_Payload(__import__("subprocess").Popen, (["touch", str(marker)],))),
     "subprocess.Popen"),
    (lambda marker: pickle.dumps({"x": _Payload(np.load, (str(marker),))}), "numpy"),
    (lambda marker: pickle.dumps(__import__("collections").OrderedDict(a=1)), "collections.OrderedDict"),
    (lambda marker: pickle.dumps(_Payload(getattr, (np.ndarray, "tofile")), 2), "getattr"),
])
def test_anything_but_arrays_is_refused(tmp_path, make, refused):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(make(marker))
    with pytest.raises(MotionFileError) as info:
        safe_pickle.load(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:") and refused in msg and "\n" not in msg
    assert not marker.exists()


def test_smpl_standins_only_when_asked_and_chumpy_never_imported(tmp_path):
    arrays = ff.fake_smpl_arrays()
    path = ff.write_smpl_pkl(tmp_path / "SMPL_MALE.pkl", arrays)
    assert "chumpy" not in sys.modules
    with pytest.raises(MotionFileError, match="chumpy.ch.Ch"):
        safe_pickle.load(path)
    d = safe_pickle.load(path, smpl=True)
    assert "chumpy" not in sys.modules
    for key in ("v_template", "shapedirs", "J_regressor", "weights", "posedirs"):
        assert isinstance(d[key], np.ndarray)
        np.testing.assert_array_equal(d[key], arrays[key])
    assert d["bs_type"] == "lrotmin"


def test_csc_standin_rejects_inconsistent_structure():
    m = safe_pickle.CscMatrix()
    m.__setstate__({"_shape": (2, 2), "data": np.ones(2), "indices": np.array([0, 5]), "indptr": np.array([0, 1, 2])})
    with pytest.raises(ValueError, match="inconsistent"):
        m.toarray()


@pytest.mark.parametrize("data", [b"", b"\x80\x02}q\x00(U\x05imu_a", b"garbage, not a pickle at all", b"\x80\x02."])
def test_truncated_or_garbage_pickle(tmp_path, data):
    path = tmp_path / "bad.pkl"
    path.write_bytes(data)
    with pytest.raises(MotionFileError) as info:
        safe_pickle.load(path)
    assert str(info.value).startswith(f"{path}:pickle:")


def test_gzip_pickle(tmp_path):
    import gzip

    path = tmp_path / "x.pkl.gz"
    path.write_bytes(gzip.compress(ff.py2_pickle_bytes({"a": np.arange(3)})))
    np.testing.assert_array_equal(safe_pickle.load(path)["a"], np.arange(3))


# --- DIP-IMU ------------------------------------------------------------------------------------------

def test_fill_nan_four_passes_forward_and_backward():
    x = np.arange(30.0)
    x[15:18] = np.nan          # interior gap: forward pass 1 fills 15, backward pass 1 fills 17, pass 2 fills 16
    x[0:10] = np.nan           # leading gap of 10: the backward steps reach 4 frames only
    x[25:] = np.nan            # trailing gap of 5: forward steps fill 4 frames
    y = dip.fill_nan(x)
    np.testing.assert_array_equal(y[6:10], [10.0] * 4)
    assert np.all(np.isnan(y[:6])) and np.isnan(y[29])
    np.testing.assert_array_equal(y[15:18], [14.0, 14.0, 18.0])
    np.testing.assert_array_equal(y[25:29], [24.0] * 4)


@pytest.fixture(scope="module")
def dip_source():
    seq = ff.demo_motion(80, walk=False, seed=2)
    return seq, synthesize_imu(seq)


def _heading(a, b):
    """Rotation H with a = H b (both (3, 3)); asserted to be about z."""
    h = a @ b.T
    assert abs(h[2, 2] - 1.0) < 1e-9
    return h


def test_dip_loader(tmp_path, dip_source):
    seq, imu = dip_source
    path = tmp_path / "s_09" / "01.pkl"
    path.parent.mkdir()
    ff.write_dip_pickle(path, seq, imu.orientation, imu.free_acceleration, nan_frames={7: [20, 21, 22]})
    take = dip.load_dip(path)
    assert take.name == "s_09_01" and take.num_frames == seq.num_frames - 12
    m = take.motion
    h = _heading(m.local_rot[0, 0], seq.local_rot[6, 0])
    np.testing.assert_allclose(m.local_rot[:, 1:], seq.local_rot[6:-6, 1:], atol=1e-12)
    np.testing.assert_allclose(m.local_rot[:, 0], h @ seq.local_rot[6:-6, 0], atol=1e-12)
    np.testing.assert_allclose(rot.geodesic_angle(m.local_rot[0, 0], np.eye(3)) < np.pi, True)
    assert abs(np.arctan2(m.local_rot[0, 0][1, 0], m.local_rot[0, 0][0, 0])) < 1e-12   # faces +x at frame 0
    # no translation: constant pelvis, the floor estimate at z = 0
    assert np.ptp(m.root_translation, axis=0).max() == 0.0
    assert abs(smpl.floor_height(m)) < 1e-12
    # IMUs: our order, world converted, heading applied; the NaN frames were filled from neighbours
    exp_ori = h @ imu.orientation[6:-6]
    exp_acc = imu.free_acceleration[6:-6] @ h.T
    ok = np.ones(take.num_frames, bool)
    ok[14:17] = False   # filled frames of sensor column 7 (left forearm) after trimming 6
    np.testing.assert_allclose(take.orientation[ok], exp_ori[ok], atol=1e-12)
    np.testing.assert_allclose(take.free_acceleration[ok], exp_acc[ok], atol=1e-12)
    np.testing.assert_allclose(take.orientation[~ok, 1:], exp_ori[~ok, 1:], atol=1e-12)
    np.testing.assert_allclose(take.orientation[14, 0], exp_ori[13, 0], atol=1e-12)   # copied forward


def test_dip_discards_when_nan_remains(tmp_path, dip_source):
    seq, imu = dip_source
    path = ff.write_dip_pickle(tmp_path / "gap.pkl", seq, imu.orientation, imu.free_acceleration,
                               nan_frames={11: list(range(30, 45))})
    with pytest.raises(dip.DiscardedSequence, match="NaN"):
        dip.load_dip(path)


@pytest.mark.parametrize("mutate, where", [
    (lambda d: d.pop("imu_ori"), "imu_ori"),
    (lambda d: d.__setitem__("imu_acc", np.zeros((10, 16, 3))), "imu_acc"),
    (lambda d: d.__setitem__("gt", "not an array"), "gt"),
])
def test_dip_malformed_fields_are_named(tmp_path, mutate, where):
    d = {"imu_acc": np.zeros((20, 17, 3)), "imu_ori": np.tile(np.eye(3), (20, 17, 1, 1)), "gt": np.zeros((20, 72))}
    mutate(d)
    path = ff.write_py2_pickle(tmp_path / "m.pkl", d)
    with pytest.raises(MotionFileError) as info:
        dip.load_dip(path)
    assert str(info.value).startswith(f"{path}:{where}:")


# --- TotalCapture ------------------------------------------------------------------------------------

def _tc_tree(root: Path, seq, imu, bias, motions=(("S1", "acting1"), ("S1", "walking2"), ("S5", "acting3"))):
    pk = root / "pickles"
    pk.mkdir(parents=True)
    for subject, motion in motions:
        ff.write_gt_skel(root / "gt" / subject / motion / "gt_skel_gbl_pos.txt", seq)
        if (subject, motion) != ("S5", "acting3"):
            ff.write_tc_pickle(pk / f"{subject.lower()}_{motion}.pkl", seq, imu.orientation,
                               imu.free_acceleration + bias)
    return pk, root / "gt"


@pytest.fixture(scope="module")
def tc_source():
    seq = ff.demo_motion(100, seed=4)
    return seq, synthesize_imu(seq), np.random.default_rng(3).normal(scale=0.5, size=(6, 3))


def test_totalcapture_pairing_and_translation(tmp_path, tc_source):
    seq, imu, bias = tc_source
    pk, gt = _tc_tree(tmp_path, seq, imu, bias)
    pairs = tc.pair_takes(pk, gt)
    assert [(p.pickle.name, p.subject, p.motion) for p in pairs] == [
        ("s1_acting1.pkl", "S1", "acting1"), ("s1_walking2.pkl", "S1", "walking2")]   # S5/acting3 skipped
    assert all(p.names_match for p in pairs)
    tr = tc.read_gt_translation(pairs[0].gt_file)
    np.testing.assert_allclose(tr @ smpl.C_SMPL.T, seq.root_translation - seq.root_translation[0], atol=1e-9)


def test_totalcapture_take_and_bias_recalibration(tmp_path, tc_source):
    seq, imu, bias = tc_source
    pk, gt = _tc_tree(tmp_path, seq, imu, bias, motions=(("S1", "acting1"),))
    pair = tc.pair_takes(pk, gt)[0]
    raw = tc.load_totalcapture_take(pair.pickle, pair.gt_file, recalibrate=False)
    take = tc.load_totalcapture_take(pair.pickle, pair.gt_file)
    m = take.motion
    np.testing.assert_allclose(m.local_rot, seq.local_rot, atol=1e-12)       # faces +x at frame 0 already
    np.testing.assert_allclose(m.root_translation - m.root_translation[0],
                               seq.root_translation - seq.root_translation[0], atol=1e-9)
    assert abs(smpl.floor_height(m)) < 1e-12
    np.testing.assert_allclose(take.orientation, imu.orientation, atol=1e-12)   # reordered [2, 3, 0, 1, 4, 5]
    np.testing.assert_allclose(raw.free_acceleration, imu.free_acceleration + bias, atol=1e-12)
    # the constant bias is removed exactly (up to the 1e-10 in text precision of the translation file)
    np.testing.assert_allclose(take.free_acceleration, imu.free_acceleration, atol=1e-6)


def test_totalcapture_errors(tmp_path, tc_source):
    seq, imu, bias = tc_source
    pk, gt = _tc_tree(tmp_path, seq, imu, bias, motions=(("S1", "acting1"), ("S2", "rom1")))
    (pk / "s2_rom1.pkl").unlink()
    with pytest.raises(MotionFileError, match="1 pickles but 2 official take folders"):
        tc.pair_takes(pk, gt)
    f = gt / "S1" / "acting1" / "gt_skel_gbl_pos.txt"
    lines = f.read_text().splitlines()
    lines[5] = lines[5][: len(lines[5]) // 2]
    f.write_text("\n".join(lines))
    with pytest.raises(MotionFileError) as info:
        tc.read_gt_translation(f)
    assert str(info.value).startswith(f"{f}:6: expected 27 numbers")
    f.write_text("Hips\tSpine2\n1 2 3\t4 5 6\n")
    with pytest.raises(MotionFileError, match=r":1: no 'Spine' column"):
        tc.read_gt_translation(f)


# --- AMASS + SMPL ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def smpl_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("smpl")
    arrays = ff.fake_smpl_arrays(1.6)
    return arrays, ff.write_smpl_npz(d / "SMPL_NEUTRAL.npz", arrays), ff.write_smpl_pkl(d / "SMPL_NEUTRAL.pkl", arrays)


def test_smpl_model_npz_and_pkl_agree(smpl_files):
    arrays, npz, pkl = smpl_files
    a, b = smpl.load_smpl_model(npz), smpl.load_smpl_model(pkl)
    betas = np.linspace(-1, 1, 10)
    np.testing.assert_allclose(a.rest_joints(betas), b.rest_joints(betas), atol=1e-15)
    np.testing.assert_allclose(a.rest_joints(), arrays["J_regressor"] @ arrays["v_template"])
    from pip_kinematics.core.body.skeleton import Skeleton

    assert abs(a.hip_to_ankle() - smpl.hip_to_ankle(Skeleton(1.6).rest_positions)) < 2e-2


@pytest.mark.parametrize("which", ["npz", "pkl"])
def test_amass_120hz_retargeted(tmp_path, smpl_files, which):
    arrays, npz, pkl = smpl_files
    seq = ff.demo_motion(90, seed=5)
    betas = np.random.default_rng(1).normal(size=16)
    path = tmp_path / "01_01_poses.npz"
    np.savez(path, **ff.motion_to_amass(seq, arrays, betas, fps=120.0, yaw=0.9))
    out = amass.load_amass(path, npz if which == "npz" else pkl)
    assert out.num_frames == seq.num_frames and out.fps == 60.0
    np.testing.assert_allclose(out.local_rot, seq.local_rot, atol=1e-12)   # hands from SMPL-H joints 22 / 37
    np.testing.assert_allclose(out.root_translation - out.root_translation[0],
                               seq.root_translation - seq.root_translation[0], atol=1e-12)
    assert abs(smpl.floor_height(out)) < 1e-12


def test_amass_other_rates_and_short_takes(tmp_path, smpl_files):
    arrays, npz, _ = smpl_files
    seq = ff.demo_motion(60, seed=6)
    d = ff.motion_to_amass(seq, arrays, np.zeros(10), fps=60.0)
    d100 = dict(d, mocap_framerate=np.array(100.0))
    np.savez(tmp_path / "a100.npz", **d100)
    out = amass.load_amass(tmp_path / "a100.npz", npz)
    assert out.num_frames == 36     # 0.59 s at 100 Hz -> 60 Hz grid
    short = {k: (v[:13] if k in ("poses", "trans") else v) for k, v in d.items()}
    np.savez(tmp_path / "short.npz", **short)
    assert amass.load_amass(tmp_path / "short.npz", npz).num_frames == 13
    short = {k: (v[:12] if k in ("poses", "trans") else v) for k, v in d.items()}
    np.savez(tmp_path / "short12.npz", **short)
    with pytest.raises(dip.DiscardedSequence, match="12 frames"):
        amass.load_amass(tmp_path / "short12.npz", npz)


def test_amass_malformed(tmp_path, smpl_files):
    arrays, npz, _ = smpl_files
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 this is not a zip archive")
    with pytest.raises(MotionFileError, match=f"^{garbage}: not a readable .npz"):
        amass.load_amass(garbage, npz)
    seq = ff.demo_motion(30)
    d = ff.motion_to_amass(seq, arrays, np.zeros(10), fps=60.0)
    good = tmp_path / "good.npz"
    np.savez(good, **d)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(MotionFileError, match=f"^{truncated}"):
        amass.load_amass(truncated, npz)
    np.savez(tmp_path / "obj.npz", **dict(d, gender=np.array(["male", None], dtype=object)))
    with pytest.raises(MotionFileError, match=r":gender: array needs pickle, refused"):
        amass.load_amass(tmp_path / "obj.npz", npz)
    np.savez(tmp_path / "bad_poses.npz", **dict(d, poses=d["poses"][:, :100]))
    with pytest.raises(MotionFileError, match=r":poses: expected \(N, 156\)"):
        amass.load_amass(tmp_path / "bad_poses.npz", npz)
    np.savez(tmp_path / "bad_rate.npz", **dict(d, mocap_framerate=np.array(0.0)))
    with pytest.raises(MotionFileError, match=r":mocap_framerate:"):
        amass.load_amass(tmp_path / "bad_rate.npz", npz)
    bad_model = dict(arrays)
    bad_model.pop("J_regressor")
    np.savez(tmp_path / "bad_model.npz", **bad_model)
    with pytest.raises(MotionFileError, match=r"bad_model.npz:J_regressor: missing"):
        amass.load_amass(good, tmp_path / "bad_model.npz")


# --- fuzzing -------------------------------------------------------------------------------------------

from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

_VALID = ff.py2_pickle_bytes({"imu_acc": np.zeros((3, 2)), "gt": [1, 2.0, "x"], "s": {1}})


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(
    st.binary(max_size=200),
    st.tuples(st.integers(0, len(_VALID) - 1), st.binary(min_size=1, max_size=8)).map(
        lambda t: _VALID[:t[0]] + t[1] + _VALID[t[0] + len(t[1]):]),
    st.integers(0, len(_VALID)).map(lambda k: _VALID[:k]),
))
def test_fuzzed_pickles_load_or_raise_motion_file_error(data):
    try:
        safe_pickle.loads(data, path="fuzz.pkl")
    except MotionFileError as exc:
        assert str(exc).startswith("fuzz.pkl:") and "\n" not in str(exc)


def test_build_cannot_patch_allowed_classes():
    """BUILD with a slot-state dict on an allowed global would set class attributes: refused."""
    data = (b"\x80\x02cnumpy\ndtype\n" + b"N}U\x07resolveK\x01s\x86b." )
    with pytest.raises(MotionFileError, match="refused: setting the state of a type"):
        safe_pickle.loads(data)
    assert callable(safe_pickle._DTypeSpec.resolve)


# --- hostile input (issue 14): garbage refused, not discarded -----------------------------------------------

@pytest.mark.parametrize("nan_sensors, refused", [([7, 8, 11, 12, 0, 2], True), ([7, 8, 11, 12], True),
                                                  ([7], False)])
def test_dip_mostly_nan_is_refused_one_lost_sensor_is_discarded(tmp_path, dip_source, nan_sensors, refused):
    """More than half of an array NaN: a MotionFileError (pip-convert exits 2); one sensor lost (1/6 of the
    IMU values): the PIP discard rule as before."""
    seq, imu = dip_source
    frames = list(range(seq.num_frames))
    path = ff.write_dip_pickle(tmp_path / "nan.pkl", seq, imu.orientation, imu.free_acceleration,
                               nan_frames={s: frames for s in nan_sensors})
    with pytest.raises(MotionFileError) as info:
        dip.load_dip(path)
    assert isinstance(info.value, dip.DiscardedSequence) != refused
    if refused:
        assert info.value.field == "imu_acc" and "% NaN" in str(info.value)


@pytest.mark.parametrize("key, value, words", [
    ("imu_acc", 1e6, "beyond the bound of 1000 m/s"),
    ("imu_ori", 3.0, "orientation"),
    ("gt", 1e4, "beyond the bound of 100 rad"),
])
def test_dip_absurd_values_are_refused(tmp_path, dip_source, key, value, words):
    seq, imu = dip_source
    path = ff.write_dip_pickle(tmp_path / "ok.pkl", seq, imu.orientation, imu.free_acceleration)
    d = safe_pickle.load(path)
    arr = np.array(d[key])
    if key == "imu_acc":
        arr[10, 7] = value           # one sample of a used sensor (column 7: left forearm)
    elif key == "imu_ori":
        arr[10, 7] *= value          # a scaled matrix is not a rotation
    else:
        arr[10, 0] = value
    d[key] = arr
    bad = ff.write_py2_pickle(tmp_path / "bad.pkl", d)
    with pytest.raises(MotionFileError, match=words) as info:
        dip.load_dip(bad)
    assert info.value.field == key and not isinstance(info.value, dip.DiscardedSequence)


@pytest.mark.parametrize("change, field, words", [
    (lambda d: d.__setitem__("mocap_framerate", np.array(5000.0)), "mocap_framerate", r"outside \[1, 2000\] Hz"),
    (lambda d: d.__setitem__("mocap_framerate", np.array(1e-300)), "mocap_framerate", r"outside \[1, 2000\] Hz"),
    (lambda d: d["trans"].__setitem__((3, 0), 1e5), "trans", "beyond the physical bound"),
    (lambda d: d["poses"].__setitem__((3, 5), 1e9), "poses", "beyond the bound"),
])
def test_amass_absurd_values_are_refused(tmp_path, smpl_files, change, field, words):
    arrays, npz, _ = smpl_files
    d = ff.motion_to_amass(ff.demo_motion(60, seed=6), arrays, np.zeros(10))
    change(d)
    path = tmp_path / "bad.npz"
    np.savez(path, **d)
    with pytest.raises(MotionFileError, match=words) as info:
        amass.load_amass(path, npz)
    assert info.value.field == field or str(path) in str(info.value)


def test_npz_that_is_a_plain_npy_or_a_fifo_is_refused(tmp_path):
    import os

    npy = tmp_path / "a.npz"
    np.save(tmp_path / "a.npy", np.zeros(3))
    (tmp_path / "a.npy").rename(npy)
    with pytest.raises(MotionFileError, match="no zip signature"):
        smpl.read_npz(npy)
    os.mkfifo(tmp_path / "f.npz")
    with pytest.raises(MotionFileError, match="not a regular file"):
        smpl.read_npz(tmp_path / "f.npz")
