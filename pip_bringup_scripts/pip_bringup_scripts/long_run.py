"""Long still run (the original's supplementary Fig. 9): constant IMU input through kinematics + physics.

``run_still(frames)`` feeds ``frames`` frames of constant calibrated orientations and zero free acceleration at
60 Hz through the stages the live pipeline and ``pip-process`` run in-process (the node's
:class:`KinematicsStage` frame by frame, then :class:`PhysicsStage` with pip-process's physics configuration), and
measures how far the body moves. ``pose``: ``tpose`` (every bone R_MB = I, the networks seeded with the T-pose)
or ``sit`` (:func:`sitting_pose`: the bone orientations of a body seated on a chair, hips and knees at 90 deg,
arms down; the networks seeded with that pose, as after the original's sit-down). Seated and standing give the
same orientations at these six sensors (shanks vertical, pelvis upright) and zero acceleration says nothing
more, so within the settle the networks stand the body up (measured: knees under the hips after 1,300 frames,
31 deg from the seed) and the physics, which has no chair anyway (README "Known limit"), stands too: this run
measures drift after a seated start, not a held seated pose; a real sit-down motion before the still part would
be needed for that:

* the SETTLE: from the first frame to frame ``settle_frames`` (default 1200 = 20 s). The networks leave the
  T-pose seed within a few frames for their own estimate of a still T-pose input (right hip 35 deg and knee
  39 deg off the T-pose, heels 7 cm up, pelvis 15 cm behind the soles: a pose no body can hold unsupported);
  the physics settles onto it (heels down, leaning on the root residual) and then stays;
* the DRIFT: from ``settle_frames`` to the end: root horizontal slide and sink (m), the kinematics' joint
  orientation drift (deg per joint: its maximum and its sum over the 24 joints, the original's "accumulated"
  figure), the physics pose drift (deg, max over joints); NaN check; not-OK physics frames; RSS (MiB) after
  set-up and at the end.

``pip-bench still`` (:func:`add_arguments` / :func:`run`) prints the figures and can write them as JSON.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

FPS = 60.0
STAMP0_NS = 1_000_000_000


def _rss_mib() -> float:
    """Resident set size of this process, MiB (Linux /proc)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (deg) between rotation stacks a, b (..., 3, 3)."""
    tr = np.einsum("...ji,...ji->...", a, b)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


POSES = ("tpose", "sit")


def sitting_pose() -> np.ndarray:
    """Local joint rotations (24, 3, 3) of a seated body: hips flexed and knees bent 90 deg (thighs level, shanks
    vertical), arms hanging (80 deg down from the T-pose), everything else as in the T-pose (docs/frames.md)."""
    from pip_kinematics.core.body import rotations as rot
    from pip_kinematics.core.body.skeleton import tpose

    local = tpose()
    local[1] = local[2] = rot.rot_y(np.array(-np.pi / 2))      # thigh forward
    local[4] = local[5] = rot.rot_y(np.array(np.pi / 2))       # shank down again
    local[16], local[17] = rot.rot_x(np.array(-np.deg2rad(80.0))), rot.rot_x(np.array(np.deg2rad(80.0)))
    return local


def still_input(pose: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(calibrated bone orientations R_MB (6, 3, 3) of the IMU sites, the networks' seed pose or None = T-pose)."""
    if pose == "tpose":
        return np.tile(np.eye(3), (6, 1, 1)), None
    if pose != "sit":
        raise ValueError(f"pose must be one of {', '.join(POSES)}, got {pose!r}")
    from pip_kinematics.core.body.skeleton import IMU_JOINTS, Skeleton, forward_kinematics

    local = sitting_pose()
    glob, _ = forward_kinematics(local, Skeleton().offsets)
    return glob[list(IMU_JOINTS)], local


def run_still(frames: int, *, settle_frames: int = 1200, weights: str | None = None, backend: str = "int8",
              height_m: float = 1.75, physics: bool = True, pose: str = "tpose",
              progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``frames`` still frames (module docstring); returns a JSON-ready dict of figures (m, deg, MiB, ms)."""
    from pip_kinematics.runtime.kinematics_stage import KinematicsStage, load_estimator

    if frames < 2 or not 0 < settle_frames < frames:
        raise ValueError(f"need frames >= 2 and 0 < settle_frames < frames, got {frames}, {settle_frames}")
    ori, seed = still_input(pose)
    est = load_estimator(weights, backend=backend, height_m=height_m)
    kin = KinematicsStage(est)
    kin.reset(seed)
    stage = None
    if physics:
        from pip_physics.core.optimizer import PhysicsOptimizer
        from pip_physics.runtime.physics_stage import PhysicsStage

        from .process import ProcessOptions, physics_config

        stage = PhysicsStage(PhysicsOptimizer(physics_config(ProcessOptions(), height_m)))
    acc = np.zeros((6, 3))
    rss0 = _rss_mib()
    finite = True
    not_ok = 0
    root = {}
    kin_rot = {}
    phys_rot = {}
    max_slide = max_sink = 0.0
    chunk = max(1, frames // 100)
    t0 = time.perf_counter()
    for k in range(frames):
        stamp = STAMP0_NS + int(round(k * 1e9 / FPS))
        out = kin.step(ori, acc, stamp).output
        finite &= bool(np.isfinite(out.local_rot).all() and np.isfinite(out.joint_velocity).all())
        if stage is not None:
            p = stage.step(out.local_rot, out.joint_velocity, out.contact_probability, stamp)
            not_ok += int(p.status) != 0
            finite &= bool(np.isfinite(p.q).all() and np.isfinite(p.v).all())
            if k > settle_frames:
                d = p.root_translation - root["settle"]
                max_slide = max(max_slide, float(np.hypot(d[0], d[1])))
                max_sink = max(max_sink, float(-d[2]))
        for key, at in (("start", 0), ("settle", settle_frames)):
            if k == at:
                kin_rot[key] = out.local_rot.copy()
                if stage is not None:
                    root[key], phys_rot[key] = p.root_translation.copy(), p.local_rotation.copy()
        if progress and (k + 1) % chunk == 0:
            progress(chunk)
    wall = time.perf_counter() - t0
    drift = _angles_deg(kin_rot["settle"], out.local_rot)
    res: dict[str, Any] = {
        "frames": int(frames), "settle_frames": int(settle_frames), "pose": pose, "backend": backend,
        "ms_per_frame": round(wall / frames * 1e3, 4), "finite": finite,
        "kinematics_joint_drift_max_deg": float(drift.max()),
        "kinematics_joint_drift_sum_deg": float(drift.sum()),
        "kinematics_settle_max_deg": float(_angles_deg(kin_rot["start"], kin_rot["settle"]).max()),
        "rss_start_mib": round(rss0, 1), "rss_end_mib": round(_rss_mib(), 1),
    }
    if stage is not None:
        settle = root["settle"] - root["start"]
        end = p.root_translation - root["settle"]
        res.update({
            "physics_not_ok_frames": int(not_ok),
            "root_start_m": root["start"].tolist(), "root_settle_m": root["settle"].tolist(),
            "root_end_m": p.root_translation.tolist(),
            "settle_slide_m": float(np.hypot(settle[0], settle[1])), "settle_sink_m": float(-settle[2]),
            "root_slide_m": float(np.hypot(end[0], end[1])), "root_sink_m": float(-end[2]),
            "root_slide_max_m": max_slide, "root_sink_max_m": max_sink,
            "physics_pose_drift_max_deg": float(_angles_deg(phys_rot["settle"], p.local_rotation).max()),
        })
    return res


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``pip-bench still`` (run it with :func:`run`)."""
    parser.add_argument("--frames", type=int, default=1_000_000, help="still frames at 60 Hz (default 1,000,000)")
    parser.add_argument("--settle-frames", type=int, default=1200,
                        help="frames the body may settle before the drift is measured (default 1200 = 20 s)")
    parser.add_argument("--weights", default=None, help="kinematics weights (default: the shipped weights)")
    parser.add_argument("--backend", default="int8", choices=("int8", "script", "eager"),
                        help="kinematics kernel (default int8, the kinematics node's)")
    parser.add_argument("--pose", choices=POSES, default="tpose",
                        help="still input: the T-pose, or seated after a sit-down (default tpose)")
    parser.add_argument("--no-physics", action="store_true", help="kinematics only")
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")
    return parser


def main(argv: list[str] | None = None, prog: str = "pip-bench still") -> int:
    """``pip-bench still [--frames N] ...``: parse, validate, :func:`run`."""
    ap = add_arguments(argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0]))
    args = ap.parse_args(argv)
    if args.frames < 2 or not 0 < args.settle_frames < args.frames:
        ap.error("need --frames >= 2 and 0 < --settle-frames < --frames")
    return run(args)


def run(args: argparse.Namespace) -> int:
    """``pip-bench still``: run, print one line per figure, optionally write JSON; 0, or 1 on NaN."""
    res = run_still(args.frames, settle_frames=args.settle_frames, weights=args.weights, backend=args.backend,
                    physics=not args.no_physics, pose=args.pose)
    for k, v in res.items():
        print(f"{k:<34} {v}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2))
    return 0 if res["finite"] else 1
