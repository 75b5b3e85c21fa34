"""kinematics node: ``pip_msgs/ImuFrame`` -> ``pip_msgs/BodyKinematics`` (SHELL).

Topics (relative names, default namespace ``/pip``):

- subscribes ``imu_frame`` (``pip_msgs/ImuFrame``, reliable keep-last 10)
- publishes ``body_kinematics`` (``pip_msgs/BodyKinematics``), ``kinematics_pose`` (``pip_msgs/BodyPose``),
  ``kinematics/ready`` (``std_msgs/Bool``, transient local) and ``/diagnostics``

THIS IS A SHELL: no network runs. For every ImuFrame it publishes one BodyKinematics that carries only the input
header and the joint names; ``local_rotation``, ``joint_velocity``, ``joint_position`` and ``contact_probability``
are EMPTY (no estimate is computed, none is faked). Nothing is published on ``kinematics_pose`` yet (a pose needs
an estimate). The estimator (``pip_kinematics.core.estimator``) replaces this in a later issue.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus
from pip_msgs.msg import BodyKinematics, BodyPose, ImuFrame
from rclpy.node import Node

from pip_kinematics.core.skeleton import JOINT_NAMES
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
)


class KinematicsNode(Node):
    """Shell of the kinematics node (see the module docstring for what it does NOT do yet)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("kinematics", **kwargs)
        self.params = declare_parameters(self, PARAMETERS)
        self.health = NodeHealth(self, inputs=["in:imu_frame"], period_s=self.params["diagnostics_period"])
        self.kinematics_pub = self.create_publisher(BodyKinematics, "body_kinematics", STREAM_QOS)
        self.pose_pub = self.create_publisher(BodyPose, "kinematics_pose", STREAM_QOS)
        self.frame_sub = self.create_subscription(ImuFrame, "imu_frame", self._on_frame, STREAM_QOS)
        self.health.set_status(DiagnosticStatus.OK, "node shell: headers forwarded, no estimate computed")
        self.health.set_ready(True)

    def _on_frame(self, frame: ImuFrame) -> None:
        self.health.count("in:imu_frame")
        out = BodyKinematics()
        out.header = frame.header
        out.joint_names = list(JOINT_NAMES)
        self.kinematics_pub.publish(out)
        self.health.count("out:body_kinematics")


def main(args: list[str] | None = None) -> int:
    return spin_node(KinematicsNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
