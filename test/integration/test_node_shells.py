"""The three nodes as separate processes: readiness, message flow, every pip_msgs type across processes,
the calibration service, parameter validation, and a clean SIGINT shutdown (exit code 0).

The kinematics node runs an UNTRAINED tiny random stack written into the test's tmp dir (plumbing only; the
accuracy of the shipped weights is checked by the evaluation tests).

Each wait is bounded (discovery on loopback takes up to ~2.6 s; bounds are ~10x the expected time).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import pytest

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Point, Quaternion, Vector3  # noqa: E402
from pip_msgs.msg import BodyKinematics, BodyPose, ContactForces, ContactPoint, ImuFrame  # noqa: E402
from pip_msgs.srv import Calibrate  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from pip_bringup_scripts.processes import start_node, start_process, stop_all  # noqa: E402
from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until, wait_for_matches  # noqa: E402
from pip_kinematics.core.body.skeleton import IMU_SITES, JOINT_NAMES  # noqa: E402
from pip_kinematics.ros.node_common import STREAM_QOS  # noqa: E402

pytestmark = pytest.mark.integration

NODES = (("pip_kinematics", "imu_ingest"), ("pip_kinematics", "kinematics"), ("pip_physics", "physics"))
READY_TIMEOUT = 60.0  # process start (torch import, TorchScript warm-up) + discovery on 2 busy cores
FLOW_TIMEOUT = 20.0
ECHO_HELPER = Path(__file__).with_name("echo_helper.py")


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class Pipeline:
    """Test-side endpoints around the three node processes and the echo helper process."""

    def __init__(self, node, executor, procs):
        self.node, self.executor, self.procs = node, executor, procs
        self.received: dict[str, list] = {"imu_frame": [], "body_kinematics": [], "joint_states": [],
                                          "diagnostics": []}
        self.echoed: dict[str, list] = {}

        def keep(key):
            return lambda msg: self.received[key].append(msg)

        self.subs = [
            node.create_subscription(ImuFrame, "/pip/imu_frame", keep("imu_frame"), STREAM_QOS),
            node.create_subscription(BodyKinematics, "/pip/body_kinematics", keep("body_kinematics"), STREAM_QOS),
            node.create_subscription(JointState, "/pip/joint_states", keep("joint_states"), 10),
        ]
        self.diag_sub = node.create_subscription(DiagnosticArray, "/diagnostics", keep("diagnostics"), 10)
        self.imu_pubs = {site: node.create_publisher(Imu, f"/pip/imu/{site}", 10) for site in IMU_SITES}
        self.echo_pubs, self.echo_subs = {}, []
        for t in (ImuFrame, BodyKinematics, BodyPose, ContactForces):
            name = t.__name__
            self.echoed[name] = []
            self.echo_pubs[name] = node.create_publisher(t, f"/pip_test/in/{name}", STREAM_QOS)
            self.echo_subs.append(node.create_subscription(
                t, f"/pip_test/out/{name}", lambda msg, name=name: self.echoed[name].append(msg), STREAM_QOS))
        self.ready = ReadyWatcher(node, [exe for _p, exe in NODES])
        self.echo_ready = ReadyWatcher(node, ["echo"], namespace="/pip_test")

    def spin_until(self, predicate, timeout):
        return spin_until(self.executor, predicate, timeout)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name} (rc={p.poll()}) ---\n{p.read_log()[-3000:]}" for p in self.procs)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory, untrained_weights):
    import os

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    tmp = tmp_path_factory.mktemp("node_shells")
    log_dir = tmp / "logs"
    weights = untrained_weights
    env = dict(os.environ)  # conftest put LOCALHOST + this run's ROS_DOMAIN_ID here
    # the ingest runs uncalibrated here: the kinematics node is told to process such frames (its default drops them)
    ros_args = {"kinematics": ("-p", f"weights:={weights}", "-p", "process_uncalibrated:=true")}
    procs = [start_node(pkg, exe, ros_args=ros_args.get(exe, ()), env=env, log_dir=log_dir) for pkg, exe in NODES]
    procs.append(start_process([sys.executable, str(ECHO_HELPER)], name="echo_helper", env=env, log_dir=log_dir))
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_node_shells", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    pipe = Pipeline(node, executor, procs)
    try:
        ok = pipe.spin_until(lambda: (pipe.ready.all_ready and pipe.echo_ready.all_ready)
                             or any(p.poll() is not None for p in procs), READY_TIMEOUT)
        assert ok and pipe.ready.all_ready and pipe.echo_ready.all_ready, (
            f"not ready in {READY_TIMEOUT} s: {pipe.ready.not_ready() + pipe.echo_ready.not_ready()}\n{pipe.logs()}")
        yield pipe
    finally:
        codes = stop_all(procs, timeout=10.0, kill_timeout=5.0)
        pipe.exit_codes = codes
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_each_node_publishes_diagnostics(pipeline):
    names = {"/pip/imu_ingest", "/pip/kinematics", "/pip/physics"}

    def seen():
        return names <= {s.name for arr in pipeline.received["diagnostics"] for s in arr.status}

    assert pipeline.spin_until(seen, 10.0), pipeline.logs()
    status = next(s for arr in pipeline.received["diagnostics"] for s in arr.status if s.name == "/pip/physics")
    keys = {kv.key for kv in status.values}
    assert "in:body_kinematics" in keys and "ready" in keys


def test_imu_streams_flow_through_three_processes(pipeline):
    """Six Imu streams -> ImuFrame (ingest) -> BodyKinematics (kinematics) -> JointState (physics)."""
    assert wait_for_matches(pipeline.executor, list(pipeline.imu_pubs.values()) + pipeline.subs, FLOW_TIMEOUT)
    # a distinct, normalised orientation per site, so that the copy into ImuFrame can be checked
    quats = {site: Quaternion(x=0.1 * k, y=0.0, z=0.0, w=math.sqrt(1.0 - (0.1 * k) ** 2))
             for k, site in enumerate(IMU_SITES)}
    sent: list[int] = []
    deadline = time.monotonic() + FLOW_TIMEOUT
    got = lambda: any(_stamp_ns(m.header) in sent for m in pipeline.received["joint_states"])  # noqa: E731
    # stamps on an exact 60 Hz grid, whatever the publishing loop's pace on a loaded machine: the ingest estimates
    # the input rate from the stamps, and wall-clock stamps of a late loop would make it resample onto its own grid
    t0 = pipeline.node.get_clock().now().nanoseconds
    while not got() and time.monotonic() < deadline:
        ns = t0 + round(len(sent) * 1e9 / 60.0)
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        sent.append(ns)
        for site, pub in pipeline.imu_pubs.items():
            msg = Imu()
            msg.header.stamp = stamp
            msg.header.frame_id = f"imu_{site}_link"
            msg.orientation = quats[site]
            msg.linear_acceleration.z = 9.81
            pub.publish(msg)
        pipeline.spin_until(got, 1.0 / 60.0)
    assert got(), f"no JointState came back in {FLOW_TIMEOUT} s\n{pipeline.logs()}"

    js = next(m for m in pipeline.received["joint_states"] if _stamp_ns(m.header) in sent)
    stamp = _stamp_ns(js.header)
    stage = lambda topic: [m for m in pipeline.received[topic] if _stamp_ns(m.header) == stamp]  # noqa: E731
    # the earlier stages' messages of that stamp travel on other topics: wait for them (bounded), then a little
    # longer so that a duplicate would show
    pipeline.spin_until(lambda: stage("imu_frame") and stage("body_kinematics"), FLOW_TIMEOUT)
    pipeline.spin_until(lambda: False, 0.2)
    frames, kins = stage("imu_frame"), stage("body_kinematics")
    assert len(frames) == 1 and len(kins) == 1, "each stage forwards the IMU stamp exactly once"
    frame, kin = frames[0], kins[0]
    assert list(frame.sensor_names) == list(IMU_SITES)
    assert [(q.x, q.y, q.z, q.w) for q in frame.orientation] == [
        (quats[s].x, quats[s].y, quats[s].z, quats[s].w) for s in IMU_SITES]
    # the real ingest (issue 6): uncalibrated frames carry the raw orientations and the free acceleration in I
    assert frame.calibrated is False and len(frame.free_acceleration) == len(IMU_SITES)
    assert frame.header.frame_id == "odom"
    assert list(kin.joint_names) == list(JOINT_NAMES)
    # every stage fills its arrays: 24 joints, two feet, 69 revolute joint states
    assert len(kin.local_rotation) == len(kin.joint_velocity) == len(kin.joint_position) == 24
    assert len(kin.contact_probability) == 2
    assert len(js.name) == len(js.position) == len(js.velocity) == len(js.effort) == 69


def test_every_pip_msgs_type_crosses_processes(pipeline):
    """One message of each pip_msgs type goes to the echo helper process and comes back equal."""
    frame = ImuFrame(sensor_names=list(IMU_SITES), orientation=[Quaternion(w=1.0)] * 6,
                     free_acceleration=[Vector3(x=0.5, y=-0.25, z=9.0)] * 6, calibrated=True, resampled=True)
    frame.header.frame_id = "odom"
    frame.header.stamp.sec = 12
    kin = BodyKinematics(joint_names=list(JOINT_NAMES), local_rotation=[Quaternion(z=1.0, w=0.0)] * 24,
                         joint_velocity=[Vector3(x=1.0)] * 24, joint_position=[Point(z=-0.5)] * 24,
                         contact_probability=[0.25, 0.75])
    pose = BodyPose(joint_names=list(JOINT_NAMES), local_rotation=[Quaternion(w=1.0)] * 24,
                    root_translation=Point(x=1.0, y=2.0, z=0.9), joint_position=[Point(x=3.0)] * 24)
    contacts = ContactForces(
        contacts=[ContactPoint(name="left_heel", position=Point(x=0.1), force=Vector3(z=400.0), in_contact=True),
                  ContactPoint(name="right_toe", position=Point(y=-0.1), force=Vector3(), in_contact=False)],
        total_force=Vector3(z=400.0), center_of_pressure=Point(x=0.1, z=0.0),
        zero_moment_point=Point(x=float("nan"), y=float("nan"), z=0.0),
        solver_status=ContactForces.SOLVER_FALLBACK, solve_time=2.0 ** -11, fallback_count=3)  # float32-exact
    sent = {"ImuFrame": frame, "BodyKinematics": kin, "BodyPose": pose, "ContactForces": contacts}
    assert wait_for_matches(pipeline.executor, list(pipeline.echo_pubs.values()) + pipeline.echo_subs,
                            FLOW_TIMEOUT), pipeline.logs()
    deadline = time.monotonic() + FLOW_TIMEOUT
    done = lambda: all(pipeline.echoed[k] for k in sent)  # noqa: E731
    while not done() and time.monotonic() < deadline:  # resend: the helper's side may still be discovering us
        for name, msg in sent.items():
            if not pipeline.echoed[name]:
                pipeline.echo_pubs[name].publish(msg)
        pipeline.spin_until(done, 0.5)
    assert done(), f"not echoed: {[k for k in sent if not pipeline.echoed[k]]}\n{pipeline.logs()}"
    for name in ("ImuFrame", "BodyKinematics", "BodyPose"):
        assert pipeline.echoed[name][0] == sent[name], name
    back = pipeline.echoed["ContactForces"][0]
    assert math.isnan(back.zero_moment_point.x) and math.isnan(back.zero_moment_point.y)
    back.zero_moment_point = contacts.zero_moment_point = Point()
    assert back == contacts
    assert back.contacts[0].name == "left_heel" and back.solver_status == ContactForces.SOLVER_FALLBACK


def test_calibrate_service_answers(pipeline):
    client = pipeline.node.create_client(Calibrate, "/pip/imu_ingest/calibrate")
    try:
        assert pipeline.spin_until(client.service_is_ready, FLOW_TIMEOUT), pipeline.logs()
        for step, reference in ((Calibrate.Request.HEADING, "nope"), (7, "")):
            future = client.call_async(Calibrate.Request(step=step, reference_sensor=reference, duration=0.0))
            assert pipeline.spin_until(future.done, FLOW_TIMEOUT)
            response = future.result()
            assert response.accepted is False and response.message  # refused at once, and says why
        assert "unknown step" in response.message  # (accepted steps: test_calibration_node.py)
    finally:
        pipeline.node.destroy_client(client)


def test_sigint_stops_every_process_with_exit_code_0(pipeline):
    codes = stop_all(pipeline.procs, timeout=10.0, kill_timeout=5.0)
    assert codes == {p.name: 0 for p in pipeline.procs}, pipeline.logs()
    for proc in pipeline.procs[:3]:
        assert "final counts:" in proc.read_log()
        assert "Traceback" not in proc.read_log(), proc.read_log()


def test_invalid_startup_parameter_exits_nonzero(start_ros_node):
    proc = start_ros_node("pip_kinematics", "imu_ingest", ros_args=["-p", "calibration.reference_sensor:=nope"],
                          name="imu_ingest_bad_param")
    deadline = time.monotonic() + READY_TIMEOUT
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() == 2, proc.read_log()
    assert "calibration.reference_sensor='nope'" in proc.read_log()
