"""``pip-process``: the suite's graph run in one process over bags, as fast as possible, writing what the nodes
publish.

    pip-process IN_BAG... --out DIR [--stages ingest,kinematics,physics] [--jobs N] [--weights W]
                [--backend int8|script|eager|module] [--init tpose|ground-truth|ground-truth-moving] [--single-pd]
                [--calibration auto|known|prefix] [--height-m H] [--mass-kg KG] [--solver daqp|osqp|quadprog]
                [--joint-model spherical|pip_euler] [-p NODE:NAME:=VALUE ...] [--storage mcap|sqlite3]
                [--overwrite] [--quiet]
                [--plots] [--plots-dir DIR]

Offline is the graph run in one process; live is the same graph run as processes (docs/runtime.md). The stages
are the nodes' own objects (:mod:`pip_kinematics.runtime`: :class:`IngestStage`, :class:`KinematicsStage`,
:class:`PhysicsStage`), built from the nodes' parameter defaults, in the order of the graph table
(:data:`pip_kinematics.runtime.graph.GRAPH`), and they pass each other the CDR bytes the nodes would publish:
every Imu message of the bag, in bag order, goes to the ingest stage; every ImuFrame it returns to the kinematics
stage; every BodyKinematics to the physics stage. So the output bag holds the messages the live pipeline would
publish, with the same drops and counts, every header stamp (and bag time) equal to the input IMU stamp; a test
replays the sample bag through ``pip-pipeline`` and through this tool and requires the same output.

Per input bag, one output bag ``DIR/<name of IN_BAG>`` (:mod:`bag_io` layout; metadata ``pip.take`` copied,
``pip.calibration`` = the calibration the ingest used, ``pip.process`` = the options, counts and timings) with the
topics the graph's nodes publish (``/pip/imu_frame``, ``/pip/calibrated`` excepted: a state, not a stream), up to
the last stage of ``--stages`` (a prefix of ``ingest,kinematics,physics``; default all three), and
``/pip/ground_truth`` copied when present. The physics node's latched messages (``/pip/robot_description``,
``/tf_static``) are written once, at the stamp of the first physics output; ``/tf`` per frame like the node.

* **Calibration** (``--calibration``): ``known`` = the bag's stored calibration (``pip.calibration``), as
  ``pip-pipeline``'s default gives it to the node in a calibration file; ``prefix`` = the live procedure on the
  bag's calibration prefix (``pip.take.calibration_prefix``): the stream starts uncalibrated and HEADING then
  TPOSE run on the ingest stage while the stream is in each window (:func:`prefix_steps`, the rule of
  ``pip-pipeline --calibration service``); the frames before carry raw orientations (``calibrated = false``, the
  kinematics stage processes them and resets at the first calibrated frame); ``auto`` (default) = ``prefix`` when
  the bag's prefix has samples in both windows, else ``known`` (a note says why: e.g. the sample bag's prefix has
  an empty heading window).
* **Initial state** (``--init``): ``tpose`` (default, the live protocol) seeds the networks with the T-pose and
  starts the translation at (0, 0, T-pose pelvis height) and the physics at x = y = 0, as the nodes do;
  ``ground-truth`` seeds them with the first ground-truth frame's pose and root position (the paper's offline
  protocol, whose sequences start at rest: the networks start with zero velocity); ``ground-truth-moving`` also
  with the ground truth's joint velocities between its first two frames (:func:`initial_velocity`; for takes cut
  in mid-motion, such as the CMU test takes: a run starts at 3-4 m/s, and from zero velocity the networks need
  about 0.5 s to reach it), which the physics then starts with too (it starts with the reference's root velocity).
* **Kinematics backend** (``--backend``): the node's default (``int8``) unless chosen.
* **Physics**: ``--single-pd`` switches the position PD off (Table 2 ablation); ``--joint-model pip_euler`` runs
  it on the original's Euler-angle coordinates, to compare with the original only.

With ``--plots`` each output bag's figures and animation (:mod:`plots`, as ``pip-plot``) go into
``DIR/plots/<name of IN_BAG>/`` (``--plots-dir D``: ``D/<name of IN_BAG>/``), against the input's ground truth when
it has one, else of the estimate alone.

Several bags run over ``--jobs N`` processes (spawned, one thread each). A progress bar counts frames. Exit status
0 when every bag was processed, 2 on a bad argument or when any bag (or its ``--plots``) failed (one line per
failure).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import bag_io, bag_raw

PROG = "pip-process"
STAGES = ("ingest", "kinematics", "physics")
CALIBRATION_MODES = ("auto", "known", "prefix")
INIT_MODES = ("tpose", "ground-truth", "ground-truth-moving")
#: the physics body coordinates (pip_physics.core.humanoid.JOINT_MODELS; repeated here so that parsing the
#: command line does not import Pinocchio)
JOINT_MODELS = ("spherical", "pip_euler")
WORLD_FRAME = bag_io.WORLD_FRAME


@dataclass(frozen=True)
class ProcessOptions:
    """Options of one run (see the module docstring); validated on construction."""

    stages: tuple[str, ...] = STAGES
    weights: str | None = None
    backend: str = "int8"                # the kinematics node's default
    init: str = "tpose"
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
    params: tuple[tuple[str, str, Any], ...] = ()   # (node, parameter, value): --param NODE:NAME:=VALUE

    def __post_init__(self) -> None:
        st = tuple(self.stages)
        object.__setattr__(self, "stages", st)
        if not st or st != STAGES[:len(st)]:
            raise ValueError(f"--stages must be a prefix of {','.join(STAGES)} (got {','.join(st) or 'nothing'})")
        if self.init not in INIT_MODES:
            raise ValueError(f"--init must be one of {INIT_MODES}, got {self.init!r}")
        from pip_kinematics.runtime.kinematics_stage import BACKEND_CHOICES

        if self.backend not in BACKEND_CHOICES:
            raise ValueError(f"--backend must be one of {BACKEND_CHOICES}, got {self.backend!r}")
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
        for node, name, _ in self.params:
            if node not in PARAM_NODES:
                raise ValueError(f"--param {node}:{name}: NODE must be one of {', '.join(PARAM_NODES)}")

    def overrides(self, node: str) -> dict[str, Any]:
        """The ``--param`` values given for ``node`` (the last one of a name wins)."""
        return {name: value for n, name, value in self.params if n == node}


#: The nodes whose parameters ``--param`` sets (the stages built from parameter values).
PARAM_NODES = ("kinematics", "physics")


def parse_param(text: str) -> tuple[str, str, Any]:
    """``NODE:NAME:=VALUE`` -> (node, name, value); VALUE is read as a YAML scalar, as ``ros2 run ... -p`` reads
    it (``12`` an int, ``0.5`` a float, ``true`` a bool, other text a string). ValueError when malformed."""
    import yaml

    head, sep, raw = text.partition(":=")
    node, _, name = head.partition(":")
    if not sep or not node or not name:
        raise ValueError(f"--param {text!r}: expected NODE:NAME:=VALUE, e.g. physics:contact.start_hold_frames:=0")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    if isinstance(value, dict) or (isinstance(value, list) and not all(isinstance(v, (int, float)) for v in value)):
        raise ValueError(f"--param {text!r}: VALUE must be a scalar or a list of numbers")
    return node, name, value


def _with_overrides(values: dict[str, Any], overrides: dict[str, Any], node: str) -> dict[str, Any]:
    unknown = sorted(set(overrides) - set(values))
    if unknown:
        raise ValueError(f"--param: the {node} node has no parameter(s) {', '.join(unknown)}")
    values.update(overrides)
    return values


# ------------------------------------------------------------------------------------------- the report


def ingest_sync_config():
    """The live ``imu_ingest`` node's :class:`ImuSyncConfig` with its parameter defaults."""
    from pip_kinematics.runtime.ingest_stage import PARAMETERS, sync_config
    from pip_kinematics.runtime.params import defaults

    values = defaults(PARAMETERS)
    return sync_config(values, values["sensor_names"])


def sync_report(sync, messages: dict[str, int], by_sensor: dict[tuple[int, str], int]) -> dict[str, Any]:
    """The synchroniser's counters as a summary: ``messages`` per site, ``frames_in`` / ``frames_out``, ``dropped``
    (total), ``drops`` {cause: n} and ``drops_by_sensor`` {site: {cause: n}} (non-zero only; ``malformed`` =
    undecodable bytes, the node's decode drop), ``events`` (non-zero), ``input_rate_hz``, ``resampling``."""
    from pip_kinematics.core.body.skeleton import IMU_SITES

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


def prefix_problem(stamps: np.ndarray, prefix: dict) -> str | None:
    """Why the calibration ``prefix`` cannot be run on these sample ``stamps`` (ns), or None when it can: a
    HEADING or T-POSE window that is empty (``t1 <= t0``: e.g. a prefix converted with ``--heading-seconds 0``,
    like the sample bag) or holds no sample."""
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


def initial_velocity(gt, height_m: float) -> np.ndarray:
    """Joint velocities (24, 3) m/s in the root frame between the first two ground-truth frames (``gt``:
    :class:`bag_io.PoseArrays`; FK on the ``height_m`` skeleton): the networks' velocity seed of
    ``--init ground-truth-moving``. Zero for a one-frame take."""
    from pip_kinematics.core.body.skeleton import NUM_JOINTS, Skeleton, forward_kinematics

    if len(gt.stamps) < 2:
        return np.zeros((NUM_JOINTS, 3))
    _, pos = forward_kinematics(gt.local_rot[:2], Skeleton(height_m).offsets, gt.root_translation[:2])
    dt = (int(gt.stamps[1]) - int(gt.stamps[0])) * 1e-9
    if not dt > 0:
        return np.zeros((NUM_JOINTS, 3))
    return (pos[1] - pos[0]) / dt @ gt.local_rot[0, 0]


def calibration_mode(bag: Path, info: dict, mode: str) -> tuple[str, str | None]:
    """(``known`` or ``prefix``, note) for ``--calibration`` ``mode``: ``auto`` runs the prefix when both its
    windows hold samples, else uses the known calibration (the note says why)."""
    prefix = info.get("calibration_prefix")
    if mode == "known" or (mode == "auto" and not prefix):
        return "known", None
    if not prefix:
        raise ValueError(f"{bag}: --calibration prefix, but the bag has no calibration prefix")
    stamps = np.array([bag_raw.cdr_stamp(raw) for _, _, _, raw in bag_raw.read_raw(bag, [bag_io.imu_topic(
        prefix.get("reference_sensor", "pelvis"))])], dtype=np.int64)
    problem = prefix_problem(stamps, prefix)
    if problem is None:
        return "prefix", None
    if mode == "prefix":
        raise ValueError(f"{bag}: --calibration prefix: {problem}")
    return "known", f"calibration: {problem}; used the bag's known calibration (pip.calibration)"


class PrefixCalibration:
    """Runs HEADING then TPOSE on the ingest stage while the stream is in each window of a bag's calibration
    prefix, by the rule ``pip-pipeline --calibration service`` follows live (:func:`prefix_steps`)."""

    def __init__(self, prefix: dict) -> None:
        from pip_kinematics.runtime.ingest_stage import prefix_steps

        self.steps = prefix_steps(prefix)
        self.reference = prefix.get("reference_sensor", "pelvis")
        self.results: list[str] = []

    def poll(self, stage, stamp_ns: int) -> None:
        """After a frame stamped ``stamp_ns`` (ns) came out of ``stage``: start the next step when it is due."""
        if not self.steps or stage.collector is not None or stamp_ns < self.steps[0][1]:
            return
        name, _, duration = self.steps.pop(0)
        accepted, message = stage.start_calibration(name, duration, self.reference)
        self.results.append(f"{name}: {message}")
        if not accepted:
            raise ValueError(f"calibration prefix: {name} refused: {message}")


# ---------------------------------------------------------------------------------------------- one bag


def physics_config(opts: ProcessOptions, height_m: float):
    """The PhysicsConfig of a run (the node's ``<group>.<field>`` parameters of :func:`physics_values`)."""
    from pip_physics.runtime.physics_stage import config_from_params

    return config_from_params(physics_values(opts, height_m))


def physics_values(opts: ProcessOptions, height_m: float) -> dict[str, Any]:
    """The physics node's parameter values of a run: defaults with the subject's height, ``--mass-kg``,
    ``--solver``, ``--joint-model`` and ``--single-pd`` applied."""
    from pip_kinematics.runtime.params import defaults
    from pip_physics.runtime.physics_stage import all_parameters

    values = defaults(all_parameters())
    values.update({"humanoid.height_m": float(height_m), "gains.dual": not opts.single_pd})
    if opts.mass_kg is not None:
        values["humanoid.mass_kg"] = float(opts.mass_kg)
    if opts.solver:
        values["solver.name"] = opts.solver
    if opts.joint_model:
        values["humanoid.joint_model"] = opts.joint_model
    return _with_overrides(values, opts.overrides("physics"), "physics")


def kinematics_values(opts: ProcessOptions, height_m: float) -> dict[str, Any]:
    """The kinematics node's parameter values of a run: defaults with ``--weights``, ``--backend``, the
    subject's height and one thread."""
    from pip_kinematics.runtime.kinematics_stage import PARAMETERS
    from pip_kinematics.runtime.params import defaults

    values = defaults(PARAMETERS)
    values.update({"weights": opts.weights or "", "backend": opts.backend, "height_m": float(height_m),
                   "threads": opts.threads, "reseed_after_gap_s": opts.reseed_after_gap_s})
    return _with_overrides(values, opts.overrides("kinematics"), "kinematics")


def output_path(bag: str | Path, out_dir: str | Path) -> Path:
    return Path(out_dir) / Path(bag).resolve().name


def _first_gt_index(gt_stamps: np.ndarray, stamp0: int) -> int:
    hit = np.flatnonzero(gt_stamps == stamp0)
    return int(hit[0]) if hit.size else int(np.argmin(np.abs(gt_stamps - stamp0)))


def report_summary(rep) -> dict[str, Any]:
    """A stage's :class:`CountingReporter` as JSON: counts, warnings by kind (count and first lines), infos."""
    return {"counts": dict(rep.counts),
            "warnings": {k: {"count": rep.warning_counts[k], "first": v} for k, v in rep.warnings.items()},
            "infos": rep.infos[:20]}


def process_bag(bag: str | Path, out_dir: str | Path, opts: ProcessOptions = ProcessOptions(),
                progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Process one bag into ``out_dir/<bag name>`` through the graph's stages in one process (module docstring);
    returns a JSON-ready summary (frames, counts per stage, timings, fps, ...).

    ``progress(n)`` is called with the number of IMU frames newly done. Raises :class:`bag_io.BagError` /
    ValueError on input problems (nothing is left behind: writing is atomic).
    """
    from pip_kinematics.core.imu.calibration_store import CalibrationState, load_calibration_file, save_calibration_file
    from pip_kinematics.core.nets.estimator import resolve_weights_path
    from pip_kinematics.core.body.skeleton import IMU_SITES, Skeleton
    from pip_kinematics.runtime.graph import GRAPH
    from pip_kinematics.runtime.ingest_stage import IngestStage
    from pip_kinematics.runtime.kinematics_stage import stage_from_params as kinematics_stage
    from pip_kinematics.runtime.report import CountingReporter

    bag = Path(bag)
    t_start = time.perf_counter()
    timings = {"ingest_s": 0.0, "kinematics_s": 0.0, "physics_s": 0.0}
    topics = bag_io.bag_topics(bag)
    info = bag_io.read_take_info(bag)
    height = opts.height_m if opts.height_m is not None else bag_io.take_height_m(info)
    index = {bag_io.imu_topic(site): i for i, site in enumerate(IMU_SITES)}
    missing = [t for t in index if t not in topics]
    if missing:
        raise bag_io.BagError(f"{bag}: no messages on {', '.join(missing)}")
    gt = bag_io.read_pose_topic(bag) if bag_io.GROUND_TRUTH_TOPIC in topics else None
    cal_source, cal_note = calibration_mode(bag, info, opts.calibration)
    notes = [m for m in (cal_note,) if m]

    reports = {name: CountingReporter() for name in GRAPH.names}
    rate_hz = bag_raw.bag_rate_hz(bag)      # as pip-pipeline sets it: no rate estimation holding the first frames
    ingest = IngestStage({"sync.input_rate": float(rate_hz)} if rate_hz else {}, source=f"{PROG} {bag.name}")
    prefix_run = None
    if cal_source == "known":   # through a calibration file, as pip-pipeline hands it to the node
        with tempfile.TemporaryDirectory(prefix="pip-process-") as tmp:
            path = save_calibration_file(Path(tmp) / "calibration.yaml",
                                         CalibrationState(bag_io.read_calibration(bag), True, True),
                                         source=f"{PROG}: known calibration of {bag}")
            ingest.set_calibration(load_calibration_file(path), "file")
    else:
        prefix_run = PrefixCalibration(info["calibration_prefix"])
    kin = phys = None
    if "kinematics" in opts.stages:
        kin = kinematics_stage(kinematics_values(opts, height))
        if opts.init.startswith("ground-truth") and gt is not None:
            kin.initial_pose = gt.local_rot[0]
            kin.initial_root_translation = gt.root_translation[0].copy()
            if opts.init == "ground-truth-moving":
                kin.initial_velocity = initial_velocity(gt, height)
            kin.reset()
    if "physics" in opts.stages:
        from pip_physics.runtime.physics_stage import stage_from_params as physics_stage

        phys = physics_stage(physics_values(opts, height))
        if opts.init.startswith("ground-truth") and gt is not None:
            phys.initial_root_xy = gt.root_translation[0, :2].copy()
            phys.restart()
    timings["setup_s"] = time.perf_counter() - t_start

    out_path = output_path(bag, out_dir)
    if out_path.resolve() == bag.resolve():
        raise ValueError(f"{bag}: the output bag would replace the input (choose another --out)")
    ns = GRAPH.namespace
    type_of = GRAPH.outputs()
    stage_topics = {name: {t.name: t.absolute(ns) for t in GRAPH.node(name).publishes} for name in GRAPH.names}
    messages = {site: 0 for site in IMU_SITES}
    accepted = [0] * len(IMU_SITES)
    by_sensor: dict[tuple[int, str], int] = {}
    rep_ingest = reports["imu_ingest"]
    frames = 0
    written: dict[str, int] = {}
    pc = time.perf_counter
    chunk = 60

    def write(w, stage: str, relative: str, data: bytes, stamp: int) -> None:
        topic = stage_topics[stage][relative]
        w.write_raw(topic, type_of[topic], stamp, data)
        written[topic] = written.get(topic, 0) + 1

    latched = phys.latched_cdr() if phys is not None else {}
    with bag_raw.RawBagWriter(out_path, storage=opts.storage, overwrite=opts.overwrite) as w:
        if info:
            w.set_metadata("take", info)
        for topic, msgtype, _, raw in bag_raw.read_raw(bag, list(index)):
            if msgtype != bag_io.IMU_TYPE:
                raise bag_io.BagError(f"{bag}: {topic} has type {msgtype}, expected {bag_io.IMU_TYPE}")
            i = index[topic]
            messages[IMU_SITES[i]] += 1
            malformed, before = rep_ingest.counts.get("drop:malformed", 0), ingest.sync.samples_accepted
            t0 = pc()
            out = ingest.handle(i, raw, rep_ingest)
            timings["ingest_s"] += pc() - t0
            accepted[i] += ingest.sync.samples_accepted - before
            drops = [(d.sensor, d.cause) for d in ingest.sync.last_drops]
            if rep_ingest.counts.get("drop:malformed", 0) != malformed:
                drops = [(i, "malformed")]
            for key in drops:
                by_sensor[key] = by_sensor.get(key, 0) + 1
            for frame in out:
                stamp = bag_raw.cdr_stamp(frame)
                if prefix_run is not None:
                    prefix_run.poll(ingest, stamp)
                write(w, "imu_ingest", "imu_frame", frame, stamp)
                frames += 1
                if kin is not None:
                    t0 = pc()
                    kmsgs, res = kin.handle(frame, reports["kinematics"])
                    timings["kinematics_s"] += pc() - t0
                    for rel, data in kmsgs.items():
                        write(w, "kinematics", rel, data, stamp)
                    if phys is not None and res is not None:
                        for rel, data in latched.items():   # once, before the first physics output
                            write(w, "physics", rel, data, stamp)
                        latched = {}
                        t0 = pc()
                        pmsgs, _ = phys.handle(kmsgs["body_kinematics"], reports["physics"])
                        timings["physics_s"] += pc() - t0
                        for rel, data in pmsgs.items():
                            write(w, "physics", rel, data, stamp)
                if progress and frames % chunk == 0:
                    progress(chunk)
        if progress and frames % chunk:
            progress(frames % chunk)
        sync = sync_report(ingest.sync, messages, by_sensor)
        for k, site in enumerate(IMU_SITES):
            if messages[site] and not accepted[k]:
                why = ", ".join(f"{c} {n}" for c, n in sync["drops_by_sensor"].get(site, {}).items())
                raise bag_io.BagError(f"{bag}: IMU {site}: all {messages[site]} samples dropped ({why})")
        if frames == 0:
            raise bag_io.BagError(f"{bag}: no synchronised IMU frame ({sync['samples_accepted']} samples accepted, "
                                  f"{sync['dropped']} dropped: {sync['drops']})")
        state = ingest.calibration_state
        if prefix_run is not None:
            notes += [f"calibration {r}" for r in prefix_run.results]
            if not state.calibrated:
                raise ValueError(f"{bag}: the calibration prefix did not calibrate the ingest "
                                 f"({'; '.join(prefix_run.results) or 'no step ran'}; {ingest.last_result})")
            notes.append(f"calibration: {ingest.last_result}")
        w.set_calibration(state.calibration)
        if gt is not None:
            for topic, msgtype, log_ns, raw in bag_raw.read_raw(bag, [bag_io.GROUND_TRUTH_TOPIC]):
                w.write_raw(topic, msgtype, log_ns, raw)   # copied byte for byte
        else:
            notes.append("no ground truth")
        line = drops_line(sync)
        if line:
            notes.append(line)
        timings["total_s"] = pc() - t_start
        summary: dict[str, Any] = {
            "bag": str(bag), "out": str(out_path), "frames": int(frames), "stages": list(opts.stages),
            "calibration": cal_source, "init": opts.init, "dual_pd": not opts.single_pd, "height_m": height,
            "weights": str(resolve_weights_path(opts.weights)) if kin is not None else None,
            "backend": kin.estimator.backend if kin is not None else None,
            "notes": notes, "ingest": sync, "written": written,
            "params": {node: opts.overrides(node) for node in PARAM_NODES if opts.overrides(node)},
            "stages_report": {name: report_summary(reports[name]) for name in GRAPH.names},
        }
        if phys is not None:
            counts = reports["physics"].counts
            summary.update({"not_ok_frames": int(phys.not_ok),
                            "fallback_frames": int(counts.get("status:FALLBACK", 0)),
                            "failed_frames": int(counts.get("status:FAILED", 0)),
                            "solver_counts": phys.solver_counts(),
                            "mass_kg": float(phys.optimizer.humanoid.total_mass),
                            "solver": phys.optimizer.solver.name,
                            "joint_model": phys.optimizer.config.humanoid.joint_model})
        summary["timings"] = {k: round(v, 4) for k, v in timings.items()}
        summary["frames_per_s"] = round(frames / timings["total_s"], 2) if timings["total_s"] > 0 else None
        w.set_metadata("process", {k: v for k, v in summary.items() if k not in ("out",)})
    return summary


# ---------------------------------------------------------------------------------------- several bags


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
            with ProcessPoolExecutor(max_workers=min(jobs, len(bags)), mp_context=ctx) as pool:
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
    ap.add_argument("--backend", default="int8", help="kinematics inference backend: int8 (the node's default), "
                    "script, eager, module")
    ap.add_argument("--init", choices=INIT_MODES, default="tpose",
                    help="initial state: tpose (the nodes' live protocol, default), ground-truth (the first "
                         "ground-truth frame's pose and position, the paper's offline protocol) or "
                         "ground-truth-moving (and its velocities, for takes cut in mid-motion)")
    ap.add_argument("--single-pd", action="store_true", help="rotation PD only (ablation; default: dual PD)")
    ap.add_argument("--calibration", choices=CALIBRATION_MODES, default="auto",
                    help="known (bag metadata), prefix (solved from the calibration prefix), auto (default)")
    ap.add_argument("--height-m", type=float, default=None, help="subject height, m (default: the bag's)")
    ap.add_argument("--mass-kg", type=float, default=None, help="subject mass, kg (default 70)")
    ap.add_argument("--solver", choices=("daqp", "osqp", "quadprog"), default=None, help="QP solver")
    ap.add_argument("--joint-model", choices=JOINT_MODELS, default=None,
                    help="physics body coordinates: spherical (default) or pip_euler (the original's, to compare)")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                    help="set one parameter of the kinematics or physics stage as the node's -p would (repeatable; "
                    "e.g. physics:contact.start_hold_frames:=0)")
    ap.add_argument("--storage", choices=bag_io.STORAGES, default="mcap", help="output storage (mcap)")
    ap.add_argument("--overwrite", action="store_true", help="replace existing output bags")
    ap.add_argument("--json", type=Path, default=None, help="write the per-bag summaries to this JSON file")
    ap.add_argument("--quiet", action="store_true", help="no progress bar and no summary table")
    ap.add_argument("--plots", action="store_true", help="also write each bag's figures and animation (pip-plot) "
                    "into OUT/plots/<bag>/, against the input's ground truth when it has one")
    ap.add_argument("--plots-dir", type=Path, default=None, help="--plots into this folder instead of OUT/plots")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error("--jobs must be >= 1")
    args.plots = args.plots or args.plots_dir is not None
    if args.plots and "kinematics" not in [s.strip() for s in args.stages.split(",")]:
        ap.error("--plots needs a pose: --stages with kinematics")
    return args


def format_summary(results: list[dict[str, Any]]) -> str:
    lines = [f"{'bag':<24} {'frames':>7} {'dropped':>7} {'frames/s':>9} {'kin s':>7} {'phys s':>7} "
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
                     f"{r.get('not_ok_frames', '-'):>6}  "
                     f"{r['calibration']}")
    return "\n".join(lines + notes)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    err = lambda msg: print(f"{PROG}: error: {' '.join(str(msg).split())}", file=sys.stderr)  # noqa: E731
    try:
        opts = ProcessOptions(stages=tuple(s.strip() for s in args.stages.split(",") if s.strip()),
                              weights=args.weights, backend=args.backend, init=args.init,
                              single_pd=args.single_pd, calibration=args.calibration, height_m=args.height_m,
                              mass_kg=args.mass_kg, solver=args.solver, joint_model=args.joint_model,
                              storage=args.storage, overwrite=args.overwrite,
                              params=tuple(parse_param(p) for p in args.param))
    except ValueError as exc:
        err(exc)
        return 2
    if "kinematics" in opts.stages:  # fail early, once, on missing weights
        from pip_kinematics.core.nets.estimator import resolve_weights_path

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
    plots_failed = write_plots(args, results, err) if args.plots else 0
    return 2 if failed or plots_failed else 0


def write_plots(args: argparse.Namespace, results: list[dict[str, Any]], err: Callable[[str], None]) -> int:
    """``--plots``: :func:`plots.plots_for_run` of every processed bag into ``PLOTS_DIR/<bag>/`` (``--plots-dir``,
    default ``OUT/plots``); returns the number of bags whose figures failed (each said by ``err``)."""
    from .plots import plots_for_run

    folder = args.plots_dir or args.out / "plots"
    log = (lambda m: None) if args.quiet else (lambda m: print(f"[{PROG} plots] {m}", flush=True))  # noqa: E731
    failed = 0
    for r in results:
        if "error" in r:
            continue
        try:
            plots_for_run(r["bag"], r["out"], folder / Path(r["out"]).name, log=log)
        except (bag_io.BagError, OSError) as exc:
            err(f"{r['bag']}: plots: {exc}")
            failed += 1
    return failed


if __name__ == "__main__":
    sys.exit(main())
