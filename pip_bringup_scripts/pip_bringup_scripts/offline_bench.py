"""``pip-bench offline``: ``pip-process`` throughput on one long take, with ``--jobs 1`` and ``--jobs 2``.

The take is the sample bag (a CMU test take, 439 frames) cycled until it lasts ``--minutes`` (default 2.1), every
copy restamped to follow the last without a gap (the pose jumps at each seam, as a real take would not; the cost
per frame is what is measured). ``--jobs 1`` processes it once in one worker; ``--jobs 2`` processes two copies in
two workers at once. Reported per run: frames, wall time, frames/s, times real time (60 Hz) overall and per job,
the stage split of the in-process timings (ingest, kinematics, physics; the rest is reading and writing the bags),
and the machine it ran on (in the JSON of ``pip-bench``). Start-up (imports, weights, model) is included in the
wall time and reported apart.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from . import bag_io, bag_raw


def long_take(src: Path, dst: Path, minutes: float) -> Path:
    """``src`` cycled to at least ``minutes`` long at ``dst`` (metadata and calibration kept)."""
    summary = bag_raw.bag_summary(src)
    pelvis = bag_io.imu_topic("pelvis")
    n = summary["topics"][pelvis][1]
    stamps = [bag_raw.cdr_stamp(r) for _, _, _, r in bag_raw.read_raw(src, [pelvis])]
    period = (stamps[-1] - stamps[0]) + round((stamps[-1] - stamps[0]) / max(1, n - 1))
    copies = max(1, int(-(-minutes * 60e9 // period)))
    info = bag_io.read_take_info(src)
    with bag_raw.RawBagWriter(dst, overwrite=True) as w:
        w.set_calibration(bag_io.read_calibration(src))
        w.set_metadata("take", {**info, "name": f"{info.get('name', src.name)}_x{copies}",
                                "note": f"{src.name} cycled {copies} times (pip-bench offline)"})
        for k in range(copies):
            shift = k * period
            for topic, msgtype, log_ns, raw in bag_raw.read_raw(src):
                data = bag_raw.with_cdr_stamp(raw, bag_raw.cdr_stamp(raw, msgtype) + shift, msgtype) \
                    if bag_raw.has_header(msgtype) else raw
                w.write_raw(topic, msgtype, log_ns + shift, data)
    return dst


def bench_offline(minutes: float = 2.1, work_dir: Path | None = None) -> dict[str, Any]:
    from .demo import SAMPLE_BAG
    from .process import ProcessOptions, process_bags

    tmp = Path(tempfile.mkdtemp(prefix="pip-bench-offline-")) if work_dir is None else Path(work_dir)
    try:
        take = long_take(SAMPLE_BAG, tmp / "long_take", minutes)
        frames = bag_io.bag_topics(take)[bag_io.imu_topic("pelvis")][1]
        runs = {}
        for jobs in (1, 2):
            bags = [take] if jobs == 1 else [take, shutil.copytree(take, tmp / "long_take_b", dirs_exist_ok=True)]
            t0 = time.perf_counter()
            results = process_bags(bags, tmp / f"out_jobs{jobs}", ProcessOptions(overwrite=True), jobs=jobs,
                                   show_progress=False)
            wall = time.perf_counter() - t0
            bad = [r["error"] for r in results if "error" in r]
            if bad:
                raise ValueError(f"pip-process failed: {bad[0]}")
            total = sum(r["frames"] for r in results)
            tm = results[0]["timings"]
            runs[f"jobs{jobs}"] = {
                "jobs": jobs, "bags": len(bags), "frames": total, "wall_s": round(wall, 2),
                "frames_per_s": round(total / wall, 1), "real_time_x": round(total / wall / 60.0, 2),
                "real_time_x_per_job": round(total / wall / 60.0 / jobs, 2),
                "per_frame_ms": {k.removesuffix("_s"): round(1e3 * tm[k] / results[0]["frames"], 3)
                                 for k in ("ingest_s", "kinematics_s", "physics_s")},
                "io_and_rest_ms": round(1e3 * (tm["total_s"] - tm["setup_s"] - tm["ingest_s"] - tm["kinematics_s"]
                                               - tm["physics_s"]) / results[0]["frames"], 3),
                "setup_s": tm["setup_s"], "in_worker_frames_per_s": results[0]["frames_per_s"]}
        return {"take": f"{SAMPLE_BAG.name} cycled, {frames} frames ({frames / 60.0 / 60.0:.2f} min at 60 Hz)",
                "frames": frames, "runs": runs, "target_real_time_x_per_core": 20.0, "table": format_offline(runs)}
    finally:
        if work_dir is None:
            shutil.rmtree(tmp, ignore_errors=True)


def format_offline(runs: dict[str, dict]) -> str:
    lines = [f"{'pip-process':<12} {'frames':>7} {'wall s':>7} {'frames/s':>9} {'x real time':>11} {'per job':>8}  "
             "per frame (ms): ingest / kinematics / physics / bag I/O + rest; start-up"]
    for name, r in runs.items():
        pf = r["per_frame_ms"]
        lines.append(f"--jobs {r['jobs']:<5} {r['frames']:>7} {r['wall_s']:>7.1f} {r['frames_per_s']:>9.1f} "
                     f"{r['real_time_x']:>11.2f} {r['real_time_x_per_job']:>8.2f}  {pf['ingest']:.3f} / "
                     f"{pf['kinematics']:.3f} / {pf['physics']:.3f} / {r['io_and_rest_ms']:.3f}; {r['setup_s']:.2f} s")
    lines.append("target: >= 20x real time per core with physics")
    return "\n".join(lines)
