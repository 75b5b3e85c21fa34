"""``pip-bench e2e``: end-to-end latency of the live pipeline, three node processes against one (``pip_suite``).

Usage::

    pip-bench e2e [--bag B] [--frames N] [--executors single,events] [--json OUT] [--work-dir DIR]

Each run is one ``pip-pipeline`` (:mod:`pipeline`: replay in real time, recorder, the bag's known calibration,
``--no-evaluate``) on the same input: ``--bag`` (default the sample bag ``pip_bringup_scripts/data/16_17``), or
its first ``--frames`` frames written to a bag of their own (:func:`backlog.write_fast_bag`). The runs, in this
order, for each executor of ``--executors`` (``PIP_EXECUTOR`` of the node processes, node_common.py):
``3 processes`` (``imu_ingest``, ``kinematics``, ``physics`` each its own process, the default deployment) and
``1 process`` (``pip-pipeline --composed``: one ``pip_suite`` process, one executor).

Per run: the end-to-end LATENCY (IMU publish by the replay -> ``/pip/joint_states`` receive by the recorder,
``pip-pipeline``'s figure, ms) median, p99 and max, and the median latency to the earlier stages' outputs
(``/pip/imu_frame``, ``/pip/body_kinematics``: where the time goes; each node's median step time, its
``/diagnostics`` ``step_ms_median``, is in the JSON); the DROPPED frames (replayed - answered); the start-up (nodes
started -> all ready, s); and what else ran meanwhile: the host's CPU use over the run (``/proc/stat``) minus what
this benchmark's own processes used (their CPU time), as a share of all cores (``other load %``). The header
names the CPU (:mod:`cpu_info`) and the load average; the target of issue 18 (one process: p99 <= 3 ms at 60 Hz)
is flagged on the one-process rows. Timings on a shared machine vary from run to run: repeat and compare.

Exit status 0 when every run completed (whatever the figures), 1 when one failed, 2 for bad arguments.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PROG = "pip-bench e2e"
TARGET_P99_MS = 3.0
"""Issue 18: one-process end-to-end latency p99 at 60 Hz, ms."""
MODES = (("3 processes", False), ("1 process", True))
HOP_TOPICS = ("/pip/imu_frame", "/pip/body_kinematics")
"""The earlier stages' main outputs: the median latency to each (IMU publish -> receive) says where the time goes."""
EXECUTORS = ("single", "events")


def host_busy_s() -> float:
    """CPU seconds all cores of this host have spent busy since boot (``/proc/stat``; 0.0 where unreadable)."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return 0.0
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)   # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def own_cpu_s() -> float:
    """CPU seconds of this process and its waited-for descendants (the pipeline and its node processes)."""
    usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    return sum(u.ru_utime + u.ru_stime for u in usage)


def input_bag(bag: Path, frames: int | None, work: Path) -> tuple[Path, int]:
    """(the bag to replay, its frames): ``bag`` itself, or its first ``frames`` frames written into ``work``."""
    from . import bag_io
    from .backlog import write_fast_bag

    total = bag_io.bag_topics(bag)[bag_io.imu_topic(bag_io.IMU_SITES[-1])][1]
    if frames is None or frames >= total:
        return bag, total
    info = write_fast_bag(bag, work / f"{bag.name}_first{frames}", frames=frames)
    return work / f"{bag.name}_first{frames}", info["frames"]


def run_once(bag: Path, composed: bool, executor: str, work: Path, env: dict[str, str]) -> dict[str, Any]:
    """One ``pip-pipeline`` run; its figures (module docstring). RuntimeError when it fails."""
    name = f"{'composed' if composed else 'processes'}_{executor}"
    summary = work / f"{name}.json"
    cmd = [sys.executable, "-m", "pip_bringup_scripts.pipeline", "--bag", str(bag), "--out", str(work / name),
           "--log-dir", str(work / f"{name}.logs"), "--json", str(summary), "--no-evaluate", "--overwrite",
           "--progress-period", "1e9", *(["--composed"] if composed else [])]
    busy0, own0, t0 = host_busy_s(), own_cpu_s(), time.monotonic()
    proc = subprocess.run(cmd, env=dict(env, PIP_EXECUTOR=executor), capture_output=True, text=True, timeout=600)
    wall = time.monotonic() - t0
    others = max(0.0, (host_busy_s() - busy0) - (own_cpu_s() - own0)) / (wall * (os.cpu_count() or 1))
    if proc.returncode != 0 or not summary.is_file():
        raise RuntimeError(f"pip-pipeline {'--composed ' if composed else ''}with PIP_EXECUTOR={executor} exited "
                           f"{proc.returncode}: {(proc.stdout + proc.stderr).strip()[-1500:]}")
    doc = json.loads(summary.read_text())
    ready = re.search(r"nodes ready in ([\d.]+) s", proc.stdout)
    hops = {t: (doc["topics"].get(t, {}).get("latency") or {}).get("median_ms") for t in HOP_TOPICS}
    steps = {n: d["values"].get("step_ms_median") for n, d in doc["node_diagnostics"].items()}
    return {"mode": "1 process" if composed else "3 processes", "composed": composed, "executor": executor,
            "processes": 1 if composed else len(doc["stages"]), "latency_ms": doc["latency_ms"],
            "hop_median_ms": hops, "step_ms_median": {n: float(v) for n, v in steps.items() if v is not None},
            "frames_replayed": doc["frames_replayed"], "frames_answered": doc["frames_answered"],
            "dropped_frames": doc["dropped_frames"], "ready_s": float(ready.group(1)) if ready else None,
            "exit_codes": doc["exit_codes"], "wall_s": round(wall, 1), "other_load_pct": round(100.0 * others, 1)}


def bench_e2e(bag: Path, frames: int | None, executors: list[str], work: Path) -> dict[str, Any]:
    """Every run of the module docstring in ``work``: {"bag", "frames", "runs": [figures per run]}."""
    from .processes import ros_env

    work.mkdir(parents=True, exist_ok=True)
    replayed, n = input_bag(bag, frames, work)
    env = ros_env()
    runs = []
    for executor in executors:
        for mode, composed in MODES:
            print(f"[{PROG}] {mode}, PIP_EXECUTOR={executor} ...", flush=True)
            runs.append(run_once(replayed, composed, executor, work, env))
    return {"bag": str(bag), "replayed": str(replayed), "frames": n, "domain_id": int(env["ROS_DOMAIN_ID"]),
            "target_p99_ms": TARGET_P99_MS, "runs": runs}


def format_e2e(result: dict[str, Any]) -> str:
    """The table ``pip-bench e2e`` prints."""
    lines = [f"{'mode':<12} {'executor':<8} {'frames':>6} {'dropped':>7} {'median ms':>9} {'p99 ms':>7} "
             f"{'max ms':>7} {'ImuFrame':>8} {'BodyKin':>7} {'ready s':>7} {'other load %':>12}  "
             f"target (1 process: p99 <= {TARGET_P99_MS:g} ms)"]
    for r in result["runs"]:
        lat = r["latency_ms"] or {}
        g = lambda k: lat.get(k, float("nan"))  # noqa: E731
        flag = ("ok" if g("p99_ms") <= TARGET_P99_MS else "OVER") if r["composed"] else ""
        ready = f"{r['ready_s']:.1f}" if r["ready_s"] is not None else "?"
        lines.append(f"{r['mode']:<12} {r['executor']:<8} {r['frames_replayed']:>6} {r['dropped_frames']:>7} "
                     f"{g('median_ms'):>9.2f} {g('p99_ms'):>7.2f} {g('max_ms'):>7.2f}"
                     + "".join(f" {h:>{w}.2f}" if h is not None else f" {'?':>{w}}"
                               for h, w in zip(r["hop_median_ms"].values(), (8, 7)))
                     + f" {ready:>7} "
                     f"{r['other_load_pct']:>12.1f}  {flag}".rstrip())
    lines.append("latency: IMU publish (pip-replay) -> /pip/joint_states receive (pip-record), real time, 60 Hz; "
                 "ImuFrame, BodyKin: the median to /pip/imu_frame and /pip/body_kinematics")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``pip-bench e2e``."""
    parser.add_argument("--bag", type=Path, default=None, help="input bag (default: the sample bag 16_17)")
    parser.add_argument("--frames", type=int, default=None, help="replay only the first N frames (default: all)")
    parser.add_argument("--executors", default=",".join(EXECUTORS),
                        help=f"PIP_EXECUTOR values to run each mode with (default {','.join(EXECUTORS)})")
    parser.add_argument("--json", type=Path, default=None, help="write all figures to this JSON file")
    parser.add_argument("--work-dir", type=Path, default=None,
                        help="keep the bags, logs and summaries here (default: a temporary folder)")
    return parser


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """``pip-bench e2e [options]``: parse, run every mode, print the header and the table, write --json."""
    ap = add_arguments(argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0]))
    args = ap.parse_args(argv)
    executors = [e.strip() for e in args.executors.split(",") if e.strip()]
    if not executors or set(executors) - set(EXECUTORS):
        ap.error(f"--executors: a comma-separated subset of {','.join(EXECUTORS)}, got {args.executors!r}")
    if args.frames is not None and args.frames < 10:
        ap.error("--frames must be >= 10")
    from .cpu_info import describe, summary_line
    from .demo import SAMPLE_BAG

    bag = args.bag or SAMPLE_BAG
    if not (bag / "metadata.yaml").is_file():
        ap.error(f"--bag {bag}: not a bag folder")
    load = os.getloadavg()
    machine = describe()
    print(f"{prog}: {bag.name}{'' if args.frames is None else f', first {args.frames} frames'}; "
          f"{os.cpu_count()} CPUs, load average {load[0]:.2f}\n{prog}: {summary_line(machine)}", flush=True)
    try:
        if args.work_dir is not None:
            result = bench_e2e(bag, args.frames, executors, args.work_dir)
        else:
            with tempfile.TemporaryDirectory(prefix="pip-bench-e2e-") as tmp:
                result = bench_e2e(bag, args.frames, executors, Path(tmp))
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    result.update(machine=machine, load_average=[load, os.getloadavg()])
    print()
    print(format_e2e(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
