"""``pip-convert``: motion datasets -> ROS 2 bags with REP 145 IMU topics and the ground truth.

Usage::

    pip-convert bvh FILE.bvh[.gz]... --out DIR
    pip-convert amc --asf F.asf FILE.amc[.gz]... --out DIR
    pip-convert dip FILE.pkl... --out DIR
    pip-convert totalcapture --pickles DIR --gt DIR --out DIR
    pip-convert amass FILE.npz... --smpl MODEL(.npz|.pkl) --out DIR
    common options: --storage mcap|sqlite3  --height M  --seed N  --calibration-prefix S  --heading-seconds S
                    --blend-seconds S  --reference-sensor SITE  --imu-noise none|realistic|FILE  --overwrite
                    --quiet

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

Errors: a malformed input prints ONE line ``pip-convert: error: FILE:LINE: problem`` (or ``FILE:FIELD:`` /
``FILE:``) on stderr and exits with status 2; the bag being written is removed (bags of earlier takes, complete,
stay). Takes that a dataset rule discards (DIP NaN left, AMASS <= 12 frames) are skipped with a warning. Hostile
input is such an error too, in bounded memory: a FIFO, device or directory, a file or gzip stream beyond the
readers' size limits, absurd values (positions beyond 10 km, frame times outside [1/2000, 1] s, a take more than
half NaN; the limits are documented in ``pip_kinematics.core.data.source`` and the readers).
"""
from __future__ import annotations

import argparse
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
from pip_kinematics.core.data.synthesis import TPOSE_LOCAL, with_hold
from pip_kinematics.core.imu.ingest import GRAVITY, Calibration, encode_rep145
from pip_kinematics.core.body.skeleton import IMU_SITES

from . import bag_io

__all__ = ["ConvertOptions", "BagContent", "random_calibration", "take_name", "with_calibration_prefix",
           "build_bag_content", "write_bag", "convert_take", "main"]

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
    """Everything one bag holds, as arrays on the 60 Hz grid: ground truth ``motion`` (prefix included),
    calibrated IMU readings ``r_mb`` (N, 6, 3, 3) / ``a_m`` (N, 6, 3) and their REP 145 encoding ``r_is`` /
    ``f_s`` / ``omega_s``, the ``calibration``, ``stamps`` (N,) ns and the ``info`` dict (pip.take metadata)."""

    motion: MotionSequence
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


def build_bag_content(take, calibration: Calibration, opts: ConvertOptions, *, source_format: str) -> BagContent:
    """Arrays of one bag from a :class:`MotionSequence` (synthetic IMUs) or a ``dip.ImuTake`` (measured)."""
    from pip_kinematics.core.data.synthesis import synthesize_imu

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
    """Write ``content`` as one bag at ``path`` (atomic, :class:`bag_io.BagWriter`)."""
    seq = content.motion
    positions = seq.positions
    topics = [bag_io.imu_topic(s) for s in IMU_SITES]
    with bag_io.BagWriter(path, storage=storage, overwrite=overwrite) as w:
        w.set_calibration(content.calibration)
        w.set_metadata("take", content.info)
        frames = _progress(range(seq.num_frames), total=seq.num_frames, desc=seq.name, enabled=progress)
        for k in frames:
            st = int(content.stamps[k])
            for i, site in enumerate(IMU_SITES):
                w.write(topics[i], bag_io.IMU_TYPE, st,
                        bag_io.imu_message(st, site, content.r_is[k, i], content.f_s[k, i], content.omega_s[k, i]))
            w.write(bag_io.GROUND_TRUTH_TOPIC, bag_io.BODY_POSE_TYPE, st,
                    bag_io.body_pose_message(st, seq.local_rot[k], seq.root_translation[k], positions[k]))
    return path


def convert_take(take, opts: ConvertOptions, *, source_format: str, calibration: Calibration | None = None) -> Path:
    """Build and write the bag of one take into ``opts.out / <take name>``; returns the bag path."""
    cal = calibration or random_calibration(opts.seed)
    content = build_bag_content(take, cal, opts, source_format=source_format)
    return write_bag(content, opts.out / content.info["name"], storage=opts.storage, overwrite=opts.overwrite,
                     progress=opts.progress)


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
    return p


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 error)."""
    from pip_kinematics.core.data.dip import DiscardedSequence

    args = _parser().parse_args(argv)
    err = lambda msg: print(f"{PROG}: error: {_one_line(msg)}", file=sys.stderr)  # noqa: E731
    try:
        opts = ConvertOptions(out=args.out, storage=args.storage, height_m=args.height, seed=args.seed,
                              calibration_prefix_s=args.calibration_prefix, heading_s=args.heading_seconds,
                              blend_s=args.blend_seconds, reference_sensor=args.reference_sensor,
                              overwrite=args.overwrite, progress=False if args.quiet else None,
                              imu_errors=error_model(args.imu_noise))
    except ValueError as exc:
        err(exc)
        return 2
    calibration = random_calibration(opts.seed)
    written, skipped = [], []
    t0 = time.perf_counter()
    label = "<input>"
    try:
        for label, load in _takes(args, opts):
            try:
                take = load()
            except DiscardedSequence as exc:
                print(f"{PROG}: warning: {_one_line(exc)}; skipped", file=sys.stderr)
                skipped.append(label)
                continue
            written.append(convert_take(take, opts, source_format=args.format, calibration=calibration))
    except MotionFileError as exc:
        err(exc)
        return 2
    except bag_io.BagError as exc:
        err(exc)
        return 2
    except (ValueError, OSError) as exc:
        err(f"{label}: {exc}")
        return 2
    except KeyboardInterrupt:
        err("interrupted (the bag being written was removed)")
        return 130
    except MemoryError:   # the readers bound what they allocate; this is the last line of defence
        err(f"{label}: out of memory while reading (input too large for this machine)")
        return 2
    except Exception as exc:  # noqa: BLE001 - one line for users; --debug shows the traceback
        if args.debug:
            raise
        err(f"{label}: internal error: {type(exc).__name__}: {exc} (rerun with --debug for a traceback)")
        return 2
    if not args.quiet:
        print(f"{PROG}: wrote {len(written)} bag(s) to {opts.out}"
              + (f", skipped {len(skipped)}" if skipped else "") + f" in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
