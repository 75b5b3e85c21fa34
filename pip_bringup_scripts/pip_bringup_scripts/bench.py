"""``pip-bench``: per-frame latency of the cores on one thread pinned to one core (``make bench``).

    pip-bench [kinematics|physics|pipeline|all|backlog|offline] [--frames N] [--minutes M] [--weights W] [--cpu K | --no-pin]
              [--pace-hz HZ]
              [--int8-path avx512f|avx2|generic] [--json OUT] [--work-dir DIR]
    pip-bench soak [--minutes M] [--json OUT]       (pip_bringup_scripts.soak: the three node processes, 60 Hz)
    pip-bench still [--frames N] [--after SIT_DOWN] [--json OUT]  (long_run: a still body, supp. Fig. 9)
    pip-bench e2e [--bag B] [--frames N] [--json OUT] (pip_bringup_scripts.e2e_bench: 3 node processes vs 1)

Every run records the machine (:mod:`cpu_info`: CPU model, SIMD flags, the int8 product in use, each loaded
OpenBLAS's core type and threads, torch's version, threads and capability) in its header and its JSON
(``machine``). ``--int8-path`` forces a lower int8 product; with ``OPENBLAS_CORETYPE`` (e.g. ``Haswell``) and
``ATEN_CPU_CAPABILITY=avx2`` in the command's environment this emulates an AVX2-only CPU's code paths.

* ``kinematics``: :func:`pip_kinematics.core.nets.estimator.bench_kinematics` -- one
  :meth:`KinematicsEstimator.step` per frame (numpy in, numpy out, post-processing included), TorchScript kernel,
  1 torch thread. Weights: ``--weights``, else the shipped weights, else a random full-size stack (same cost).
  Target median <= 1.0 ms.
* ``physics``: :func:`pip_physics.core.benchmark.bench_physics` -- one :meth:`PhysicsOptimizer.step` per frame
  on its synthetic contact-rich reference, once per QP solver, plus the solver comparison on identical QPs (its
  own table is printed). Target median <= 0.5 ms for the dynamics + QP + integration part
  (``PhysicsOutput.core_time``); a second row gives the whole ``step()`` (plus input validation and the derived
  outputs).
* ``pipeline``: ingest + kinematics + physics in-process, frame by frame, on the sample bag's IMU stream
  (``pip_bringup_scripts/data``; a synthetic standing take when it is missing): :func:`ingest.ingest` of one
  REP 145 frame, :meth:`KinematicsStage.step`, :meth:`PhysicsStage.step` -- what the three nodes compute, without
  DDS. A second row adds writing the nodes' output messages (their CDR bytes, as the nodes publish them). Target median <= 1.5 ms.
  With random weights the physics sees a meaningless reference (more QP iterations, fallbacks): use trained
  weights for representative figures. The ROS end-to-end latency (IMU publish -> ``/pip/joint_states``
  receive) is measured by ``pip-pipeline``. The pipeline rows split into its stages (ingest, kinematics, physics,
  messages), each also timed ALONE on the same inputs: the pipeline median minus the stages' medians alone is what
  running them one after the other costs (cache, allocator and predictor state), printed with the process's
  threads and the CPU each used during the loop. ``--pace-hz 60`` starts each frame on the 60 Hz grid (the core
  idles in between, as live): what a frame costs live, where caches and the core's power state are cold
  (README "Accuracy and speed": about twice the back-to-back figure on the EPYC VM).
* ``backlog`` (not in ``all``): :mod:`backlog` -- the three node processes (``--composed``: the one-process
  ``pip_suite``) at 4x real time and on a 240 Hz stream, frames dropped and latency over time.
* ``offline`` (not in ``all``): :mod:`offline_bench` -- ``pip-process`` throughput on one long take with
  ``--jobs 1`` and ``--jobs 2``; target >= 20x real time per core with physics.

Pinning: the process is pinned to ONE core (``--cpu K``, default the last core it may run on; ``--no-pin`` keeps
the affinity) and every library runs one thread (torch, OpenMP/BLAS). On a machine shared with other jobs the
p99 figures include their interference: the report says the load average.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

PROG = "pip-bench"
TARGETS_MS = {"kinematics": 1.0, "physics": 0.5, "pipeline": 1.5}


def _stats(ms: np.ndarray) -> dict[str, float]:
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "mean_ms": float(ms.mean()),
            "max_ms": float(ms.max()), "frames": int(ms.size)}


def pin_to_one_core(cpu: int | None) -> int | None:
    """Pin this process to ``cpu`` (default: the last allowed core); returns the core, None if not possible."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
        core = allowed[-1] if cpu is None else int(cpu)
        os.sched_setaffinity(0, {core})
        return core
    except (AttributeError, OSError, ValueError):
        return None


def _weights_or_none(weights: str | None) -> str | None:
    """The weights file to use (``--weights``, else the shipped one), None when there is none (random stack)."""
    from pip_kinematics.core.nets.estimator import resolve_weights_path

    try:
        path = resolve_weights_path(weights)
    except FileNotFoundError:
        return None
    if not path.is_file():
        if weights:
            raise FileNotFoundError(f"weights file not found: {path}")
        return None
    return str(path)


# ------------------------------------------------------------------------------------------------- parts


def bench_kinematics_part(frames: int, weights: str | None, backend: str) -> dict[str, Any]:
    from pip_kinematics.core.nets.estimator import bench_kinematics

    path = _weights_or_none(weights)
    r = bench_kinematics(path, frames=frames, warmup=min(200, max(20, frames // 10)), threads=1, backend=backend)
    r["weights"] = path or "random full-size stack"
    if backend == "int8":
        from pip_kinematics.core.nets.step_int8 import int8_path

        r["int8_path"] = int8_path()   # which int8 product this CPU runs (avx512f, avx2 or generic)
    return r


def bench_physics_part(frames: int) -> dict[str, Any]:
    from pip_physics.core.benchmark import bench_physics, format_bench

    r = bench_physics(n_frames=frames)
    d = r["runs"][r["default_solver"]]
    return {"median_ms": d["core_median_ms"], "p99_ms": d["core_p99_ms"], "step_median_ms": d["step_median_ms"],
            "step_p99_ms": d["step_p99_ms"], "qp_median_ms": d["solve_median_ms"],
            "qp_p99_ms": d["solve_p99_ms"], "frames": frames, "solver": r["default_solver"],
            "table": format_bench(r), "raw": r}


def _pipeline_input(frames: int):
    """(stamps ns, R_IS (N, 6, 3, 3), f_S (N, 6, 3), calibration, initial pose, source) for the pipeline bench."""
    from pip_bringup_scripts import bag_io
    from pip_bringup_scripts.demo import SAMPLE_BAG
    from pip_kinematics.core.imu.ingest import Calibration, encode_rep145

    if (SAMPLE_BAG / "metadata.yaml").is_file():
        stamps, r_is, f_s = bag_io.read_imu_arrays(SAMPLE_BAG)
        cal = bag_io.read_calibration(SAMPLE_BAG)
        gt = bag_io.read_pose_topic(SAMPLE_BAG)
        source = f"sample bag {SAMPLE_BAG.name} ({len(stamps)} frames, cycled)"
        init = gt.local_rot[0]
    else:
        from pip_kinematics.core.data.motion import MotionSequence
        from pip_kinematics.core.body.skeleton import Skeleton, tpose
        from pip_kinematics.core.data.synthesis import synthesize_imu

        sk = Skeleton()
        n = 600
        trans = np.column_stack([0.01 * np.sin(np.arange(n) / 60.0), np.zeros(n), np.full(n, sk.pelvis_height)])
        seq = MotionSequence("stand", tpose((n,)), trans, sk, 60.0, "synthetic", "stand")
        imu = synthesize_imu(seq)
        cal = Calibration()
        r_is, f_s = encode_rep145(imu.orientation, imu.free_acceleration, cal)
        stamps = bag_io.grid_stamps(n)
        source = "synthetic standing take (sample bag missing)"
        init = None
    reps = int(np.ceil(frames / len(stamps)))
    period = int(stamps[-1] - stamps[0]) + int(round(1e9 / 60))
    stamps = np.concatenate([stamps + k * period for k in range(reps)])[:frames]
    r_is = np.concatenate([r_is] * reps)[:frames]
    f_s = np.concatenate([f_s] * reps)[:frames]
    return stamps, r_is, f_s, cal, init, source


def bench_pipeline_part(frames: int, weights: str | None, backend: str, pace_hz: float | None = None
                        ) -> dict[str, Any]:
    import torch

    from pip_kinematics.core.imu.ingest import ingest
    from pip_kinematics.runtime.kinematics_stage import KinematicsStage, kinematics_cdr, load_estimator
    from pip_physics.core.optimizer import PhysicsOptimizer
    from pip_physics.runtime.physics_stage import PhysicsStage, physics_cdr

    torch.set_num_threads(1)
    path = _weights_or_none(weights)
    if path is None:
        from pip_kinematics.core.nets.estimator import KinematicsEstimator
        from pip_kinematics.core.nets.networks import KinematicsStack, StackConfig

        torch.manual_seed(0)
        est = KinematicsEstimator(KinematicsStack(StackConfig()), threads=1, backend=backend)
    else:
        est = load_estimator(path, threads=1, backend=backend)
    stamps, r_is, f_s, cal, init, source = _pipeline_input(frames)
    kin = KinematicsStage(est)
    phys = PhysicsStage(PhysicsOptimizer())
    warm = min(60, frames)
    kin.reset(init)
    for k in range(warm):  # warm-up (TorchScript specialisation, solver caches), then restart the stream
        r_mb, a_m = ingest(r_is[k], f_s[k], cal)
        res = kin.step(r_mb, a_m, int(stamps[k]))
        phys.step(res.output.local_rot, res.output.joint_velocity, res.output.contact_probability, int(stamps[k]))
    kin.reset(init)
    phys.restart()
    statuses, kin_outputs = [], []
    stage = np.empty((frames, len(STAGES)))   # wall ms of ingest / kinematics / physics / messages per frame
    cpu = np.empty(frames)                    # thread CPU ms of the compute part (less sensitive to other jobs)
    threads0 = thread_cpu_times()
    pc, tt = time.perf_counter, time.thread_time
    start = pc()
    for k in range(frames):
        if pace_hz:   # the live duty cycle: each frame starts on its 1/pace_hz grid, the core idles in between
            rest = start + k / pace_hz - pc()
            if rest > 0:
                time.sleep(rest)
        st = int(stamps[k])
        c0, t0 = tt(), pc()
        r_mb, a_m = ingest(r_is[k], f_s[k], cal)
        t1 = pc()
        res = kin.step(r_mb, a_m, st)
        t2 = pc()
        out = phys.step(res.output.local_rot, res.output.joint_velocity, res.output.contact_probability, st)
        t3, c3 = pc(), tt()
        kinematics_cdr(st, "odom", res.output, res.root_translation, res.joint_positions)
        physics_cdr(st, out, phys.not_ok, phys.frames, phys.tf)
        t4 = pc()
        stage[k] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3)
        cpu[k] = c3 - c0
        statuses.append(int(out.status))
        kin_outputs.append((res.output.local_rot.copy(), res.output.joint_velocity.copy(),   # copies: the
                            res.output.contact_probability.copy(), st))                 # kernel reuses buffers
    threads = thread_census(threads0)
    stage *= 1e3
    compute = stage[:, :3].sum(axis=1)
    result = _stats(compute)
    msg = _stats(compute + stage[:, 3])
    stages = {name: _stats(stage[:, i]) for i, name in enumerate(STAGES)}
    isolated = _isolated_stages(kin, phys, init, stamps, r_is, f_s, cal, kin_outputs)
    iso_sum = sum(isolated[n]["median_ms"] for n in STAGES[:3])
    result.update({"with_messages_median_ms": msg["median_ms"], "with_messages_p99_ms": msg["p99_ms"],
                   "compute_cpu_median_ms": float(np.median(cpu)) * 1e3,
                   "stages": stages, "isolated": isolated,
                   # what running the stages one after the other costs beyond each stage run alone
                   "interleaving_ms": result["median_ms"] - iso_sum, "threads": threads,
                   "input": source, "weights": path or "random full-size stack", "pace_hz": pace_hz,
                   "physics_not_ok_frames": int(np.count_nonzero(statuses))})
    return result


STAGES = ("ingest", "kinematics", "physics", "messages")


def _isolated_stages(kin, phys, init, stamps, r_is, f_s, cal, kin_outputs) -> dict[str, dict]:
    """Each compute stage timed ALONE on the pipeline's inputs (ingest + kinematics on the IMU frames, then
    physics on the kinematics outputs recorded in the pipeline loop): the stages' own cost, without the cache
    and branch-predictor state that the other stages leave behind."""
    from pip_kinematics.core.imu.ingest import ingest

    n = len(kin_outputs)
    t = np.empty((n, 3))
    pc = time.perf_counter
    kin.reset(init)
    for k in range(n):
        t0 = pc()
        r_mb, a_m = ingest(r_is[k], f_s[k], cal)
        t1 = pc()
        kin.step(r_mb, a_m, int(stamps[k]))
        t[k, :2] = (t1 - t0, pc() - t1)
    phys.restart()
    for k, (local_rot, velocity, contact, st) in enumerate(kin_outputs):
        t0 = pc()
        phys.step(local_rot, velocity, contact, st)
        t[k, 2] = pc() - t0
    return {name: _stats(t[:, i] * 1e3) for i, name in enumerate(STAGES[:3])}


def thread_cpu_times() -> dict[int, tuple[str, float]]:
    """{thread id: (name, user + system CPU s)} of this process's threads (``/proc/self/task``; {} elsewhere)."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out = {}
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:  # pragma: no cover - non-Linux
        return out
    for tid in tids:
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:   # the thread ended meanwhile
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)   # utime, stime (fields 14, 15)
    return out


def thread_census(before: dict[int, tuple[str, float]]) -> list[dict[str, Any]]:
    """The process's threads now, with the CPU s each used since ``before`` (main thread first)."""
    now = thread_cpu_times()
    main_tid = os.getpid()
    return [{"tid": tid, "name": name, "main": tid == main_tid,
             "cpu_s_during": round(cpu - before.get(tid, (name, 0.0))[1], 3)}
            for tid, (name, cpu) in sorted(now.items(), key=lambda kv: kv[0] != main_tid)]


def bench_offline_part(args: argparse.Namespace) -> dict[str, Any]:
    """:func:`pip_bringup_scripts.offline_bench.bench_offline` (``--work-dir`` keeps its bags)."""
    from .offline_bench import bench_offline

    return bench_offline(args.minutes, args.work_dir)


def bench_backlog_part(args: argparse.Namespace) -> dict[str, Any]:
    """:func:`pip_bringup_scripts.backlog.bench_backlog` in a temporary folder (or ``--work-dir``)."""
    import tempfile

    from .backlog import bench_backlog, format_backlog

    if args.work_dir is not None:
        r = bench_backlog(args.work_dir, composed=args.composed)
    else:
        with tempfile.TemporaryDirectory(prefix="pip-bench-backlog-") as tmp:
            r = bench_backlog(Path(tmp), composed=args.composed)
    return {"runs": r, "table": format_backlog(r)}


# ----------------------------------------------------------------------------------------------- report


def format_table(results: dict[str, dict]) -> str:
    lines = [f"{'part':<22} {'frames':>7} {'median ms':>10} {'p99 ms':>8} {'mean ms':>8} {'max ms':>8} "
             f"{'target':>8}  notes"]

    def row(name, r, median, p99, target, notes=""):
        mean = r.get("mean_ms", float("nan")) if median == r.get("median_ms") else float("nan")
        mx = r.get("max_ms", float("nan")) if median == r.get("median_ms") else float("nan")
        flag = "" if target is None else ("ok" if median <= target else "OVER")
        tgt = "" if target is None else f"<= {target:g}"
        lines.append(f"{name:<22} {r.get('frames', 0):>7} {median:>10.3f} {p99:>8.3f} {mean:>8.3f} {mx:>8.3f} "
                     f"{tgt:>8}  {flag} {notes}".rstrip())

    if "kinematics" in results:
        r = results["kinematics"]
        product = f" ({r['int8_path']})" if "int8_path" in r else ""
        row("kinematics", r, r["median_ms"], r["p99_ms"], TARGETS_MS["kinematics"],
            f"backend {r.get('backend')}{product}, {r.get('weights')}")
    if "physics" in results:
        r = results["physics"]
        row("physics", r, r["median_ms"], r["p99_ms"], TARGETS_MS["physics"],
            f"dynamics + QP + integration; solver {r['solver']}, QP alone {r['qp_median_ms']:.3f} / "
            f"{r['qp_p99_ms']:.3f} ms")
        row("physics step()", r, r["step_median_ms"], r["step_p99_ms"], None,
            "as above plus input validation and the derived outputs (wrenches, CoP, ZMP)")
    if "pipeline" in results:
        r = results["pipeline"]
        paced = f"; paced at {r['pace_hz']:g} Hz" if r.get("pace_hz") else "; frames back to back"
        row("pipeline", r, r["median_ms"], r["p99_ms"], TARGETS_MS["pipeline"],
            f"{r['input']}; physics not OK on {r['physics_not_ok_frames']} frames{paced}")
        row("pipeline + messages", r, r["with_messages_median_ms"], r["with_messages_p99_ms"], None,
            "as above plus writing the nodes' output messages (CDR bytes)")
        for name in STAGES:
            st, iso = r["stages"][name], r["isolated"].get(name)
            row(f"  {name}", st, st["median_ms"], st["p99_ms"], None,
                "in the pipeline loop" + (f"; alone {iso['median_ms']:.3f} / {iso['p99_ms']:.3f} ms" if iso else ""))
        busy = [t for t in r["threads"] if not t["main"] and t["cpu_s_during"] > 0.0]
        lines.append(f"  pipeline - stages alone: {r['interleaving_ms']:+.3f} ms median; thread CPU "
                     f"{r['compute_cpu_median_ms']:.3f} ms median; {len(r['threads'])} threads, "
                     + (", ".join(f"{t['name']} {t['cpu_s_during']} s" for t in busy) or "no other thread used CPU"))
    return "\n".join(lines)


#: Subcommand -> (runner (args, backend) -> result dict, one-line help). ``all`` runs the first three.
PARTS: dict[str, tuple[Callable[[argparse.Namespace, str], dict], str]] = {
    "kinematics": (lambda a, b: bench_kinematics_part(a.frames, a.weights, b), "the estimator step alone"),
    "physics": (lambda a, b: bench_physics_part(a.frames), "the physics step alone (every QP solver)"),
    "pipeline": (lambda a, b: bench_pipeline_part(a.frames, a.weights, b, a.pace_hz),
                 "ingest + kinematics + physics"),
    "backlog": (lambda a, b: bench_backlog_part(a), "the three node processes at 4x real time and on a 240 Hz "
                "stream (pip-pipeline; --frames unused)"),
    "offline": (lambda a, b: bench_offline_part(a), "pip-process on one long take (--minutes) with --jobs 1 and "
                "--jobs 2 (--frames unused; not pinned)"),
}
ALL = ("kinematics", "physics", "pipeline")
#: long runs with options of their own: ``pip-bench soak|still [options]`` hands the rest of the command line over
DELEGATED: dict[str, tuple[str, str]] = {
    "soak": ("pip_bringup_scripts.soak", "N minutes of 60 Hz input through the three node processes: drops, "
             "latency per minute, RSS per node (pip-bench soak --help)"),
    "still": ("pip_bringup_scripts.long_run", "a still T-pose for N frames through kinematics + physics: root and "
              "joint drift, NaN, memory (pip-bench still --help)"),
    "e2e": ("pip_bringup_scripts.e2e_bench", "end-to-end latency (IMU publish -> /pip/joint_states) of the live "
            "pipeline as three node processes and as one (pip_suite), with dropped frames (pip-bench e2e --help)"),
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=PROG, description="Per-frame latency of the PIP cores (1 thread, 1 core).",
                                 epilog="; ".join(f"{k}: {h}" for k, (_, h) in (*PARTS.items(), *DELEGATED.items())))
    ap.add_argument("part", nargs="?", default="all", choices=(*PARTS, "all"))
    ap.add_argument("--frames", type=int, default=1000, help="timed frames per part (default 1000)")
    ap.add_argument("--weights", default=None, help="kinematics weights (default: the shipped weights)")
    ap.add_argument("--backend", default=None,
                    help="kinematics inference backend (default: the kinematics node's default)")
    ap.add_argument("--cpu", type=int, default=None, help="core to pin to (default: the last allowed one)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    ap.add_argument("--int8-path", choices=("avx512f", "avx2", "generic"), default=None,
                    help="force the int8 product (a lower one than the CPU's, e.g. to emulate an AVX2-only CPU)")
    ap.add_argument("--pace-hz", type=float, default=None, metavar="HZ",
                    help="pipeline: start each frame on a 1/HZ grid (e.g. 60: the live duty cycle, the core idle "
                         "between frames) instead of back to back")
    ap.add_argument("--json", type=Path, default=None, help="write all figures to this JSON file")
    ap.add_argument("--work-dir", type=Path, default=None,
                    help="backlog, offline: keep their bags, logs and recordings here (default: a temporary folder)")
    ap.add_argument("--minutes", type=float, default=2.1, help="offline: length of the long take (default 2.1)")
    ap.add_argument("--composed", action="store_true",
                    help="backlog: the one-process pip_suite instead of the three node processes")
    args = ap.parse_args(argv)
    if args.frames < 10:
        ap.error("--frames must be >= 10")
    if args.pace_hz is not None and not (0.1 <= args.pace_hz <= 10000.0):
        ap.error("--pace-hz must be in [0.1, 10000]")
    return args


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in DELEGATED:
        import importlib

        return importlib.import_module(DELEGATED[argv[0]][0]).main(argv[1:], prog=f"{PROG} {argv[0]}")
    args = parse_args(argv)
    # backlog's node processes would inherit the pinning: they run on every core, as they do live
    core = None if args.no_pin or args.part in ("backlog", "offline") else pin_to_one_core(args.cpu)
    import torch

    from .cpu_info import describe, summary_line

    torch.set_num_threads(1)
    if args.int8_path:
        from pip_kinematics.core.nets.step_int8 import set_int8_path

        set_int8_path(args.int8_path)
    parts = ALL if args.part == "all" else (args.part,)
    if args.backend is None:
        from pip_kinematics.runtime.kinematics_stage import PARAMETERS

        backend = next(p.default for p in PARAMETERS if p.name == "backend")
    else:
        backend = args.backend
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover
        load = (float("nan"),) * 3
    machine = describe()
    print(f"{PROG}: {', '.join(parts)}; {args.frames} frames each; 1 thread, "
          f"{'pinned to CPU ' + str(core) if core is not None else 'not pinned'}; "
          f"{platform.machine()}, {os.cpu_count()} CPUs, load average {load[0]:.2f}\n"
          f"{PROG}: {summary_line(machine)}", flush=True)
    results: dict[str, dict] = {}
    try:
        for part in parts:
            t0 = time.perf_counter()
            print(f"[{PROG}] {part} ...", flush=True)
            results[part] = PARTS[part][0](args, backend)
            print(f"[{PROG}] {part} done in {time.perf_counter() - t0:.1f} s", flush=True)
    except (FileNotFoundError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    print()
    if set(results) - {"backlog", "offline"}:
        print(format_table(results))
    for part in ("physics", "backlog", "offline"):
        if part in results:
            print()
            print(results[part]["table"])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        clean = {k: {kk: vv for kk, vv in v.items() if kk != "table"} for k, v in results.items()}
        args.json.write_text(json.dumps({"cpu": core, "load_average": load, "machine": machine,
                                         "results": clean}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
