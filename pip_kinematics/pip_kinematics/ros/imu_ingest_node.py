"""imu_ingest node: six ``sensor_msgs/Imu`` streams -> synchronised, validated, calibrated ``pip_msgs/ImuFrame``.

Topics and services (relative names, default namespace ``/pip``; all remappable):

- subscribes ``imu/<site>`` (``sensor_msgs/Imu``, REP 145, sensor-data QoS: best effort, depth
  ``imu_qos_depth``) for each site of ``sensor_names``
  (default ``left_forearm right_forearm left_shank right_shank head pelvis``)
- publishes ``imu_frame`` (``pip_msgs/ImuFrame``, reliable keep-last 60), one per synchronised 60 Hz frame
- publishes ``calibrated`` (``std_msgs/Bool``, transient local: late joiners see the state),
  ``imu_ingest/ready`` (``std_msgs/Bool``, transient local; true once the subscriptions exist) and ``/diagnostics``
  (``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period``: message counts, drops by cause, events,
  rates, calibration state)
- service ``imu_ingest/calibrate`` (``pip_msgs/srv/Calibrate``, steps HEADING and TPOSE)

What it does (the algorithm lives in the core; this node converts and delegates):

1. Every Imu sample goes to :class:`pip_kinematics.core.imu_sync.ImuSynchronizer`, which validates it (NaN,
   quaternion norm, zero / duplicate / backward stamps, out-of-range force; each drop counted by cause), groups
   the six sensors by stamp within ``sync.tolerance``, stops output while a sensor is silent longer than
   ``sync.sensor_timeout`` (diagnostics ERROR; PIP needs all six) and resamples other rates onto the
   ``output_rate`` grid (``resampled = true``). A sample whose ``orientation_covariance[0]`` is -1 (REP 145:
   no orientation) is dropped as ``no_orientation``.
2. Calibration (PIP_REFERENCE.md §1.3, :mod:`pip_kinematics.core.ingest`): the service ACCEPTS a step and returns
   at once; the following synchronised frames are collected (driven by their stamps, never blocking the executor)
   for ``duration`` s (0 = ``calibration.duration``), then the core solver runs. HEADING (one reference sensor
   held x forward / z up) gives R_MI; TPOSE gives R_SB. A new HEADING invalidates the T-pose part: run TPOSE
   after it. ``calibrated`` turns true once both parts are done (or were loaded from ``calibration_file``).
   A step whose frames stop arriving for ``max(2 s, 4 * sync.sensor_timeout)`` fails (diagnostics).
   Each successful step is written to ``calibration_file`` (YAML, :mod:`pip_kinematics.core.calibration_store`;
   ``calibration.save``), which is loaded at start (a missing file is created by the first step; a malformed one
   stops the node with exit status 2).
3. Output: calibrated frames carry R_MB = R_MI R_IS R_SB and the world free acceleration
   a_M = R_MI R_IS f_S + (0, 0, -9.81) (``calibrated = true``). UNTIL CALIBRATED the frames carry the RAW sensor
   orientations R_IS and the free acceleration in the sensor's own REP 145 reference frame (z up, so removing
   gravity is still right; heading arbitrary), ``calibrated = false`` (the ImuFrame convention); set
   ``publish_uncalibrated:=false`` to publish nothing until calibrated. The stamp of a frame is the stamp of the
   ``sync.stamp_sensor`` sample (or its 60 Hz grid time when resampled); every downstream output copies it.

Parameters: see ``PARAMETERS`` below and ``config/imu_ingest.yaml`` (same defaults, commented).
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from pip_msgs.msg import ImuFrame
from pip_msgs.srv import Calibrate
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool

from pip_kinematics.core import rotations as rot
from pip_kinematics.core.calibration_store import CalibrationState, load_calibration_file, save_calibration_file
from pip_kinematics.core.imu_sync import ImuSyncConfig, ImuSynchronizer, SyncFrame
from pip_kinematics.core.ingest import GRAVITY, Calibration, CalibrationSolver, free_acceleration, ingest
from pip_kinematics.core.skeleton import IMU_SITES
from pip_kinematics.ros import cdr
from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    LATCHED_QOS,
    STREAM_QOS,
    NodeHealth,
    NodeUsage,
    ParamSpec,
    declare_parameters,
    spin_node,
)

STEP_NAMES = {Calibrate.Request.HEADING: "heading", Calibrate.Request.TPOSE: "tpose"}
_IDENTITY = Calibration()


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


def _cross_check(values: dict) -> str | None:
    names = list(values["sensor_names"])
    if values["calibration.reference_sensor"] not in names:
        return (f"calibration.reference_sensor={values['calibration.reference_sensor']!r} "
                f"is not one of sensor_names {names}")
    try:
        sync_config(values, names)
    except ValueError as exc:
        return str(exc)
    return None


class _IngestHealth(NodeHealth):
    """NodeHealth that refreshes the ingest's figures right before each diagnostics message and the final line."""

    def __init__(self, node: "ImuIngestNode", **kwargs) -> None:
        self._refresh = node._refresh_diagnostics
        super().__init__(node, **kwargs)

    def build_diagnostics(self):
        self._refresh()
        return super().build_diagnostics()

    def log_final(self) -> None:
        self._refresh()
        super().log_final()


class ImuIngestNode(Node):
    """IMU ingest: synchronise, validate, resample, calibrate (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("imu_ingest", **kwargs)
        self.params = declare_parameters(self, PARAMETERS, cross_check=_cross_check)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.sensor_names = tuple(self.params["sensor_names"])
        self.sync = ImuSynchronizer(sync_config(self.params, self.sensor_names))
        self._synced_counts: dict[str, int] = {}
        self._rate_mark = (time.monotonic(), {})
        self._last_rx = [None] * len(self.sensor_names)       # monotonic time of each sensor's last message
        self._last_frame_rx: float | None = None
        self._timed_out_logged: set[int] = set()
        self.health = _IngestHealth(self, inputs=[f"in:imu/{s}" for s in self.sensor_names],
                                    period_s=self.params["diagnostics_period"])
        for key in self.sync.counters():
            self.health.count(key, 0)
            self._synced_counts[key] = 0
        self.frame_pub = self.create_publisher(ImuFrame, "imu_frame", STREAM_QOS)
        self.calibrated_pub = self.create_publisher(Bool, "calibrated", LATCHED_QOS)

        # calibration state
        self.calibration_state = CalibrationState(Calibration())
        self._sources = {"heading": "none", "tpose": "none"}
        self._collector: CalibrationSolver | None = None
        self._collect_last = 0.0
        self._last_result = ""
        self._calibration_error = ""
        self._load_calibration()
        self._publish_calibrated()

        qos = QoSProfile(history=qos_profile_sensor_data.history, depth=int(self.params["imu_qos_depth"]),
                         reliability=qos_profile_sensor_data.reliability,
                         durability=qos_profile_sensor_data.durability)
        self.imu_subs = [
            self.create_subscription(Imu, f"imu/{site}", lambda data, i=i: self._on_imu(i, data), qos, raw=True)
            for i, site in enumerate(self.sensor_names)
        ]
        self.calibrate_srv = self.create_service(Calibrate, "~/calibrate", self._on_calibrate)
        self._watchdog = self.create_timer(0.25, self._on_watchdog)
        self.health.set_ready(True)

    # --- parameters ---------------------------------------------------------------------------------------
    def _on_parameters_set(self, params) -> None:
        for p in params:
            if p.name in self.params:
                self.params[p.name] = p.value
        self.sync.configure(sync_config(self.params, self.sensor_names))

    # --- calibration file ---------------------------------------------------------------------------------
    def _load_calibration(self) -> None:
        path = self.params["calibration_file"]
        if not path:
            return
        try:
            state = load_calibration_file(path)
        except FileNotFoundError:
            self.get_logger().info(f"calibration_file {path} does not exist yet: starting uncalibrated "
                                   "(the first calibration step writes it)")
            return
        except (OSError, ValueError) as exc:
            raise ValueError(f"calibration_file: {exc}") from None
        self.calibration_state = state
        self._sources = {"heading": "file" if state.heading_calibrated else "none",
                         "tpose": "file" if state.tpose_calibrated else "none"}
        self.get_logger().info(f"loaded calibration from {path} (heading: {state.heading_calibrated}, "
                               f"T-pose: {state.tpose_calibrated})")

    def _save_calibration(self) -> None:
        path = self.params["calibration_file"]
        if not path or not self.params["calibration.save"]:
            return
        try:
            save_calibration_file(path, self.calibration_state, source=f"{self.get_fully_qualified_name()} "
                                  "calibrate service")
        except OSError as exc:
            self._calibration_error = f"cannot write {path}: {exc}"
            self.get_logger().error(self._calibration_error)

    def _publish_calibrated(self) -> None:
        self.calibrated_pub.publish(Bool(data=self.calibration_state.calibrated))

    # --- input --------------------------------------------------------------------------------------------
    def _on_imu(self, index: int, data: bytes) -> None:
        """One sensor's ``sensor_msgs/Imu`` as the CDR bytes of the raw subscription."""
        self.health.count(f"in:imu/{self.sensor_names[index]}")
        self._last_rx[index] = time.monotonic()
        sample = self.health.decode(cdr.read_imu, data, f"{self.sensor_names[index]} Imu message")
        if sample is None:
            return
        if not sample.has_orientation:
            self.sync.reject(index, "no_orientation", sample.stamp_ns, "orientation_covariance[0] == -1")
            frames = []
        else:
            frames = self.sync.add(index, sample.stamp_ns, sample.orientation, sample.linear_acceleration)
        if self.sync.last_drops:
            d = self.sync.last_drops[-1]
            self.get_logger().warning(
                f"dropped a {self.sensor_names[d.sensor]} sample ({d.cause}: {d.detail}); drops so far: "
                + ", ".join(f"{k}={v}" for k, v in self.sync.drops.items() if v), throttle_duration_sec=5.0)
        if self.sync.timed_out != self._timed_out_logged:
            new = self.sync.timed_out - self._timed_out_logged
            if new:
                self.get_logger().warning(
                    f"sensor(s) {', '.join(self.sensor_names[i] for i in sorted(new))} silent for more than "
                    f"{self.sync.config.sensor_timeout_s:g} s: no frames until they are back")
            back = self._timed_out_logged - self.sync.timed_out
            if back:
                self.get_logger().info(f"sensor(s) {', '.join(self.sensor_names[i] for i in sorted(back))} back")
            self._timed_out_logged = set(self.sync.timed_out)
        for frame in frames:
            self._on_frame(frame)

    def _on_frame(self, frame: SyncFrame) -> None:
        self._last_frame_rx = time.monotonic()
        if self._collector is not None:
            self._collect_last = self._last_frame_rx
            if self._collector.add_sample(frame.stamp_s, frame.r_is):
                self._finish_calibration()
        state = self.calibration_state
        if state.calibrated:
            r_mb, a_m = ingest(frame.r_is, frame.specific_force, state.calibration)
            quats = rot.matrix_to_quat(r_mb)
        elif self.params["publish_uncalibrated"]:
            quats = frame.quat_xyzw
            a_m = free_acceleration(frame.r_is, frame.specific_force, _IDENTITY)
        else:
            return
        self.frame_pub.publish(cdr.imu_frame_cdr(
            frame.stamp_ns, self.sensor_names, quats, a_m, calibrated=state.calibrated,
            resampled=frame.resampled, frame_id=self.params["frame_id"]))
        self.health.count("out:imu_frame")

    # --- calibration service ------------------------------------------------------------------------------
    def _on_calibrate(self, request: Calibrate.Request, response: Calibrate.Response) -> Calibrate.Response:
        self.health.count("srv:calibrate")
        response.accepted = False
        step = STEP_NAMES.get(request.step)
        reference = request.reference_sensor or self.params["calibration.reference_sensor"]
        duration = float(request.duration) or float(self.params["calibration.duration"])
        recent = max(1.0, 2.0 * self.sync.config.sensor_timeout_s)
        if step is None:
            response.message = f"unknown step {request.step} (HEADING=0, TPOSE=1)"
        elif reference not in self.sensor_names:
            response.message = f"unknown reference_sensor {reference!r} (one of {list(self.sensor_names)})"
        elif not (math.isfinite(duration) and 0.0 < duration <= 600.0):
            response.message = f"duration must be in (0, 600] s, got {request.duration}"
        elif self._collector is not None:
            response.message = f"a {self._collector.step} step is already running"
        elif self._last_frame_rx is None or time.monotonic() - self._last_frame_rx > recent:
            response.message = "no synchronised IMU frames in the last " f"{recent:g} s: start the sensors first"
        else:
            self._collector = CalibrationSolver(
                step, duration, reference_sensor=self.sensor_names.index(reference),
                heading_only=bool(self.params["calibration.heading_only"]),
                min_samples=int(self.params["calibration.min_samples"]),
                max_spread_deg=float(self.params["calibration.max_spread_deg"]))
            self._collect_last = time.monotonic()
            self._calibration_error = ""
            response.accepted = True
            response.message = (f"{step} started: averaging {duration:g} s of frames"
                                + (f" (reference sensor {reference})" if step == "heading" else ""))
            self.get_logger().info(response.message)
        if not response.accepted:
            self.get_logger().warning(f"calibrate refused: {response.message}")
        return response

    def _finish_calibration(self) -> None:
        solver, self._collector = self._collector, None
        try:
            result = solver.finish(self.calibration_state.calibration)
        except ValueError as exc:
            self._fail_calibration(str(exc))
            return
        old = self.calibration_state
        if result.step == "heading":   # a new heading invalidates the device-to-bone part
            self.calibration_state = CalibrationState(result.calibration, True, False)
            self._sources = {"heading": "service", "tpose": "none"}
        else:
            self.calibration_state = CalibrationState(result.calibration, old.heading_calibrated, True)
            self._sources["tpose"] = "service"
        self._last_result = (f"{result.step} done: {result.num_samples} frames ({result.num_rejected} rejected), "
                             f"spread rms {result.spread_rms_deg:.2f} deg, max {result.spread_max_deg:.2f} deg"
                             + ("; " + "; ".join(result.warnings) if result.warnings else ""))
        self.get_logger().info(self._last_result + f"; calibrated: {self.calibration_state.calibrated}")
        for w in result.warnings:
            self.get_logger().warning(w)
        self._save_calibration()
        self._publish_calibrated()

    def _fail_calibration(self, reason: str) -> None:
        self._collector = None
        self._calibration_error = reason
        self._last_result = f"failed: {reason}"
        self.get_logger().error(f"calibration step failed: {reason}")

    def _on_watchdog(self) -> None:
        if self._collector is None:
            return
        stall = max(2.0, 4.0 * self.sync.config.sensor_timeout_s)
        if time.monotonic() - self._collect_last > stall:
            self._fail_calibration(f"{self._collector.step}: no synchronised IMU frames for {stall:g} s "
                                   f"({self._collector.num_samples} collected)")

    # --- diagnostics --------------------------------------------------------------------------------------
    def _refresh_diagnostics(self) -> None:
        health, sync = self.health, self.sync
        for key, value in sync.counters().items():
            delta = value - self._synced_counts.get(key, 0)
            if delta:
                health.count(key, delta)
            self._synced_counts[key] = value
        now = time.monotonic()
        counts = health.counts
        t_mark, old = self._rate_mark
        dt = max(now - t_mark, 1e-6)
        for site in self.sensor_names:
            key = f"in:imu/{site}"
            health.set_value(f"rate:imu/{site}", f"{(counts.get(key, 0) - old.get(key, 0)) / dt:.1f}")
        health.set_value("rate:imu_frame", f"{(counts.get('out:imu_frame', 0) - old.get('out:imu_frame', 0)) / dt:.1f}")
        self._rate_mark = (now, counts)
        health.set_value("input_rate_hz", "unknown" if sync.input_rate_hz is None else f"{sync.input_rate_hz:.2f}")
        health.set_value("resampling", "unknown" if sync.resampling is None else str(sync.resampling).lower())
        timed_out = [self.sensor_names[i] for i in sorted(sync.timed_out)]
        health.set_value("timed_out_sensors", ",".join(timed_out))
        state = self.calibration_state
        health.set_value("calibrated", str(state.calibrated).lower())
        health.set_value("calibration.heading", self._sources["heading"])
        health.set_value("calibration.tpose", self._sources["tpose"])
        if self._collector is not None:
            c = self._collector
            step_text = f"collecting {c.step}: {c.elapsed_s:.1f}/{c.duration_s:g} s, {c.num_samples} frames"
        else:
            step_text = "idle"
        health.set_value("calibration.step", step_text)
        health.set_value("calibration.last_result", self._last_result)
        health.set_value("calibration_file", self.params["calibration_file"])

        silent = [s for s, t in zip(self.sensor_names, self._last_rx)
                  if t is not None and now - t > sync.config.sensor_timeout_s]
        if timed_out:
            health.set_status(DiagnosticStatus.ERROR, f"no frames: sensor(s) {', '.join(timed_out)} timed out")
        elif silent and len(silent) == len(self.sensor_names):
            health.set_status(DiagnosticStatus.WARN, "no IMU data for "
                              f"{min(now - t for t in self._last_rx if t is not None):.1f} s")
        elif silent:
            health.set_status(DiagnosticStatus.ERROR, f"no data from {', '.join(silent)}")
        elif self._calibration_error:
            health.set_status(DiagnosticStatus.WARN, f"calibration failed: {self._calibration_error}")
        elif self._collector is not None:
            health.set_status(DiagnosticStatus.OK, f"calibrating: {step_text}")
        elif not state.calibrated:
            health.set_status(DiagnosticStatus.WARN, "not calibrated: frames carry raw sensor orientations "
                              "(call ~/calibrate HEADING then TPOSE, or set calibration_file)")
        else:
            health.set_status(DiagnosticStatus.OK, "calibrated; streaming" + (" (resampled)" if sync.resampling
                                                                              else ""))


USAGE = NodeUsage("imu_ingest", "pip_kinematics", __doc__.split("\n\n")[0].replace("``", ""), PARAMETERS,
                  config="imu_ingest.yaml")


def main(args: list[str] | None = None) -> int:
    """``imu_ingest [--help] [--ros-args ...]``; ``args``: the command line, program first (default sys.argv)."""
    return spin_node(ImuIngestNode, args, USAGE)


if __name__ == "__main__":
    raise SystemExit(main())

