"""Live faults on the whole pipeline (three node processes, shipped weights, the sample bag's known calibration),
fed at 60 Hz by :class:`pip_bringup_scripts.soak.ImuFeeder` (the sample bag, looped, restamped to wall time):

- the kinematics node killed (SIGKILL) and restarted mid-stream: the ingest and physics keep running (same pids,
  ImuFrames still flowing), output resumes within 1 s of the restarted node's ``/pip/kinematics/ready``, its
  start-up time and the delay to the first output of a frame sent after the ready are printed, and the fresh
  estimator's seed is logged;
- one IMU topic silent: no output for the frames it misses, the ingest's diagnostics go ERROR naming the sensor,
  output resumes by itself when it is back, and the kinematics' re-seed after the stamp gap is logged;
- a 1 s burst of NaN and zero quaternions at 100 Hz on one topic, on top of the stream: counted drops
  (``drop:nan``, ``drop:bad_quaternion``), no crash, the stream goes on during the burst.

One set of node processes serves the module; each test first waits until live output flows, so none depends on
another having run. Every wait is bounded and waits on the event it expects.
"""
from __future__ import annotations

import math
import os
import signal
import time

import pytest

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool

from pip_bringup_scripts.processes import start_node, stop_all
from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until
from pip_bringup_scripts.soak import SAMPLE_BAG, ImuFeeder, OutputMonitor, load_bag_frames, start_pipeline_nodes
from pip_kinematics.ros.node_common import LATCHED_QOS, STREAM_QOS

pytestmark = pytest.mark.integration

READY_TIMEOUT = 120.0   # torch import + weights on 2 busy cores, plus discovery
FLOW_TIMEOUT = 20.0
RESUME_AFTER_READY_S = 1.0   # issue #14: output resumes within 1 s of the restarted node's ready
INGEST = "/pip/imu_ingest"


class Live:
    """The test's endpoints: the feeder, the JointState monitor, ready states, ingest diagnostics, ImuFrame count."""

    def __init__(self, node, executor, procs, log_dir):
        from pip_msgs.msg import ImuFrame

        self.node, self.executor, self.procs, self.log_dir = node, executor, procs, log_dir
        self.monitor = OutputMonitor(node)
        self.feeder = ImuFeeder(node, load_bag_frames(SAMPLE_BAG))
        self.ready_log: dict[str, list[tuple[float, bool]]] = {}
        self.diag: list[tuple[float, DiagnosticStatus]] = []
        self.imu_frames = [0]
        self.subs = [node.create_subscription(ImuFrame, "/pip/imu_frame", self._count_frame, STREAM_QOS, raw=True),
                     node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)]
        for name in ("imu_ingest", "kinematics", "physics"):
            self.ready_log[name] = []
            self.subs.append(node.create_subscription(
                Bool, f"/pip/{name}/ready", lambda m, n=name: self.ready_log[n].append((time.monotonic(), m.data)),
                LATCHED_QOS))
        self.bad_pub = node.create_publisher(Imu, "/pip/imu/head", 100)

    def _count_frame(self, _data) -> None:
        self.imu_frames[0] += 1

    def _on_diag(self, arr) -> None:
        self.diag.extend((time.monotonic(), s) for s in arr.status if s.name == INGEST)

    def spin_until(self, predicate, timeout: float) -> bool:
        return spin_until(self.executor, predicate, timeout)

    def wait_flowing(self, timeout: float = FLOW_TIMEOUT) -> bool:
        """Until a JointState comes back for a frame sent from now on."""
        mark = len(self.feeder.sent)
        sent_since = lambda: set(self.feeder.sent[mark:])  # noqa: E731
        return self.spin_until(lambda: bool(sent_since() & self.monitor.stamps()), timeout)

    def ingest_values(self, timeout: float = 5.0) -> dict[str, str]:
        """The values of an ingest diagnostics message published from now on."""
        n = len(self.diag)
        assert self.spin_until(lambda: len(self.diag) > n, timeout), self.logs()
        return {kv.key: kv.value for kv in self.diag[-1][1].values}

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    def logs(self) -> str:
        return "\n".join(f"--- {n} (rc={p.poll()}) ---\n{p.read_log()[-2500:]}" for n, p in self.procs.items())


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    log_dir = tmp_path_factory.mktemp("faults") / "logs"
    procs = start_pipeline_nodes(SAMPLE_BAG, log_dir, dict(os.environ), ingest_args=("-p", "diagnostics_period:=0.2"))
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_faults", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    lv = Live(node, executor, procs, log_dir)
    try:
        ready = ReadyWatcher(node, list(procs))
        assert lv.spin_until(lambda: ready.all_ready or len(lv.alive()) < 3, READY_TIMEOUT), lv.logs()
        assert ready.all_ready, lv.logs()
        assert lv.spin_until(lambda: lv.feeder.matched() and lv.monitor.sub.get_publisher_count() > 0,
                             FLOW_TIMEOUT), lv.logs()
        lv.feeder.start()
        assert lv.wait_flowing(), "no JointState came back\n" + lv.logs()
        yield lv
    finally:
        lv.feeder.stop()
        codes = stop_all(list(procs.values()), timeout=10.0, kill_timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert all(c == 0 for c in codes.values()), f"exit codes {codes}\n{lv.logs()}"


def test_kinematics_killed_and_restarted_mid_stream(live):
    assert live.wait_flowing(), live.logs()
    others = {n: live.procs[n].pid for n in ("imu_ingest", "physics")}
    old = live.procs["kinematics"]
    os.killpg(old.pid, signal.SIGKILL)
    assert old.popen.wait(timeout=10.0) == -signal.SIGKILL
    # the ingest keeps publishing ImuFrames with nobody processing them
    frames = live.imu_frames[0]
    assert live.spin_until(lambda: live.imu_frames[0] >= frames + 30, 5.0), live.logs()
    dead_mark = len(live.monitor.received)

    t_start = time.monotonic()
    live.procs["kinematics"] = start_node("pip_kinematics", "kinematics", env=dict(os.environ),
                                          log_dir=live.log_dir, name="kinematics_restarted")
    readies = live.ready_log["kinematics"]
    fresh_ready = lambda: [t for t, v in readies if v and t > t_start]  # noqa: E731
    assert live.spin_until(lambda: bool(fresh_ready()) or live.procs["kinematics"].poll() is not None,
                           READY_TIMEOUT), live.logs()
    assert fresh_ready(), live.logs()
    t_ready = fresh_ready()[0]
    startup_s = t_ready - t_start
    # output resumes: the first JointState after the ready (frames queued while the node loaded come first: the
    # restarted node's endpoints were discovered while it loaded), then one for a frame sent after the ready
    ready_stamp = live.node.get_clock().now().nanoseconds - int((time.monotonic() - t_ready) * 1e9)
    after = lambda: [(r, s) for r, s, _ in live.monitor.received[dead_mark:] if r >= t_ready]  # noqa: E731
    live_out = lambda: [r for r, s in after() if s >= ready_stamp]  # noqa: E731
    live.spin_until(lambda: bool(live_out()), 10.0)
    assert after() and live_out(), "no output after the restart\n" + live.logs()
    resumed_s, live_s = after()[0][0] - t_ready, live_out()[0] - t_ready
    print(f"\nkinematics restart: start -> ready {startup_s:.2f} s; ready -> output {resumed_s:.3f} s, -> output "
          f"of a frame sent after the ready {live_s:.3f} s; feeder schedule resets {live.feeder.lag_resets}")
    assert resumed_s <= RESUME_AFTER_READY_S, f"output {resumed_s:.2f} s after ready\n{live.logs()}"
    assert {n: live.procs[n].pid for n in others} == others and len(live.alive()) == 3, live.logs()
    assert "networks seeded from the T-pose" in live.procs["kinematics"].read_log(), live.logs()


def test_silent_sensor_stops_output_names_it_and_output_resumes(live):
    assert live.wait_flowing(), live.logs()
    kin_log = live.procs["kinematics"]
    reseeds = kin_log.read_log().count("re-seeded from the last estimate")
    silent_from = len(live.feeder.sent)
    live.feeder.silent = {"right_shank"}
    # the ingest says ERROR "no data from right_shank" as soon as its receive times show the silence, then
    # "right_shank timed out" once the synchroniser gives up on it: wait for the second (under load the first can
    # be the only one for a while)
    values = lambda s: {kv.key: kv.value for kv in s.values}  # noqa: E731
    errored = lambda: [s for t, s in live.diag if s.level == DiagnosticStatus.ERROR  # noqa: E731
                       and "right_shank" in s.message and values(s).get("timed_out_sensors") == "right_shank"]
    try:
        assert live.spin_until(lambda: bool(errored()), 10.0), \
            f"no ERROR naming right_shank as timed out\n{live.logs()}"
        assert "timed out" in errored()[-1].message
        # keep it silent a while longer: the stamp gap seen downstream is then > reseed_after_gap_s (0.5 s)
        live.spin_until(lambda: False, 0.6)
    finally:
        silent_to = len(live.feeder.sent)
        live.feeder.silent = set()
    assert live.wait_flowing(5.0), "output did not resume with the sensor\n" + live.logs()
    missed = set(live.feeder.sent[silent_from:silent_to])
    assert len(missed) >= 60 and not (missed & live.monitor.stamps()), "no output for the frames it missed"
    assert live.spin_until(lambda: live.diag[-1][1].level != DiagnosticStatus.ERROR, 5.0), live.logs()
    assert live.ingest_values()["timed_out_sensors"] == ""
    assert live.spin_until(lambda: kin_log.read_log().count("re-seeded from the last estimate") > reseeds, 5.0), \
        "the kinematics re-seed after the gap is logged\n" + live.logs()
    assert len(live.alive()) == 3, live.logs()


def test_nan_and_zero_quaternion_burst_is_counted_and_the_stream_goes_on(live):
    assert live.wait_flowing(), live.logs()
    before = live.ingest_values()
    mark = len(live.feeder.sent)
    burst = 100   # 1 s at 100 Hz: NaN and zero quaternions alternately, on /pip/imu/head only
    t0 = time.monotonic()
    for k in range(burst):
        msg = Imu()
        msg.header.stamp = live.node.get_clock().now().to_msg()
        msg.header.frame_id = "imu_head"
        if k % 2 == 0:
            msg.orientation.x, msg.orientation.w = math.nan, 1.0
        else:
            msg.orientation.w = 0.0
        msg.linear_acceleration.z = 9.81
        live.bad_pub.publish(msg)
        live.spin_until(lambda: False, max(0.0, t0 + (k + 1) / 100.0 - time.monotonic()))
    during = set(live.feeder.sent[mark:])
    nan0, zero0 = int(before["drop:nan"]), int(before["drop:bad_quaternion"])

    def counts():
        v = live.ingest_values()
        return int(v["drop:nan"]) - nan0, int(v["drop:bad_quaternion"]) - zero0

    # both causes counted; best-effort delivery (sensor-data QoS) on 2 busy cores may lose some of the samples,
    # so the bound is "seen", not "all": the numbers are printed
    assert live.spin_until(lambda: min(counts()) >= 1, 10.0), f"drops not counted: {counts()}\n{live.logs()}"
    live.spin_until(lambda: sum(counts()) >= burst, 2.0)
    nan, zero = counts()
    assert nan <= burst / 2 and zero <= burst / 2, "each bad sample is one drop, no more"
    assert live.wait_flowing(5.0), "the stream stopped after the burst\n" + live.logs()
    got = during & live.monitor.stamps()
    print(f"\nburst of {burst} bad samples at 100 Hz: drop:nan +{nan}, drop:bad_quaternion +{zero}; "
          f"{len(got)}/{len(during)} frames sent during the burst came out")
    assert got, "the stream goes on during the burst\n" + live.logs()
    assert len(live.alive()) == 3, live.logs()
    assert "Traceback" not in live.logs()
