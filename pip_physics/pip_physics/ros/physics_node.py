"""physics node: ``pip_msgs/BodyKinematics`` -> joint states, odometry, ground reaction forces (SHELL).

Topics (relative names, default namespace ``/pip``):

- subscribes ``body_kinematics`` (``pip_msgs/BodyKinematics``, reliable keep-last 10)
- publishes ``joint_states`` (``sensor_msgs/JointState``), ``odom`` (``nav_msgs/Odometry``, ``odom`` -> ``pelvis``),
  ``grf/left`` and ``grf/right`` (``geometry_msgs/WrenchStamped`` in ``l_sole`` / ``r_sole``),
  ``contact_forces`` (``pip_msgs/ContactForces``), ``body_pose`` (``pip_msgs/BodyPose``),
  ``physics/ready`` (``std_msgs/Bool``, transient local) and ``/diagnostics``

THIS IS A SHELL: no optimizer runs. For every BodyKinematics it publishes one JointState that carries only the
input header, with EMPTY name/position/velocity/effort arrays (no joint state is computed, none is faked).
The other publishers exist so that the topology is in place, but nothing is published on them: an Odometry,
wrench, contact or pose message would need computed values. The optimizer (``pip_physics.core``) replaces this.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from pip_msgs.msg import BodyKinematics, BodyPose, ContactForces
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    STREAM_QOS,
    NodeHealth,
    ParamSpec,
    declare_parameters,
    spin_node,
)

PARAMETERS = (
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics messages, s", min=0.05, max=60.0,
              read_only=True),
    ParamSpec("odom_frame", "odom", "world frame: header.frame_id of odom, contact_forces and body_pose",
              read_only=True, check=lambda v: None if v else "odom_frame must not be empty"),
    ParamSpec("base_frame", "pelvis", "child_frame_id of odom (the root body)", read_only=True,
              check=lambda v: None if v else "base_frame must not be empty"),
)


class PhysicsNode(Node):
    """Shell of the physics node (see the module docstring for what it does NOT do yet)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("physics", **kwargs)
        self.params = declare_parameters(self, PARAMETERS)
        self.health = NodeHealth(self, inputs=["in:body_kinematics"], period_s=self.params["diagnostics_period"])
        self.joint_state_pub = self.create_publisher(JointState, "joint_states", 10)
        self.odom_pub = self.create_publisher(Odometry, "odom", 10)
        self.grf_left_pub = self.create_publisher(WrenchStamped, "grf/left", 10)
        self.grf_right_pub = self.create_publisher(WrenchStamped, "grf/right", 10)
        self.contact_pub = self.create_publisher(ContactForces, "contact_forces", 10)
        self.pose_pub = self.create_publisher(BodyPose, "body_pose", 10)
        self.kinematics_sub = self.create_subscription(BodyKinematics, "body_kinematics", self._on_kinematics,
                                                       STREAM_QOS)
        self.health.set_status(DiagnosticStatus.OK, "node shell: headers forwarded, no physics computed")
        self.health.set_ready(True)

    def _on_kinematics(self, msg: BodyKinematics) -> None:
        self.health.count("in:body_kinematics")
        out = JointState()
        out.header = msg.header
        self.joint_state_pub.publish(out)
        self.health.count("out:joint_states")


def main(args: list[str] | None = None) -> int:
    return spin_node(PhysicsNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
