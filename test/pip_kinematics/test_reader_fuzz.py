"""Fuzzing every reader (issue 14, item 4): small valid files, mutated (cut, flipped bytes, inserted huge numbers,
NaN, huge counts), must give ONLY the reader's documented error, in bounded time; bombs (a header declaring
10^9 frames, a zip / gzip / pickle bomb, a huge sparse shape) are refused in bounded memory (max RSS of a child
process). Readers and their documented errors: BVH, ASF/AMC, DIP, TotalCapture, AMASS (+ SMPL model):
MotionFileError; weights: WeightsFileError; calibration YAML: ValueError; bags (bag_io): BagError.

Reproducible: ``derandomize=True``; every fuzz test is bounded by ``max_examples`` and a per-example deadline
(the whole file runs in ~40 s on the 2-core machine).
"""
from __future__ import annotations

import gzip
import inspect
import re
import subprocess
import sys
import textwrap
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pip_kinematics.core.data import MotionFileError
from pip_kinematics.core.data.asf_amc import read_asf, read_asf_amc
from pip_kinematics.core.data.bvh import read_bvh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tiny_mocap import TINY_AMC, TINY_ASF  # noqa: E402
import foreign_fixtures as ff  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
FUZZ = dict(derandomize=True, deadline=timedelta(seconds=20), database=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# --- mutations ------------------------------------------------------------------------------------------

HOSTILE = [b"1e308", b"-1e308", b"nan", b"-inf", b"1e-300", b"1000000000", b"123456789012345678901234567890",
           b"-0", b"\x00", b"\xff\xfe", b"{", b"}", b"\n", b"CHANNELS 6", b"Frames: 1000000000", b"Frame Time: 1e-300"]
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:e-?\d+)?")

op = st.tuples(st.sampled_from(["cut", "flip", "insert", "number", "dup"]), st.integers(0, 2**31),
               st.integers(1, 255), st.sampled_from(HOSTILE))
ops = st.lists(op, min_size=1, max_size=4)


def mutate(data: bytes, operations) -> bytes:
    """Apply (kind, position, byte, token) operations; positions wrap around the current length."""
    b = bytearray(data)
    for kind, pos, byte, tok in operations:
        k = pos % (len(b) + 1)
        if kind == "cut":
            del b[k:]
        elif kind == "flip" and b:
            b[k % len(b)] ^= byte
        elif kind == "insert":
            b[k:k] = tok
        elif kind == "dup":
            b[k:k] = b[k:k + byte * 7]
        elif kind == "number":
            nums = list(_NUMBER.finditer(bytes(b)))
            if nums:
                m = nums[pos % len(nums)]
                b[m.start():m.end()] = tok
    return bytes(b)


def _write(tmp: Path, name: str, data: bytes) -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


# --- seed files ----------------------------------------------------------------------------------------

BVH_TEXT = b"""HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftUpLeg
  {
    OFFSET 9 -3 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -42 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -40 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0083333
0 90 0 1 2 3 10 0 0 20 0 0
1 90 0 1 2 3 11 0 0 21 0 0
2 90 0 1 2 3 12 0 0 22 0 0
"""

ASF_TEXT, AMC_TEXT = TINY_ASF.encode(), TINY_AMC.encode()


def test_seed_files_are_valid(tmp_path):
    """The mutations start from files every reader accepts (else the fuzzing would test nothing)."""
    src = read_bvh(_write(tmp_path, "t.bvh", BVH_TEXT))
    assert src.num_frames == 3 and src.num_joints == 3
    src = read_asf_amc(_write(tmp_path, "t.amc", AMC_TEXT), _write(tmp_path, "t.asf", ASF_TEXT))
    assert src.num_frames == 2


@settings(max_examples=150, **FUZZ)
@given(operations=ops, compress=st.booleans())
def test_fuzz_bvh(tmp_path, operations, compress):
    data = mutate(BVH_TEXT, operations)
    p = _write(tmp_path, "f.bvh.gz" if compress else "f.bvh", gzip.compress(data) if compress else data)
    try:
        src = read_bvh(p)
    except MotionFileError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(str(p))
        return
    # accepted: every value is finite and within the documented bounds
    assert np.all(np.isfinite(src.local_rot)) and 0.0005 <= src.frame_time <= 1.0
    assert all(np.abs(t * src.length_unit_m).max() <= 1e4 for t in src.translations.values())


@settings(max_examples=100, **FUZZ)
@given(operations=ops, which=st.sampled_from(["asf", "amc"]))
def test_fuzz_asf_amc(tmp_path, operations, which):
    asf = _write(tmp_path, "t.asf", mutate(ASF_TEXT, operations) if which == "asf" else ASF_TEXT)
    amc = _write(tmp_path, "t_01.amc", mutate(AMC_TEXT, operations) if which == "amc" else AMC_TEXT)
    try:
        src = read_asf_amc(amc, asf)
    except MotionFileError as exc:
        assert "\n" not in str(exc)
        return
    assert np.all(np.isfinite(src.local_rot)) and np.abs(src.root_position * src.length_unit_m).max() <= 1e4


# --- DIP / TotalCapture pickles, AMASS npz ---------------------------------------------------------------

@pytest.fixture(scope="module")
def dataset_seeds(tmp_path_factory):
    from pip_kinematics.core.data.synthesis import synthesize_imu

    d = tmp_path_factory.mktemp("seeds")
    seq = ff.demo_motion(20)
    imu = synthesize_imu(seq)
    dip = ff.write_dip_pickle(d / "dip.pkl", seq, imu.orientation, imu.free_acceleration)
    tc = ff.write_tc_pickle(d / "tc.pkl", seq, imu.orientation, imu.free_acceleration)
    gt = ff.write_gt_skel(d / "gt_skel_gbl_pos.txt", seq)
    arrays = ff.fake_smpl_arrays(1.6)
    model = ff.write_smpl_npz(d / "smpl.npz", arrays)
    amass = d / "take.npz"
    np.savez(amass, **ff.motion_to_amass(seq, arrays, np.full(10, 0.5)))
    return {"dip": dip.read_bytes(), "tc": tc.read_bytes(), "gt": Path(gt).read_bytes(),
            "amass": amass.read_bytes(), "model": model, "smpl_npz": Path(model).read_bytes()}


def test_dataset_seeds_are_valid(tmp_path, dataset_seeds):
    from pip_kinematics.core.data.amass import load_amass
    from pip_kinematics.core.data.dip import load_dip
    from pip_kinematics.core.data.totalcapture import load_totalcapture_take

    assert load_dip(_write(tmp_path, "a.pkl", dataset_seeds["dip"])).num_frames == 8
    load_totalcapture_take(_write(tmp_path, "b.pkl", dataset_seeds["tc"]), _write(tmp_path, "g.txt", dataset_seeds["gt"]))
    load_amass(_write(tmp_path, "c.npz", dataset_seeds["amass"]), dataset_seeds["model"])


@settings(max_examples=60, **FUZZ)
@given(operations=ops, compress=st.booleans())
def test_fuzz_dip_pickle(tmp_path, dataset_seeds, operations, compress):
    from pip_kinematics.core.data.dip import load_dip

    data = mutate(dataset_seeds["dip"], operations)
    p = _write(tmp_path, "f.pkl", gzip.compress(data, 1) if compress else data)
    try:
        take = load_dip(p)
    except MotionFileError as exc:   # DiscardedSequence is one
        assert "\n" not in str(exc)
        return
    assert np.all(np.isfinite(take.free_acceleration)) and np.abs(take.free_acceleration).max() <= 1e3


@settings(max_examples=40, **FUZZ)
@given(operations=ops, which=st.sampled_from(["tc", "gt"]))
def test_fuzz_totalcapture(tmp_path, dataset_seeds, operations, which):
    from pip_kinematics.core.data.totalcapture import load_totalcapture_take

    pk = _write(tmp_path, "f.pkl", mutate(dataset_seeds["tc"], operations) if which == "tc" else dataset_seeds["tc"])
    gt = _write(tmp_path, "g.txt", mutate(dataset_seeds["gt"], operations) if which == "gt" else dataset_seeds["gt"])
    try:
        take = load_totalcapture_take(pk, gt, recalibrate=False)
    except MotionFileError as exc:
        assert "\n" not in str(exc)
        return
    assert np.abs(take.motion.root_translation).max() <= 1e4


@settings(max_examples=60, **FUZZ)
@given(operations=ops, which=st.sampled_from(["amass", "smpl_npz"]))
def test_fuzz_amass_npz(tmp_path, dataset_seeds, operations, which):
    from pip_kinematics.core.data.amass import load_amass

    take = _write(tmp_path, "f.npz", mutate(dataset_seeds["amass"], operations) if which == "amass"
                  else dataset_seeds["amass"])
    model = _write(tmp_path, "m.npz", mutate(dataset_seeds["smpl_npz"], operations) if which == "smpl_npz"
                   else dataset_seeds["smpl_npz"])
    try:
        seq = load_amass(take, model)
    except MotionFileError as exc:
        assert "\n" not in str(exc)
        return
    assert np.abs(seq.root_translation).max() <= 1e4


# --- weights, calibration YAML, bags ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def weights_bytes(tmp_path_factory):
    sys.path.insert(0, str(REPO / "test"))
    from conftest import write_untrained_weights

    return write_untrained_weights(tmp_path_factory.mktemp("w") / "w.pt").read_bytes()


@settings(max_examples=60, **FUZZ)
@given(operations=ops)
def test_fuzz_weights(tmp_path, weights_bytes, operations):
    from pip_kinematics.core.nets.networks import WeightsFileError, load_weights

    p = _write(tmp_path, "w.pt", mutate(weights_bytes, operations))
    try:
        load_weights(p)
    except WeightsFileError as exc:
        assert str(exc).startswith(str(p))


def test_weights_legacy_deflated_or_non_regular_are_refused(tmp_path, weights_bytes):
    """The legacy (non-zip) torch format allocates storages of a size the file declares: refused, like deflated
    members (a decompression bomb) and non-regular files."""
    import os
    import zipfile

    import torch

    from pip_kinematics.core.nets.networks import WeightsFileError, load_weights

    torch.save({"format": "x"}, tmp_path / "legacy.pt", _use_new_zipfile_serialization=False)
    src = zipfile.ZipFile(_write(tmp_path, "w.pt", weights_bytes))
    with zipfile.ZipFile(tmp_path / "deflated.pt", "w", zipfile.ZIP_DEFLATED) as zf:
        for info in src.infolist():
            zf.writestr(info.filename, src.read(info))
    os.mkfifo(tmp_path / "fifo.pt")
    for name, words in (("legacy.pt", "zip format"), ("deflated.pt", "compressed"), ("fifo.pt", "regular file")):
        with pytest.raises(WeightsFileError, match=words):
            load_weights(tmp_path / name)
    load_weights(tmp_path / "w.pt")   # the seed itself loads


@pytest.fixture(scope="module")
def calibration_bytes(tmp_path_factory):
    from pip_kinematics.core.body import rotations as rot
    from pip_kinematics.core.imu.calibration_store import CalibrationState, save_calibration_file
    from pip_kinematics.core.imu.ingest import Calibration

    cal = Calibration(rot.rot_z(0.3), np.stack([rot.rot_z(0.1 * k) for k in range(6)]))
    return save_calibration_file(tmp_path_factory.mktemp("c") / "c.yaml", CalibrationState(cal, True, True)).read_bytes()


YAML_HOSTILE = [b"&a [*a]", b"[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[", b"!!python/object:os.system",
                b".nan", b"1e999", b"{", b"- - -", b"\t", b"? ", b"%YAML 9.9"]


@settings(max_examples=100, **FUZZ)
@given(operations=ops, extra=st.sampled_from(YAML_HOSTILE), at=st.integers(0, 2**31))
def test_fuzz_calibration_yaml(tmp_path, calibration_bytes, operations, extra, at):
    from pip_kinematics.core.imu.calibration_store import load_calibration_file

    data = mutate(calibration_bytes, operations)
    k = at % (len(data) + 1)
    p = _write(tmp_path, "c.yaml", data[:k] + extra + data[k:])
    try:
        state = load_calibration_file(p)
    except ValueError as exc:
        assert str(exc).startswith(str(p))
        return
    assert np.all(np.isfinite(state.calibration.device_to_bone))


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    sys.path.insert(0, str(REPO / "pip_bringup_scripts"))
    from pip_bringup_scripts import bag_io
    from pip_bringup_scripts.convert import ConvertOptions, build_bag_content, random_calibration, write_bag

    out = tmp_path_factory.mktemp("bag")
    content = build_bag_content(ff.demo_motion(5), random_calibration(0), ConvertOptions(out=out),
                                source_format="bvh")
    bag = write_bag(content, out / "b", progress=False)
    assert bag_io.read_imu_arrays(bag)[0].shape == (5,)
    return bag


def _read_whole_bag(bag):
    from pip_bringup_scripts import bag_io

    bag_io.bag_topics(bag)
    bag_io.read_imu_arrays(bag)
    bag_io.read_pose_topic(bag)
    bag_io.read_calibration(bag)
    bag_io.read_take_info(bag)


@settings(max_examples=30, **FUZZ)
@given(operations=ops, target=st.sampled_from(["b.mcap", "metadata.yaml", "pip_calibration.yaml"]))
def test_fuzz_bag_reading(tmp_path, small_bag, operations, target):
    import shutil

    from pip_bringup_scripts import bag_io

    bag = tmp_path / "b"
    if bag.exists():
        shutil.rmtree(bag)
    shutil.copytree(small_bag, bag)
    f = bag / target
    f.write_bytes(mutate(f.read_bytes(), operations))
    try:
        _read_whole_bag(bag)
    except bag_io.BagError as exc:
        assert "\n" not in str(exc).strip() or target != "b.mcap"
        assert str(bag) in str(exc)


def test_bag_with_a_fifo_or_device_is_refused(tmp_path, small_bag):
    import os
    import shutil

    from pip_bringup_scripts import bag_io

    for kind in ("fifo", "zero"):
        bag = tmp_path / kind
        shutil.copytree(small_bag, bag)
        (bag / "b.mcap").unlink()
        if kind == "fifo":
            os.mkfifo(bag / "b.mcap")
        else:
            (bag / "b.mcap").symlink_to("/dev/zero")
        with pytest.raises(bag_io.BagError, match="not a regular file"):
            _read_whole_bag(bag)


# --- bombs: refused with bounded memory (max RSS of a child process) --------------------------------------

RSS_LIMIT_MB = 200   # MB; the bare interpreter with the readers imported is ~70 MB


def peak_rss_mb() -> float:
    """Peak RSS (MB) of this process image: ``VmHWM`` of /proc/self/status. Not ``getrusage``: on Linux its
    ``ru_maxrss`` survives ``exec`` (a child spawned from a 300 MB pytest reports >= 300 MB)."""
    with open("/proc/self/status") as fh:
        return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmHWM:")) / 1024


def _child_rss(code: str, tmp: Path) -> tuple[str, float]:
    """Run ``code`` (which must print the refusal) in a child; returns (its stdout, its peak RSS in MB)."""
    prog = textwrap.dedent("""
        import sys
        sys.path[:0] = [{repo!r} + "/pip_kinematics", {repo!r} + "/pip_bringup_scripts", {here!r}]
        {peak}
        try:
        {body}
        finally:
            print("RSS_MB", peak_rss_mb())
    """).format(repo=str(REPO), here=str(Path(__file__).resolve().parent),
                peak=textwrap.indent(inspect.getsource(peak_rss_mb), "        ").lstrip(),
                body=textwrap.indent(textwrap.dedent(code), "    "))
    r = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, timeout=240, cwd=tmp)
    assert r.returncode == 0, r.stderr[-2000:]
    rss = float(re.search(r"RSS_MB (\S+)", r.stdout).group(1))
    return r.stdout, rss


def _expect_refusal(code: str, tmp: Path, words: str) -> float:
    out, rss = _child_rss(code, tmp)
    assert "REFUSED" in out and re.search(words, out), out
    assert rss < RSS_LIMIT_MB, f"{rss:.0f} MB"
    print(f"bomb refused ({words}): child max RSS {rss:.0f} MB")
    return rss


_TRY = """
from pip_kinematics.core.data import MotionFileError
try:
    {call}
    print("ACCEPTED")
except MotionFileError as exc:
    print("REFUSED", exc)
"""


def test_bomb_bvh_header_declares_1e9_frames(tmp_path):
    text = BVH_TEXT.replace(b"Frames: 3", b"Frames: 1000000000")
    _write(tmp_path, "h.bvh", text)
    _expect_refusal(_TRY.format(call="from pip_kinematics.core.data.bvh import read_bvh; read_bvh('h.bvh')"),
                    tmp_path, "joint-frames")


def test_bomb_bvh_absurd_joint_count(tmp_path):
    """2 * 10^4 channel-less joints and 1000 one-value frames: the (N, J, 3, 3) rotations would be 1.4 GB."""
    joints = b"".join(b"JOINT j%d\n{\nOFFSET 0 1 0\n}\n" % k for k in range(20_000))
    text = (b"HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n" + joints + b"}\nMOTION\nFrames: 1000\n"
            b"Frame Time: 0.01\n" + b"1\n" * 1000)
    _write(tmp_path, "j.bvh", text)
    _expect_refusal(_TRY.format(call="from pip_kinematics.core.data.bvh import read_bvh; read_bvh('j.bvh')"),
                    tmp_path, "joint-frames")


def test_bomb_amc_many_dofless_bones(tmp_path):
    """2 * 10^4 dof-less ASF bones and 1000 AMC frames: 2e7 joint-frames (1.4 GB of rotations)."""
    n_bones = 20_000
    bones = b"".join(b"begin\nname b%d\ndirection 0 1 0\nlength 1\nend\n" % k for k in range(n_bones))
    hier = b"root " + b" ".join(b"b%d" % k for k in range(n_bones)) + b"\n"
    asf = ASF_TEXT.replace(b":hierarchy\n  begin\n", b":hierarchy\n  begin\n" + hier).replace(
        b"  end\n:hierarchy", b"  end\n" + bones + b":hierarchy")
    _write(tmp_path, "t.asf", asf)
    amc = b":DEGREES\n" + b"".join(b"%d\nroot 0 0 0 0 0 0\nfemur 0 0 0\ntibia 0\n" % k for k in range(1, 1001))
    _write(tmp_path, "t_01.amc", amc)
    _expect_refusal(_TRY.format(call="from pip_kinematics.core.data.asf_amc import read_asf_amc; "
                                     "read_asf_amc('t_01.amc', 't.asf')"), tmp_path, "joint-frames")


def gzip_bomb(mib: int) -> bytes:
    """A multi-member gzip stream inflating to ``mib`` MiB of zeros (one 1 MiB member repeated: ~1 kB each). Its
    trailer states 1 MiB (the last member's size), so only the counting pass can refuse it."""
    return gzip.compress(b"\x00" * (1 << 20), 9) * mib


def test_bomb_gzip_pickle(tmp_path):
    """A DIP 'pickle' of 300 kB inflating to 300 MiB (limit 256 MiB): refused by the counting pass."""
    _write(tmp_path, "b.pkl", gzip_bomb(300))
    _expect_refusal(_TRY.format(call="from pip_kinematics.core.data.dip import load_dip; load_dip('b.pkl')"),
                    tmp_path, "inflates beyond")


def _npz_with_header(path: Path, shape, payload: bytes, *, declare_size: int | None = None) -> Path:
    import struct
    import zipfile

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("poses.npy", "w") as m:
            np.lib.format.write_array_header_1_0(m, {"descr": "<f8", "fortran_order": False, "shape": shape})
            m.write(payload)
    if declare_size is not None:   # patch the member's uncompressed size (local header and central directory)
        b = bytearray(path.read_bytes())
        struct.pack_into("<I", b, b.index(b"PK\x03\x04") + 22, declare_size)
        struct.pack_into("<I", b, b.index(b"PK\x01\x02") + 24, declare_size)
        path.write_bytes(bytes(b))
    return path


def test_bomb_npz_member_and_header(tmp_path):
    """An npz member declaring 3 GiB inflated, and one whose .npy header declares 10^12 floats (8 TB)."""
    _npz_with_header(tmp_path / "zip.npz", (4,), b"\x00" * 32, declare_size=3 * 2**30)
    _npz_with_header(tmp_path / "hdr.npz", (10**12,), b"\x00" * 64)
    code = "from pip_kinematics.core.data.smpl import read_npz\n"
    _expect_refusal(_TRY.format(call=code + "    read_npz('zip.npz')"), tmp_path, "inflate to more than")
    _expect_refusal(_TRY.format(call=code + "    read_npz('hdr.npz')"), tmp_path, "declares")


def test_bomb_sparse_smpl_shape(tmp_path):
    """An SMPL .pkl whose sparse J_regressor claims 40000 x 40000 (1.6e9 dense floats, 12.8 GB) in a few kB."""
    import scipy.sparse

    arrays = ff.fake_smpl_arrays(1.6)
    ff.write_py2_pickle(tmp_path / "big.pkl", {"v_template": arrays["v_template"],
                                               "J_regressor": scipy.sparse.csc_matrix((40000, 40000))})
    assert (tmp_path / "big.pkl").stat().st_size < 1e6
    _expect_refusal(_TRY.format(call="from pip_kinematics.core.data.smpl import load_smpl_model; "
                                     "load_smpl_model('big.pkl')"), tmp_path, "inconsistent structure")
