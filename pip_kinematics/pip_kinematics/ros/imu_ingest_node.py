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

What it does (:class:`pip_kinematics.runtime.ingest_stage.IngestStage`, the stage ``pip-process`` runs too;
this node feeds it the subscriptions' bytes, publishes what it returns and serves the calibration service):

1. Every Imu sample goes to :class:`pip_kinematics.core.imu.imu_sync.ImuSynchronizer`, which validates it (NaN,
   quaternion norm, zero / duplicate / backward stamps, out-of-range force; each drop counted by cause), groups
   the six sensors by stamp within ``sync.tolerance``, stops output while a sensor is silent longer than
   ``sync.sensor_timeout`` (diagnostics ERROR; PIP needs all six) and resamples other rates onto the
   ``output_rate`` grid (``resampled = true``). A sample whose ``orientation_covariance[0]`` is -1 (REP 145:
   no orientation) is dropped as ``no_orientation``.
2. Calibration (docs/calibration.md, :mod:`pip_kinematics.core.imu.ingest`): the service ACCEPTS a step and returns
   at once; the following synchronised frames are collected (driven by their stamps, never blocking the executor)
   for ``duration`` s (0 = ``calibration.duration``), then the core solver runs. HEADING (one reference sensor
   held x forward / z up) gives R_MI; TPOSE gives R_SB. A new HEADING invalidates the T-pose part: run TPOSE
   after it. ``calibrated`` turns true once both parts are done (or were loaded from ``calibration_file``).
   A step whose frames stop arriving for ``max(2 s, 4 * sync.sensor_timeout)`` fails (diagnostics).
   Each successful step is written to ``calibration_file`` (YAML, :mod:`pip_kinematics.core.imu.calibration_store`;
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

import time

from diagnostic_msgs.msg import DiagnosticStatus
from pip_msgs.srv import Calibrate
from rclpy.node import Node
from std_msgs.msg import Bool

from pip_kinematics.runtime.graph import GRAPH, TopicSpec
from pip_kinematics.runtime.ingest_stage import PARAMETERS, IngestStage, cross_check
from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    NodeHealth,
    NodeReporter,
    NodeUsage,
    create_endpoints,
    declare_parameters,
    raw_subscription,
    spin_node,
)

SPEC = GRAPH.node("imu_ingest")
STEP_NAMES = {Calibrate.Request.HEADING: "heading", Calibrate.Request.TPOSE: "tpose"}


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
        super().__init__(SPEC.name, **kwargs)
        self.params = declare_parameters(self, PARAMETERS, cross_check=cross_check)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.stage = IngestStage(self.params, source=f"{self.get_fully_qualified_name()} calibrate service")
        self.sensor_names = self.stage.sensor_names
        self.sync = self.stage.sync
        self._synced_counts: dict[str, int] = {}
        self._rate_mark = (time.monotonic(), {})
        self._last_rx = [None] * len(self.sensor_names)       # monotonic time of each sensor's last message
        self._last_frame_rx: float | None = None
        self.health = _IngestHealth(self, inputs=[f"in:imu/{s}" for s in self.sensor_names],
                                    period_s=self.params["diagnostics_period"])
        for key in self.sync.counters():
            self.health.count(key, 0)
            self._synced_counts[key] = 0
        self.report = NodeReporter(self, self.health)
        self._collect_last = 0.0
        self.stage.load_calibration(self.report)
        self.stage.on_calibration_changed = self._publish_calibrated
        self.pubs, _ = create_endpoints(self, SPEC)
        imu = SPEC.subscribes[0]   # every imu/<site> topic has its type and QoS; the sites follow sensor_names
        self.imu_subs = [raw_subscription(self, TopicSpec(f"imu/{site}", imu.type, imu.qos),
                                          lambda data, i=i: self._on_imu(i, data), int(self.params["imu_qos_depth"]))
                         for i, site in enumerate(self.sensor_names)]
        self._publish_calibrated()
        self.calibrate_srv = self.create_service(Calibrate, "~/calibrate", self._on_calibrate)
        self._watchdog = self.create_timer(0.25, self._on_watchdog)
        self.health.set_ready(True)

    # --- parameters ---------------------------------------------------------------------------------------
    def _on_parameters_set(self, params) -> None:
        for p in params:
            if p.name in self.params:
                self.params[p.name] = p.value
        self.stage.configure(self.params)

    def _publish_calibrated(self) -> None:
        self.pubs["calibrated"].publish(Bool(data=self.stage.calibration_state.calibrated))

    # --- input --------------------------------------------------------------------------------------------
    def _on_imu(self, index: int, data: bytes) -> None:
        """One sensor's ``sensor_msgs/Imu`` as the CDR bytes of the raw subscription."""
        self.health.count(f"in:imu/{self.sensor_names[index]}")
        self._last_rx[index] = time.monotonic()
        synced = self.stage.frames_synced
        frames = self.stage.handle(index, data, self.report)
        if self.stage.frames_synced != synced:
            self._last_frame_rx = self._collect_last = time.monotonic()
        for frame in frames:
            self.pubs["imu_frame"].publish(frame)

    # --- calibration service ------------------------------------------------------------------------------
    def _on_calibrate(self, request: Calibrate.Request, response: Calibrate.Response) -> Calibrate.Response:
        self.health.count("srv:calibrate")
        recent = max(1.0, 2.0 * self.sync.config.sensor_timeout_s)
        step = STEP_NAMES.get(request.step)
        if step is None:
            response.accepted, response.message = False, f"unknown step {request.step} (HEADING=0, TPOSE=1)"
        elif (self.stage.collector is None
              and (self._last_frame_rx is None or time.monotonic() - self._last_frame_rx > recent)):
            response.accepted = False
            response.message = f"no synchronised IMU frames in the last {recent:g} s: start the sensors first"
        else:
            response.accepted, response.message = self.stage.start_calibration(
                step, float(request.duration), request.reference_sensor)
            self._collect_last = time.monotonic()
        if response.accepted:
            self.get_logger().info(response.message)
        else:
            self.get_logger().warning(f"calibrate refused: {response.message}")
        return response

    def _on_watchdog(self) -> None:
        collector = self.stage.collector
        if collector is None:
            return
        stall = max(2.0, 4.0 * self.sync.config.sensor_timeout_s)
        if time.monotonic() - self._collect_last > stall:
            self.stage.fail_calibration(f"{collector.step}: no synchronised IMU frames for {stall:g} s "
                                        f"({collector.num_samples} collected)", self.report)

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
        stage = self.stage
        state = stage.calibration_state
        health.set_value("calibrated", str(state.calibrated).lower())
        health.set_value("calibration.heading", stage.sources["heading"])
        health.set_value("calibration.tpose", stage.sources["tpose"])
        if stage.collector is not None:
            c = stage.collector
            step_text = f"collecting {c.step}: {c.elapsed_s:.1f}/{c.duration_s:g} s, {c.num_samples} frames"
        else:
            step_text = "idle"
        health.set_value("calibration.step", step_text)
        health.set_value("calibration.last_result", stage.last_result)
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
        elif stage.calibration_error:
            health.set_status(DiagnosticStatus.WARN, f"calibration failed: {stage.calibration_error}")
        elif stage.collector is not None:
            health.set_status(DiagnosticStatus.OK, f"calibrating: {step_text}")
        elif not state.calibrated:
            health.set_status(DiagnosticStatus.WARN, "not calibrated: frames carry raw sensor orientations "
                              "(call ~/calibrate HEADING then TPOSE, or set calibration_file)")
        else:
            health.set_status(DiagnosticStatus.OK, "calibrated; streaming" + (" (resampled)" if sync.resampling
                                                                              else ""))


USAGE = NodeUsage(SPEC.name, SPEC.package, __doc__.split("\n\n")[0].replace("``", ""), PARAMETERS,
                  config="imu_ingest.yaml")


def main(args: list[str] | None = None) -> int:
    """``imu_ingest [--help] [--ros-args ...]``; ``args``: the command line, program first (default sys.argv)."""
    return spin_node(ImuIngestNode, args, USAGE)


if __name__ == "__main__":
    raise SystemExit(main())

