"""kinematics node: ``pip_msgs/ImuFrame`` -> ``pip_msgs/BodyKinematics`` + ``pip_msgs/BodyPose`` (the PIP RNN stack).

Topics (relative names, default namespace ``/pip``):

- subscribes ``imu_frame`` (``pip_msgs/ImuFrame``, reliable keep-last 60)
- publishes ``body_kinematics`` (``pip_msgs/BodyKinematics``: 24 local rotations, world joint velocities,
  root-relative joint positions, left/right foot contact probabilities), ``kinematics_pose`` (``pip_msgs/BodyPose``:
  the networks' pose with the root translation integrated from the estimated root velocity, the paper's "without
  physics" output), both with the header (stamp and frame_id) of the ImuFrame they came from,
  ``kinematics/ready`` (``std_msgs/Bool``, transient local) and ``/diagnostics``

Per frame it runs :meth:`pip_kinematics.core.estimator.KinematicsEstimator.step` (one frame in, one frame out,
LSTM state carried). Behaviour, in order of the stream:

- **Start-up**: the weights are loaded (``weights``; empty = the shipped weights, :func:`resolve_weights_path`),
  the kernel runs ``warmup_frames`` dummy frames (TorchScript specialises on the first calls) and the estimator is
  reset; only then ``kinematics/ready`` turns true. A missing or malformed weights file logs one clear error and
  the process exits with status 2 (no crash loop: a supervisor sees a configuration error, not a crash).
- **Learned initialisation** (live protocol, ARCHITECTURE.md §4b): the first frame seeds I_PL with the leaf joint
  positions of the calibration T-pose and I_VA with zero velocity. The integrated root translation starts at
  ``initial_root_translation`` (NaN components: x = y = 0, z = the T-pose pelvis height of ``height_m``).
- **Gaps**: a stamp gap longer than ``reseed_after_gap_s`` re-seeds the networks from the LAST ESTIMATED pose (not
  from a T-pose) and the translation is not integrated across the gap (one frame's step is used). A stamp going
  backwards (a replay restarted) is treated the same way (``reseed:gap``, ``reseed:stamp_backwards`` in the
  diagnostics); a frame with the previous frame's stamp is a duplicate and dropped (``drop:duplicate``).
- **Uncalibrated frames** (``ImuFrame.calibrated`` false: raw sensor orientations): with
  ``process_uncalibrated`` true (default) they are processed anyway, so that every input frame has an output
  (stamps line up, downstream stays alive, the runner's drop count stays meaningful), with a throttled warning;
  their estimates are meaningless. On the FIRST calibrated frame after uncalibrated ones the estimator and the
  translation are reset as at start-up (the subject has just held the calibration T-pose, which is exactly the
  seed). With ``process_uncalibrated`` false such frames are dropped and counted (``drop:uncalibrated``).
- **Invalid frames** (wrong sensor set, non-finite values, missing free accelerations) are dropped, counted
  (``drop:invalid``) and warned about (throttled); the sensor order of a valid frame may differ from
  ``IMU_SITES``: it is reordered by name. Bytes that are no ImuFrame at all (the subscription is raw, decoded by
  :mod:`pip_kinematics.ros.cdr`) are dropped as ``drop:malformed``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from pip_msgs.msg import BodyKinematics, BodyPose, ImuFrame
from rclpy.node import Node

from pip_kinematics.core import rotations as rot
from pip_kinematics.core.native import _kernels
from pip_kinematics.core.skeleton import IMU_SITES, JOINT_NAMES, Skeleton, forward_kinematics
from pip_kinematics.ros import cdr
from pip_kinematics.ros import msg_conversions as mc
from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    STREAM_QOS,
    NodeHealth,
    NodeUsage,
    ParamSpec,
    declare_parameters,
    spin_node,
)

DT = 1.0 / 60.0
"""Nominal frame period of the networks, s (60 Hz)."""

BACKEND_CHOICES = ("script", "eager", "module", "int8")
"""``pip_kinematics.core.estimator.BACKENDS`` (a test holds them equal), written here so that importing this
module does not import torch: ``--help`` stays fast and the node creates its endpoints (DDS discovery runs in the
background) before the slow torch import of its start-up."""

_ESTIMATOR_NAMES = ("default_weights_path", "resolve_weights_path")


def __getattr__(name: str):
    """The shipped weights' lookup lives in the core (pip-process, pip-bench, the demo import it from here too);
    re-exported lazily, as its module imports torch."""
    if name in _ESTIMATOR_NAMES:
        from pip_kinematics.core import estimator

        return getattr(estimator, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_estimator(weights: str | os.PathLike | None, *, device: str = "cpu", threads: int | None = 1,
                   backend: str = "script", height_m: float = 1.75, reseed_after_gap_s: float = 0.5):
    """A :class:`~pip_kinematics.core.estimator.KinematicsEstimator` or ValueError with one clear sentence.

    Missing file, unreadable/malformed file and wrong shapes all become ValueError (so that the node's main exits
    with status 2 instead of crashing). ``device="cuda"`` without CUDA falls back to CPU (the caller warns:
    compare ``estimator.device``)."""
    import torch

    from pip_kinematics.core.estimator import KinematicsEstimator, resolve_weights_path

    try:
        path = resolve_weights_path(weights)
    except FileNotFoundError as exc:
        raise ValueError(str(exc)) from None
    if not path.is_file():
        raise ValueError(f"weights file not found: {path}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        device = "cpu"
    try:
        return KinematicsEstimator(path, device=device, threads=threads, backend=backend,
                                   skeleton=Skeleton(height_m), reseed_after_gap_s=reseed_after_gap_s)
    except FileNotFoundError:
        raise ValueError(f"weights file not found: {path}") from None
    except (ValueError, TypeError, KeyError, RuntimeError, OSError) as exc:  # WeightsFileError is a ValueError
        raise ValueError(f"cannot load kinematics weights {path}: {exc}") from None


# ----------------------------------------------------------------------------------------- root translation


def frame_dt(prev_ns: int | None, cur_ns: int, max_gap_s: float) -> float:
    """Time step (s) used to integrate the root velocity into frame ``cur_ns``: the stamp difference when it is in
    (0, ``max_gap_s``], else one nominal frame :data:`DT` (first frame after a gap or a restart)."""
    if prev_ns is None:
        return 0.0
    dt = (int(cur_ns) - int(prev_ns)) * 1e-9
    return dt if 0.0 < dt <= max_gap_s else DT


def integrate_root_translation(stamps_ns: np.ndarray, root_velocity: np.ndarray, start: np.ndarray,
                               max_gap_s: float) -> np.ndarray:
    """Root translation track (N, 3) m: ``p[0] = start``, ``p[k] = p[k-1] + v[k] * dt_k`` with ``v`` the estimated
    WORLD root velocity (N, 3) m/s and ``dt_k`` = :func:`frame_dt` of consecutive stamps (ns). The same rule as the
    node's per-frame integration, vectorised (pip-process)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    v = np.asarray(root_velocity, dtype=np.float64)
    dt = np.zeros(len(stamps))
    if len(stamps) > 1:
        d = np.diff(stamps) * 1e-9
        dt[1:] = np.where((d > 0.0) & (d <= max_gap_s), d, DT)
    return np.asarray(start, dtype=np.float64) + np.cumsum(v * dt[:, None], axis=0)


def default_root_translation(skeleton: Skeleton, value=None) -> np.ndarray:
    """``value`` (3,) with NaN components replaced by the T-pose default (0, 0, pelvis height), m."""
    base = np.array([0.0, 0.0, skeleton.pelvis_height])
    if value is None:
        return base
    v = np.asarray(list(value), dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"initial_root_translation must have 3 values, got {v.size}")
    return np.where(np.isfinite(v), v, base)


# ------------------------------------------------------------------------------------------------- stage


@dataclass(frozen=True)
class KinematicsResult:
    """One processed frame: the estimator output, the integrated root translation (3,) and the global joint
    positions (24, 3) of ``kinematics_pose`` (world, m)."""

    output: object  # pip_kinematics.core.estimator.KinematicsOutput
    root_translation: np.ndarray
    joint_positions: np.ndarray


class KinematicsStage:
    """The node's per-frame logic without ROS: estimator step + root translation integration (also used by
    pip-bench's pipeline figure).

    ``initial_root_translation`` (3,) m: where the integrated pelvis starts (after :meth:`reset`).
    """

    def __init__(self, estimator, initial_root_translation: np.ndarray | None = None) -> None:
        self.estimator = estimator
        self.skeleton: Skeleton = estimator.skeleton
        self.initial_root_translation = default_root_translation(self.skeleton, initial_root_translation)
        self.root_translation = self.initial_root_translation.copy()
        self._last_ns: int | None = None
        self.backwards = 0
        self.gaps = 0

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp (ns) of the last processed frame (None after a reset)."""
        return self._last_ns

    def reset(self, init_pose_local_rot: np.ndarray | None = None, root_translation: np.ndarray | None = None
              ) -> None:
        """Next frame seeds from ``init_pose_local_rot`` (default: T-pose) with zero velocity; translation restarts
        at ``root_translation`` (default: the initial one)."""
        self.estimator.reset(init_pose_local_rot)
        self.root_translation = (self.initial_root_translation if root_translation is None
                                 else np.asarray(root_translation, dtype=np.float64)).copy()
        self._last_ns = None

    def step(self, orientation: np.ndarray, free_acceleration: np.ndarray, stamp_ns: int) -> KinematicsResult:
        """One calibrated frame (bone orientations (6, 3, 3), free accelerations (6, 3) m/s^2, world, IMU_SITES
        order) stamped ``stamp_ns`` (ns). A gap longer than ``reseed_after_gap_s`` or a stamp going backwards
        re-seeds the estimator from its last estimate first (counted in :attr:`gaps` / :attr:`backwards`)."""
        est = self.estimator
        stamp_ns = int(stamp_ns)
        if self._last_ns is not None:
            if stamp_ns < self._last_ns:
                self.backwards += 1
                est.reseed()
            elif stamp_ns - self._last_ns > est.reseed_after_gap_s * 1e9:
                self.gaps += 1
                est.reseed()
        out = est.step(orientation, free_acceleration)
        dt = frame_dt(self._last_ns, stamp_ns, est.reseed_after_gap_s)
        self.root_translation = self.root_translation + out.joint_velocity[0] * dt
        self._last_ns = stamp_ns
        _, pos = forward_kinematics(out.local_rot, self.skeleton.offsets, self.root_translation)
        return KinematicsResult(out, self.root_translation.copy(), pos)


# ----------------------------------------------------------------------------------------- conversions
# The node takes and publishes CDR bytes (pip_kinematics.ros.cdr, held to msg_conversions by the tests).


def imu_frame_arrays(f: mc.ImuFrameArrays, sites: tuple[str, ...] = IMU_SITES):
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
    """(``body_kinematics``, ``kinematics_pose``) of one estimator output (``KinematicsOutput``) as the CDR bytes
    the node publishes (``BodyKinematics``, ``BodyPose``), stamped ``stamp`` (ns) in ``frame_id``. ``local_quat``
    (24, 4) xyzw: the local rotations as quaternions when already converted (pip-process converts whole takes
    at once), else from ``output.local_rot``."""
    q = rot.matrix_to_quat(output.local_rot) if local_quat is None else local_quat
    kin = cdr.body_kinematics_cdr(stamp, JOINT_NAMES, q, output.joint_velocity, output.joint_position,
                                  np.clip(output.contact_probability, 0.0, 1.0), frame_id=frame_id)
    pose = cdr.body_pose_cdr(stamp, JOINT_NAMES, q, root_translation, joint_positions, frame_id=frame_id)
    return kin, pose


# ---------------------------------------------------------------------------------------------- the node


def _check_translation(v) -> str | None:
    return None if len(list(v)) == 3 else "initial_root_translation must have 3 values (NaN = default)"


PARAMETERS = (
    ParamSpec("weights", "", "kinematics weights file (.pt, weights_only loadable); empty: the shipped weights",
              read_only=True),
    ParamSpec("device", "cpu", "torch device: cpu, or cuda (falls back to cpu with a warning when unavailable)",
              choices=("cpu", "cuda"), read_only=True),
    ParamSpec("threads", 1, "torch intra-op threads (process-wide)", min=1, max=256, read_only=True),
    ParamSpec("backend", "int8", "inference kernel (KinematicsEstimator backend): int8 (default: the C kernel "
              "with int8 LSTM matrices, 0.30 ms/frame here; vs fp32 0.08 deg / 0.7 mm mean difference on the test "
              "split), script (fused TorchScript kernel in fp32, bit-compatible with pip-process, 1.12 ms), eager, "
              "module (reference nn.LSTM)", choices=BACKEND_CHOICES, read_only=True),
    ParamSpec("height_m", 1.75, "subject height, m: skeleton of the T-pose seed and of kinematics_pose",
              min=1.0, max=2.5, read_only=True),
    ParamSpec("reseed_after_gap_s", 0.5, "a stamp gap longer than this re-seeds the networks from the last "
              "estimated pose, s", min=0.001, max=3600.0, read_only=True),
    ParamSpec("initial_root_translation", [math.nan, math.nan, math.nan],
              "start of the integrated root translation (x, y, z), m, world; NaN: x = y = 0, z = T-pose pelvis "
              "height", read_only=True, check=_check_translation),
    ParamSpec("process_uncalibrated", True, "process ImuFrames with calibrated=false (warns) instead of dropping "
              "them; the first calibrated frame resets the estimator", read_only=True),
    ParamSpec("warmup_frames", 10, "dummy frames run through the kernel before ready", min=0, max=10000,
              read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics messages, s", min=0.05, max=60.0,
              read_only=True),
)


class KinematicsNode(Node):
    """The kinematics node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("kinematics", **kwargs)
        self.params = p = declare_parameters(self, PARAMETERS)
        log = self.get_logger()
        self.health = NodeHealth(self, inputs=["in:imu_frame"], period_s=p["diagnostics_period"])
        self.health.set_status(DiagnosticStatus.WARN, "loading weights")
        # endpoints first: DDS discovery matches them in the background while torch imports and the weights load
        # (no callback runs before spin; frames sent meanwhile wait in the keep-last-60 reader queue), so that
        # output resumes as soon as ready turns true, also after a restart mid-stream
        self.kinematics_pub = self.create_publisher(BodyKinematics, "body_kinematics", STREAM_QOS)
        self.pose_pub = self.create_publisher(BodyPose, "kinematics_pose", STREAM_QOS)
        self.frame_sub = self.create_subscription(ImuFrame, "imu_frame", self._on_frame, STREAM_QOS, raw=True)
        t0 = time.perf_counter()
        try:
            est = load_estimator(p["weights"] or None, device=p["device"], threads=p["threads"],
                                 backend=p["backend"], height_m=p["height_m"],
                                 reseed_after_gap_s=p["reseed_after_gap_s"])
        except ValueError as exc:
            log.error(str(exc))
            raise
        t_load = time.perf_counter() - t0
        if p["device"] != "cpu" and est.device.type == "cpu":
            log.warning(f"device {p['device']!r} is not available: running on cpu")
        self.stage = KinematicsStage(est, default_root_translation(est.skeleton, p["initial_root_translation"]))
        self._warm_up(int(p["warmup_frames"]))
        from pip_kinematics.core.estimator import resolve_weights_path

        self.weights_path = str(resolve_weights_path(p["weights"] or None))
        self._was_calibrated: bool | None = None
        self._step_ms: list[float] = []
        self.health.set_value("weights", self.weights_path)
        self.health.set_value("device", str(est.device))
        self.health.set_value("backend", est.backend)
        backend = f"{est.backend} ({_kernels.int8_path()} product)" if est.backend == "int8" else est.backend
        log.info(f"weights {self.weights_path} loaded in {t_load:.2f} s (torch import included) and warmed up in "
                 f"{time.perf_counter() - t0 - t_load:.2f} s (device {est.device}, backend {backend}, "
                 f"{p['threads']} thread(s))")
        self.health.set_status(DiagnosticStatus.OK, "running")
        self.health.set_ready(True)

    def _warm_up(self, frames: int) -> None:
        """Run dummy frames (a resting T-pose) through the kernel, then reset to the live T-pose seed."""
        ori = np.tile(np.eye(3), (len(IMU_SITES), 1, 1))
        acc = np.zeros((len(IMU_SITES), 3))
        for _ in range(frames):
            self.stage.estimator.step(ori, acc)
        self.stage.reset()

    def _on_frame(self, data: bytes) -> None:
        self.health.count("in:imu_frame")
        log = self.get_logger()
        frame = self.health.decode(cdr.read_imu_frame, data, "ImuFrame")
        if frame is None:
            return
        if not frame.calibrated:
            if not self.params["process_uncalibrated"]:
                self.health.count("drop:uncalibrated")
                log.warning("dropping ImuFrames with calibrated=false (process_uncalibrated is false)",
                            throttle_duration_sec=10.0)
                return
            log.warning("ImuFrame not calibrated yet: processing raw orientations (estimates are meaningless "
                        "until calibration)", throttle_duration_sec=10.0)
            self.health.count("uncalibrated")
        elif self._was_calibrated is False:
            log.info("first calibrated frame: estimator reset to the calibration T-pose")
            self.stage.reset()
            self.health.count("reset:calibrated")
        arrays, why = imu_frame_arrays(frame)
        if arrays is None:
            self.health.count("drop:invalid")
            log.warning(f"dropping invalid ImuFrame: {why}", throttle_duration_sec=5.0)
            return
        stamp_ns = frame.stamp_ns
        if stamp_ns == self.stage.last_stamp_ns:
            self.health.count("drop:duplicate")
            log.warning("dropping an ImuFrame with the same stamp as the previous one", throttle_duration_sec=5.0)
            return
        self._was_calibrated = bool(frame.calibrated)
        t0 = time.perf_counter()
        res = self._step(arrays, stamp_ns)
        self._step_ms.append((time.perf_counter() - t0) * 1e3)
        kin, pose = kinematics_cdr(stamp_ns, frame.frame_id, res.output, res.root_translation, res.joint_positions)
        self.kinematics_pub.publish(kin)
        self.health.count("out:body_kinematics")
        self.pose_pub.publish(pose)
        self.health.count("out:kinematics_pose")
        if len(self._step_ms) >= 120:
            ms = np.array(self._step_ms)
            self.health.set_value("step_ms_median", f"{np.median(ms):.3f}")
            self.health.set_value("step_ms_max", f"{ms.max():.3f}")
            self._step_ms.clear()

    def _step(self, arrays, stamp_ns: int) -> KinematicsResult:
        stage = self.stage
        gaps, backwards, last_ns = stage.gaps, stage.backwards, stage.last_stamp_ns
        res = stage.step(arrays[0], arrays[1], stamp_ns)
        if last_ns is None:
            self.get_logger().info(f"first frame (stamp {stamp_ns} ns): networks seeded from the T-pose")
        if stage.gaps != gaps:
            self.health.count("reseed:gap")
            self.get_logger().warning(f"stamp gap of {(stamp_ns - last_ns) * 1e-9:.3f} s: re-seeded from the last "
                                      "estimate", throttle_duration_sec=5.0)
        if stage.backwards != backwards:
            self.health.count("reseed:stamp_backwards")
            self.get_logger().warning("stamp went backwards: re-seeded from the last estimate",
                                      throttle_duration_sec=5.0)
        return res


USAGE = NodeUsage("kinematics", "pip_kinematics", __doc__.split("\n\n")[0].replace("``", ""), PARAMETERS,
                  config="kinematics.yaml")


def main(args: list[str] | None = None) -> int:
    """``kinematics [--help] [--ros-args ...]``; ``args``: the command line, program first (default sys.argv)."""
    return spin_node(KinematicsNode, args, USAGE)


if __name__ == "__main__":
    raise SystemExit(main())
