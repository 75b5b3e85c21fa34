"""The ingest stage: six ``sensor_msgs/Imu`` streams (CDR bytes) in, synchronised, validated and calibrated
``pip_msgs/ImuFrame`` bytes out, with its state (the synchroniser's buffers, the calibration and a running
calibration step). No ROS: the ``imu_ingest`` node and ``pip-process`` run this same object (docs/runtime.md).

1. Every Imu sample goes to :class:`pip_kinematics.core.imu.imu_sync.ImuSynchronizer`, which validates it (NaN,
   quaternion norm, zero / duplicate / backward stamps, out-of-range force; each drop counted by cause), groups
   the six sensors by stamp within ``sync.tolerance``, stops output while a sensor is silent longer than
   ``sync.sensor_timeout`` and resamples other rates onto the ``output_rate`` grid (``resampled = true``). A
   sample whose ``orientation_covariance[0]`` is -1 (REP 145: no orientation) is dropped as ``no_orientation``.
2. Calibration (docs/calibration.md, :mod:`pip_kinematics.core.imu.ingest`): :meth:`IngestStage.start_calibration`
   starts a step; the following synchronised frames are collected (driven by their stamps) for its duration, then
   the core solver runs. HEADING gives R_MI, TPOSE gives R_SB; a new HEADING invalidates the T-pose part.
   Each successful step is written to ``calibration_file`` when set (``calibration.save``).
3. Output: calibrated frames carry R_MB = R_MI R_IS R_SB and the world free acceleration
   a_M = R_MI R_IS f_S + (0, 0, -9.81) (``calibrated = true``). Until calibrated the frames carry the raw sensor
   orientations R_IS and the free acceleration in the sensor's own REP 145 reference frame (``calibrated =
   false``), or nothing with ``publish_uncalibrated`` false. A frame's stamp is the ``sync.stamp_sensor``
   sample's (or its grid time when resampled).
"""
from __future__ import annotations

import math
from typing import Callable

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.imu.calibration_store import CalibrationState, load_calibration_file, save_calibration_file
from pip_kinematics.core.imu.imu_sync import ImuSyncConfig, ImuSynchronizer, SyncFrame
from pip_kinematics.core.imu.ingest import GRAVITY, Calibration, CalibrationSolver, free_acceleration, ingest
from pip_kinematics.core.body.skeleton import IMU_SITES
from pip_kinematics.runtime import cdr
from pip_kinematics.runtime.params import ConfigError, ParamSpec, resolve
from pip_kinematics.runtime.report import Reporter

CALIBRATION_STEPS = ("heading", "tpose")
_IDENTITY = Calibration()
PREFIX_MARGIN_S = 0.3
"""A calibration step on a bag's prefix starts this far into its window and ends this far before its end, s
(a quarter of a window shorter than 1.2 s)."""


def prefix_steps(prefix: dict) -> list[tuple[str, int, float]]:
    """(step, start stamp ns, duration s) of the HEADING and TPOSE windows of a bag's calibration prefix
    (``pip.take.calibration_prefix``: half-open windows in bag-time ns): the rule by which ``pip-pipeline
    --calibration service`` calls the node's service and ``pip-process`` starts the same steps."""
    out = []
    for step in CALIBRATION_STEPS:
        t0, t1 = (int(v) for v in prefix[step])
        margin = min(PREFIX_MARGIN_S, 0.25 * (t1 - t0) / 1e9)
        out.append((step, t0 + int(margin * 1e9), (t1 - t0) / 1e9 - 2.0 * margin))
    return out


def _check_sensor_names(names) -> str | None:
    names = list(names)
    if len(names) != len(IMU_SITES):
        return f"sensor_names must list {len(IMU_SITES)} sites (got {len(names)})"
    if len(set(names)) != len(names) or any(not n for n in names):
        return "sensor_names must be distinct, non-empty names"
    return None


PARAMETERS = (
    ParamSpec("sensor_names", list(IMU_SITES),
              "IMU site names, in the network's order; topics are imu/<name>", read_only=True,
              check=_check_sensor_names),
    ParamSpec("frame_id", "odom", "frame_id written into imu_frame headers (the world frame)", read_only=True,
              check=lambda v: None if v else "frame_id must not be empty"),
    ParamSpec("imu_qos_depth", 60, "queue depth of each imu/<site> subscription (sensor-data QoS)",
              min=1, max=1000, read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics messages, s", min=0.05, max=60.0,
              read_only=True),
    ParamSpec("output_rate", 60.0, "rate of imu_frame, Hz; other sensor rates are resampled onto this grid",
              min=1.0, max=1000.0, read_only=True),
    ParamSpec("publish_uncalibrated", True,
              "publish frames before calibration (raw sensor orientations, calibrated=false)"),
    ParamSpec("sync.tolerance", 0.008,
              "max stamp spread of the six samples of one frame, s (keep below half the sample period)",
              min=0.0005, max=0.1),
    ParamSpec("sync.sensor_timeout", 0.5,
              "a sensor silent this long (stamps) is timed out: no frames until it is back, s", min=0.05, max=10.0),
    ParamSpec("sync.stamp_sensor", "pelvis", "site whose sample stamp a synchronised frame carries"),
    ParamSpec("sync.input_rate", 0.0, "the sensors' frame rate, Hz; 0 = estimate it from the stamps",
              min=0.0, max=2000.0),
    ParamSpec("sync.rate_tolerance", 0.1,
              "relative band around output_rate within which frames pass through without resampling",
              min=0.0, max=0.5),
    ParamSpec("validation.quaternion_norm_tolerance", 0.01,
              "drop samples whose |quaternion| differs from 1 by more (smaller errors are renormalised)",
              min=1e-6, max=0.5),
    ParamSpec("validation.max_specific_force", 16.0 * GRAVITY,
              "drop samples whose |linear_acceleration| exceeds this, m/s^2 (0 = no check)", min=0.0, max=1e4),
    ParamSpec("calibration_file", "",
              "YAML calibration loaded at start and written after each calibration step ('' = none)",
              read_only=True),
    ParamSpec("calibration.save", True, "write calibration_file after each successful step"),
    ParamSpec("calibration.reference_sensor", "pelvis",
              "site held in the known orientation (x forward, z up) during the HEADING step"),
    ParamSpec("calibration.duration", 3.0, "default averaging window of a calibration step, s",
              min=0.1, max=60.0),
    ParamSpec("calibration.heading_only", True,
              "HEADING: keep only the rotation about z (REP 145 reference frames are z up)"),
    ParamSpec("calibration.min_samples", 10, "frames a step needs at least", min=1, max=100000),
    ParamSpec("calibration.max_spread_deg", 5.0,
              "warn when the sensors moved more than this (rms, deg) during a step", min=0.1, max=180.0),
)


def sync_config(values: dict, sensor_names) -> ImuSyncConfig:
    """The core's configuration from the node's parameter values (raises ValueError when inconsistent)."""
    names = list(sensor_names)
    stamp_sensor = values["sync.stamp_sensor"]
    if stamp_sensor not in names:
        raise ValueError(f"sync.stamp_sensor={stamp_sensor!r} is not one of sensor_names {names}")
    return ImuSyncConfig(
        num_sensors=len(names),
        tolerance_s=float(values["sync.tolerance"]),
        quaternion_norm_tolerance=float(values["validation.quaternion_norm_tolerance"]),
        max_specific_force=float(values["validation.max_specific_force"]),
        sensor_timeout_s=float(values["sync.sensor_timeout"]),
        output_rate_hz=float(values["output_rate"]),
        input_rate_hz=float(values["sync.input_rate"]),
        rate_tolerance=float(values["sync.rate_tolerance"]),
        stamp_sensor=names.index(stamp_sensor),
    )


def cross_check(values: dict) -> str | None:
    names = list(values["sensor_names"])
    if values["calibration.reference_sensor"] not in names:
        return (f"calibration.reference_sensor={values['calibration.reference_sensor']!r} "
                f"is not one of sensor_names {names}")
    try:
        sync_config(values, names)
    except ValueError as exc:
        return str(exc)
    return None



class IngestStage:
    """Synchronise, validate, resample and calibrate (see the module docstring); ``values``: the parameter
    values (:data:`PARAMETERS` names; missing ones take their defaults, checked: :class:`ConfigError`).

    ``on_calibration_changed()`` is called after each finished calibration step (the node publishes
    ``calibrated``); ``source`` is written into the calibration file.
    """

    def __init__(self, values: dict | None = None, *, source: str = "imu_ingest") -> None:
        self.values = resolve(PARAMETERS, values, cross_check)
        self.sensor_names = tuple(self.values["sensor_names"])
        self.sync = ImuSynchronizer(sync_config(self.values, self.sensor_names))
        self.source = source
        self.calibration_state = CalibrationState(Calibration())
        self.sources = {"heading": "none", "tpose": "none"}
        self.collector: CalibrationSolver | None = None
        self.last_result = ""
        self.calibration_error = ""
        self.on_calibration_changed: Callable[[], None] | None = None
        self._timed_out_logged: set[int] = set()
        self.frames_synced = 0
        """Synchronised frames so far (published or not)."""

    def configure(self, values: dict) -> None:
        """New parameter values (the node's on-set callback has validated them)."""
        self.values.update(values)
        self.sync.configure(sync_config(self.values, self.sensor_names))

    # --- calibration --------------------------------------------------------------------------------------
    def set_calibration(self, state: CalibrationState, source: str) -> None:
        """Use ``state`` from now on (``source``: where it came from, e.g. ``file``)."""
        self.calibration_state = state
        self.sources = {"heading": source if state.heading_calibrated else "none",
                        "tpose": source if state.tpose_calibrated else "none"}

    def load_calibration(self, report: Reporter) -> None:
        """Load ``calibration_file`` when set; a missing file is fine (the first step writes it), a malformed one
        is a :class:`ConfigError`."""
        path = self.values["calibration_file"]
        if not path:
            return
        try:
            state = load_calibration_file(path)
        except FileNotFoundError:
            report.info(f"calibration_file {path} does not exist yet: starting uncalibrated "
                        "(the first calibration step writes it)")
            return
        except (OSError, ValueError) as exc:
            raise ConfigError(f"calibration_file: {exc}") from None
        self.set_calibration(state, "file")
        report.info(f"loaded calibration from {path} (heading: {state.heading_calibrated}, "
                    f"T-pose: {state.tpose_calibrated})")

    def start_calibration(self, step: str, duration: float = 0.0, reference: str = "") -> tuple[bool, str]:
        """(accepted, message): start collecting a ``step`` ("heading" or "tpose") for ``duration`` s
        (0: ``calibration.duration``) with ``reference`` (empty: ``calibration.reference_sensor``)."""
        reference = reference or self.values["calibration.reference_sensor"]
        duration = float(duration) or float(self.values["calibration.duration"])
        if step not in CALIBRATION_STEPS:
            return False, f"unknown step {step!r} (one of {', '.join(CALIBRATION_STEPS)})"
        if reference not in self.sensor_names:
            return False, f"unknown reference_sensor {reference!r} (one of {list(self.sensor_names)})"
        if not (math.isfinite(duration) and 0.0 < duration <= 600.0):
            return False, f"duration must be in (0, 600] s, got {duration}"
        if self.collector is not None:
            return False, f"a {self.collector.step} step is already running"
        self.collector = CalibrationSolver(
            step, duration, reference_sensor=self.sensor_names.index(reference),
            heading_only=bool(self.values["calibration.heading_only"]),
            min_samples=int(self.values["calibration.min_samples"]),
            max_spread_deg=float(self.values["calibration.max_spread_deg"]))
        self.calibration_error = ""
        return True, (f"{step} started: averaging {duration:g} s of frames"
                      + (f" (reference sensor {reference})" if step == "heading" else ""))

    def fail_calibration(self, reason: str, report: Reporter) -> None:
        self.collector = None
        self.calibration_error = reason
        self.last_result = f"failed: {reason}"
        report.warning(f"calibration step failed: {reason}", key="calibration")

    def _finish_calibration(self, report: Reporter) -> None:
        solver, self.collector = self.collector, None
        try:
            result = solver.finish(self.calibration_state.calibration)
        except ValueError as exc:
            self.fail_calibration(str(exc), report)
            return
        old = self.calibration_state
        if result.step == "heading":   # a new heading invalidates the device-to-bone part
            self.calibration_state = CalibrationState(result.calibration, True, False)
            self.sources = {"heading": "service", "tpose": "none"}
        else:
            self.calibration_state = CalibrationState(result.calibration, old.heading_calibrated, True)
            self.sources["tpose"] = "service"
        self.last_result = (f"{result.step} done: {result.num_samples} frames ({result.num_rejected} rejected), "
                            f"spread rms {result.spread_rms_deg:.2f} deg, max {result.spread_max_deg:.2f} deg"
                            + ("; " + "; ".join(result.warnings) if result.warnings else ""))
        report.info(self.last_result + f"; calibrated: {self.calibration_state.calibrated}")
        for w in result.warnings:
            report.warning(w, key="calibration")
        path = self.values["calibration_file"]
        if path and self.values["calibration.save"]:
            try:
                save_calibration_file(path, self.calibration_state, source=self.source)
            except OSError as exc:
                self.calibration_error = f"cannot write {path}: {exc}"
                report.warning(self.calibration_error, key="calibration")
        if self.on_calibration_changed is not None:
            self.on_calibration_changed()

    # --- samples -> frames --------------------------------------------------------------------------------
    def handle(self, index: int, data: bytes, report: Reporter) -> list[bytes]:
        """One sensor's ``sensor_msgs/Imu`` (CDR bytes; ``index`` into ``sensor_names``) -> the ImuFrame messages
        (CDR bytes) it completes (usually 0 or 1)."""
        try:
            sample = cdr.read_imu(data)
        except cdr.CdrError as exc:
            report.count("drop:malformed")
            report.warning(f"dropping a malformed {self.sensor_names[index]} Imu message: {exc}", key="malformed")
            return []
        sync = self.sync
        if not sample.has_orientation:
            sync.reject(index, "no_orientation", sample.stamp_ns, "orientation_covariance[0] == -1")
            frames = []
        else:
            frames = sync.add(index, sample.stamp_ns, sample.orientation, sample.linear_acceleration)
        if sync.last_drops:
            d = sync.last_drops[-1]
            report.warning(f"dropped a {self.sensor_names[d.sensor]} sample ({d.cause}: {d.detail}); drops so far: "
                           + ", ".join(f"{k}={v}" for k, v in sync.drops.items() if v), key="drop")
        if sync.timed_out != self._timed_out_logged:
            new = sync.timed_out - self._timed_out_logged
            if new:
                report.warning(f"sensor(s) {', '.join(self.sensor_names[i] for i in sorted(new))} silent for more "
                               f"than {sync.config.sensor_timeout_s:g} s: no frames until they are back",
                               key="timeout")
            back = self._timed_out_logged - sync.timed_out
            if back:
                report.info(f"sensor(s) {', '.join(self.sensor_names[i] for i in sorted(back))} back")
            self._timed_out_logged = set(sync.timed_out)
        out = []
        self.frames_synced += len(frames)
        for frame in frames:
            msg = self._frame(frame, report)
            if msg is not None:
                out.append(msg)
        return out

    def _frame(self, frame: SyncFrame, report: Reporter) -> bytes | None:
        if self.collector is not None and self.collector.add_sample(frame.stamp_s, frame.r_is):
            self._finish_calibration(report)
        state = self.calibration_state
        if state.calibrated:
            r_mb, a_m = ingest(frame.r_is, frame.specific_force, state.calibration)
            quats = rot.matrix_to_quat(r_mb)
        elif self.values["publish_uncalibrated"]:
            quats = frame.quat_xyzw
            a_m = free_acceleration(frame.r_is, frame.specific_force, _IDENTITY)
        else:
            return None
        report.count("out:imu_frame")
        return cdr.imu_frame_cdr(frame.stamp_ns, self.sensor_names, quats, a_m, calibrated=state.calibrated,
                                 resampled=frame.resampled, frame_id=self.values["frame_id"])
