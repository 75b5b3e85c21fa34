"""``pip-convert`` on hostile input, end to end (issue 14, item 4): each defect found by the hostile-user probe
gets its test. Every case: exit 2, ONE line ``pip-convert: error: FILE[:LINE|:FIELD]: problem`` on stderr, no
partial output, bounded time and bounded peak RSS of the converter process.

Peak RSS is the child's ``VmHWM`` (written at exit by a small runner around the console entry point), not
``getrusage``: on Linux ``ru_maxrss`` survives ``exec``, so a child of a 300 MB pytest would report >= 300 MB.
"""
from __future__ import annotations

import gzip
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pip_kinematics.core.paths import mocap_dir

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "pip_kinematics"))
import foreign_fixtures as ff  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
MOCAP = mocap_dir()
TAKE = MOCAP / "cmu_bvh" / "07_10.bvh.gz"
RSS_LIMIT_MB = 200          # the converter with its readers imported is ~70 MB; a held 256 MiB text would exceed it
TIMEOUT_S = 120             # mostly interpreter start-up and imports on a loaded 2-core machine

_RUNNER = """
import atexit, os, runpy, sys
def _peak():
    with open("/proc/self/status") as fh:
        kb = next(int(ln.split()[1]) for ln in fh if ln.startswith("VmHWM:"))
    with open(os.environ["PIP_TEST_PEAK_RSS"], "w") as out:
        out.write(str(kb))
atexit.register(_peak)
sys.argv = ["pip-convert"] + sys.argv[1:]
runpy.run_module("pip_bringup_scripts.convert", run_name="__main__")
"""


def convert(tmp: Path, *argv: str) -> tuple[int, str, float, Path]:
    """Run pip-convert in a child: (exit status, stderr, peak RSS MB, output folder)."""
    out = tmp / "out"
    rss_file = tmp / "peak_rss_kb"
    env = {**os.environ, "PIP_TEST_PEAK_RSS": str(rss_file),
           "PYTHONPATH": os.pathsep.join([str(REPO / "pip_kinematics"), str(REPO / "pip_bringup_scripts"),
                                          os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-c", _RUNNER, *argv, "--out", str(out), "--quiet"], capture_output=True,
                       text=True, timeout=TIMEOUT_S, env=env)
    rss = int(rss_file.read_text()) / 1024
    print(f"{argv[0]} {Path(argv[-1]).name}: exit {r.returncode}, peak RSS {rss:.0f} MB: {r.stderr.strip()}")
    return r.returncode, r.stderr, rss, out


def assert_refused(result, path: Path, words: str, *, line: bool = False) -> None:
    code, err, rss, out = result
    assert code == 2, err
    loc = re.escape(str(path)) + (r":\d+" if line else r"(:[\w.]+)?")
    assert re.fullmatch(rf"pip-convert: error: {loc}: .*(?:{words}).*\n", err), err
    assert not out.exists() or not any(out.iterdir()), "partial output left"
    assert rss < RSS_LIMIT_MB, f"peak RSS {rss:.0f} MB"


# --- bounded memory whatever the file --------------------------------------------------------------------

def test_gzip_bomb_is_refused_in_bounded_memory(tmp_path):
    """300 MiB of spaces in 300 kB (one member repeated: the trailer states 1 MiB, so the streamed counting pass
    must refuse it). Before: a 0.97 MB bomb of 1 GB peaked at 2.0 GB RSS."""
    p = tmp_path / "bomb.bvh.gz"
    p.write_bytes(gzip.compress(b" " * (1 << 20), 9) * 300)
    assert p.stat().st_size < 1e6
    assert_refused(convert(tmp_path, "bvh", str(p)), p, "inflates beyond")


def test_gzip_trailer_declaring_gigabytes_is_refused_unread(tmp_path):
    p = tmp_path / "claims.bvh.gz"
    data = gzip.compress(b"HIERARCHY\n" * 100)
    p.write_bytes(data[:-4] + (2**30).to_bytes(4, "little"))
    assert_refused(convert(tmp_path, "bvh", str(p)), p, "declares 1073741824 bytes")


@pytest.mark.parametrize("kind", ["dev_zero", "dev_urandom", "fifo", "directory"])
def test_non_regular_input_is_refused_at_once(tmp_path, kind):
    """Before: /dev/zero reached 7.7 GB then 'internal error', /dev/urandom ran until killed, a FIFO hung."""
    p = tmp_path / "take.bvh"
    if kind.startswith("dev_"):
        p.symlink_to("/dev/" + kind[4:])
    elif kind == "fifo":
        os.mkfifo(p)
    else:
        p.mkdir()
    assert_refused(convert(tmp_path, "bvh", str(p)), p, "not a regular file")


def test_pickle_of_dev_zero_is_refused(tmp_path):
    p = tmp_path / "s.pkl"
    p.symlink_to("/dev/zero")
    assert_refused(convert(tmp_path, "dip", str(p)), p, "not a regular file")


# --- finite garbage ---------------------------------------------------------------------------------------

def _take_text(frames: int = 30) -> list[str]:
    lines = gzip.decompress(TAKE.read_bytes()).decode().splitlines()
    k = lines.index("MOTION")
    return lines[:k + 1] + [f"Frames: {frames}", lines[k + 2]] + lines[k + 3:k + 3 + frames]


@pytest.mark.shared_data(MOCAP)
def test_the_short_take_converts(tmp_path):
    """The base of the cases below is a good file (else they would test nothing)."""
    p = tmp_path / "ok.bvh"
    p.write_text("\n".join(_take_text()) + "\n")
    code, err, rss, out = convert(tmp_path, "bvh", str(p))
    assert code == 0 and err == "" and (out / "ok").is_dir()
    assert rss < 400


@pytest.mark.shared_data(MOCAP)
@pytest.mark.parametrize("case, words", [
    ("root_1e308", "beyond the physical bound"),       # before: exit 0, 24 non-finite Imu messages
    ("frame_time_1e-300", r"outside \[1/2000, 1\] s"),  # before: a 1-frame bag
    ("frame_time_10", r"outside \[1/2000, 1\] s"),
    ("angle_1e200", "beyond the bound"),
    ("frames_1e9", "joint-frames"),
])
def test_finite_garbage_in_a_bvh_is_refused(tmp_path, case, words):
    lines = _take_text()
    k = lines.index("MOTION")
    if case == "root_1e308":
        row = lines[k + 8].split()
        row[0] = "1e308"
        lines[k + 8] = " ".join(row)
    elif case.startswith("frame_time"):
        lines[k + 2] = "Frame Time: " + case.split("_")[-1]
    elif case == "angle_1e200":
        row = lines[k + 5].split()
        row[10] = "1e200"
        lines[k + 5] = " ".join(row)
    else:
        lines[k + 1] = "Frames: 1000000000"
    p = tmp_path / f"{case}.bvh"
    p.write_text("\n".join(lines) + "\n")
    assert_refused(convert(tmp_path, "bvh", str(p)), p, words, line=True)


def _dip_pickle(path: Path, acc: np.ndarray, ori: np.ndarray, gt: np.ndarray) -> Path:
    """A Python 2 pickle like the real DIP-IMU files."""
    return ff.write_py2_pickle(path, {"imu_acc": acc, "imu_ori": ori, "gt": gt})


@pytest.mark.parametrize("case, field", [("all_nan", "imu_acc"), ("mostly_nan", "imu_ori"),
                                         ("zero_frames", "imu_acc")])
def test_nan_or_empty_dip_pickle_is_refused(tmp_path, case, field):
    """Before: an all-NaN DIP pickle exited 0 with 0 bags."""
    n = 40
    acc = np.zeros((n, 17, 3))
    ori = np.broadcast_to(np.eye(3), (n, 17, 3, 3)).copy()
    gt = np.zeros((n, 72))
    if case == "all_nan":
        acc[:] = np.nan
        ori[:] = np.nan
        gt[:] = np.nan
    elif case == "mostly_nan":
        ori[: int(0.8 * n)] = np.nan
    else:
        acc, ori, gt = acc[:0], ori[:0], gt[:0]
    p = _dip_pickle(tmp_path / f"{case}.pkl", acc, ori, gt)
    result = convert(tmp_path, "dip", str(p))
    assert_refused(result, p, "NaN|shape")
    assert f"{p}:{field}:" in result[1]
