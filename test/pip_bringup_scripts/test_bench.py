"""pip-bench: the machine record (CPU, SIMD, int8 product, BLAS, torch) in its JSON and header, the pipeline's
per-stage breakdown, and the CPU facts' parsing."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pip_bringup_scripts import bench, cpu_info

AMD_CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu vme sse sse2 ssse3 fma sse4_1 sse4_2 avx f16c avx2 bmi2
"""


def _run_bench(tmp_path: Path, *args: str) -> tuple[dict, str]:
    out = tmp_path / "bench.json"
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "PIP_INT8_PATH")}
    proc = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.bench", *args, "--frames", "10", "--no-pin",
                           "--json", str(out)], capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(out.read_text()), proc.stdout


def test_cpu_model_and_flags_parse_an_avx2_only_cpu():
    model, simd = cpu_info.cpu_model_and_flags(AMD_CPUINFO)
    assert model == "AMD EPYC 7B13"
    assert simd == {"avx512f": False, "avx2": True, "fma": True}
    assert cpu_info.cpu_model_and_flags("") == ("unknown", {f: False for f in cpu_info.SIMD_FLAGS})


def test_describe_reads_this_process():
    info = cpu_info.describe()
    text = Path("/proc/cpuinfo").read_text()
    assert info["model"] == re.search(r"^model name\s*:\s*(.+)$", text, re.M).group(1).strip()
    flags = set(re.search(r"^flags\s*:\s*(.+)$", text, re.M).group(1).split())
    assert info["simd"] == {f: f in flags for f in cpu_info.SIMD_FLAGS}
    # numpy and scipy each load an OpenBLAS; each must name the kernel set its dispatch chose
    assert {b["owner"] for b in info["blas"]} >= {"numpy", "scipy"}
    assert all(isinstance(b["corename"], str) and b["corename"] for b in info["blas"])
    assert all(isinstance(b["threads"], int) and b["threads"] >= 1 for b in info["blas"])


def test_thread_census_lists_the_main_thread_first():
    census = bench.thread_census(bench.thread_cpu_times())
    assert census[0]["main"] and census[0]["tid"] == os.getpid()
    assert all(t["cpu_s_during"] >= 0.0 for t in census)


def test_pipeline_json_and_header_record_the_machine(tmp_path):
    import torch

    doc, stdout = _run_bench(tmp_path, "pipeline")
    m = doc["machine"]
    model, simd = cpu_info.cpu_model_and_flags()
    assert m["model"] == model and m["simd"] == simd
    best = "avx512f" if simd["avx512f"] else ("avx2" if simd["avx2"] and simd["fma"] else "generic")
    assert m["int8_path"] == best
    assert m["torch"]["version"] == torch.__version__ and m["torch"]["threads"] == 1
    assert m["blas"] and all(b["corename"] for b in m["blas"])
    assert all(b["threads"] == 1 for b in m["blas"])        # the bench limits BLAS to one thread
    header = stdout.splitlines()[1]
    assert f"CPU {model}" in header and f"int8 product {best}" in header and "OpenBLAS" in header
    p = doc["results"]["pipeline"]
    assert set(p["stages"]) == set(bench.STAGES) and set(p["isolated"]) == set(bench.STAGES[:3])
    assert all(p["stages"][s]["frames"] == 10 for s in bench.STAGES)
    # the compute row is the sum of the three compute stages, frame by frame
    assert p["median_ms"] >= max(p["stages"][s]["median_ms"] for s in bench.STAGES[:3])
    assert p["threads"][0]["main"] and p["threads"][0]["cpu_s_during"] > 0.0


def test_paced_pipeline_starts_each_frame_on_the_grid():
    """--pace-hz: the frames start 1/HZ apart (the loop idles between them), so 12 frames at 40 Hz take at least
    11/40 s; back to back they take a small fraction of that. The result says how it was paced."""
    import time

    t0 = time.perf_counter()
    paced = bench.bench_pipeline_part(12, None, "int8", pace_hz=40.0)
    paced_s = time.perf_counter() - t0
    assert paced["pace_hz"] == 40.0 and paced_s >= 11 / 40.0
    assert "paced at 40 Hz" in bench.format_table({"pipeline": paced})
    assert "frames back to back" in bench.format_table({"pipeline": bench.bench_pipeline_part(12, None, "int8")})
    with pytest.raises(SystemExit):
        bench.parse_args(["pipeline", "--pace-hz", "0"])


def test_forced_int8_product_is_recorded(tmp_path):
    path = "generic"   # the plain-C product, which every CPU has
    doc, stdout = _run_bench(tmp_path, "kinematics", "--int8-path", path)
    assert doc["machine"]["int8_path"] == path
    assert doc["results"]["kinematics"]["int8_path"] == path
    assert f"int8 product {path}" in stdout


def test_fast_bag_keeps_the_source_samples_and_interpolates_between(tmp_path):
    import numpy as np

    from pip_bringup_scripts import bag_io
    from pip_bringup_scripts.backlog import write_fast_bag
    from pip_bringup_scripts.demo import SAMPLE_BAG

    info = write_fast_bag(SAMPLE_BAG, tmp_path / "hz240", cycles=2, upsample=4)
    s0, r0, f0 = bag_io.read_imu_arrays(SAMPLE_BAG)
    s, r, f = bag_io.read_imu_arrays(tmp_path / "hz240")
    assert info["fps"] == 240.0 and len(s) == info["frames"] == (2 * len(s0) - 1) * 4 + 1
    assert np.all(np.diff(s) > 0) and np.abs(np.diff(s) - 1e9 / 240).max() <= 1.0      # ns: rounding only
    assert np.array_equal(s[:4 * len(s0):4], s0)
    # every 4th sample is a source sample (rotation through the quaternion round trip of the bag: 1e-12)
    np.testing.assert_allclose(r[:4 * len(s0):4], r0, atol=1e-12)
    np.testing.assert_allclose(f[:4 * len(s0):4], f0, atol=1e-12)
    # halfway between source samples: their mean, up to the new stamp's 1 ns rounding (< 1 ns / 16.7 ms of the
    # step between the two samples, which is < 100 m/s^2 here: < 6e-6 m/s^2)
    mid = (f0[:-1] + f0[1:]) / 2
    np.testing.assert_allclose(f[2:4 * (len(s0) - 1):4], mid, rtol=0, atol=6e-6)
    assert bag_io.read_take_info(tmp_path / "hz240")["fps"] == 240.0


def test_latency_over_time_finds_a_growing_backlog(tmp_path):
    import numpy as np

    from pip_bringup_scripts.backlog import FINAL, latency_over_time
    from pip_bringup_scripts.bag_raw import RawBagWriter, read_raw, with_cdr_stamp
    from pip_bringup_scripts.demo import SAMPLE_BAG

    src = next(iter(read_raw(SAMPLE_BAG, ["/pip/imu/pelvis"])))   # one stamped message's CDR bytes

    sent = [10**9 + k * 16_666_667 for k in range(40)]
    publish = [s + 5 for s in sent]
    live = tmp_path / "live"
    with RawBagWriter(live) as w:     # receive time = publish + 2 ms + 1 ms per frame: backlog of 60 ms/s
        for k, (s, p) in enumerate(zip(sent, publish)):
            w.write_raw(FINAL, src[1], p + 2_000_000 + k * 1_000_000, with_cdr_stamp(src[3], s))
    res = latency_over_time(live, {"sent": sent, "publish": publish})
    assert res["messages"][FINAL] == 40
    np.testing.assert_allclose(res["latency"]["slope_ms_per_s"], 60.0, rtol=1e-3)
    assert res["latency"]["last_quarter_median_ms"] > res["latency"]["first_quarter_median_ms"] + 25


def test_still_and_soak_are_pip_bench_subcommands_with_their_own_options(tmp_path):
    """``pip-bench still|soak`` hand the rest of the command line to their module: a short still run writes its
    figures; soak's usage names its own options (running it starts ROS processes: test/integration)."""
    out = tmp_path / "still.json"
    proc = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.bench", "still", "--frames", "120",
                           "--settle-frames", "60", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    assert res["frames"] == 120 and res["finite"] and res["backend"] == "int8"
    assert {"root_slide_m", "root_sink_m", "kinematics_joint_drift_sum_deg", "rss_end_mib"} <= set(res)
    usage = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.bench", "soak", "--help"],
                           capture_output=True, text=True, timeout=60)
    assert usage.returncode == 0 and usage.stdout.startswith("usage: pip-bench soak") and "--minutes" in usage.stdout
    bad = subprocess.run([sys.executable, "-m", "pip_bringup_scripts.bench", "still", "--frames", "10",
                          "--settle-frames", "20"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "settle-frames" in bad.stderr
