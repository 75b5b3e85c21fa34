"""The suite's graph, declared once: its nodes in stream order, the topics each takes and publishes, their
message types and QoS. The nodes create their endpoints from it, ``pip-process`` runs its stages in its order and
names its output topics from it, ``pip-pipeline`` and the launch file start its nodes, and the tests check it
against the running nodes (docs/runtime.md).

Names are relative to the namespace (default ``/pip``), except those starting with ``/`` (``/tf``,
``/tf_static``: one TF tree for the whole ROS graph, as tf2 expects; the physics node's ``frame_prefix`` keeps
several bodies apart in it). QoS profiles by name: ``stream`` (reliable, keep last 60,
volatile: the per-frame topics), ``latched`` (reliable, keep last 1, transient local: states late joiners must
see), ``sensor`` (best effort, keep last ``imu_qos_depth``, volatile: REP 145 sensor data). Every node also
publishes ``<node>/ready`` (latched ``std_msgs/Bool``) and ``/diagnostics``.
"""
from __future__ import annotations

from dataclasses import dataclass

from pip_kinematics.core.body.skeleton import IMU_SITES

NAMESPACE = "pip"
QOS_PROFILES = ("stream", "latched", "sensor")


@dataclass(frozen=True)
class TopicSpec:
    name: str        #: relative to the namespace
    type: str        #: ROS type string, ``package/msg/Name``
    qos: str = "stream"

    def __post_init__(self) -> None:
        if self.qos not in QOS_PROFILES:
            raise ValueError(f"{self.name}: unknown QoS profile {self.qos!r}")

    def absolute(self, namespace: str = NAMESPACE) -> str:
        if self.name.startswith("/"):
            return self.name
        return f"/{namespace.strip('/')}/{self.name}" if namespace.strip("/") else f"/{self.name}"


@dataclass(frozen=True)
class NodeSpec:
    name: str
    package: str
    executable: str
    subscribes: tuple[TopicSpec, ...]
    publishes: tuple[TopicSpec, ...]
    main_output: str  #: the relative topic that carries one message per processed frame

    def topic(self, name: str) -> TopicSpec:
        for t in self.subscribes + self.publishes:
            if t.name == name:
                return t
        raise KeyError(f"{self.name} has no topic {name!r}")


@dataclass(frozen=True)
class Graph:
    nodes: tuple[NodeSpec, ...]
    namespace: str = NAMESPACE

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"no node {name!r} in the graph (nodes: {', '.join(self.names)})")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n.name for n in self.nodes)

    def outputs(self, upto: str | None = None) -> dict[str, str]:
        """{absolute topic: type} of everything the nodes publish (only up to node ``upto`` when given)."""
        out: dict[str, str] = {}
        for n in self.nodes:
            out.update({t.absolute(self.namespace): t.type for t in n.publishes})
            if n.name == upto:
                break
        return out

    def link(self, upstream: str, downstream: str) -> str:
        """The absolute topic ``downstream`` takes from ``upstream``."""
        pubs = {t.name for t in self.node(upstream).publishes}
        for t in self.node(downstream).subscribes:
            if t.name in pubs:
                return t.absolute(self.namespace)
        raise KeyError(f"{downstream} takes nothing from {upstream}")


IMU_TYPE = "sensor_msgs/msg/Imu"

GRAPH = Graph((
    NodeSpec("imu_ingest", "pip_kinematics", "imu_ingest",
             subscribes=tuple(TopicSpec(f"imu/{site}", IMU_TYPE, "sensor") for site in IMU_SITES),
             publishes=(TopicSpec("imu_frame", "pip_msgs/msg/ImuFrame"),
                        TopicSpec("calibrated", "std_msgs/msg/Bool", "latched")),
             main_output="imu_frame"),
    NodeSpec("kinematics", "pip_kinematics", "kinematics",
             subscribes=(TopicSpec("imu_frame", "pip_msgs/msg/ImuFrame"),),
             publishes=(TopicSpec("body_kinematics", "pip_msgs/msg/BodyKinematics"),
                        TopicSpec("kinematics_pose", "pip_msgs/msg/BodyPose")),
             main_output="body_kinematics"),
    NodeSpec("physics", "pip_physics", "physics",
             subscribes=(TopicSpec("body_kinematics", "pip_msgs/msg/BodyKinematics"),),
             publishes=(TopicSpec("joint_states", "sensor_msgs/msg/JointState"),
                        TopicSpec("odom", "nav_msgs/msg/Odometry"),
                        TopicSpec("grf/left", "geometry_msgs/msg/WrenchStamped"),
                        TopicSpec("grf/right", "geometry_msgs/msg/WrenchStamped"),
                        TopicSpec("contact_forces", "pip_msgs/msg/ContactForces"),
                        TopicSpec("body_pose", "pip_msgs/msg/BodyPose"),
                        TopicSpec("/tf", "tf2_msgs/msg/TFMessage"),
                        TopicSpec("/tf_static", "tf2_msgs/msg/TFMessage", "latched"),
                        TopicSpec("robot_description", "std_msgs/msg/String", "latched")),
             main_output="joint_states"),
))
"""The three nodes of the suite, in stream order."""
