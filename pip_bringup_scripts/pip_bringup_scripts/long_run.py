"""Long still run (the original's supplementary Fig. 9): constant IMU input through kinematics + physics.

``run_still(frames)`` feeds ``frames`` frames of constant calibrated orientations and zero free acceleration at
60 Hz through the stages the live pipeline and ``pip-process`` run in-process (the node's
:class:`KinematicsStage` frame by frame, then :class:`PhysicsStage` with pip-process's physics configuration), and
measures how far the body moves. The still input is either the T-pose (every bone R_MB = I, the networks seeded
with the T-pose) or, as in the original's test, the last frame of a recorded sit-down (``after``,
:func:`load_sit_down`: e.g. CMU 14_27, a test take that ends seated on a stool; its virtual IMUs are played first,
the networks seeded with its first frame). Seated and standing give the same orientations at these six sensors
(shanks vertical, pelvis upright) and zero acceleration says nothing more, so only the networks' memory of the
sit-down keeps the body seated: the run reports the hips' and knees' angle to the sit-down's last frame at the
start of the still part and at its end (a seeded seated pose without the motion was stood up within 1,300
frames). The physics has no chair (README "Known limit"): its seated body rests on the root residual.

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
import sys
import time
from dataclasses import dataclass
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


#: Joints whose held angle tells seated from standing (SMPL indices: hips, knees).
SEATED_JOINTS: dict[str, int] = {"left_hip": 1, "right_hip": 2, "left_knee": 4, "right_knee": 5}


@dataclass(frozen=True)
class SitDown:
    """A recorded motion that ends seated, as the still run's prefix: its virtual IMUs (``orientation`` (N, 6, 3, 3)
    calibrated bone orientations, ``free_acceleration`` (N, 6, 3) m/s^2 world, IMU_SITES order, 60 Hz), the
    ground-truth local rotations of its first and last frames (24, 3, 3) and its name."""

    name: str
    orientation: np.ndarray
    free_acceleration: np.ndarray
    first_pose: np.ndarray
    last_pose: np.ndarray


def load_sit_down(path: str | Path, *, height_m: float = 1.75, asf: str | Path | None = None) -> SitDown:
    """Read a motion file that ends seated (BVH, or AMC with its ASF: ``asf`` or the one beside it, as the cache
    finds it) onto our skeleton of ``height_m`` and synthesize its noise-free IMUs (the virtual sensors of the
    training data, core/data/synthesis.py). Refuses a take whose last frame is not seated (both hips flexed
    >= 45 deg): the run after it would not measure a held seated pose."""
    from pip_kinematics.core.data import load_motion
    from pip_kinematics.core.data.cache import find_asf
    from pip_kinematics.core.data.synthesis import synthesize_imu

    path = Path(path)
    stem = path.name.split(".")[0]
    if asf is None and path.name.lower().endswith((".amc", ".amc.gz")):
        asf = find_asf(path, stem)
        if asf is None:
            raise ValueError(f"{path}: no ASF skeleton beside the AMC take")
    seq = load_motion(path, asf=asf, height_m=height_m)
    last = seq.local_rot[-1]
    hips = _angles_deg(last[[1, 2]], np.eye(3))
    if not (hips >= 45.0).all():
        raise ValueError(f"{path}: the take does not end seated (hip flexion {hips.round(1).tolist()} deg at its "
                         "last frame; need >= 45 on both sides)")
    imu = synthesize_imu(seq)
    return SitDown(stem, imu.orientation, imu.free_acceleration, seq.local_rot[0].copy(), last.copy())


def _seated_error(local_rot: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Angle (deg) of each of :data:`SEATED_JOINTS` between an estimate and the sit-down's last frame."""
    return {name: float(_angles_deg(local_rot[j], truth[j])) for name, j in SEATED_JOINTS.items()}


def run_still(frames: int, *, settle_frames: int = 1200, weights: str | None = None, backend: str = "int8",
              height_m: float = 1.75, physics: bool = True, after: SitDown | None = None,
              progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``frames`` still frames (module docstring); returns a JSON-ready dict of figures (m, deg, MiB, ms).
    ``after``: play this sit-down first (the networks seeded with its first frame), then hold its last frame's
    orientations; the settle and the drift count from the first still frame. Default: the still T-pose."""
    from pip_kinematics.runtime.kinematics_stage import KinematicsStage, load_estimator

    if frames < 2 or not 0 < settle_frames < frames:
        raise ValueError(f"need frames >= 2 and 0 < settle_frames < frames, got {frames}, {settle_frames}")
    if after is None:
        ori, seed, pose, n_prefix = np.tile(np.eye(3), (6, 1, 1)), None, "tpose", 0
    else:
        ori, seed, pose = after.orientation[-1], after.first_pose, f"after {after.name}"
        n_prefix = len(after.orientation)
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
    for i in range(n_prefix + frames):
        k = i - n_prefix      # still frame index; < 0 during the sit-down
        stamp = STAMP0_NS + int(round(i * 1e9 / FPS))
        if k < 0:
            out = kin.step(after.orientation[i], after.free_acceleration[i], stamp).output
        else:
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
        if progress and k >= 0 and (k + 1) % chunk == 0:
            progress(chunk)
    wall = time.perf_counter() - t0
    drift = _angles_deg(kin_rot["settle"], out.local_rot)
    res: dict[str, Any] = {
        "frames": int(frames), "settle_frames": int(settle_frames), "pose": pose, "backend": backend,
        "ms_per_frame": round(wall / (n_prefix + frames) * 1e3, 4), "finite": finite,
        "kinematics_joint_drift_max_deg": float(drift.max()),
        "kinematics_joint_drift_sum_deg": float(drift.sum()),
        "kinematics_settle_max_deg": float(_angles_deg(kin_rot["start"], kin_rot["settle"]).max()),
        "rss_start_mib": round(rss0, 1), "rss_end_mib": round(_rss_mib(), 1),
    }
    if after is not None:
        start = _seated_error(kin_rot["start"], after.last_pose)
        end = _seated_error(out.local_rot, after.last_pose)
        res.update({
            "sit_down_frames": int(n_prefix),
            "seated_truth_deg": {n: float(_angles_deg(after.last_pose[j], np.eye(3)))
                                 for n, j in SEATED_JOINTS.items()},
            "seated_error_start_deg": start, "seated_error_end_deg": end,
            "seated_error_end_max_deg": max(end.values()),
        })
        if stage is not None:
            res["physics_seated_error_end_deg"] = _seated_error(p.local_rotation, after.last_pose)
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
    parser.add_argument("--after", type=Path, default=None, metavar="MOTION",
                        help="play this motion file first (BVH, or AMC with --asf / the ASF beside it; it must end "
                             "seated, e.g. CMU 14_27), then hold its last frame (default: a still T-pose)")
    parser.add_argument("--asf", type=Path, default=None, help="ASF skeleton of an AMC --after take")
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
    after = None
    if args.after is not None:
        try:
            after = load_sit_down(args.after, asf=args.asf)
        except (OSError, ValueError) as exc:
            print(f"error: --after: {exc}", file=sys.stderr)
            return 2
    res = run_still(args.frames, settle_frames=args.settle_frames, weights=args.weights, backend=args.backend,
                    physics=not args.no_physics, after=after)
    for k, v in res.items():
        print(f"{k:<34} {v}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2))
    return 0 if res["finite"] else 1
