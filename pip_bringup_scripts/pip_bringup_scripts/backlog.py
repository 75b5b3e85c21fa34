"""``pip-bench backlog``: does the pipeline keep up with a fast input? (issue 14, item 5)

Three short runs of ``pip-pipeline`` (three node processes, or ``--composed``: the one-process ``pip_suite``; replay,
recorder; LOCALHOST discovery, one private
``ROS_DOMAIN_ID``), each on a bag written here from the sample bag's IMU stream:

* ``1x``: the 60 Hz stream once, in real time: the reference the two fast runs compare with;
* ``4x``: the 60 Hz stream, ``cycles`` times end to end (stamps continued), replayed at ``--rate 4``: 240 Imu
  messages/s per sensor, 240 frames/s through every node;
* ``240hz``: the same stream upsampled to 240 Hz (orientations slerped, specific forces linearly interpolated
  between the 60 Hz samples; body rates from the new orientations), replayed in real time: the ingest takes
  1,440 Imu messages/s and resamples them onto its 60 Hz grid (core/imu_sync.py), the later nodes run at 60 Hz.

Per run: frames the ingest published (``/pip/imu_frame``) against the frames expected, frames the last node
answered (``/pip/joint_states``), the ingest's drop counters, and the end-to-end latency (receive time of
``/pip/joint_states`` - publish time of the IMU sample with that stamp, or the nearest earlier one for resampled
frames) over time: median of the first and the last quarter of the run and the slope of a line fitted to
latency against publish time (ms per s). A backlog shows as a slope well above 0 and a last quarter far above the
first; drops as answered < expected.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from . import bag_io
from .bag_raw import cdr_stamp, read_raw

FINAL = "/pip/joint_states"
FIRST = "/pip/imu_frame"


def write_fast_bag(src: Path, dst: Path, *, cycles: int = 1, upsample: int = 1,
                   frames: int | None = None) -> dict[str, Any]:
    """Write ``dst``: the IMU topics of ``src`` (its first ``frames`` frames when given) repeated ``cycles`` times
    and upsampled ``upsample``-fold (see the module docstring) with its calibration; returns {"frames", "fps",
    "duration_s"}."""
    from scipy.spatial.transform import Rotation, Slerp

    stamps, r_is, f_s = (a[:frames] for a in bag_io.read_imu_arrays(src))
    fps = float(bag_io.read_take_info(src).get("fps", 60.0))
    period = int(round(1e9 / fps))
    n = len(stamps)
    span = int(stamps[-1] - stamps[0]) + period
    stamps = np.concatenate([stamps + k * span for k in range(cycles)])
    r_is = np.concatenate([r_is] * cycles)
    f_s = np.concatenate([f_s] * cycles)
    if upsample > 1:   # upsample - 1 new samples evenly between consecutive old ones; the old ones are kept
        frac = np.arange(upsample) / upsample
        t_new = np.append(np.round(stamps[:-1, None] + frac * np.diff(stamps)[:, None]).astype(np.int64).ravel(),
                          stamps[-1])
        t_old = (stamps - stamps[0]).astype(np.float64)
        tq = (t_new - stamps[0]).astype(np.float64)
        r_new = np.empty((len(t_new), 6, 3, 3))
        for s in range(6):
            r_new[:, s] = Slerp(t_old, Rotation.from_matrix(r_is[:, s]))(tq).as_matrix()
        f_new = np.stack([np.stack([np.interp(tq, t_old, f_s[:, s, c]) for c in range(3)], axis=-1)
                          for s in range(6)], axis=1)
        stamps, r_is, f_s = t_new, r_new, f_new
    out_fps = fps * upsample
    rates = bag_io.body_rates(r_is, fps=out_fps)
    take = dict(bag_io.read_take_info(src), fps=out_fps, num_frames=int(len(stamps)),
                name=f"{src.name}_x{cycles}_{out_fps:g}hz")
    take.pop("calibration_prefix", None)
    with bag_io.BagWriter(dst, overwrite=True) as w:
        w.set_calibration(bag_io.read_calibration(src))
        w.set_metadata("take", take)
        for k, st in enumerate(stamps.tolist()):
            for s, site in enumerate(bag_io.IMU_SITES):
                w.write(bag_io.imu_topic(site), bag_io.IMU_TYPE, st,
                        bag_io.imu_message(st, site, r_is[k, s], f_s[k, s], rates[k, s]))
    return {"frames": int(len(stamps)), "source_frames": n * cycles, "fps": out_fps,
            "duration_s": (int(stamps[-1] - stamps[0]) + period / upsample) / 1e9}


def latency_over_time(live: Path, stamp_map: dict) -> dict[str, Any]:
    """Latency of the FINAL topic against the publish time of its IMU sample (nearest sent stamp at or before)."""
    sent = np.asarray(stamp_map["sent"], dtype=np.int64)
    publish = np.asarray(stamp_map["publish"], dtype=np.int64)
    order = np.argsort(sent)
    sent, publish = sent[order], publish[order]
    counts: dict[str, int] = {FINAL: 0, FIRST: 0}
    pub_t, lat = [], []
    for topic, _, log_ns, raw in read_raw(live, [FINAL, FIRST]):
        counts[topic] += 1
        if topic != FINAL:
            continue
        i = int(np.searchsorted(sent, cdr_stamp(raw), side="right")) - 1
        if i >= 0:
            pub_t.append(publish[i])
            lat.append((log_ns - publish[i]) / 1e6)
    out: dict[str, Any] = {"messages": counts}
    if len(lat) < 8:
        return {**out, "latency": None}
    t = (np.array(pub_t) - pub_t[0]) / 1e9
    lat = np.array(lat)
    q = len(lat) // 4
    slope = float(np.polyfit(t, lat, 1)[0]) if t[-1] > 0 else float("nan")
    return {**out, "latency": {"median_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)),
                               "max_ms": float(lat.max()), "first_quarter_median_ms": float(np.median(lat[:q])),
                               "last_quarter_median_ms": float(np.median(lat[-q:])),
                               "slope_ms_per_s": slope, "span_s": float(t[-1])}}


def run_case(bag: Path, rate: float, work: Path, domain_id: int, expected_frames: int,
             composed: bool = False) -> dict[str, Any]:
    """One ``pip-pipeline`` run of ``bag`` at ``rate`` (``composed``: the one-process ``pip_suite``); the figures
    of the module docstring."""
    from .pipeline import load_stamp_map
    from .processes import ros_env

    out, logs = work / f"{bag.name}.out", work / f"{bag.name}.logs"
    summary = work / f"{bag.name}.json"
    cmd = [sys.executable, "-m", "pip_bringup_scripts.pipeline", "--bag", str(bag), "--out", str(out),
           "--rate", f"{rate:g}", "--log-dir", str(logs), "--json", str(summary), "--keep-live", "--no-evaluate",
           "--overwrite", "--progress-period", "1e9", *(["--composed"] if composed else [])]
    proc = subprocess.run(cmd, env=ros_env(domain_id), capture_output=True, text=True, timeout=240)
    if proc.returncode != 0 or not summary.is_file():
        raise RuntimeError(f"pip-pipeline exited {proc.returncode}: {proc.stderr.strip()[-600:]}")
    doc = json.loads(summary.read_text())
    res = latency_over_time(logs / "live", load_stamp_map(logs / "stamp_map.json"))
    publish = load_stamp_map(logs / "stamp_map.json")["publish"]
    res.update({"bag": str(bag), "rate": rate, "imu_messages_replayed": int(len(publish)) * 6,
                "replay_span_s": float((publish.max() - publish.min()) / 1e9) if len(publish) else 0.0,
                "frames_expected": expected_frames, "ingest_drops": doc.get("ingest_drops", {}),
                "frames_ingested": res["messages"][FIRST], "frames_answered": res["messages"][FINAL]})
    res["frames_dropped"] = expected_frames - res["frames_answered"]
    return res


def bench_backlog(work: Path, *, cycles: int = 3, domain_id: int | None = None,
                  composed: bool = False) -> dict[str, Any]:
    """The three runs (module docstring) in ``work``, three node processes or (``composed``) the one-process
    ``pip_suite``; returns {"1x", "4x", "240hz": figures, "mode"}."""
    from .demo import SAMPLE_BAG

    domain = int(domain_id if domain_id is not None else os.environ.get("ROS_DOMAIN_ID", 173))
    work.mkdir(parents=True, exist_ok=True)
    fast = write_fast_bag(SAMPLE_BAG, work / "x4", cycles=cycles)
    dense = write_fast_bag(SAMPLE_BAG, work / "hz240", cycles=1, upsample=4)
    # the 240 Hz take yields its 60 Hz source frames (the ingest's grid lands on them), less its start-up hold
    real = write_fast_bag(SAMPLE_BAG, work / "x1", cycles=1)
    return {"1x": {**run_case(work / "x1", 1.0, work, domain, real["frames"], composed), "input": real},
            "4x": {**run_case(work / "x4", 4.0, work, domain, fast["frames"], composed), "input": fast},
            "240hz": {**run_case(work / "hz240", 1.0, work, domain, dense["source_frames"], composed),
                      "input": dense},
            "mode": "one process (pip_suite)" if composed else "three node processes"}


def format_backlog(result: dict[str, Any]) -> str:
    """The table ``pip-bench backlog`` prints."""
    lines = [f"mode: {result.get('mode', 'three node processes')}",
             f"{'run':<7} {'IMU msg/s':>9} {'expected':>8} {'ingested':>8} {'answered':>8} {'dropped':>7} "
             f"{'lat med':>7} {'p99':>7} {'1st q':>7} {'last q':>7} {'slope ms/s':>10}  ingest drops"]
    for name, r in result.items():
        if name == "mode":
            continue
        lat = r["latency"] or {}
        g = lambda k: lat.get(k, float("nan"))  # noqa: E731
        per_s = r["imu_messages_replayed"] / max(r["replay_span_s"], 1e-9)
        lines.append(f"{name:<7} {per_s:>9.0f} {r['frames_expected']:>8} {r['frames_ingested']:>8} "
                     f"{r['frames_answered']:>8} {r['frames_dropped']:>7} {g('median_ms'):>7.2f} {g('p99_ms'):>7.2f} "
                     f"{g('first_quarter_median_ms'):>7.2f} {g('last_quarter_median_ms'):>7.2f} "
                     f"{g('slope_ms_per_s'):>10.3f}  "
                     + (", ".join(f"{k}={v}" for k, v in r["ingest_drops"].items()) or "none"))
    return "\n".join(lines)
