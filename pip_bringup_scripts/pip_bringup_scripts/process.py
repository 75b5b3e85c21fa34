"""``pip-process``: run the PIP cores in-process over bags, as fast as possible, and write what the nodes publish.

    pip-process IN_BAG... --out DIR [--stages ingest,kinematics,physics] [--jobs N] [--weights W]
                [--no-learned-init] [--single-pd] [--calibration auto|known|prefix] [--height-m H]
                [--mass-kg KG] [--solver daqp|osqp|quadprog] [--joint-model spherical|pip_euler]
                [--storage mcap|sqlite3] [--overwrite] [--quiet]

No ROS processes and no DDS: the same cores the nodes run (ingest math, :class:`KinematicsEstimator`,
:class:`PhysicsOptimizer`) and the same message building (the nodes' own ``kinematics_cdr`` and ``physics_cdr``:
the CDR bytes the nodes publish, from :mod:`pip_kinematics.ros.cdr`), so the output bag holds the messages the
live pipeline would publish, with every header stamp (and bag time) equal to the input IMU stamp.

Per input bag, one output bag ``DIR/<name of IN_BAG>`` (:mod:`bag_io` layout; metadata ``pip.take`` and the
``pip.calibration`` used are copied, ``pip.process`` records the options and timings) with:

==================================  =======================================  ================
topic                               type                                      stage
==================================  =======================================  ================
``/pip/imu_frame``                  ``pip_msgs/msg/ImuFrame``                  ingest
``/pip/body_kinematics``            ``pip_msgs/msg/BodyKinematics``            kinematics
``/pip/kinematics_pose``            ``pip_msgs/msg/BodyPose``                  kinematics
``/pip/joint_states``               ``sensor_msgs/msg/JointState``             physics
``/pip/odom``                       ``nav_msgs/msg/Odometry``                  physics
``/pip/grf/left``, ``/pip/grf/right``  ``geometry_msgs/msg/WrenchStamped``     physics
``/pip/contact_forces``             ``pip_msgs/msg/ContactForces``             physics
``/pip/body_pose``                  ``pip_msgs/msg/BodyPose``                  physics
``/pip/ground_truth``               ``pip_msgs/msg/BodyPose`` (copied)         always, if present
==================================  =======================================  ================

Stages (``--stages``, a prefix of ``ingest,kinematics,physics``; default all three):

* **ingest**: the six ``/pip/imu/<site>`` topics (REP 145), in bag order, one sample at a time through the live
  ``imu_ingest`` node's own :class:`~pip_kinematics.core.imu_sync.ImuSynchronizer` with the node's default
  configuration (:func:`read_synced_imu`): NaN / bad-quaternion / out-of-range / duplicate / backwards /
  unmatched samples are dropped and counted by cause and sensor, gaps counted, other rates resampled to 60 Hz;
  the summary's ``ingest`` report and a stderr warning name every drop; a sensor whose samples are ALL dropped
  fails the bag (one line naming it). Then calibrated bone orientations and world free accelerations
  (:func:`pip_kinematics.core.ingest.ingest`). Calibration (``--calibration``): ``known`` = the bag's
  stored calibration (``pip.calibration``); ``prefix`` = solved from the bag's calibration prefix
  (``pip.take.calibration_prefix``: the HEADING window of the reference sensor, then the T-POSE window of all six,
  :func:`solve_heading` / :func:`solve_tpose`, as the live node would); ``auto`` (default) = ``prefix`` when the
  bag starts with one whose two windows hold frames, else ``known`` (a note in the summary says why: e.g. the
  sample bag's prefix has an empty heading window, converted with ``--heading-seconds 0``). The calibration is
  applied to every frame.
* **kinematics**: the whole take through the networks at once (:meth:`KinematicsEstimator.run_sequence`, equal to
  frame-by-frame stepping; per-frame stepping with the node's gap rule when the stamps have gaps). Offline protocol
  (ARCHITECTURE.md §4b): the learned initialisation is seeded from the FIRST GROUND-TRUTH FRAME (a T-pose for a
  bag with a calibration prefix; no ground truth: the T-pose) with zero velocity; ``--no-learned-init`` starts
  every LSTM from zero state (the paper's Table 2 ablation). The ``kinematics_pose`` root translation starts at the
  first ground-truth root translation and integrates the estimated root velocity (the node's rule).
* **physics**: :class:`PhysicsStage` frame by frame (reset to the first estimated pose at the first ground-truth
  x, y with the feet on the floor); ``--single-pd`` switches the position PD off (Table 2 ablation);
  ``--joint-model pip_euler`` runs it on the original's Euler-angle coordinates (pip_physics.core.pip_euler), to
  compare with the original only.

Several bags run over ``--jobs N`` processes (spawned, one torch thread each). A progress bar counts frames.
Exit status 0 when every bag was processed, 2 on a bad argument or when any bag failed (one line per failure).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import bag_io, bag_raw

PROG = "pip-process"
STAGES = ("ingest", "kinematics", "physics")
CALIBRATION_MODES = ("auto", "known", "prefix")
#: the physics body coordinates (pip_physics.core.humanoid.JOINT_MODELS; repeated here so that parsing the
#: command line does not import Pinocchio)
JOINT_MODELS = ("spherical", "pip_euler")
WORLD_FRAME = bag_io.WORLD_FRAME

TOPIC_IMU_FRAME = "/pip/imu_frame"
TOPIC_BODY_KINEMATICS = "/pip/body_kinematics"
TOPIC_KINEMATICS_POSE = "/pip/kinematics_pose"


@dataclass(frozen=True)
class ProcessOptions:
    """Options of one run (see the module docstring); validated on construction."""

    stages: tuple[str, ...] = STAGES
    weights: str | None = None
    learned_init: bool = True
    single_pd: bool = False
    calibration: str = "auto"
    height_m: float | None = None        # None: the bag's pip.take height_m, else 1.75
    mass_kg: float | None = None         # None: PhysicsConfig default (70 kg)
    solver: str | None = None            # None: PhysicsConfig default
    joint_model: str | None = None       # None: PhysicsConfig default (spherical); "pip_euler": the original's
    storage: str = "mcap"
    overwrite: bool = False
    reseed_after_gap_s: float = 0.5
    threads: int = 1

    def __post_init__(self) -> None:
        st = tuple(self.stages)
        object.__setattr__(self, "stages", st)
        if not st or st != STAGES[:len(st)]:
            raise ValueError(f"--stages must be a prefix of {','.join(STAGES)} (got {','.join(st) or 'nothing'})")
        if self.calibration not in CALIBRATION_MODES:
            raise ValueError(f"--calibration must be one of {CALIBRATION_MODES}, got {self.calibration!r}")
        if self.storage not in bag_io.STORAGES:
            raise ValueError(f"--storage must be one of {bag_io.STORAGES}, got {self.storage!r}")
        if self.height_m is not None and not (math.isfinite(self.height_m) and 1.0 <= self.height_m <= 2.5):
            raise ValueError(f"--height-m must be in [1.0, 2.5] m, got {self.height_m}")
        if self.mass_kg is not None and not (math.isfinite(self.mass_kg) and 20.0 <= self.mass_kg <= 250.0):
            raise ValueError(f"--mass-kg must be in [20, 250] kg, got {self.mass_kg}")
        if self.joint_model is not None and self.joint_model not in JOINT_MODELS:
            raise ValueError(f"--joint-model must be one of {JOINT_MODELS}, got {self.joint_model!r}")
        if self.threads < 1:
            raise ValueError("--threads must be >= 1")


# ---------------------------------------------------------------------------------------- bag writing


def ros_type_name(cls) -> str:
    """``pip_msgs.msg.BodyPose`` -> ``"pip_msgs/msg/BodyPose"`` (the bag's type string of an rclpy class)."""
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


# ------------------------------------------------------------------------------- IMU samples -> frames


def ingest_sync_config():
    """The live ``imu_ingest`` node's :class:`ImuSyncConfig`: its parameter defaults through its own
    ``sync_config`` (so the offline path validates, groups and resamples exactly as the node does)."""
    from pip_kinematics.ros.imu_ingest_node import PARAMETERS, sync_config

    values = {p.name: p.default for p in PARAMETERS}
    return sync_config(values, values["sensor_names"])


@dataclass(frozen=True, eq=False)
class SyncedImu:
    """A bag's IMU samples after the live synchroniser: ``stamps`` (N,) int64 ns (frame stamps: the pelvis
    sample's, or the 60 Hz grid time when resampled), ``r_is`` (N, 6, 3, 3) R_IS, ``f_s`` (N, 6, 3) specific force
    m/s^2 (sensor frame), ``resampled`` (N,) bool, and ``report`` (JSON-ready: messages, drops by cause and by
    sensor, events; :func:`sync_report`)."""

    stamps: np.ndarray
    r_is: np.ndarray
    f_s: np.ndarray
    resampled: np.ndarray
    report: dict[str, Any]


def sync_report(sync, messages: dict[str, int], by_sensor: dict[tuple[int, str], int]) -> dict[str, Any]:
    """The synchroniser's counters as a summary: ``messages`` per site, ``frames_in`` / ``frames_out``, ``dropped``
    (total), ``drops`` {cause: n} and ``drops_by_sensor`` {site: {cause: n}} (non-zero only; ``malformed`` =
    undecodable bytes, the node's decode drop), ``events`` (non-zero), ``input_rate_hz``, ``resampling``."""
    from pip_kinematics.core.skeleton import IMU_SITES

    per: dict[str, dict[str, int]] = {}
    for (i, cause), k in sorted(by_sensor.items()):
        per.setdefault(IMU_SITES[i], {})[cause] = k
    drops: dict[str, int] = {}
    for causes in per.values():
        for cause, k in causes.items():
            drops[cause] = drops.get(cause, 0) + k
    return {"messages": dict(messages), "samples_accepted": int(sync.samples_accepted),
            "frames_in": int(sync.frames_in), "frames_out": int(sync.frames_out),
            "dropped": int(sum(drops.values())), "drops": drops, "drops_by_sensor": per,
            "events": {k: int(v) for k, v in sync.events.items() if v},
            "input_rate_hz": None if sync.input_rate_hz is None else round(float(sync.input_rate_hz), 3),
            "resampling": sync.resampling}


def read_synced_imu(bag: str | Path, config=None) -> SyncedImu:
    """The six ``/pip/imu/<site>`` topics in bag (log-time) order, decoded as the node decodes them
    (:func:`cdr.read_imu`) and fed one sample at a time through the node's :class:`ImuSynchronizer`
    (``config``: default :func:`ingest_sync_config`): bad samples (NaN, bad quaternion, out of range, duplicate,
    backwards, unmatched, ...) are dropped and counted by cause and sensor, gaps counted, other rates resampled.

    Raises :class:`bag_io.BagError` naming the sensor when a topic is missing or ALL of a sensor's samples are
    dropped, or when no frame comes out."""
    from pip_kinematics.core import rotations as rot
    from pip_kinematics.core.imu_sync import ImuSynchronizer
    from pip_kinematics.core.skeleton import IMU_SITES
    from pip_kinematics.ros import cdr

    path = Path(bag)
    sync = ImuSynchronizer(config or ingest_sync_config())
    index = {bag_io.imu_topic(site): i for i, site in enumerate(IMU_SITES)}
    messages = {site: 0 for site in IMU_SITES}
    accepted = [0] * len(IMU_SITES)
    by_sensor: dict[tuple[int, str], int] = {}
    stamps, quats, forces, resampled = [], [], [], []
    for topic, msgtype, _, raw in bag_raw.read_raw(path, list(index)):
        if msgtype != bag_io.IMU_TYPE:
            raise bag_io.BagError(f"{path}: {topic} has type {msgtype}, expected {bag_io.IMU_TYPE}")
        i = index[topic]
        messages[IMU_SITES[i]] += 1
        try:
            sample = cdr.read_imu(raw)
        except ValueError:
            by_sensor[(i, "malformed")] = by_sensor.get((i, "malformed"), 0) + 1
            continue
        before = sync.samples_accepted
        if not sample.has_orientation:
            sync.reject(i, "no_orientation", sample.stamp_ns, "orientation_covariance[0] == -1")
            frames = []
        else:
            frames = sync.add(i, sample.stamp_ns, sample.orientation, sample.linear_acceleration)
        accepted[i] += sync.samples_accepted - before
        for d in sync.last_drops:
            by_sensor[(d.sensor, d.cause)] = by_sensor.get((d.sensor, d.cause), 0) + 1
        for f in frames:
            stamps.append(f.stamp_ns)
            quats.append(f.quat_xyzw)
            forces.append(f.specific_force)
            resampled.append(f.resampled)
    report = sync_report(sync, messages, by_sensor)
    missing = [bag_io.imu_topic(s) for s in IMU_SITES if messages[s] == 0]
    if missing:
        raise bag_io.BagError(f"{path}: no messages on {', '.join(missing)}")
    for i, site in enumerate(IMU_SITES):
        if accepted[i] == 0:
            why = ", ".join(f"{c} {k}" for c, k in report["drops_by_sensor"].get(site, {}).items())
            raise bag_io.BagError(f"{path}: IMU {site}: all {messages[site]} samples dropped ({why})")
    if not stamps:
        raise bag_io.BagError(f"{path}: no synchronised IMU frame ({report['samples_accepted']} samples accepted, "
                              f"{report['dropped']} dropped: {report['drops']})")
    return SyncedImu(np.array(stamps, dtype=np.int64), rot.quat_to_matrix(np.array(quats)), np.array(forces),
                     np.array(resampled, dtype=bool), report)


def drops_line(report: dict[str, Any]) -> str | None:
    """One line naming every drop by cause and sensor (``duplicate 60 (pelvis 60); ...``), None without drops."""
    if not report.get("dropped"):
        return None
    parts = []
    for cause, total in report["drops"].items():
        sensors = ", ".join(f"{site} {c[cause]}" for site, c in report["drops_by_sensor"].items() if cause in c)
        parts.append(f"{cause} {total} ({sensors})")
    return f"dropped {report['dropped']} of {sum(report['messages'].values())} IMU samples: " + "; ".join(parts)


# ------------------------------------------------------------------------------------------ calibration


def prefix_calibration(stamps: np.ndarray, r_is: np.ndarray, prefix: dict):
    """Calibration solved from a bag's calibration prefix (``pip.take.calibration_prefix``, bag-time ns
    half-open windows): heading from the reference sensor in ``heading``, device-to-bone from ``tpose``."""
    from pip_kinematics.core import rotations as rot
    from pip_kinematics.core.ingest import Calibration, solve_heading, solve_tpose
    from pip_kinematics.core.skeleton import IMU_SITES

    def window(key: str) -> np.ndarray:
        t0, t1 = (int(v) for v in prefix[key])
        idx = np.flatnonzero((stamps >= t0) & (stamps < t1))
        if idx.size == 0:
            raise ValueError(f"calibration prefix: no IMU samples in the {key} window [{t0}, {t1}) ns")
        return idx

    ref = IMU_SITES.index(prefix.get("reference_sensor", "pelvis"))
    align = prefix.get("reference_alignment_xyzw")
    p = None if align is None else rot.quat_to_matrix(np.asarray(align, dtype=np.float64))
    r_mi = solve_heading(r_is[window("heading"), ref], p)
    r_sb = solve_tpose(r_is[window("tpose")], r_mi)
    return Calibration(r_mi, r_sb)


def prefix_problem(stamps: np.ndarray, prefix: dict) -> str | None:
    """Why the calibration ``prefix`` cannot be solved on these frame ``stamps`` (ns), or None when it can: a
    HEADING or T-POSE window that is empty (``t1 <= t0``: e.g. a prefix converted with ``--heading-seconds 0``,
    like the sample bag) or holds no frame."""
    for key in ("heading", "tpose"):
        try:
            t0, t1 = (int(v) for v in prefix[key])
        except (KeyError, TypeError, ValueError):
            return f"the calibration prefix has no valid {key} window ({prefix.get(key)!r})"
        if t1 <= t0:
            return f"the calibration prefix's {key} window [{t0}, {t1}) ns is empty"
        if not np.any((stamps >= t0) & (stamps < t1)):
            return f"no IMU frame in the calibration prefix's {key} window [{t0}, {t1}) ns"
    return None


def choose_calibration(bag: Path, info: dict, stamps: np.ndarray, r_is: np.ndarray, mode: str):
    """(Calibration, source, note) for ``mode`` auto/known/prefix (module docstring). ``auto`` uses the prefix
    only when both its windows hold frames; otherwise the known calibration, and ``note`` says why (else None)."""
    prefix = info.get("calibration_prefix")
    if mode == "prefix" or (mode == "auto" and prefix):
        if not prefix:
            raise ValueError(f"{bag}: --calibration prefix, but the bag has no calibration prefix")
        problem = prefix_problem(stamps, prefix)
        if problem is None:
            return prefix_calibration(stamps, r_is, prefix), "prefix", None
        if mode == "prefix":
            raise ValueError(f"{bag}: --calibration prefix: {problem}")
        return (bag_io.read_calibration(bag), "known",
                f"calibration: {problem}; used the bag's known calibration (pip.calibration)")
    return bag_io.read_calibration(bag), "known", None


# -------------------------------------------------------------------------------------------- kinematics


def _zero_state_sequence(est, orientation: np.ndarray, free_acceleration: np.ndarray):
    """The whole sequence through the stack from ZERO LSTM state (no learned initialisation)."""
    import torch

    from pip_kinematics.core.estimator import KinematicsOutput
    from pip_kinematics.core.network_io import network_input

    ori = torch.as_tensor(np.asarray(orientation), dtype=est.dtype, device=est.device)
    acc = torch.as_tensor(np.asarray(free_acceleration), dtype=est.dtype, device=est.device)
    x = network_input(ori, acc).unsqueeze(0)
    with torch.inference_mode():
        out, _ = est.stack.forward_sequence(x)
    names = [f.name for f in dataclasses.fields(KinematicsOutput)]
    return KinematicsOutput(*[out[n][0].cpu().numpy().astype(np.float64) for n in names])


def run_kinematics(est, stamps: np.ndarray, r_mb: np.ndarray, a_m: np.ndarray, init_pose: np.ndarray | None,
                   start_translation: np.ndarray, learned_init: bool = True,
                   progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Kinematics of a whole take: estimator outputs (N, ...), integrated root translation (N, 3) and global
    joint positions (N, 24, 3) of ``kinematics_pose``."""
    from pip_kinematics.core.skeleton import forward_kinematics
    from pip_kinematics.ros.kinematics_node import KinematicsStage, integrate_root_translation

    gap_ns = est.reseed_after_gap_s * 1e9
    d = np.diff(stamps)
    regular = bool(np.all(d > 0) and np.all(d <= gap_ns))
    if not learned_init:
        out = _zero_state_sequence(est, r_mb, a_m)
    elif regular:
        out = est.run_sequence(r_mb, a_m, init_local_rot=init_pose)
    else:  # gaps / restarts: the node's per-frame rule
        from pip_kinematics.core.estimator import KinematicsOutput

        stage = KinematicsStage(est, start_translation)
        stage.reset(init_pose, start_translation)
        outs = []
        for k in range(len(stamps)):
            outs.append(stage.step(r_mb[k], a_m[k], int(stamps[k])).output)
        out = KinematicsOutput(*[np.stack([getattr(o, f.name) for o in outs])
                                 for f in dataclasses.fields(KinematicsOutput)])
    if progress:
        progress(0)
    root = integrate_root_translation(stamps, out.joint_velocity[:, 0], start_translation, est.reseed_after_gap_s)
    _, pos = forward_kinematics(out.local_rot, est.skeleton.offsets, root)
    return {"output": out, "root_translation": root, "joint_positions": pos}


# ---------------------------------------------------------------------------------------------- one bag


def physics_config(opts: ProcessOptions, height_m: float):
    """The PhysicsConfig of a run: defaults with the subject's height, ``--mass-kg``, ``--solver`` and
    ``--single-pd`` applied (the node's ``<group>.<field>`` parameters map onto the same dataclasses)."""
    from pip_physics.ros.physics_node import config_from_params

    values: dict[str, Any] = {"humanoid.height_m": float(height_m), "gains.dual": not opts.single_pd}
    if opts.mass_kg is not None:
        values["humanoid.mass_kg"] = float(opts.mass_kg)
    if opts.solver:
        values["solver.name"] = opts.solver
    if opts.joint_model:
        values["humanoid.joint_model"] = opts.joint_model
    return config_from_params(values)



def _first_gt_index(gt_stamps: np.ndarray, stamp0: int) -> int:
    hit = np.flatnonzero(gt_stamps == stamp0)
    return int(hit[0]) if hit.size else int(np.argmin(np.abs(gt_stamps - stamp0)))


def output_path(bag: str | Path, out_dir: str | Path) -> Path:
    return Path(out_dir) / Path(bag).resolve().name


def process_bag(bag: str | Path, out_dir: str | Path, opts: ProcessOptions = ProcessOptions(),
                progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Process one bag into ``out_dir/<bag name>``; returns a JSON-ready summary (frames, timings, fps, ...).

    ``progress(n)`` is called with the number of frames newly done (the physics loop reports as it goes).
    Raises :class:`bag_io.BagError` / ValueError on input problems (nothing is left behind: writing is atomic).
    """
    from pip_kinematics.core.ingest import ingest
    from pip_kinematics.core.skeleton import Skeleton
    from pip_kinematics.core import rotations as rot
    from pip_kinematics.core.skeleton import IMU_SITES
    from pip_kinematics.ros import cdr
    from pip_kinematics.ros.kinematics_node import kinematics_cdr, load_estimator, resolve_weights_path
    from pip_physics.ros.physics_node import OUTPUT_TYPES, PhysicsFrames, physics_cdr

    bag = Path(bag)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    topics = bag_io.bag_topics(bag)
    info = bag_io.read_take_info(bag)
    height = opts.height_m if opts.height_m is not None else float(info.get("height_m") or 1.75)
    skeleton = Skeleton(height)
    imu = read_synced_imu(bag)
    stamps, r_is, f_s = imu.stamps, imu.r_is, imu.f_s
    n = len(stamps)
    gt = bag_io.read_pose_topic(bag) if bag_io.GROUND_TRUTH_TOPIC in topics else None
    timings["read_s"] = time.perf_counter() - t_start

    t = time.perf_counter()
    cal, cal_source, cal_note = choose_calibration(bag, info, stamps, r_is, opts.calibration)
    r_mb, a_m = ingest(r_is, f_s, cal)
    timings["ingest_s"] = time.perf_counter() - t

    i0 = _first_gt_index(gt.stamps, int(stamps[0])) if gt is not None else None
    init_pose = gt.local_rot[i0] if gt is not None else None
    start = gt.root_translation[i0].copy() if gt is not None else np.array([0.0, 0.0, skeleton.pelvis_height])
    notes = [] if gt is not None else ["no ground truth: learned init from the T-pose, translation from (0, 0, "
                                       "T-pose pelvis height)"]
    notes += [m for m in (cal_note, drops_line(imu.report)) if m]

    kin = None
    if "kinematics" in opts.stages:
        t = time.perf_counter()
        # "eager": run_sequence uses the nn.LSTM stack; the per-frame kernel (only for takes with gaps) needs no
        # TorchScript compilation here
        est = load_estimator(opts.weights, threads=opts.threads, backend="eager", height_m=height,
                             reseed_after_gap_s=opts.reseed_after_gap_s)
        kin = run_kinematics(est, stamps, r_mb, a_m, init_pose, start, learned_init=opts.learned_init)
        timings["kinematics_s"] = time.perf_counter() - t
        if "physics" not in opts.stages and progress:
            progress(n)

    phys = None
    phys_summary: dict[str, Any] = {}
    if "physics" in opts.stages:
        from pip_physics.core.optimizer import PhysicsOptimizer
        from pip_physics.ros.physics_node import PhysicsStage

        t = time.perf_counter()
        stage = PhysicsStage(PhysicsOptimizer(physics_config(opts, height)), reset_after_gap_s=opts.reseed_after_gap_s,
                             initial_root_xy=start[:2])
        out_k = kin["output"]
        phys = []
        chunk = max(1, n // 50)
        for k in range(n):
            phys.append(stage.step(out_k.local_rot[k], out_k.joint_velocity[k], out_k.contact_probability[k],
                                   int(stamps[k])))
            if progress and (k + 1) % chunk == 0:
                progress(chunk)
        if progress and n % chunk:
            progress(n % chunk)
        timings["physics_s"] = time.perf_counter() - t
        status = np.array([int(o.status) for o in phys])
        phys_summary = {"not_ok_frames": int(np.count_nonzero(status)),
                        "fallback_frames": int(np.count_nonzero(status == 1)),
                        "failed_frames": int(np.count_nonzero(status == 2)),
                        "step_ms_median": float(np.median([o.step_time for o in phys]) * 1e3),
                        "mass_kg": float(stage.optimizer.humanoid.total_mass),
                        "solver": stage.optimizer.solver.name, "dual_pd": not opts.single_pd,
                        "joint_model": stage.optimizer.config.humanoid.joint_model}
    elif progress and "kinematics" not in opts.stages:
        progress(n)

    # --- write
    t = time.perf_counter()
    out_path = output_path(bag, out_dir)
    if out_path.resolve() == bag.resolve():
        raise ValueError(f"{bag}: the output bag would replace the input (choose another --out)")
    type_of = {TOPIC_IMU_FRAME: "pip_msgs/msg/ImuFrame", TOPIC_BODY_KINEMATICS: "pip_msgs/msg/BodyKinematics",
               TOPIC_KINEMATICS_POSE: "pip_msgs/msg/BodyPose"}
    type_of.update({f"/pip/{k}": ros_type_name(v) for k, v in OUTPUT_TYPES.items()})
    frames = PhysicsFrames()
    summary: dict[str, Any] = {
        "bag": str(bag), "out": str(out_path), "frames": int(n), "stages": list(opts.stages),
        "calibration": cal_source, "learned_init": opts.learned_init, "dual_pd": not opts.single_pd,
        "height_m": height, "weights": None, "notes": notes, "ingest": imu.report,
    }
    if kin is not None:
        summary["weights"] = str(resolve_weights_path(opts.weights))
    summary.update(phys_summary)
    not_ok = np.cumsum([int(o.status) != 0 for o in phys]) if phys is not None else None
    with bag_raw.RawBagWriter(out_path, storage=opts.storage, overwrite=opts.overwrite) as w:
        w.set_calibration(cal)
        if info:
            w.set_metadata("take", info)

        imu_q = rot.matrix_to_quat(r_mb)                                   # whole take at once
        kin_q = rot.matrix_to_quat(kin["output"].local_rot) if kin is not None else None
        for k in range(n):
            st = int(stamps[k])
            w.write_raw(TOPIC_IMU_FRAME, type_of[TOPIC_IMU_FRAME], st,
                        cdr.imu_frame_cdr(st, IMU_SITES, imu_q[k], a_m[k], calibrated=True,
                                          resampled=bool(imu.resampled[k]),
                                          frame_id=WORLD_FRAME))
            if kin is not None:
                o = kin["output"]
                ok = type(o)(*[getattr(o, f)[k] for f in o.__dataclass_fields__])
                kmsg, pmsg = kinematics_cdr(st, WORLD_FRAME, ok, kin["root_translation"][k],
                                            kin["joint_positions"][k], local_quat=kin_q[k])
                w.write_raw(TOPIC_BODY_KINEMATICS, type_of[TOPIC_BODY_KINEMATICS], st, kmsg)
                w.write_raw(TOPIC_KINEMATICS_POSE, type_of[TOPIC_KINEMATICS_POSE], st, pmsg)
            if phys is not None:
                for topic, m in physics_cdr(st, phys[k], int(not_ok[k]), frames).items():
                    w.write_raw(f"/pip/{topic}", type_of[f"/pip/{topic}"], st, m)
        if gt is not None:
            for topic, msgtype, log_ns, raw in bag_raw.read_raw(bag, [bag_io.GROUND_TRUTH_TOPIC]):
                w.write_raw(topic, msgtype, log_ns, raw)   # copied byte for byte
        timings["write_s"] = time.perf_counter() - t
        timings["total_s"] = time.perf_counter() - t_start
        summary["timings"] = {k: round(v, 4) for k, v in timings.items()}
        summary["frames_per_s"] = round(n / timings["total_s"], 2) if timings["total_s"] > 0 else None
        w.set_metadata("process", {k: v for k, v in summary.items() if k not in ("out",)})
    return summary


# ---------------------------------------------------------------------------------------- several bags


def _worker_init() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def _worker(bag: str, out_dir: str, opts: ProcessOptions, queue) -> dict[str, Any]:
    try:
        return process_bag(bag, out_dir, opts, progress=(lambda n: queue.put(n)) if queue is not None else None)
    except (bag_io.BagError, ValueError, OSError) as exc:
        return {"bag": bag, "error": " ".join(str(exc).split())}


def _frame_count(bag: Path) -> int:
    try:
        topics = bag_io.bag_topics(bag)
    except bag_io.BagError:
        return 0
    return int(topics.get(bag_io.imu_topic("pelvis"), ("", 0))[1])


def process_bags(bags: list[str | Path], out_dir: str | Path, opts: ProcessOptions = ProcessOptions(),
                 jobs: int = 1, show_progress: bool | None = None) -> list[dict[str, Any]]:
    """Process several bags (``jobs`` worker processes); returns one summary per bag (``error`` on failure)."""
    from tqdm import tqdm

    bags = [Path(b) for b in bags]
    total = sum(_frame_count(b) for b in bags)
    disable = None if show_progress is None else not show_progress
    bar = tqdm(total=total, unit="frame", desc=PROG, disable=disable, file=sys.stderr, smoothing=0.1)
    results: list[dict[str, Any]] = []
    try:
        if jobs <= 1 or len(bags) == 1:
            for b in bags:
                bar.set_postfix_str(b.name)
                try:
                    results.append(process_bag(b, out_dir, opts, progress=bar.update))
                except (bag_io.BagError, ValueError, OSError) as exc:
                    results.append({"bag": str(b), "error": " ".join(str(exc).split())})
            return results
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        from queue import Empty

        ctx = mp.get_context("spawn")
        with ctx.Manager() as manager:
            queue = manager.Queue()
            with ProcessPoolExecutor(max_workers=min(jobs, len(bags)), mp_context=ctx,
                                     initializer=_worker_init) as pool:
                futures = [pool.submit(_worker, str(b), str(out_dir), opts, queue) for b in bags]
                pending = set(futures)
                while pending:
                    try:
                        bar.update(queue.get(timeout=0.2))
                    except Empty:
                        pass
                    pending = {f for f in pending if not f.done()}
                while True:
                    try:
                        bar.update(queue.get_nowait())
                    except Empty:
                        break
                results = [f.result() for f in futures]
        return results
    finally:
        bar.close()


# ------------------------------------------------------------------------------------------------- CLI


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=PROG, description="Run the PIP cores in-process over bags and write the "
                                 "topics the nodes publish (see the pip_bringup_scripts.process docstring).")
    ap.add_argument("bags", nargs="+", metavar="IN_BAG", help="input bag directories (pip-convert layout)")
    ap.add_argument("--out", required=True, type=Path, help="output folder (one bag per input, same name)")
    ap.add_argument("--stages", default=",".join(STAGES),
                    help="comma-separated prefix of ingest,kinematics,physics (default: all)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes for several bags (default 1)")
    ap.add_argument("--weights", default=None, help="kinematics weights file (default: the shipped weights)")
    ap.add_argument("--no-learned-init", action="store_true",
                    help="start the LSTMs from zero state (ablation; default: learned init from the first "
                         "ground-truth frame)")
    ap.add_argument("--single-pd", action="store_true", help="rotation PD only (ablation; default: dual PD)")
    ap.add_argument("--calibration", choices=CALIBRATION_MODES, default="auto",
                    help="known (bag metadata), prefix (solved from the calibration prefix), auto (default)")
    ap.add_argument("--height-m", type=float, default=None, help="subject height, m (default: the bag's)")
    ap.add_argument("--mass-kg", type=float, default=None, help="subject mass, kg (default 70)")
    ap.add_argument("--solver", choices=("daqp", "osqp", "quadprog"), default=None, help="QP solver")
    ap.add_argument("--joint-model", choices=JOINT_MODELS, default=None,
                    help="physics body coordinates: spherical (default) or pip_euler (the original's, to compare)")
    ap.add_argument("--storage", choices=bag_io.STORAGES, default="mcap", help="output storage (mcap)")
    ap.add_argument("--overwrite", action="store_true", help="replace existing output bags")
    ap.add_argument("--json", type=Path, default=None, help="write the per-bag summaries to this JSON file")
    ap.add_argument("--quiet", action="store_true", help="no progress bar and no summary table")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error("--jobs must be >= 1")
    return args


def format_summary(results: list[dict[str, Any]]) -> str:
    lines = [f"{'bag':<24} {'frames':>7} {'dropped':>7} {'frames/s':>9} {'kin s':>7} {'phys s':>7} {'write s':>8} "
             f"{'not OK':>6}  calibration"]
    notes = []
    for r in results:
        name = Path(r["bag"]).name
        if "error" in r:
            lines.append(f"{name:<24} error: {r['error']}")
            continue
        tm = r.get("timings", {})
        notes += [f"  {name}: {m}" for m in r.get("notes", [])]
        lines.append(f"{name:<24} {r['frames']:>7} {r.get('ingest', {}).get('dropped', 0):>7} "
                     f"{r.get('frames_per_s') or float('nan'):>9.1f} "
                     f"{tm.get('kinematics_s', float('nan')):>7.2f} {tm.get('physics_s', float('nan')):>7.2f} "
                     f"{tm.get('write_s', float('nan')):>8.2f} {r.get('not_ok_frames', '-'):>6}  "
                     f"{r['calibration']}")
    return "\n".join(lines + notes)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    err = lambda msg: print(f"{PROG}: error: {' '.join(str(msg).split())}", file=sys.stderr)  # noqa: E731
    try:
        opts = ProcessOptions(stages=tuple(s.strip() for s in args.stages.split(",") if s.strip()),
                              weights=args.weights, learned_init=not args.no_learned_init,
                              single_pd=args.single_pd, calibration=args.calibration, height_m=args.height_m,
                              mass_kg=args.mass_kg, solver=args.solver, joint_model=args.joint_model,
                              storage=args.storage,
                              overwrite=args.overwrite)
    except ValueError as exc:
        err(exc)
        return 2
    if "kinematics" in opts.stages:  # fail early, once, on missing weights
        from pip_kinematics.ros.kinematics_node import resolve_weights_path

        try:
            w = resolve_weights_path(opts.weights)
        except FileNotFoundError as exc:
            err(exc)
            return 2
        if not w.is_file():
            err(f"weights file not found: {w}")
            return 2
    missing = [b for b in args.bags if not Path(b).is_dir()]
    if missing:
        err(f"no such bag: {', '.join(missing)}")
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        results = process_bags(args.bags, args.out, opts, jobs=args.jobs,
                               show_progress=False if args.quiet else None)
    except KeyboardInterrupt:
        err("interrupted (bags being written were removed)")
        return 130
    wall = time.perf_counter() - t0
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2, default=str))
    failed = [r for r in results if "error" in r]
    for r in failed:
        err(f"{r['bag']}: {r['error']}")
    for r in results:       # drops are data problems: said even with --quiet
        line = drops_line(r["ingest"]) if "ingest" in r else None
        if line:
            print(f"{PROG}: warning: {r['bag']}: {line}", file=sys.stderr)
    if not args.quiet:
        print(format_summary(results))
        frames = sum(r.get("frames", 0) for r in results if "error" not in r)
        print(f"{PROG}: {len(results) - len(failed)}/{len(results)} bag(s), {frames} frames in {wall:.1f} s "
              f"({frames / wall if wall > 0 else float('nan'):.1f} frames/s overall) -> {args.out}")
    return 2 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
