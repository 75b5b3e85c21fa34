"""``pip-convert``: motion datasets -> ROS 2 bags with REP 145 IMU topics and the ground truth; real IMU
recordings -> the same IMU topics without ground truth (``pip-convert imu``).

Usage::

    pip-convert bvh FILE.bvh[.gz]... --out DIR
    pip-convert amc --asf F.asf FILE.amc[.gz]... --out DIR
    pip-convert dip FILE.pkl... --out DIR
    pip-convert totalcapture --pickles DIR --gt DIR --out DIR
    pip-convert amass FILE.npz... --smpl MODEL(.npz|.pkl) --out DIR
    common options: --storage mcap|sqlite3  --height M  --seed N  --calibration-prefix S  --heading-seconds S
                    --blend-seconds S  --reference-sensor SITE  --imu-noise none|realistic|FILE  --overwrite
                    --quiet
    pip-convert imu REC.npz|REC.pt... --out DIR [--fps HZ] [--ori-key K] [--acc-key K]
    pip-convert imu --sensor SITE=FILE (x6) --out DIR [--name TAKE] [--quat-order wxyz|xyzw]
                [--world enu|nwu|ned|yup] [--body flu|frd|rfu] [--acc-unit m/s2|g]
                [--acc-kind specific|specific-negated|free-world|free-sensor] [--gyro-unit rad/s|deg/s]
                [--time-unit s|ms|us|ns] [--time-offset first|none] [--missing-gyro estimate|unknown]
                [--calibration FILE] [--heading-window T0:T1 --tpose-window T0:T1 [--reference-sensor SITE]]
    imu options: --storage  --height M  --no-gravity-check  --overwrite  --quiet

One bag per input take, ``DIR/<take>/`` (layout and metadata: :mod:`bag_io`). For BVH, AMC and AMASS the IMU
data are SYNTHESISED from the ground truth (:func:`synthesis.synthesize_imu`); DIP-IMU and TotalCapture bags carry
the MEASURED bone orientations and free accelerations. Either way the calibrated readings (R_MB, a_M) are
"un-calibrated" into REP 145 sensor readings (:func:`ingest.encode_rep145`) with a known calibration drawn from
``--seed``: a shared heading offset of the sensors' reference frame, R_MI = rotation about z by a uniform angle,
and a uniformly random mounting rotation R_SB per sensor (the same calibration for every take of one run).
The calibration is stored in the bag, so ``ingest(R_IS, f_S, calibration)`` gives the readings back exactly.

``--calibration-prefix S`` (S > 0) prepends, before the take's first frame, a live-style calibration session:

1. HEADING phase (``--heading-seconds``, default 3 s): the subject stands still in the T-pose while the reference
   sensor (``--reference-sensor``, default ``pelvis``, the ingest node's default) is held aligned with the world
   (sensor x forward, z up: R_MS = I, so its R_IS = R_MI^T and it reads +9.81 m/s^2 along its z); the other
   sensors are on their bones. ``ingest.solve_heading`` on this window gives R_MI.
2. T-POSE phase (S seconds): every sensor on its bone, all bones identity (T-pose), standing still: zero free
   acceleration; ``ingest.solve_tpose`` gives R_SB.
3. BLEND (``--blend-seconds``, default 1 s): every joint slerps from identity to the take's first frame and the
   pelvis moves linearly to its first position, with quintic smootherstep timing (no velocity or acceleration
   step); then the take follows.

``--imu-noise realistic`` (or a JSON file of :class:`~pip_kinematics.core.data.imu_errors.ImuErrorModel`
fields) adds the errors of real body-worn IMUs (filter tilt and heading error, drift, jitter, residual mounting
error, soft-tissue slip, accelerometer bias and noise; docs/imu_errors.md) to the synthesised calibrated readings
before they are un-calibrated; one draw per take, seeded by ``--seed`` and the take name, recorded in the bag
metadata (``pip.take.imu_errors``). The ground truth is untouched.

The ground truth covers the prefix too (the T-pose, then the blend). The IMU readings of the prefix are
synthesised (also for measured takes, whose real data start at the take's first frame). Phase boundaries are
recorded in the bag metadata (``pip.take.calibration_prefix``, bag-time ns).

Real recordings (``imu``; readers and conventions: :mod:`pip_kinematics.core.data.imu_recording`). No ground
truth: the bags have the six IMU topics only (``pip-process`` runs on them; ``pip-evaluate`` and the evaluation
step of ``pip-pipeline`` say in one line that there is no ground truth).

* Calibrated recordings (REC.npz / REC.pt, the originals' format: ``ori`` (N, 6, 3, 3) or (N, 6, 9) bone
  orientations, ``acc`` (N, 6, 3) world free accelerations m/s^2, y-up SMPL world, our site order, ``--fps``
  (default 60) Hz; a ``.pt`` may hold lists of takes: one bag ``<stem>_<k>`` each). Converted to our z-up world as
  DIP-IMU is (docs/frames.md#dataset-conventions) and encoded with the IDENTITY calibration (R_MI = I, R_SB = I,
  :func:`ingest.encode_rep145`), stored in the bag as its known calibration: ``pip-pipeline --bag B
  --calibration known`` and ``pip-process B`` give the networks the recorded readings back (to ~1e-15). Stamps
  on the ``--fps`` grid, body rates from orientation differences as for the datasets.
* Raw per-sensor logs, one file per sensor, ``--sensor SITE=FILE`` for each of the six sites (CSV: positional
  columns ``time, q1..q4, ax, ay, az[, gx, gy, gz]``; NPZ: arrays ``time``, ``quat``, ``acc``[, ``gyro``]), with
  their conventions as options (README "Wiring real IMUs": NED world, FRD body, wxyz, g, gravity included is
  ``--world ned --body frd --quat-order wxyz --acc-unit g --acc-kind specific``). One bag ``DIR/<--name>``
  (default: the pelvis log's folder name). Each sensor keeps its OWN stamps (nothing is resampled: the ingest
  synchronises the six streams), all moved by one offset so the earliest sample is at 1 s (``--time-offset
  first``) or kept (``none``); messages in stamp order. No known calibration is written (the real mounting is
  unknown): give ``--calibration FILE`` (a ``pip_calibration/1`` YAML, e.g. the ``imu_ingest`` node's
  ``calibration_file``), or mark the recording's own calibration poses with ``--heading-window T0:T1`` (the
  reference sensor held still, x forward and z up) and ``--tpose-window T0:T1`` (seconds after the first
  sample): they become the bag's ``calibration_prefix`` and ``pip-process --calibration prefix`` /
  ``pip-pipeline --calibration service`` calibrate on them; or replay it to a live ingest and calibrate there.
  Without gyro columns the body rates are estimated from the orientation differences over each sensor's stamps
  (``--missing-gyro estimate``, default: the same rule as the dataset bags, covariance "unknown" = 0), or
  written as zeros with ``angular_velocity_covariance[0] = -1`` ("not provided", REP 145; ``unknown``). The ingest
  does not use the rates either way.

Errors: a malformed input prints ONE line ``pip-convert: error: FILE:LINE: problem`` (or ``FILE:FIELD:`` /
``FILE:``) on stderr and exits with status 2; the bag being written is removed (bags of earlier takes, complete,
stay). Takes that a dataset rule discards (DIP NaN left, AMASS <= 12 frames) are skipped with a warning. Hostile
input is such an error too, in bounded memory: a FIFO, device or directory, a file or gzip stream beyond the
readers' size limits, absurd values (positions beyond 10 km, frame times outside [1/2000, 1] s, a take more than
half NaN; the limits are documented in ``pip_kinematics.core.data.source`` and the readers). For ``imu``: a wrong
shape or column count, NaN, a quaternion of norm off 1 by more than 1e-3, a matrix that is not a rotation, stamps
that do not increase strictly, logs that do not overlap in time, a missing or repeated site, and a mean vertical
specific force far from +1 g (the symptom of a wrong ``--world`` / ``--acc-*`` option; ``--no-gravity-check``
accepts it) are refused (none is dropped silently); at most 2^22 samples in all.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.motion import FPS, MotionSequence
from pip_kinematics.core.data.imu_errors import NO_ERRORS, ImuErrorModel, apply_imu_errors, error_model
from pip_kinematics.core.data.imu_recording import (ACC_KINDS, ACC_UNITS, BODY_FRAMES, GYRO_UNITS, QUAT_ORDERS,
                                                     TIME_UNITS, WORLD_FRAMES, CalibratedRecording, RawConventions,
                                                     RawStream)
from pip_kinematics.core.data.synthesis import TPOSE_LOCAL, with_hold
from pip_kinematics.core.imu.ingest import GRAVITY, Calibration, encode_rep145
from pip_kinematics.core.body.skeleton import IMU_SITES

from . import bag_io

__all__ = ["ConvertOptions", "BagContent", "random_calibration", "take_name", "with_calibration_prefix",
           "build_bag_content", "recording_bag_content", "write_bag", "write_streams", "convert_take", "main"]

PROG = "pip-convert"


@dataclass(frozen=True)
class ConvertOptions:
    """Options shared by every subcommand (see the module docstring); validated on construction."""

    out: Path = Path(".")
    storage: str = "mcap"
    height_m: float = 1.75
    seed: int = 0
    calibration_prefix_s: float = 0.0
    heading_s: float = 3.0
    blend_s: float = 1.0
    reference_sensor: str = "pelvis"
    overwrite: bool = False
    progress: bool | None = None     # None: tqdm decides (off when stderr is not a terminal)
    imu_errors: ImuErrorModel = NO_ERRORS

    def __post_init__(self) -> None:
        if self.storage not in bag_io.STORAGES:
            raise ValueError(f"--storage must be one of {bag_io.STORAGES}, got {self.storage!r}")
        for name in ("calibration_prefix_s", "heading_s", "blend_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 600.0):
                raise ValueError(f"{name} must be in [0, 600] s, got {v}")
        if self.reference_sensor not in IMU_SITES:
            raise ValueError(f"--reference-sensor must be one of {IMU_SITES}, got {self.reference_sensor!r}")
        if not (math.isfinite(self.height_m) and 1.0 <= self.height_m <= 2.5):
            raise ValueError(f"--height must be in [1.0, 2.5] m, got {self.height_m}")


def random_calibration(seed: int) -> Calibration:
    """The "known calibration" of a run: R_MI = rot_z(uniform(-pi, pi)), R_SB uniform random (6 sensors)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    heading = rot.rot_z(rng.uniform(-np.pi, np.pi))
    r_sb = Rotation.random(len(IMU_SITES), random_state=rng).as_matrix()
    return Calibration(heading, r_sb)


def take_name(path: str | Path) -> str:
    """``07_10.bvh.gz`` -> ``07_10``."""
    name = Path(path).name
    for ext in (".gz", ".bvh", ".amc", ".pkl", ".npz"):
        if name.lower().endswith(ext):
            name = name[: -len(ext)]
    return name


# --- bag content -------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BagContent:
    """Everything one bag holds, as arrays on the frame grid (60 Hz, or ``--fps`` for ``imu`` recordings):
    ground truth ``motion`` (prefix included; None for a recording without ground truth: no ground-truth topic),
    calibrated IMU readings ``r_mb`` (N, 6, 3, 3) / ``a_m`` (N, 6, 3) and their REP 145 encoding ``r_is`` /
    ``f_s`` / ``omega_s``, the ``calibration``, ``stamps`` (N,) ns and the ``info`` dict (pip.take metadata)."""

    motion: MotionSequence | None
    r_mb: np.ndarray
    a_m: np.ndarray
    r_is: np.ndarray
    f_s: np.ndarray
    omega_s: np.ndarray
    calibration: Calibration
    stamps: np.ndarray
    info: dict = field(default_factory=dict)


def with_calibration_prefix(seq: MotionSequence, tpose_s: float, *, heading_s: float = 3.0,
                            blend_s: float = 1.0) -> tuple[MotionSequence, dict[str, int]]:
    """``seq`` with the standing T-pose (``heading_s + tpose_s``, facing world x) and the blend prepended (module
    docstring; :func:`pip_kinematics.core.data.synthesis.with_hold`).

    Returns the longer sequence and the phase boundaries as frame indices ``{"heading": 0, "tpose": h,
    "blend": h + t, "motion": h + t + b}``."""
    h = int(round(heading_s * seq.fps))
    t = int(round(tpose_s * seq.fps))
    b = int(round(blend_s * seq.fps))
    out = with_hold(seq, TPOSE_LOCAL, h + t, b, at="start")
    return out, {"heading": 0, "tpose": h, "blend": h + t, "motion": h + t + b}


def recording_bag_content(rec: CalibratedRecording, calibration: Calibration, opts: ConvertOptions, *,
                          source_format: str) -> BagContent:
    """Arrays of one bag of a calibrated recording without ground truth (``pip-convert imu FILE``): the readings
    (R_MB, a_M in our world) encoded with ``calibration`` (identity by default), stamps on the ``rec.fps`` grid,
    body rates from the orientation differences."""
    if opts.calibration_prefix_s > 0.0 or not opts.imu_errors.is_zero:
        raise ValueError(f"{rec.name}: a recording without ground truth takes no calibration prefix or IMU noise")
    r_is, f_s = encode_rep145(rec.orientation, rec.free_acceleration, calibration)
    stamps = bag_io.grid_stamps(rec.num_frames, fps=rec.fps)
    info: dict[str, Any] = {
        "name": rec.name, "source": rec.source, "format": source_format, "fps": float(rec.fps),
        "num_frames": rec.num_frames, "height_m": float(opts.height_m), "imu_sites": list(IMU_SITES),
        "imu_source": "measured", "ground_truth": False, "stamp0_ns": int(bag_io.STAMP0_NS),
        "motion_start_index": 0, "calibration_prefix": None, "imu_errors": None,
    }
    return BagContent(None, rec.orientation, rec.free_acceleration, r_is, f_s, bag_io.body_rates(r_is, rec.fps),
                      calibration, stamps, info)


def build_bag_content(take, calibration: Calibration, opts: ConvertOptions, *, source_format: str) -> BagContent:
    """Arrays of one bag from a :class:`MotionSequence` (synthetic IMUs), a ``dip.ImuTake`` (measured) or a
    :class:`CalibratedRecording` (measured, no ground truth: :func:`recording_bag_content`)."""
    from pip_kinematics.core.data.synthesis import synthesize_imu

    if isinstance(take, CalibratedRecording):
        return recording_bag_content(take, calibration, opts, source_format=source_format)

    measured = hasattr(take, "free_acceleration") and hasattr(take, "motion")
    seq: MotionSequence = take.motion if measured else take
    if abs(seq.fps - FPS) > 1e-6:
        raise ValueError(f"{seq.name}: expected a 60 Hz take, got {seq.fps} Hz")
    phases = None
    gt = seq
    if opts.calibration_prefix_s > 0.0:
        gt, phases = with_calibration_prefix(seq, opts.calibration_prefix_s, heading_s=opts.heading_s,
                                             blend_s=opts.blend_s)
    imu = synthesize_imu(gt)
    r_mb = imu.orientation.copy()
    a_m = imu.free_acceleration.copy()
    k0 = phases["motion"] if phases else 0
    if measured:
        r_mb[k0:] = take.orientation
        a_m[k0:] = take.free_acceleration
    errors_seed = None
    if not opts.imu_errors.is_zero:
        if measured:
            raise ValueError("--imu-noise adds errors to synthetic IMUs; this take's IMU data are measured")
        errors_seed = [int(opts.seed) % 2**32, *seq.name.encode()]  # per take, reproducible from --seed and the name
        r_mb, a_m = apply_imu_errors(r_mb, a_m, opts.imu_errors, fps=gt.fps, rng=np.random.default_rng(errors_seed))
    r_is, f_s = encode_rep145(r_mb, a_m, calibration)
    ref = IMU_SITES.index(opts.reference_sensor)
    if phases and phases["tpose"] > 0:
        # Reference sensor held aligned with the world (R_MS = I) and at rest: R_IS = R_MI^T R_MS = R_MI^T and
        # f_S = R_MS^T (a_M - g_vec) = (0, 0, +g).
        hs = slice(0, phases["tpose"])
        r_is[hs, ref] = calibration.heading.T
        f_s[hs, ref] = (0.0, 0.0, GRAVITY)
    omega = bag_io.body_rates(r_is, gt.fps)
    stamps = bag_io.grid_stamps(gt.num_frames)
    ns = lambda k: int(stamps[k]) if k < len(stamps) else int(bag_io.grid_stamps(k + 1)[-1])  # noqa: E731
    info: dict[str, Any] = {
        "name": seq.name, "source": str(seq.source), "format": source_format, "fps": FPS,
        "num_frames": int(gt.num_frames), "height_m": float(seq.skeleton.height_m), "seed": int(opts.seed),
        "imu_sites": list(IMU_SITES), "imu_source": "measured" if measured else "synthetic",
        "stamp0_ns": int(bag_io.STAMP0_NS), "motion_start_index": int(k0), "calibration_prefix": None,
        "imu_errors": None if errors_seed is None else {"model": opts.imu_errors.to_dict(), "seed": int(opts.seed)},
    }
    if phases:
        info["calibration_prefix"] = {
            "reference_sensor": opts.reference_sensor,
            "reference_alignment_xyzw": [0.0, 0.0, 0.0, 1.0],
            "heading": [ns(phases["heading"]), ns(phases["tpose"])],
            "tpose": [ns(phases["tpose"]), ns(phases["blend"])],
            "blend": [ns(phases["blend"]), ns(phases["motion"])],
            "motion_start": ns(phases["motion"]),
        }
    return BagContent(gt, r_mb, a_m, r_is, f_s, omega, calibration, stamps, info)


def _progress(iterable, *, total: int, desc: str, enabled: bool | None, leave: bool = False):
    if enabled is False:
        return iterable
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a project dependency
        return iterable
    disable = None if enabled is None else not enabled   # None: tqdm turns itself off when not on a terminal
    return tqdm(iterable, total=total, desc=desc, unit="frame", leave=leave, disable=disable, file=sys.stderr)


def write_bag(content: BagContent, path: Path, *, storage: str = "mcap", overwrite: bool = False,
              progress: bool | None = None) -> Path:
    """Write ``content`` as one bag at ``path`` (atomic, :class:`bag_io.BagWriter`); no ``/pip/ground_truth``
    topic when ``content.motion`` is None."""
    seq = content.motion
    positions = seq.positions if seq is not None else None
    topics = [bag_io.imu_topic(s) for s in IMU_SITES]
    n = len(content.stamps)
    with bag_io.BagWriter(path, storage=storage, overwrite=overwrite) as w:
        w.set_calibration(content.calibration)
        w.set_metadata("take", content.info)
        frames = _progress(range(n), total=n, desc=content.info.get("name", path.name), enabled=progress)
        for k in frames:
            st = int(content.stamps[k])
            for i, site in enumerate(IMU_SITES):
                w.write(topics[i], bag_io.IMU_TYPE, st,
                        bag_io.imu_message(st, site, content.r_is[k, i], content.f_s[k, i], content.omega_s[k, i]))
            if seq is not None:
                w.write(bag_io.GROUND_TRUTH_TOPIC, bag_io.BODY_POSE_TYPE, st,
                        bag_io.body_pose_message(st, seq.local_rot[k], seq.root_translation[k], positions[k]))
    return path


def convert_take(take, opts: ConvertOptions, *, source_format: str, calibration: Calibration | None = None) -> Path:
    """Build and write the bag of one take into ``opts.out / <take name>``; returns the bag path."""
    cal = calibration or random_calibration(opts.seed)
    content = build_bag_content(take, cal, opts, source_format=source_format)
    return write_bag(content, opts.out / content.info["name"], storage=opts.storage, overwrite=opts.overwrite,
                     progress=opts.progress)


# --- pip-convert imu: real recordings (no ground truth) ------------------------------------------------

IMU_FORMAT_CALIBRATED = "imu-calibrated"
IMU_FORMAT_RAW = "imu-raw"
TIME_OFFSETS = ("first", "none")
MISSING_GYRO = ("estimate", "unknown")


def write_streams(streams: list[RawStream], path: Path, info: dict, *, calibration: Calibration | None = None,
                  storage: str = "mcap", overwrite: bool = False, progress: bool | None = None) -> Path:
    """Write six sensors' REP 145 streams (:class:`RawStream`, IMU_SITES order), each at its OWN stamps, in stamp
    order (ties in site order), atomically; no ground truth; ``calibration`` stored as the known one if given."""
    stamps = np.concatenate([s.stamps for s in streams])
    sensor = np.concatenate([np.full(s.num_samples, i) for i, s in enumerate(streams)])
    index = np.concatenate([np.arange(s.num_samples) for s in streams])
    order = np.lexsort((sensor, stamps))
    with bag_io.BagWriter(path, storage=storage, overwrite=overwrite) as w:
        if calibration is not None:
            w.set_calibration(calibration)
        w.set_metadata("take", info)
        for j in _progress(order, total=len(order), desc=info.get("name", path.name), enabled=progress):
            s, k, st = streams[sensor[j]], index[j], int(stamps[j])
            w.write(bag_io.imu_topic(s.site), bag_io.IMU_TYPE, st,
                    bag_io.imu_message(st, s.site, s.r_is[k], s.f_s[k], s.omega_s[k], rates_known=s.rates_known))
    return path


def sensor_files(pairs: list[str] | None) -> dict[str, str]:
    """``--sensor SITE=FILE`` values -> {site: file} in IMU_SITES order; ValueError for an unknown, repeated or
    missing site (all six are needed: PIP uses every sensor)."""
    files: dict[str, str] = {}
    for pair in pairs or []:
        site, sep, path = pair.partition("=")
        if not sep or not path:
            raise ValueError(f"--sensor {pair!r}: expected SITE=FILE")
        if site not in IMU_SITES:
            raise ValueError(f"--sensor {pair!r}: unknown site {site!r} (sites: {', '.join(IMU_SITES)})")
        if site in files:
            raise ValueError(f"--sensor {site} given twice")
        files[site] = path
    missing = [s for s in IMU_SITES if s not in files]
    if missing:
        raise ValueError(f"missing --sensor for {', '.join(missing)} (all six sites are needed)")
    return {s: files[s] for s in IMU_SITES}


def _window_s(text: str | None, option: str) -> tuple[float, float] | None:
    """``T0:T1`` (s, 0 <= T0 < T1) or None."""
    if text is None:
        return None
    try:
        t0, t1 = (float(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"{option} {text!r}: expected T0:T1 in seconds") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1):
        raise ValueError(f"{option} {text!r}: need 0 <= T0 < T1")
    return t0, t1


def calibration_windows(args, t0_ns: int, end_ns: int) -> dict | None:
    """``pip.take.calibration_prefix`` from ``--heading-window`` / ``--tpose-window`` (s after the first sample
    at ``t0_ns``; HEADING before TPOSE, inside the recording ending at ``end_ns``), or None without them."""
    heading = _window_s(args.heading_window, "--heading-window")
    tpose = _window_s(args.tpose_window, "--tpose-window")
    if heading is None and tpose is None:
        return None
    if heading is None or tpose is None:
        raise ValueError("--heading-window and --tpose-window go together (HEADING, then TPOSE)")
    if heading[1] > tpose[0]:
        raise ValueError("--heading-window must end before --tpose-window starts")
    ns = lambda s: t0_ns + int(round(s * 1e9))  # noqa: E731
    if ns(tpose[1]) > end_ns:
        raise ValueError(f"--tpose-window ends at {tpose[1]} s, after the recording ({(end_ns - t0_ns) / 1e9:.3f} s)")
    h, t = [ns(heading[0]), ns(heading[1])], [ns(tpose[0]), ns(tpose[1])]
    return {"reference_sensor": args.reference_sensor, "reference_alignment_xyzw": [0.0, 0.0, 0.0, 1.0],
            "heading": h, "tpose": t, "blend": [t[1], t[1]], "motion_start": t[1]}


def _shift_stamps(streams: list[RawStream], mode: str) -> tuple[list[RawStream], int]:
    """``first``: one offset for all six so the earliest sample is at ``bag_io.STAMP0_NS`` (relative timing kept);
    ``none``: as recorded (stamps must be > 0). Returns the streams and the offset (ns)."""
    offset = bag_io.STAMP0_NS - min(int(s.stamps[0]) for s in streams) if mode == "first" else 0
    for s in streams:
        if int(s.stamps[0]) + offset <= 0:
            raise MotionFileError(s.source, None, "time <= 0 with --time-offset none (ROS stamps must be positive)",
                                  field="time")
    return [dataclasses.replace(s, stamps=s.stamps + offset) for s in streams], offset


def _check_overlap(streams: list[RawStream]) -> None:
    """The six streams must share a time span (the ingest needs all six sensors at once)."""
    late = max(streams, key=lambda s: int(s.stamps[0]))
    early = min(streams, key=lambda s: int(s.stamps[-1]))
    if int(late.stamps[0]) >= int(early.stamps[-1]):
        raise MotionFileError(late.source, None, f"starts {(late.stamps[0] - early.stamps[-1]) / 1e9:.3f} s after "
                                                 f"the {early.site} log ({early.source}) ends: the six logs must "
                                                 "overlap in time")


def _rate_hz(stamps: np.ndarray) -> float | None:
    return round(1e9 / float(np.median(np.diff(stamps))), 3) if len(stamps) > 1 else None


def read_raw_streams(files: dict[str, str], conv: RawConventions, *, estimate_rates: bool, gravity_check: bool,
                     label: list[str]) -> list[RawStream]:
    """The six logs as REP 145 streams (IMU_SITES order); at most ``MAX_SAMPLES`` samples in all."""
    from pip_kinematics.core.data import imu_recording as rec

    streams, budget = [], rec.MAX_SAMPLES
    for site, path in files.items():
        label[0] = path
        table = rec.read_raw_table(path, max_rows=budget)
        budget -= len(table.time)
        streams.append(rec.raw_to_rep145(table, conv, site, estimate_rates=estimate_rates,
                                         gravity_check=gravity_check))
    return streams


def _load_calibration(path: str | None, label: list[str]) -> Calibration | None:
    from pip_kinematics.core.imu.calibration_store import load_calibration_file

    if path is None:
        return None
    label[0] = path
    return load_calibration_file(path).calibration


def convert_raw(args, label: list[str]) -> Path:
    """``pip-convert imu --sensor ...``: one bag of the six raw logs (module docstring)."""
    conv = RawConventions(quat_order=args.quat_order, world=args.world, body=args.body, acc_unit=args.acc_unit,
                          acc_kind=args.acc_kind, gyro_unit=args.gyro_unit, time_unit=args.time_unit)
    files = sensor_files(args.sensor)
    calibration = _load_calibration(args.calibration, label)
    streams = read_raw_streams(files, conv, estimate_rates=args.missing_gyro == "estimate",
                               gravity_check=not args.no_gravity_check, label=label)
    label[0] = "--sensor"
    streams, offset = _shift_stamps(streams, args.time_offset)
    _check_overlap(streams)
    t0 = min(int(s.stamps[0]) for s in streams)
    prefix = calibration_windows(args, t0, max(int(s.stamps[-1]) for s in streams))
    pelvis = streams[IMU_SITES.index("pelvis")]
    name = args.name or Path(files["pelvis"]).resolve().parent.name or "imu_recording"
    info: dict[str, Any] = {
        "name": name, "source": files["pelvis"], "sources": files, "format": IMU_FORMAT_RAW,
        "fps": _rate_hz(pelvis.stamps), "num_frames": pelvis.num_samples, "height_m": float(args.height),
        "imu_sites": list(IMU_SITES), "imu_source": "measured", "ground_truth": False, "stamp0_ns": t0,
        "time_offset_ns": offset, "motion_start_index": 0, "calibration_prefix": prefix, "imu_errors": None,
        "conventions": dataclasses.asdict(conv),
        "angular_velocity": {s.site: "gyro" if s.gyro_measured else ("orientation differences" if s.rates_known
                                                                     else "unknown") for s in streams},
    }
    if info["fps"] is None:
        del info["fps"]
    return write_streams(streams, Path(args.out) / name, info, calibration=calibration, storage=args.storage,
                         overwrite=args.overwrite, progress=False if args.quiet else None)


def convert_calibrated(args, label: list[str]) -> list[Path]:
    """``pip-convert imu FILE...``: one bag per take of each calibrated recording, identity known calibration."""
    from pip_kinematics.core.data.imu_recording import load_calibrated

    opts = ConvertOptions(out=args.out, storage=args.storage, height_m=args.height, overwrite=args.overwrite,
                          progress=False if args.quiet else None)
    written = []
    for path in args.files:
        label[0] = path
        for rec in load_calibrated(path, fps=args.fps, ori_key=args.ori_key, acc_key=args.acc_key,
                                   gravity_check=not args.no_gravity_check):
            content = recording_bag_content(rec, Calibration(), opts, source_format=IMU_FORMAT_CALIBRATED)
            written.append(write_bag(content, opts.out / rec.name, storage=opts.storage, overwrite=opts.overwrite,
                                     progress=opts.progress))
    return written


def _imu_work(args):
    """The work of ``pip-convert imu`` for :func:`_guarded`: calibrated files or raw ``--sensor`` logs."""
    def work(label: list[str]) -> list[Path]:
        if bool(args.files) == bool(args.sensor):
            raise ValueError("give calibrated recordings (FILE.npz / FILE.pt) or six --sensor SITE=FILE logs"
                             + (", not both" if args.files else ""))
        if args.files:
            for option in ("calibration", "heading_window", "tpose_window", "name"):
                if getattr(args, option) is not None:
                    raise ValueError(f"--{option.replace('_', '-')} applies to --sensor logs only")
            return convert_calibrated(args, label)
        return [convert_raw(args, label)]
    return work


# --- loaders per subcommand ----------------------------------------------------------------------------

def _load_motion(path: str, **kw) -> MotionSequence:
    from pip_kinematics.core.data import load_motion

    return load_motion(path, **kw)


def _takes(args, opts: ConvertOptions) -> Iterator[tuple[str, Callable[[], Any]]]:
    """(input label, loader) per take: loading is deferred so errors name the right file."""
    h = opts.height_m
    if args.format == "bvh":
        for f in args.files:
            yield f, lambda f=f: _load_motion(f, height_m=h)
    elif args.format == "amc":
        for f in args.files:
            yield f, lambda f=f: _load_motion(f, asf=args.asf, height_m=h)
    elif args.format == "dip":
        from pip_kinematics.core.data.dip import load_dip

        for f in args.files:
            yield f, lambda f=f: load_dip(f, height_m=h)
    elif args.format == "totalcapture":
        from pip_kinematics.core.data import totalcapture as tc

        pairs = tc.pair_takes(args.pickles, args.gt)
        for pair in pairs:
            if not pair.names_match:
                print(f"{PROG}: warning: {pair.pickle} lined up with {pair.gt_file.parent} (names differ)",
                      file=sys.stderr)
            yield str(pair.pickle), lambda pair=pair: tc.load_totalcapture_take(pair.pickle, pair.gt_file, height_m=h)
    elif args.format == "amass":
        from pip_kinematics.core.data.amass import load_amass
        from pip_kinematics.core.data.smpl import load_smpl_model

        model = load_smpl_model(args.smpl)
        for f in args.files:
            yield f, lambda f=f: load_amass(f, model, height_m=h)
    else:  # pragma: no cover - argparse restricts the choices
        raise ValueError(args.format)


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--out", required=True, type=Path, help="output folder (one bag directory per take)")
    common.add_argument("--storage", choices=bag_io.STORAGES, default="mcap", help="bag storage (default mcap)")
    common.add_argument("--height", type=float, default=1.75, help="subject height of our skeleton, m (1.75)")
    common.add_argument("--seed", type=int, default=0, help="seed of the known calibration (R_MI, R_SB) (0)")
    common.add_argument("--calibration-prefix", type=float, default=0.0, metavar="S",
                        help="prepend a heading phase and S seconds of T-pose blended into the take (0 = none)")
    common.add_argument("--heading-seconds", type=float, default=3.0, help="heading phase length, s (3)")
    common.add_argument("--blend-seconds", type=float, default=1.0, help="T-pose -> first frame blend, s (1)")
    common.add_argument("--reference-sensor", default="pelvis", choices=IMU_SITES,
                        help="sensor held aligned with the world in the heading phase (pelvis)")
    common.add_argument("--imu-noise", default="none", metavar="none|realistic|FILE",
                        help="sensor errors added to synthetic IMUs: none, realistic (docs/imu_errors.md) or a "
                        "JSON file of the model's fields; drawn per take from --seed and the take name (none)")
    common.add_argument("--overwrite", action="store_true", help="replace existing bags")
    common.add_argument("--quiet", action="store_true", help="no progress bars or summary")
    common.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")

    p = argparse.ArgumentParser(prog=PROG, description="Convert motion datasets to ROS 2 bags (REP 145 IMUs + "
                                "ground truth).", epilog="See the pip_bringup_scripts.convert docstring.")
    sub = p.add_subparsers(dest="format", required=True, metavar="FORMAT")
    s = sub.add_parser("bvh", parents=[common], help="BVH files (.bvh, .bvh.gz)")
    s.add_argument("files", nargs="+")
    s = sub.add_parser("amc", parents=[common], help="ASF/AMC takes (.amc, .amc.gz) of one skeleton")
    s.add_argument("--asf", required=True, help="the ASF skeleton file")
    s.add_argument("files", nargs="+")
    s = sub.add_parser("dip", parents=[common], help="DIP-IMU raw pickles")
    s.add_argument("files", nargs="+")
    s = sub.add_parser("totalcapture", parents=[common], help="TotalCapture (DIP pickles + official gt)")
    s.add_argument("--pickles", required=True, help="folder of the DIP-fitted TotalCapture pickles")
    s.add_argument("--gt", required=True, help="folder with S1..S5/<motion>/gt_skel_gbl_pos.txt")
    s = sub.add_parser("amass", parents=[common], help="AMASS .npz takes")
    s.add_argument("--smpl", required=True, help="SMPL model file (.npz, or the original .pkl)")
    s.add_argument("files", nargs="+")
    _imu_parser(sub)
    return p


IMU_DESCRIPTION = """Real six-IMU recordings -> one REP 145 bag each, WITHOUT ground truth (no /pip/ground_truth).

  pip-convert imu REC.npz|REC.pt... --out DIR [--fps 60] [--ori-key ori] [--acc-key acc]
      calibrated readings as the original PIP / TransPose use them: ori (N, 6, 3, 3) bone orientations and acc
      (N, 6, 3) world free accelerations (m/s^2, gravity removed), y-up SMPL world, our sensor order. Known
      calibration = identity (R_MI = I, R_SB = I): pip-pipeline --bag B --calibration known, pip-process B.
  pip-convert imu --sensor left_forearm=LF.csv ... --sensor pelvis=P.csv --out DIR [conventions]
      one raw log per sensor (all six sites), CSV columns time,q1..q4,ax,ay,az[,gx,gy,gz] or NPZ arrays
      time/quat/acc[/gyro]; each sensor keeps its own stamps. No known calibration (give --calibration FILE, or
      --heading-window/--tpose-window for the HEADING / TPOSE parts of the recording, or calibrate when
      replaying). NED world / FRD body / g with gravity (README "Wiring real IMUs"):
      --world ned --body frd --quat-order wxyz --acc-unit g --acc-kind specific

Details: the pip_bringup_scripts.convert and pip_kinematics.core.data.imu_recording docstrings."""


def _imu_parser(sub) -> None:
    """The ``imu`` subcommand (its own options: nothing is synthesised, so no --seed / --imu-noise / prefix)."""
    s = sub.add_parser("imu", help="real IMU recordings: calibrated .npz/.pt (PIP/TransPose) or six raw logs",
                       description=IMU_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("files", nargs="*", metavar="REC", help="calibrated recordings (.npz, .pt)")
    s.add_argument("--out", required=True, type=Path, help="output folder (one bag directory per take)")
    s.add_argument("--storage", choices=bag_io.STORAGES, default="mcap", help="bag storage (default mcap)")
    s.add_argument("--height", type=float, default=1.75, help="subject height (pip.take height_m), m (1.75)")
    s.add_argument("--no-gravity-check", action="store_true",
                   help="accept a recording whose mean vertical specific force is not about +1 g (or, calibrated, "
                        "whose mean vertical free acceleration is not about 0)")
    s.add_argument("--overwrite", action="store_true", help="replace existing bags")
    s.add_argument("--quiet", action="store_true", help="no progress bars or summary")
    s.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    c = s.add_argument_group("calibrated recordings (REC.npz / REC.pt)")
    c.add_argument("--fps", type=float, default=60.0, help="frame rate of the recordings, Hz (60)")
    c.add_argument("--ori-key", default="ori", help="name of the orientation array / dict key (ori)")
    c.add_argument("--acc-key", default="acc", help="name of the acceleration array / dict key (acc)")
    r = s.add_argument_group("raw per-sensor logs (--sensor SITE=FILE for each of the six sites)")
    r.add_argument("--sensor", action="append", metavar="SITE=FILE",
                   help=f"one log per site ({', '.join(IMU_SITES)}): .csv/.txt or .npz")
    r.add_argument("--name", help="take (bag) name (default: the folder of the pelvis log)")
    r.add_argument("--quat-order", choices=QUAT_ORDERS, default="wxyz", help="quaternion component order (wxyz)")
    r.add_argument("--world", choices=list(WORLD_FRAMES), default="enu",
                   help="world frame of the orientations: enu, nwu (z up), ned, yup (x left, y up, z fwd) (enu)")
    r.add_argument("--body", choices=list(BODY_FRAMES), default="flu",
                   help="sensor body axes: flu (fwd-left-up), frd (fwd-right-down), rfu (right-fwd-up) (flu)")
    r.add_argument("--acc-unit", choices=list(ACC_UNITS), default="m/s2", help="acceleration unit, g = 9.80665 "
                   "m/s^2 (m/s2)")
    r.add_argument("--acc-kind", choices=ACC_KINDS, default="specific",
                   help="specific: accelerometer reading, gravity included (+1 g up at rest); specific-negated: "
                        "the opposite sign; free-world / free-sensor: gravity removed, world / body axes (specific)")
    r.add_argument("--gyro-unit", choices=list(GYRO_UNITS), default="rad/s", help="gyro unit, body axes (rad/s)")
    r.add_argument("--time-unit", choices=list(TIME_UNITS), default="s", help="unit of the time column (s)")
    r.add_argument("--time-offset", choices=TIME_OFFSETS, default="first",
                   help="first: shift all six by one offset so the earliest sample is at 1 s; none: keep (first)")
    r.add_argument("--missing-gyro", choices=MISSING_GYRO, default="estimate",
                   help="without gyro columns: estimate the rates from orientation differences, or write zeros "
                        "marked unknown (angular_velocity_covariance[0] = -1) (estimate)")
    r.add_argument("--calibration", metavar="FILE", help="calibration YAML (pip_calibration/1, the imu_ingest "
                   "calibration_file, or a bag's pip_calibration.yaml) stored as the bag's known calibration")
    r.add_argument("--heading-window", metavar="T0:T1",
                   help="seconds after the first sample where the reference sensor is held aligned with the world "
                        "(x forward, z up): the HEADING step of pip-process --calibration prefix")
    r.add_argument("--tpose-window", metavar="T0:T1", help="seconds after the first sample of the T-pose (TPOSE)")
    r.add_argument("--reference-sensor", default="pelvis", choices=IMU_SITES,
                   help="sensor held aligned in the heading window (pelvis)")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _err(msg) -> None:
    print(f"{PROG}: error: {_one_line(msg)}", file=sys.stderr)


def _guarded(args, work: Callable[[list[str]], Any]) -> Any:
    """``work(label)`` (``label[0]``: the input being read, for error lines), or the exit status 2 / 130 after
    printing one error line."""
    label = ["<input>"]
    try:
        return work(label)
    except (MotionFileError, bag_io.BagError) as exc:
        _err(exc)
    except (ValueError, OSError) as exc:
        _err(f"{label[0]}: {exc}")
    except KeyboardInterrupt:
        _err("interrupted (the bag being written was removed)")
        return 130
    except MemoryError:   # the readers bound what they allocate; this is the last line of defence
        _err(f"{label[0]}: out of memory while reading (input too large for this machine)")
    except Exception as exc:  # noqa: BLE001 - one line for users; --debug shows the traceback
        if args.debug:
            raise
        _err(f"{label[0]}: internal error: {type(exc).__name__}: {exc} (rerun with --debug for a traceback)")
    return 2


def _dataset_work(args, opts: ConvertOptions, skipped: list[str]):
    """The work of the dataset subcommands for :func:`_guarded`: every take converted (discarded ones skipped)."""
    from pip_kinematics.core.data.dip import DiscardedSequence

    def work(label: list[str]) -> list[Path]:
        calibration = random_calibration(opts.seed)
        written = []
        for label[0], load in _takes(args, opts):
            try:
                take = load()
            except DiscardedSequence as exc:
                print(f"{PROG}: warning: {_one_line(exc)}; skipped", file=sys.stderr)
                skipped.append(label[0])
                continue
            written.append(convert_take(take, opts, source_format=args.format, calibration=calibration))
        return written
    return work


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 error)."""
    args = _parser().parse_args(argv)
    skipped: list[str] = []
    t0 = time.perf_counter()
    if args.format == "imu":
        work = _imu_work(args)
    else:
        try:
            opts = ConvertOptions(out=args.out, storage=args.storage, height_m=args.height, seed=args.seed,
                                  calibration_prefix_s=args.calibration_prefix, heading_s=args.heading_seconds,
                                  blend_s=args.blend_seconds, reference_sensor=args.reference_sensor,
                                  overwrite=args.overwrite, progress=False if args.quiet else None,
                                  imu_errors=error_model(args.imu_noise))
        except ValueError as exc:
            _err(exc)
            return 2
        work = _dataset_work(args, opts, skipped)
    written = _guarded(args, work)
    if isinstance(written, int):
        return written
    if not args.quiet:
        print(f"{PROG}: wrote {len(written)} bag(s) to {args.out}"
              + (f", skipped {len(skipped)}" if skipped else "") + f" in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
