"""The physics node as a real process: readiness, every output topic with the input stamps and the documented
frames, a NaN frame answered with a non-OK status (no crash), SIGINT exit 0, invalid parameters exit 2."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from geometry_msgs.msg import Point, Quaternion, Vector3, WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from pip_msgs.msg import BodyKinematics, BodyPose, ContactForces  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from pip_bringup_scripts.processes import stop_process  # noqa: E402
from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until, wait_for_matches  # noqa: E402
from pip_kinematics.core.body import rotations as rot  # noqa: E402
from pip_kinematics.core.body.skeleton import JOINT_NAMES  # noqa: E402
from pip_kinematics.ros.node_common import STREAM_QOS  # noqa: E402

pytestmark = pytest.mark.integration

READY_TIMEOUT = 60.0
FLOW_TIMEOUT = 20.0
TOPICS = {"joint_states": JointState, "odom": Odometry, "grf/left": WrenchStamped, "grf/right": WrenchStamped,
          "contact_forces": ContactForces, "body_pose": BodyPose}


def _ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _standing_kinematics(k: int, nan: bool = False) -> BodyKinematics:
    """Quiet standing, arms down, both feet in contact; stamped on a 60 Hz grid from 200 s."""
    local = np.tile(np.eye(3), (24, 1, 1))
    local[16] = rot.rot_x(-np.deg2rad(80.0))
    local[17] = rot.rot_x(np.deg2rad(80.0))
    q = rot.matrix_to_quat(local)
    if nan:
        q[5] = np.nan
    msg = BodyKinematics(joint_names=list(JOINT_NAMES), contact_probability=[0.95, 0.95])
    msg.header.frame_id = "odom"
    msg.header.stamp.sec = 200 + k // 60
    msg.header.stamp.nanosec = int(round((k % 60) * 1e9 / 60))
    msg.local_rotation = [Quaternion(x=float(a), y=float(b), z=float(c), w=float(d)) for a, b, c, d in q]
    msg.joint_velocity = [Vector3()] * 24
    msg.joint_position = [Point()] * 24
    return msg




CONFIG_YAML = Path(__file__).resolve().parents[2] / "pip_physics" / "config" / "physics.yaml"


def test_parameters_map_onto_the_config_dataclasses():
    from pip_physics.core.config import PhysicsConfig
    from pip_physics.runtime.physics_stage import config_from_params, config_param_specs

    specs = config_param_specs()
    assert config_from_params({s.name: s.default for s in specs}) == PhysicsConfig()
    cfg = config_from_params({"humanoid.mass_kg": 80, "solver.fallback_solver": "", "friction.normal": [0, 0, 1],
                              "gains.dual": False})
    assert cfg.humanoid.mass_kg == 80.0 and cfg.solver.fallback_solver is None and not cfg.gains.dual
    assert cfg.friction.normal == (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="mass_kg"):
        config_from_params({"humanoid.mass_kg": 5.0})


def test_outputs_stamps_frames_nan_and_sigint(start_ros_node, ros_node):
    node, executor = ros_node
    proc = start_ros_node("pip_physics", "physics", ros_args=["--params-file", str(CONFIG_YAML),
                                                               "-p", "warmup_frames:=3"])
    got: dict[str, list] = {t: [] for t in TOPICS}
    subs = [node.create_subscription(t, f"/pip/{name}", got[name].append, STREAM_QOS) for name, t in TOPICS.items()]
    pub = node.create_publisher(BodyKinematics, "/pip/body_kinematics", STREAM_QOS)
    ready = ReadyWatcher(node, ["physics"])
    assert spin_until(executor, lambda: ready.all_ready or proc.poll() is not None, READY_TIMEOUT), proc.read_log()
    assert ready.state["physics"] is True, proc.read_log()
    assert wait_for_matches(executor, [pub] + subs, FLOW_TIMEOUT), proc.read_log()

    n, nan_frame = 12, 8
    sent = []
    for k in range(n):
        msg = _standing_kinematics(k, nan=(k == nan_frame))
        sent.append(_ns(msg.header))
        pub.publish(msg)
        spin_until(executor, lambda: False, 1.0 / 60.0)
    done = lambda: all(len(v) >= n for v in got.values())  # noqa: E731
    assert spin_until(executor, done, FLOW_TIMEOUT), f"{ {k: len(v) for k, v in got.items()} }\n{proc.read_log()}"

    for name, msgs in got.items():
        assert [_ns(m.header) for m in msgs] == sent, name
    js = got["joint_states"][-1]
    assert len(js.name) == len(set(js.name)) == len(js.position) == len(js.velocity) == len(js.effort) == 69
    assert all(math.isfinite(v) for v in js.position)
    odom = got["odom"][-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "pelvis")
    assert [m.header.frame_id for m in (got["grf/left"][-1], got["grf/right"][-1])] == ["l_sole", "r_sole"]
    cf = got["contact_forces"]
    assert cf[nan_frame].solver_status != ContactForces.SOLVER_OK          # invalid input: said, not hidden
    assert cf[-1].fallback_count >= 1 and cf[nan_frame - 1].solver_status == ContactForces.SOLVER_OK
    feet = [c for c in cf[-1].contacts if any(w in c.name for w in ("heel", "toe", "sole"))]
    assert len(feet) == 8 and all(c.name.startswith(("left_", "right_")) for c in feet)
    weight = 70.0 * 9.81
    assert abs(cf[nan_frame - 1].total_force.z - weight) < 0.2 * weight   # standing: the floor carries the body
    grf_z = got["grf/left"][nan_frame - 1].wrench.force.z + got["grf/right"][nan_frame - 1].wrench.force.z
    assert grf_z > 0.5 * weight
    pose = got["body_pose"][-1]
    assert len(pose.joint_position) == 24 and all(math.isfinite(p.z) for p in pose.joint_position)

    assert stop_process(proc, timeout=10.0, kill_timeout=5.0) == 0, proc.read_log()
    log = proc.read_log()
    assert "final counts:" in log and f"out:joint_states={n}" in log and "Traceback" not in log, log


def test_invalid_parameter_exits_2(start_ros_node, wait_exit):
    proc = start_ros_node("pip_physics", "physics", ros_args=["-p", "friction.mu:=-1.0"], name="physics_bad_mu")
    assert wait_exit(proc, READY_TIMEOUT) == 2, proc.read_log()
    assert "mu must be > 0" in proc.read_log(), proc.read_log()


def test_raw_input_and_output_in_process():
    """The node's raw subscription path without DDS: malformed bytes are a counted drop; a good frame's outputs
    are the CDR bytes of the documented types, stamped with the input stamp."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message, serialize_message
    from rclpy.signals import SignalHandlerOptions

    from pip_physics.ros.physics_node import PhysicsNode

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    from tf2_msgs.msg import TFMessage

    node = PhysicsNode(context=ctx, parameter_overrides=[Parameter("warmup_frames", value=1)])
    out = []
    types = {**TOPICS, "/tf": TFMessage}
    for topic, pub in node.pubs.items():
        pub.publish = lambda m, topic=topic: out.append((topic, deserialize_message(m, types[topic])))
    try:
        node._on_kinematics(b"\x00\x01\x00\x00\x05\x00")
        assert node.health.counts["drop:malformed"] == 1 and not out
        node._on_kinematics(serialize_message(_standing_kinematics(0)))
        assert sorted(t for t, _ in out) == sorted(types)
        stamp = _ns(_standing_kinematics(0).header)
        assert all(_ns(m.transforms[0].header if t == "/tf" else m.header) == stamp for t, m in out)
        cf = dict(out)["contact_forces"]
        assert cf.solver_status == ContactForces.SOLVER_OK and len(cf.contacts) > 0
        for k, nan in ((1, False), (2, True), (3, False)):
            node._on_kinematics(serialize_message(_standing_kinematics(k, nan=nan)))
        values = {kv.key: kv.value for kv in node.health.build_diagnostics().status[0].values}
        # the first frame starts the simulation (a reset, no QP); the optimizer's counters are current at once
        assert values["not_ok_frames"] == "1" and values["qp:invalid_input"] == "1", values
        assert (values["qp:frames"], values["qp:ok"], values["qp:fallback"]) == ("3", "2", "1"), values
        assert values["qp:fourth_corner"] == "0" and values["qp:failed"] == "0", values
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _moving_kinematics(k: int) -> BodyKinematics:
    """Standing with knees, hips and elbows bending and the trunk turning (a pose the TF must follow)."""
    msg = _standing_kinematics(k)
    local = np.tile(np.eye(3), (24, 1, 1))
    local[16], local[17] = rot.rot_x(-np.deg2rad(80.0)), rot.rot_x(np.deg2rad(80.0))
    a = 0.4 * np.sin(2 * np.pi * k / 30.0)
    local[0] = rot.rot_z(np.array(a))
    local[1], local[2] = rot.rot_y(np.array(-a)), rot.rot_y(np.array(a / 2))
    local[4], local[5] = rot.rot_y(np.array(abs(a))), rot.rot_y(np.array(abs(a) / 2))
    local[18], local[19] = rot.rot_z(np.array(a)), rot.rot_z(np.array(-a))
    msg.local_rotation = [Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
                          for q in rot.matrix_to_quat(local)]
    return msg


def test_tf_and_robot_description_follow_the_physics_pose(start_ros_node, ros_node):
    """/tf composed from odom down the URDF gives, frame by frame, the joint positions /pip/body_pose publishes;
    /tf_static has the soles; robot_description (latched) reaches a subscriber that joins after the node started
    and is the URDF whose links the tree covers (what RViz's RobotModel needs, no robot_state_publisher)."""
    import xml.etree.ElementTree as ET

    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    from pip_kinematics.ros import msg_conversions as mc
    from pip_kinematics.ros.node_common import LATCHED_QOS

    node, executor = ros_node
    proc = start_ros_node("pip_physics", "physics", ros_args=["-p", "warmup_frames:=3"], name="physics_tf")
    ready = ReadyWatcher(node, ["physics"])
    assert spin_until(executor, lambda: ready.all_ready or proc.poll() is not None, READY_TIMEOUT), proc.read_log()
    tf, tf_static, description, poses = [], [], [], []
    subs = [node.create_subscription(TFMessage, "/tf", tf.append, STREAM_QOS),
            node.create_subscription(TFMessage, "/tf_static", tf_static.append, LATCHED_QOS),
            node.create_subscription(String, "/pip/robot_description", description.append, LATCHED_QOS),
            node.create_subscription(BodyPose, "/pip/body_pose", poses.append, STREAM_QOS)]
    pub = node.create_publisher(BodyKinematics, "/pip/body_kinematics", STREAM_QOS)
    assert wait_for_matches(executor, [pub] + subs, FLOW_TIMEOUT), proc.read_log()
    assert spin_until(executor, lambda: tf_static and description, FLOW_TIMEOUT), proc.read_log()
    n = 30
    for k in range(n):
        pub.publish(_moving_kinematics(k))
        spin_until(executor, lambda: False, 1.0 / 60.0)
    assert spin_until(executor, lambda: len(tf) >= n and len(poses) >= n, FLOW_TIMEOUT), (len(tf), len(poses))

    static = {t.child_frame_id for t in tf_static[-1].transforms}
    by_stamp = {_ns(p.header): p for p in poses}
    worst, moved, first = 0.0, 0.0, None
    for msg in tf:
        stamps = mc.tf_message_to_arrays(msg)[0]
        assert len(set(stamps.tolist())) == 1 and len(msg.transforms) == 70
        world = mc.tf_tree_poses([msg, tf_static[-1]])
        assert "odom" in world and np.array_equal(world["odom"][1], np.zeros(3))
        expected = mc.vectors_to_array(by_stamp[int(stamps[0])].joint_position)
        got = np.array([world[name][1] for name in JOINT_NAMES])
        worst = max(worst, float(np.abs(got - expected).max()))
        first = got if first is None else first
        moved = max(moved, float(np.abs(got - first).max()))    # the body does move: the TF follows it
    assert worst < 1e-6 and moved > 0.05, (worst, moved)
    assert {"l_sole", "r_sole"} <= set(static)
    urdf = description[-1].data
    links = {link.get("name") for link in ET.fromstring(urdf.split("\n", 1)[1]).findall("link")}
    assert links == set(world) - {"odom"}
    assert stop_process(proc, timeout=10.0, kill_timeout=5.0) == 0, proc.read_log()
