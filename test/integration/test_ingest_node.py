"""The imu_ingest node as a real process, fed by this test over DDS: clean flow, then every bad-input case
(NaN samples, a non-unit quaternion, one sensor silent for 1 s, a stamp going backwards, duplicated messages,
5 ms inter-sensor skew, a 100 Hz sensor set), each handled, counted in /diagnostics, no crash, output resumes.

One node process serves the whole module (the cases run in file order on one continuing stream, stamps always
moving forward); each case compares the diagnostics counters before and after. Frames are published at about
their real rate (the subscriptions are best effort, sensor-data QoS). Every wait is bounded, and every check waits
for the event it is about (the frame with the last stamp sent, a diagnostics message PUBLISHED after a point, by
its header stamp, or one saying what is expected), never for a fixed time: the suite holds on a loaded machine.
"""
from __future__ import annotations

import copy
import math
import time

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from pip_msgs.msg import ImuFrame  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from pip_bringup_scripts.processes import start_node, stop_process  # noqa: E402
from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until, wait_for_matches  # noqa: E402
from pip_kinematics.core.body import rotations as rot  # noqa: E402
from pip_kinematics.core.body.skeleton import IMU_SITES  # noqa: E402
from pip_kinematics.ros.msg_conversions import imu_frame_to_arrays, imu_from_arrays  # noqa: E402
from pip_kinematics.ros.node_common import STREAM_QOS  # noqa: E402

pytestmark = pytest.mark.integration

READY_TIMEOUT = 30.0
FLOW_TIMEOUT = 20.0
P60 = 1e9 / 60.0
N = len(IMU_SITES)
NODE = "/pip/imu_ingest"
# the node's best-effort stream QoS, with a reader queue deep enough that a busy test process loses no frame
FRAME_QOS = copy.copy(STREAM_QOS)
FRAME_QOS.depth = 1000


def sample(k: int, rate: float = 60.0):
    """Orientation (6, 4) and specific force (6, 3) of frame k: slow rotations about z, gravity + a small sway."""
    t = k / rate
    q = rot.matrix_to_quat(rot.rot_z(0.5 * t + 0.3 * np.arange(N)) @ rot.rot_x(np.full(N, 0.2)))
    f = np.zeros((N, 3))
    f[:, 2] = 9.81
    f[:, 0] = 0.3 * np.sin(2 * np.pi * 0.5 * t + np.arange(N))
    return q, f


class Stream:
    """Test-side publishers of the six IMU topics, subscriptions to imu_frame and /diagnostics."""

    def __init__(self, node, executor, proc):
        self.node, self.executor, self.proc = node, executor, proc
        self.pubs = [node.create_publisher(Imu, f"/pip/imu/{s}", 10) for s in IMU_SITES]
        self.frames: list = []
        self.diag: list[DiagnosticStatus] = []
        self.diag_stamps: list[int] = []     # header stamp (ns, the node's clock) of each entry of diag
        self.frame_sub = node.create_subscription(ImuFrame, "/pip/imu_frame", self.frames.append, FRAME_QOS)
        self.diag_sub = node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50)
        self.t0 = node.get_clock().now().nanoseconds
        self.next_ns = self.t0       # stamp of the next regular 60 Hz frame
        self.k = 0

    def _on_diagnostics(self, arr: DiagnosticArray) -> None:
        for status in arr.status:
            if status.name == NODE:
                self.diag.append(status)
                self.diag_stamps.append(_ns(arr.header))

    def now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def publish(self, site: int, stamp: int, q, f, **kw) -> None:
        self.pubs[site].publish(imu_from_arrays(stamp, q, f, frame_id=f"imu_{IMU_SITES[site]}", **kw))

    def send_frames(self, count: int, *, rate: float = 60.0, skew_ns=None, skip=(), mutate=None) -> list[int]:
        """Publish ``count`` frames at ``rate`` (paced in real time); returns the stamps used (stamp sensor's)."""
        period = 1e9 / rate
        stamps = []
        start = time.monotonic()
        for j in range(count):
            stamp = int(self.next_ns)
            q, f = sample(self.k)
            for i in range(N):
                if i in skip:
                    continue
                s = stamp + (0 if skew_ns is None else int(skew_ns[i]))
                qi, fi = q[i], f[i]
                if mutate is not None:
                    qi, fi = mutate(j, i, qi.copy(), fi.copy())
                self.publish(i, s, qi, fi)
            stamps.append(stamp + (0 if skew_ns is None else int(skew_ns[N - 1])))
            self.k += 1
            self.next_ns += period
            spin_until(self.executor, lambda: False, max(0.0, start + (j + 1) / rate - time.monotonic()))
        return stamps

    def values(self) -> dict[str, str]:
        assert self.diag, "no diagnostics from the ingest node yet"
        return {kv.key: kv.value for kv in self.diag[-1].values}

    def counter(self, key: str) -> int:
        return int(self.values().get(key, "0"))

    def fresh_diagnostics(self, timeout: float = FLOW_TIMEOUT) -> dict[str, str]:
        """Wait for a diagnostics message the node published after now (its header stamp), return its values."""
        since = self.now_ns()
        assert spin_until(self.executor, lambda: bool(self.diag) and self.diag_stamps[-1] > since, timeout), \
            self.logs()
        return self.values()

    def wait_diagnostics(self, predicate, timeout: float = FLOW_TIMEOUT) -> DiagnosticStatus:
        """Wait for a diagnostics message published after now for which ``predicate(status)`` holds; returns it."""
        since, n = self.now_ns(), len(self.diag)

        def match():
            return next((d for d, t in zip(self.diag[n:], self.diag_stamps[n:]) if t > since and predicate(d)), None)

        spin_until(self.executor, lambda: match() is not None, timeout)
        found = match()
        assert found is not None, f"last diagnostics: {self.diag[-1].message if self.diag else None!r}\n{self.logs()}"
        return found

    def wait_counter(self, key: str, at_least: int, timeout: float = FLOW_TIMEOUT) -> int:
        spin_until(self.executor, lambda: bool(self.diag) and self.counter(key) >= at_least, timeout)
        return self.counter(key)

    def frames_until(self, first: int, stamp: int, timeout: float = FLOW_TIMEOUT) -> list[int]:
        """Stamps of the frames from index ``first`` on, once the frame stamped ``stamp`` (or a later one) is in:
        the node keeps stamp order, so every earlier frame has come too (a lost one shows in the comparison)."""
        spin_until(self.executor, lambda: len(self.frames) > first and _ns(self.frames[-1].header) >= stamp, timeout)
        return self.frame_stamps(first)

    def drain(self, timeout: float = FLOW_TIMEOUT) -> int:
        """Wait (bounded) until the node stopped publishing frames (``out:imu_frame`` unchanged between two
        diagnostics published after now) and no frame came in meanwhile; returns the node's count. (Best effort:
        a frame lost on the way is not waited for; the caller's checks see it.)"""
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            received = len(self.frames)
            out = int(self.fresh_diagnostics(max(0.1, deadline - time.monotonic()))["out:imu_frame"])
            if out == last and len(self.frames) == received:
                return out
            last = out
        raise AssertionError(f"frames still coming after {timeout} s\n{self.logs()}")

    def frame_stamps(self, since: int = 0) -> list[int]:
        return [imu_frame_to_arrays(m).stamp_ns for m in self.frames[since:]]

    def logs(self) -> str:
        return f"--- imu_ingest (rc={self.proc.poll()}) ---\n{self.proc.read_log()[-4000:]}"


@pytest.fixture(scope="module")
def stream(tmp_path_factory):
    import os

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    log_dir = tmp_path_factory.mktemp("ingest_node") / "logs"
    proc = start_node("pip_kinematics", "imu_ingest", env=dict(os.environ), log_dir=log_dir,
                      ros_args=["-p", "diagnostics_period:=0.2", "-p", "sync.sensor_timeout:=0.5"])
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_ingest_node", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    s = Stream(node, executor, proc)
    try:
        ready = ReadyWatcher(node, ["imu_ingest"])
        assert spin_until(executor, lambda: ready.all_ready or proc.poll() is not None, READY_TIMEOUT), s.logs()
        assert ready.all_ready, s.logs()
        assert wait_for_matches(executor, s.pubs + [s.frame_sub], FLOW_TIMEOUT), s.logs()
        # handshake: send frames until the first one comes back (the readers may still be matching us)
        deadline = time.monotonic() + FLOW_TIMEOUT
        while not s.frames and time.monotonic() < deadline:
            s.send_frames(6)
        assert s.frames, "no ImuFrame came back\n" + s.logs()
        tail = s.send_frames(10)
        s.frames_until(0, tail[-1])          # the handshake's frames still in flight come in before any case
        s.fresh_diagnostics()
        yield s
    finally:
        code = stop_process(proc, timeout=10.0, kill_timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        assert code == 0, s.logs()


def _ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _drops(values: dict) -> dict[str, int]:
    return {k: int(v) for k, v in values.items() if k.startswith("drop:")}


def test_clean_stream_passes_through_uncalibrated(stream):
    before = _drops(stream.fresh_diagnostics())
    first = len(stream.frames)
    t_start = stream.now_ns()
    stamps = stream.send_frames(30)
    t_end = stream.now_ns()
    assert stream.frames_until(first, stamps[-1]) == stamps
    got = stream.frames[first:]
    arr = imu_frame_to_arrays(got[-1])
    q, f = sample(stream.k - 1)
    assert arr.sensor_names == IMU_SITES and not arr.calibrated and not arr.resampled
    assert np.abs(np.abs(np.sum(arr.orientation * q, axis=1)) - 1.0).max() < 1e-12   # raw R_IS, uncalibrated
    a_i = np.einsum("nij,nj->ni", rot.quat_to_matrix(q), f) + np.array([0.0, 0.0, -9.81])
    np.testing.assert_allclose(arr.free_acceleration, a_i, atol=1e-9)                  # gravity removed in I
    values = stream.fresh_diagnostics()
    assert _drops(values) == before, values
    assert values["calibrated"] == "false" and values["resampling"] == "false"
    assert float(values["input_rate_hz"]) == pytest.approx(60.0, rel=0.1)
    # every message published while the frames went out is in (fresh_diagnostics: a later one came, in order)
    during = [d for d, t in zip(stream.diag, stream.diag_stamps) if t_start < t <= t_end]
    assert during and all(d.level == DiagnosticStatus.WARN and "not calibrated" in d.message for d in during), \
        [d.message for d in during]
    # streaming stopped: once sync.sensor_timeout (0.5 s) has passed, the node says so
    stopped = stream.wait_diagnostics(lambda d: d.message.startswith("no IMU data for"))
    assert stopped.level == DiagnosticStatus.WARN


def test_nan_samples_are_dropped_counted_and_output_resumes(stream):
    before = stream.counter("drop:nan")
    first = len(stream.frames)

    def nan_in_some(j, i, q, f):
        if j in (5, 6) and i == 2:
            f[1] = math.nan
        if j == 7 and i == 0:
            q[0] = math.nan
        return q, f

    stamps = stream.send_frames(20, mutate=nan_in_some)
    got = stream.frames_until(first, stamps[-1])
    assert stream.wait_counter("drop:nan", before + 3) == before + 3, stream.logs()
    assert got == [s for j, s in enumerate(stamps) if j not in (5, 6, 7)], "the NaN frames are left out"
    assert stream.proc.poll() is None


def test_non_unit_quaternion_is_dropped_and_output_resumes(stream):
    before = stream.counter("drop:bad_quaternion")
    first = len(stream.frames)

    def scale(j, i, q, f):
        return (q * 1.5 if (j == 4 and i == 4) else q), f

    stamps = stream.send_frames(15, mutate=scale)
    got = stream.frames_until(first, stamps[-1])
    assert stream.wait_counter("drop:bad_quaternion", before + 1) == before + 1
    assert got == [s for j, s in enumerate(stamps) if j != 4]


def test_sensor_silent_for_one_second_times_out_then_resumes(stream):
    before = stream.counter("event:sensor_timeout")
    first = len(stream.frames)
    silent = stream.send_frames(60, skip=(3,))                  # right_shank silent for 1 s
    timed_out = lambda d: any(kv.key == "timed_out_sensors" and kv.value for kv in d.values)  # noqa: E731
    during = stream.wait_diagnostics(timed_out)
    assert stream.frame_stamps(first) == [], "no frame while a sensor is missing"
    assert {kv.key: kv.value for kv in during.values}["timed_out_sensors"] == "right_shank"
    assert during.level == DiagnosticStatus.ERROR
    after = stream.send_frames(20)
    assert stream.frames_until(first, after[-1]) == after, "output resumes with the sensor"
    values = stream.fresh_diagnostics()
    assert int(values["event:sensor_timeout"]) == before + 1 and values["timed_out_sensors"] == ""
    assert int(values["event:missing_frames"]) >= len(silent)
    assert int(values["drop:incomplete"]) + int(values["drop:unmatched"]) >= 5 * (len(silent) - 40)


def test_stamp_going_backwards_is_dropped_and_output_resumes(stream):
    before = stream.counter("drop:stamp_backwards")
    first = len(stream.frames)
    stamps = stream.send_frames(10)
    q, f = sample(stream.k)
    stream.publish(1, stamps[-3], q[1], f[1])                  # right_forearm: a stamp 3 frames old
    stamps += stream.send_frames(10)
    got = stream.frames_until(first, stamps[-1])
    assert stream.wait_counter("drop:stamp_backwards", before + 1) == before + 1
    assert got == stamps


def test_duplicated_messages_are_counted_and_ignored(stream):
    before = stream.counter("drop:duplicate")
    first = len(stream.frames)
    stamps = []
    for _ in range(5):
        stamps += stream.send_frames(2)
        q, f = sample(stream.k - 1)
        for i in range(N):                                    # the last frame again, every sensor
            stream.publish(i, stamps[-1], q[i], f[i])
    stream.frames_until(first, stamps[-1])
    assert stream.wait_counter("drop:duplicate", before + 5 * N) == before + 5 * N
    assert stream.frame_stamps(first) == stamps, "each stamp comes out once"


def test_five_ms_inter_sensor_skew_still_groups(stream):
    before = _drops(stream.fresh_diagnostics())
    first = len(stream.frames)
    rng = np.random.default_rng(0)
    skew = np.linspace(0.0, 5e6, N)                            # up to 5 ms between the sensors
    stamps = stream.send_frames(30, skew_ns=skew + np.r_[rng.uniform(-5e5, 5e5, N - 1), 0.0])
    assert stream.frames_until(first, stamps[-1]) == stamps
    after = _drops(stream.fresh_diagnostics())
    assert after == before, "no sample dropped"
    tail = stream.send_frames(5)                               # back to no skew (stamps still move forward)
    assert stream.frames_until(first, tail[-1])[-5:] == tail


def test_hundred_hz_sensors_are_resampled_to_60hz(stream):
    first = len(stream.frames)
    before = stream.fresh_diagnostics()
    out_before, in_before = int(before["out:imu_frame"]), int(before["in:imu/pelvis"])
    stream.send_frames(150, rate=100.0)                        # 1.5 s at 100 Hz
    out = stream.drain()
    msgs = [imu_frame_to_arrays(m) for m in stream.frames[first:]]
    values = stream.fresh_diagnostics()
    assert values["resampling"] == "true" and float(values["input_rate_hz"]) == pytest.approx(100.0, rel=0.05)
    steady = [m for m in msgs if m.resampled]
    assert len(msgs) == out - out_before, f"{len(msgs)} frames received of {out - out_before} published"
    assert len(steady) >= 60, f"{len(steady)} resampled frames of {len(msgs)}"
    dt = np.diff([m.stamp_ns for m in steady])
    assert np.all(np.abs(dt - P60) <= 1.0), "resampled frames lie on the 60 Hz grid"
    assert all(np.allclose(np.linalg.norm(m.orientation, axis=1), 1.0) for m in steady)
    # 60 frames out per 100 samples in (counted, not per wall second: a busy machine sends slower than 100 Hz)
    assert 0.45 <= (out - out_before) / (int(values["in:imu/pelvis"]) - in_before) <= 0.75, values
    assert stream.proc.poll() is None, stream.logs()
    # leave the stream passed through at 60 Hz for whichever case comes next (a full rate window at 60 Hz)
    def passes_through() -> bool:
        first = len(stream.frames)
        stamps = stream.send_frames(30)
        tail = stream.frames_until(first, stamps[-1])[-5:]
        return tail == stamps[-5:] and not any(imu_frame_to_arrays(m).resampled for m in stream.frames[-5:])

    assert any(passes_through() for _ in range(4)), "back at 60 Hz, the frames pass through again"


def test_parameters_are_validated_at_run_time(stream):
    """ros2 param set equivalents: in range -> applied to the core; out of range / inconsistent -> refused."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(stream.node, NODE)
    assert spin_until(stream.executor, lambda: client.services_are_ready(), FLOW_TIMEOUT), stream.logs()

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert spin_until(stream.executor, future.done, FLOW_TIMEOUT)
        return future.result().results[0]

    assert set_one("sync.tolerance", 0.006).successful
    assert not set_one("sync.tolerance", 0.5).successful                  # outside the declared range
    bad = set_one("sync.stamp_sensor", "tail")
    assert not bad.successful and "sync.stamp_sensor" in bad.reason
    assert not set_one("output_rate", 100.0).successful                   # read-only
    first = len(stream.frames)
    stamps = stream.send_frames(30)      # back at 60 Hz after the 100 Hz case, with the new tolerance
    stream.frames_until(first, stamps[-1])
    tail = [imu_frame_to_arrays(m) for m in stream.frames[first:]][-10:]
    assert [m.stamp_ns for m in tail] == stamps[-10:] and not any(m.resampled for m in tail), \
        "passes through again once a full rate window says 60 Hz"
    assert set_one("sync.tolerance", 0.008).successful


def test_malformed_imu_bytes_are_dropped_and_counted(stream):
    """Bytes that are no sensor_msgs/Imu (the node's subscriptions are raw): a counted drop, no crash."""
    before = stream.counter("drop:malformed")
    stream.pubs[0].publish(b"\x00\x01\x00\x00\x07\x00")
    assert stream.wait_counter("drop:malformed", before + 1) == before + 1, stream.logs()
    first = len(stream.frames)
    stamps = stream.send_frames(10)
    assert stream.frames_until(first, stamps[-1]) == stamps and stream.proc.poll() is None, stream.logs()


def test_no_traceback_in_the_node_log(stream):
    assert "Traceback" not in stream.proc.read_log(), stream.logs()
