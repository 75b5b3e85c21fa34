"""The kinematics stage: ``pip_msgs/ImuFrame`` bytes in, ``BodyKinematics`` + ``BodyPose`` bytes out, with its
state (the networks' LSTM state, the integrated root translation, the stream's last stamp). No ROS: the
``kinematics`` node and ``pip-process`` run this same object (docs/runtime.md).

Per frame, in order of the stream (the node's behaviour, see ``pip_kinematics.ros.kinematics_node``):

- bytes that are no ImuFrame: ``drop:malformed``; a frame with the wrong sensors, non-finite or non-unit values:
  ``drop:invalid``;
- ``calibrated`` false: ``drop:uncalibrated`` by default (no pose before calibration; the node's diagnostics say
  "waiting for calibration"), processed anyway with ``process_uncalibrated`` (counted ``uncalibrated``); the
  first calibrated frame after uncalibrated ones resets the estimator to the T-pose seed (``reset:calibrated``);
- a frame with the previous frame's stamp: ``drop:duplicate``; a gap longer than ``reseed_after_gap_s`` or a stamp
  going backwards re-seeds the networks from their last estimate (``reseed:gap``, ``reseed:stamp_backwards``).
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.body.root_translation import DT, FootFusion, RootIntegrator
from pip_kinematics.core.body.skeleton import FOOT_JOINTS, IMU_SITES, JOINT_NAMES, Skeleton, forward_kinematics
from pip_kinematics.runtime import cdr
from pip_kinematics.runtime.messages import ImuFrameArrays
from pip_kinematics.runtime.params import ConfigError, ParamSpec
from pip_kinematics.runtime.report import Reporter

__all__ = ["BACKEND_CHOICES", "DT", "PARAMETERS", "KinematicsResult", "KinematicsStage", "load_estimator",
           "default_root_translation", "imu_frame_arrays", "kinematics_cdr"]

BACKEND_CHOICES = ("script", "eager", "module", "int8")
"""``pip_kinematics.core.nets.estimator.BACKENDS`` (a test holds them equal), written here so that importing this
module does not import torch: ``--help`` stays fast and the node creates its endpoints before the torch import."""


def _check_translation(v) -> str | None:
    return None if len(list(v)) == 3 else "initial_root_translation must have 3 values (NaN = default)"


PARAMETERS = (
    ParamSpec("weights", "", "kinematics weights file (.pt, weights_only loadable); empty: the shipped weights",
              read_only=True),
    ParamSpec("device", "cpu", "torch device: cpu, or cuda (falls back to cpu with a warning when unavailable)",
              choices=("cpu", "cuda"), read_only=True),
    ParamSpec("threads", 1, "torch intra-op threads (process-wide)", min=1, max=256, read_only=True),
    ParamSpec("backend", "int8", "inference kernel: int8 (the C kernel with int8 LSTM matrices, the default), "
              "script (fused TorchScript kernel in fp32), eager, module (reference nn.LSTM); speeds and "
              "differences in the README", choices=BACKEND_CHOICES, read_only=True),
    ParamSpec("height_m", 1.75, "subject height, m: skeleton of the T-pose seed and of kinematics_pose",
              min=1.0, max=2.5, read_only=True),
    ParamSpec("reseed_after_gap_s", 0.5, "a stamp gap longer than this re-seeds the networks from the last "
              "estimated pose, s", min=0.001, max=3600.0, read_only=True),
    ParamSpec("initial_root_translation", [math.nan, math.nan, math.nan],
              "start of the integrated root translation (x, y, z), m, world; NaN: x = y = 0, z = T-pose pelvis "
              "height", read_only=True, check=_check_translation),
    ParamSpec("foot_fusion", True, "correct the networks' root velocity towards the one that keeps the supporting "
              "foot still, where the contact probabilities say so (docs/kinematics.md#root-translation); it moves "
              "the root translation and every BodyKinematics joint velocity; false: the networks' velocity alone",
              read_only=True),
    ParamSpec("foot_fusion_low", 0.5, "largest contact probability at which the feet start to count", min=0.0,
              max=1.0, read_only=True),
    ParamSpec("foot_fusion_high", 0.9, "largest contact probability from which the feet alone set the correction",
              min=0.0, max=1.0, read_only=True),
    ParamSpec("foot_fusion_time_constant", 0.1, "time constant of the feet's velocity correction (low-pass), s",
              min=0.0, max=10.0, read_only=True),
    ParamSpec("process_uncalibrated", False, "process ImuFrames with calibrated=false (warns; their poses are "
              "computed from raw sensor orientations) instead of dropping them (the default: no pose reaches a "
              "robot before calibration, and the physics starts at the first calibrated frame); the first "
              "calibrated frame resets the estimator", read_only=True),
    ParamSpec("warmup_frames", 10, "dummy frames run through the kernel before ready", min=0, max=10000,
              read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics messages, s", min=0.05, max=60.0,
              read_only=True),
)


def load_estimator(weights: str | os.PathLike | None, *, device: str = "cpu", threads: int | None = 1,
                   backend: str = "int8", height_m: float = 1.75, reseed_after_gap_s: float = 0.5):
    """A :class:`~pip_kinematics.core.nets.estimator.KinematicsEstimator`, or :class:`ConfigError` with one clear
    sentence (missing, unreadable or malformed file, wrong shapes). ``device="cuda"`` without CUDA falls back to
    CPU (the caller warns: compare ``estimator.device``)."""
    import torch

    from pip_kinematics.core.nets.estimator import KinematicsEstimator, resolve_weights_path

    try:
        path = resolve_weights_path(weights)
    except FileNotFoundError as exc:
        raise ConfigError(str(exc)) from None
    if not path.is_file():
        raise ConfigError(f"weights file not found: {path}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        device = "cpu"
    try:
        return KinematicsEstimator(path, device=device, threads=threads, backend=backend,
                                   skeleton=Skeleton(height_m), reseed_after_gap_s=reseed_after_gap_s)
    except FileNotFoundError:
        raise ConfigError(f"weights file not found: {path}") from None
    except (ValueError, TypeError, KeyError, RuntimeError, OSError) as exc:  # WeightsFileError is a ValueError
        raise ConfigError(f"cannot load kinematics weights {path}: {exc}") from None


def default_root_translation(skeleton: Skeleton, value=None) -> np.ndarray:
    """``value`` (3,) with NaN components replaced by the T-pose default (0, 0, pelvis height), m."""
    base = np.array([0.0, 0.0, skeleton.pelvis_height])
    if value is None:
        return base
    v = np.asarray(list(value), dtype=np.float64)
    if v.shape != (3,):
        raise ConfigError(f"initial_root_translation must have 3 values, got {v.size}")
    return np.where(np.isfinite(v), v, base)


def imu_frame_arrays(f: ImuFrameArrays, sites: tuple[str, ...] = IMU_SITES):
    """((orientation (6, 3, 3), free_acceleration (6, 3)) in ``sites`` order, "") of an ImuFrame's arrays, or
    (None, reason) when it cannot be used (other sensors, missing accelerations, non-finite or non-unit values)."""
    names = list(f.sensor_names)
    if sorted(names) != sorted(sites):
        return None, f"sensor_names {names} are not the sites {list(sites)}"
    if len(f.orientation) != len(names) or len(f.free_acceleration) != len(names):
        return None, (f"{len(f.orientation)} orientations and {len(f.free_acceleration)} free accelerations "
                      f"for {len(names)} sensors")
    order = [names.index(s) for s in sites]
    q, a = f.orientation[order], f.free_acceleration[order]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(a))):
        return None, "non-finite orientation or free acceleration"
    n = np.linalg.norm(q, axis=1)
    if np.any(np.abs(n - 1.0) > 1e-3):
        return None, f"orientation quaternion norms {np.round(n, 4).tolist()} are not 1"
    return (rot.quat_to_matrix(q / n[:, None]), a), ""


def kinematics_cdr(stamp: int, frame_id: str, output, root_translation: np.ndarray, joint_positions: np.ndarray,
                   local_quat: np.ndarray | None = None) -> tuple[bytes, bytes]:
    """(``body_kinematics``, ``kinematics_pose``) of one estimator output (``KinematicsOutput``) as CDR bytes
    (``BodyKinematics``, ``BodyPose``), stamped ``stamp`` (ns) in ``frame_id``. ``local_quat`` (24, 4) xyzw: the
    local rotations as quaternions when already converted, else from ``output.local_rot``."""
    q = rot.matrix_to_quat(output.local_rot) if local_quat is None else local_quat
    kin = cdr.body_kinematics_cdr(stamp, JOINT_NAMES, q, output.joint_velocity, output.joint_position,
                                  np.clip(output.contact_probability, 0.0, 1.0), frame_id=frame_id)
    pose = cdr.body_pose_cdr(stamp, JOINT_NAMES, q, root_translation, joint_positions, frame_id=frame_id)
    return kin, pose


@dataclass(frozen=True)
class KinematicsResult:
    """One processed frame: the estimator output, the integrated root translation (3,) and the global joint
    positions (24, 3) of ``kinematics_pose`` (world, m)."""

    output: object  # pip_kinematics.core.nets.estimator.KinematicsOutput
    root_translation: np.ndarray
    joint_positions: np.ndarray


_FEET = list(FOOT_JOINTS)


class KinematicsStage:
    """Estimator step + root translation, per frame (:meth:`step` on arrays, :meth:`handle` on message bytes).

    ``initial_root_translation`` (3,) m: where the integrated pelvis starts (after :meth:`reset`).
    ``process_uncalibrated``: see the module docstring. ``initial_pose`` (24, 3, 3): the learned-initialisation
    seed of every reset (default None: the T-pose, the live protocol); ``initial_velocity`` (24, 3) m/s, root
    frame: its velocity seed (default None: zero). ``fusion``: the feet's correction of the root velocity
    (:mod:`pip_kinematics.core.body.root_translation`; None: the networks' velocity alone).
    """

    def __init__(self, estimator, initial_root_translation: np.ndarray | None = None, *,
                 process_uncalibrated: bool = False, initial_pose: np.ndarray | None = None,
                 fusion: FootFusion | None = FootFusion()) -> None:
        self.estimator = estimator
        self.skeleton: Skeleton = estimator.skeleton
        self.initial_root_translation = default_root_translation(self.skeleton, initial_root_translation)
        self.initial_pose = initial_pose
        self.initial_velocity: np.ndarray | None = None
        self.process_uncalibrated = bool(process_uncalibrated)
        self.root = RootIntegrator(self.initial_root_translation, estimator.reseed_after_gap_s, fusion)
        self._was_calibrated: bool | None = None
        #: why the stage publishes nothing at the moment (None: it does); the node's diagnostics show it
        self.withheld: str | None = None
        self.backwards = 0
        self.gaps = 0

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp (ns) of the last processed frame (None after a reset)."""
        return self.root.last_ns

    @property
    def root_translation(self) -> np.ndarray:
        return self.root.position

    def reset(self, init_pose_local_rot: np.ndarray | None = None, root_translation: np.ndarray | None = None
              ) -> None:
        """Next frame seeds from ``init_pose_local_rot`` (default: ``initial_pose``, else the T-pose) with the
        velocity ``initial_velocity`` (24, 3) m/s root frame (default None: zero); translation restarts at
        ``root_translation`` (default: the initial one)."""
        self.estimator.reset(self.initial_pose if init_pose_local_rot is None else init_pose_local_rot,
                             self.initial_velocity)
        self.root.reset(self.initial_root_translation if root_translation is None else root_translation)

    def warm_up(self, frames: int) -> None:
        """Run ``frames`` dummy frames (a resting T-pose) through the kernel, then reset."""
        ori = np.tile(np.eye(3), (len(IMU_SITES), 1, 1))
        acc = np.zeros((len(IMU_SITES), 3))
        for _ in range(frames):
            self.estimator.step(ori, acc)
        self.reset()

    def step(self, orientation: np.ndarray, free_acceleration: np.ndarray, stamp_ns: int) -> KinematicsResult:
        """One calibrated frame (bone orientations (6, 3, 3), free accelerations (6, 3) m/s^2, world, IMU_SITES
        order) stamped ``stamp_ns`` (ns). A gap longer than ``reseed_after_gap_s`` or a stamp going backwards
        re-seeds the estimator from its last estimate first (counted in :attr:`gaps` / :attr:`backwards`)."""
        est = self.estimator
        stamp_ns = int(stamp_ns)
        last = self.root.last_ns
        if last is not None:
            if stamp_ns < last:
                self.backwards += 1
                est.reseed()
            elif stamp_ns - last > est.reseed_after_gap_s * 1e9:
                self.gaps += 1
                est.reseed()
        out = est.step(orientation, free_acceleration)
        _, rel = forward_kinematics(out.local_rot, self.skeleton.offsets)       # root-relative, world axes
        root = self.root.step(out.joint_velocity[0], stamp_ns, rel[_FEET], out.contact_probability)
        u = self.root.correction
        if u.any():   # the feet's correction of the root velocity moves every joint (BodyKinematics velocities)
            out = dataclasses.replace(out, joint_velocity=out.joint_velocity + u,
                                      velocity_root=out.velocity_root + u @ out.root_rotation)
        return KinematicsResult(out, root.copy(), rel + root)

    def handle(self, data: bytes, report: Reporter) -> tuple[dict[str, bytes], KinematicsResult | None]:
        """One ImuFrame as CDR bytes -> ({relative topic: CDR bytes} to publish, the result or None when the
        frame was dropped); what happened is counted and said on ``report``."""
        try:
            frame = cdr.read_imu_frame(data)
        except cdr.CdrError as exc:
            report.count("drop:malformed")
            report.warning(f"dropping a malformed ImuFrame: {exc}", key="malformed")
            return {}, None
        if not frame.calibrated:
            if not self.process_uncalibrated:
                report.count("drop:uncalibrated")
                self.withheld = ("waiting for calibration: ImuFrames with calibrated=false are not processed "
                                 "(process_uncalibrated is false)")
                report.warning(f"{self.withheld}; no pose is published until the ingest is calibrated",
                               key="uncalibrated")
                return {}, None
            report.warning("ImuFrame not calibrated yet: processing raw orientations (estimates are meaningless "
                           "until calibration)", key="uncalibrated")
            report.count("uncalibrated")
        else:
            self.withheld = None
        if frame.calibrated and self._was_calibrated is False:
            report.info("first calibrated frame: estimator reset to the calibration T-pose")
            self.reset()
            report.count("reset:calibrated")
        arrays, why = imu_frame_arrays(frame)
        if arrays is None:
            report.count("drop:invalid")
            report.warning(f"dropping invalid ImuFrame: {why}", key="invalid")
            return {}, None
        stamp_ns = frame.stamp_ns
        if stamp_ns == self.last_stamp_ns:
            report.count("drop:duplicate")
            report.warning("dropping an ImuFrame with the same stamp as the previous one", key="duplicate")
            return {}, None
        self._was_calibrated = bool(frame.calibrated)
        gaps, backwards, last_ns = self.gaps, self.backwards, self.last_stamp_ns
        res = self.step(arrays[0], arrays[1], stamp_ns)
        if last_ns is None:
            report.info(f"first frame (stamp {stamp_ns} ns): networks seeded from "
                        + ("the T-pose" if self.initial_pose is None else "the given initial pose"))
        if self.gaps != gaps:
            report.count("reseed:gap")
            report.warning(f"stamp gap of {(stamp_ns - last_ns) * 1e-9:.3f} s: re-seeded from the last estimate",
                           key="gap")
        if self.backwards != backwards:
            report.count("reseed:stamp_backwards")
            report.warning("stamp went backwards: re-seeded from the last estimate", key="backwards")
        kin, pose = kinematics_cdr(stamp_ns, frame.frame_id, res.output, res.root_translation, res.joint_positions)
        report.count("out:body_kinematics")
        report.count("out:kinematics_pose")
        return {"body_kinematics": kin, "kinematics_pose": pose}, res


def stage_from_params(values: dict) -> KinematicsStage:
    """The stage the node builds from its parameter ``values`` (PARAMETERS names): weights loaded, warmed up."""
    est = load_estimator(values["weights"] or None, device=values["device"], threads=values["threads"],
                         backend=values["backend"], height_m=values["height_m"],
                         reseed_after_gap_s=values["reseed_after_gap_s"])
    fusion = None
    if values["foot_fusion"]:
        try:
            fusion = FootFusion(values["foot_fusion_low"], values["foot_fusion_high"],
                                values["foot_fusion_time_constant"])
        except ValueError as exc:
            raise ConfigError(f"foot_fusion_low/high: {exc}") from None
    stage = KinematicsStage(est, default_root_translation(est.skeleton, values["initial_root_translation"]),
                            process_uncalibrated=values["process_uncalibrated"], fusion=fusion)
    stage.warm_up(int(values["warmup_frames"]))
    return stage
