"""Physics benchmark: per-frame time (dynamics + QP + integration) and a solver comparison. Not a test.

Two wall times per frame (``perf_counter``): ``core`` = ``PhysicsOutput.core_time``, the dynamics + QP +
integration part of the step (kinematics and dynamics terms of the current and the new state, PD targets, QP
assembly, solve, solution check, integration), and ``step``, the whole :meth:`PhysicsOptimizer.step` call, which
adds the input validation and the derived outputs (per-foot wrenches, CoP, ZMP, the output record). The thread's
CPU time of the whole step (``thread_time``: what it costs on its core when the machine is shared) is reported too.

``bench_physics(n_frames=1000)`` drives the optimizer with a synthetic, contact-rich reference (squats, weight
shifts with the contact probability of one foot dropping to 0.3, arm swings, a +-0.3 rad heading oscillation;
see :func:`synthetic_reference`) once per solver and reports the median / p99 of the core, of the whole ``step()``
and of the QP alone; each of these timed runs runs nothing else. A separate, untimed replay with the default solver hands
every ``compare_every``-th QP to the other solvers too, which gives their solve times on IDENTICAL problems and
their deviation from the reference (quadprog) solution: max |lambda| difference (N) and max |ddq| difference.
(Until this was split, the comparison solves ran inside the default solver's timed loop and their cache traffic
inflated its step median by ~25 %.) Pin the process to one core for the figures (``taskset -c 0``); BLAS threads
are limited to one here.
"""
from __future__ import annotations

import os
import time

import numpy as np

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import NUM_JOINTS, forward_kinematics

from .config import PhysicsConfig, SolverConfig
from .optimizer import PhysicsOptimizer, SolverStatus
from .solvers import make_solver

__all__ = ["synthetic_reference", "bench_physics", "format_bench"]


def synthetic_reference(optimizer: PhysicsOptimizer, n_frames: int, seed: int = 0):
    """(local_rot (N, 24, 3, 3), joint_velocity_world (N, 24, 3), contact (N, 2)) of a standing exercise."""
    h = optimizer.humanoid
    dt = optimizer.dt
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) * dt
    phase = rng.uniform(0, 2 * np.pi, 4)
    squat = 0.5 * (1 - np.cos(2 * np.pi * t / 2.5 + phase[0]))
    R = np.repeat(h.standing_pose()[None], n_frames, axis=0)
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        R[:, hip] = rotations.rot_y(-0.5 * squat)
        R[:, knee] = rotations.rot_y(1.0 * squat)
        R[:, ankle] = rotations.rot_y(-0.5 * squat)
    swing = 0.4 * np.sin(2 * np.pi * t / 1.5 + phase[1])
    R[:, 16] = R[:, 16] @ rotations.rot_z(swing)
    R[:, 17] = R[:, 17] @ rotations.rot_z(swing)
    R[:, 3] = rotations.rot_z(0.15 * np.sin(2 * np.pi * t / 3.0 + phase[2]))
    R[:, 0] = rotations.rot_z(0.3 * np.sin(2 * np.pi * t / 5.0 + phase[3]))
    # keep the lowest sole corner on the floor
    _, pos = forward_kinematics(R, h.skeleton.offsets)
    glob, _ = forward_kinematics(R, h.skeleton.offsets)
    corners = np.concatenate([pos[:, a, None, :] + np.einsum("nij,kj->nki", glob[:, a], h.foot_points[a])
                              for a in (7, 8)], axis=1)
    pos = pos + np.array([0.0, 0.0, 1.0]) * (-corners[:, :, 2].min(axis=1))[:, None, None]
    vel = np.gradient(pos, dt, axis=0)
    contact = np.ones((n_frames, 2))
    shift = np.sin(2 * np.pi * t / 4.0)
    contact[:, 0] = np.where(shift > 0.7, 0.3, 1.0)
    contact[:, 1] = np.where(shift < -0.7, 0.3, 1.0)
    assert R.shape == (n_frames, NUM_JOINTS, 3, 3)
    return R, vel, contact


def _run(solver_name: str, n_frames: int, seed: int, compare: tuple[str, ...] = (), compare_every: int = 1):
    opt = PhysicsOptimizer(PhysicsConfig(solver=SolverConfig(name=solver_name)))
    R, vel, contact = synthetic_reference(opt, n_frames + 1, seed)
    others = {name: make_solver(name, **opt.config.solver.options(name)) for name in compare}
    opt.reset(R[0])
    step_t, cpu_t, core_t, solve_t, status = [], [], [], [], []
    cmp_t = {n: [] for n in others}
    cmp_lam = {n: [] for n in others}
    cmp_ddq = {n: [] for n in others}
    cmp_fail = {n: 0 for n in others}
    V = opt.qp.variables
    for k in range(1, n_frames + 1):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        out = opt.step(R[k], vel[k], contact[k])
        step_t.append(time.perf_counter() - t0)
        cpu_t.append(time.thread_time() - c0)
        core_t.append(out.core_time)
        solve_t.append(out.solve_time)
        status.append(int(out.status))
        xs = {}
        if k % compare_every:
            continue
        for name, s in others.items():       # the same QP (opt.qp still holds this frame's problem)
            x, st = s.solve(opt.qp)
            cmp_t[name].append(s.last_info.get("wall_time", np.nan))
            if x is None or st not in ("solved", "inaccurate"):
                cmp_fail[name] += 1
            else:
                xs[name] = x
        ref = xs.get("quadprog")
        if ref is not None:
            for name, x in xs.items():
                cmp_lam[name].append(float(np.abs(x[V["lambda"]] - ref[V["lambda"]]).max()))
                cmp_ddq[name].append(float(np.abs(x[V["ddq"]] - ref[V["ddq"]]).max()))
    step_ms = np.array(step_t) * 1e3
    solve_ms = np.array(solve_t) * 1e3
    cpu_ms = np.array(cpu_t) * 1e3
    core_ms = np.array(core_t) * 1e3
    res = {"core_median_ms": float(np.median(core_ms)), "core_p99_ms": float(np.percentile(core_ms, 99)),
           "step_median_ms": float(np.median(step_ms)), "step_p99_ms": float(np.percentile(step_ms, 99)),
           "step_cpu_median_ms": float(np.median(cpu_ms)), "step_cpu_p99_ms": float(np.percentile(cpu_ms, 99)),
           "solve_median_ms": float(np.median(solve_ms)), "solve_p99_ms": float(np.percentile(solve_ms, 99)),
           "status_counts": {s.name: int(np.sum(np.array(status) == int(s))) for s in SolverStatus},
           "counters": dict(opt.counters)}
    comparison = {}
    for name in others:
        ms = np.array(cmp_t[name]) * 1e3
        comparison[name] = {"solve_median_ms": float(np.median(ms)), "solve_p99_ms": float(np.percentile(ms, 99)),
                            "failures": cmp_fail[name],
                            "max_force_diff_N": float(max(cmp_lam[name])) if cmp_lam[name] else float("nan"),
                            "max_ddq_diff": float(max(cmp_ddq[name])) if cmp_ddq[name] else float("nan")}
    return res, comparison


def bench_physics(n_frames: int = 1000, solvers: tuple[str, ...] = ("daqp", "osqp", "quadprog"),
                  default: str | None = None, seed: int = 0, compare_every: int = 5) -> dict:
    """Benchmark (see module docstring). Returns {"runs": {solver: stats}, "same_problem": {solver: stats},
    "default_solver", "n_frames", "cpu_affinity"}; all times in ms. The same-QP comparison uses every
    ``compare_every``-th frame. OSQP needs thousands of ADMM iterations on this problem: ~2 min in all."""
    default = default or PhysicsConfig().solver.name
    runs = {name: _run(name, n_frames, seed)[0] for name in solvers}
    _, comparison = _run(default, n_frames, seed, compare=tuple(solvers), compare_every=compare_every)
    try:
        aff = sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        aff = []
    return {"runs": runs, "same_problem": comparison, "default_solver": default, "n_frames": n_frames,
            "cpu_affinity": aff}


def format_bench(result: dict) -> str:
    """Plain-text tables of a :func:`bench_physics` result."""
    lines = [f"physics benchmark: {result['n_frames']} frames, default solver {result['default_solver']}, "
             f"CPUs {result['cpu_affinity']}",
             "solver     core median  core p99  step median  step p99  step CPU median  CPU p99  QP median  QP p99  "
             "(ms)  OK/FALLBACK/FAILED"]
    for name, r in result["runs"].items():
        sc = r["status_counts"]
        lines.append(f"{name:<10} {r['core_median_ms']:>11.3f} {r['core_p99_ms']:>9.3f} "
                     f"{r['step_median_ms']:>11.3f} {r['step_p99_ms']:>9.3f} {r['step_cpu_median_ms']:>16.3f} "
                     f"{r['step_cpu_p99_ms']:>8.3f} {r['solve_median_ms']:>10.3f} {r['solve_p99_ms']:>7.3f}        "
                     f"{sc['OK']}/{sc['FALLBACK']}/{sc['FAILED']}")
    if result["same_problem"]:
        lines.append("same QPs (default solver's run):")
        lines.append("solver     QP median  QP p99 (ms)  failures  max |dlambda| vs quadprog (N)  max |dddq|")
        for name, r in result["same_problem"].items():
            lines.append(f"{name:<10} {r['solve_median_ms']:>9.3f} {r['solve_p99_ms']:>8.3f} {r['failures']:>12d} "
                         f"{r['max_force_diff_N']:>25.3g} {r['max_ddq_diff']:>14.3g}")
    return "\n".join(lines)
