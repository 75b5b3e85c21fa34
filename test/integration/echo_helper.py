"""Helper PROCESS for test_node_shells: echoes one of each pip_msgs message type back to the test.

Run as ``python echo_helper.py``: subscribes to ``/pip_test/in/<Type>`` for ImuFrame, BodyKinematics, BodyPose and
ContactForces (ContactPoint travels inside ContactForces), republishes each received message unchanged on
``/pip_test/out/<Type>``, publishes latched ``/pip_test/echo/ready`` = true once set up, exits 0 on SIGINT.
"""

import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import Bool

from pip_msgs.msg import BodyKinematics, BodyPose, ContactForces, ImuFrame
from pip_kinematics.ros.node_common import LATCHED_QOS, STREAM_QOS

TYPES = (ImuFrame, BodyKinematics, BodyPose, ContactForces)


def main() -> int:
    rclpy.init()
    node = rclpy.create_node("echo", namespace="pip_test")
    try:
        pubs = {t.__name__: node.create_publisher(t, f"/pip_test/out/{t.__name__}", STREAM_QOS) for t in TYPES}
        subs = [node.create_subscription(t, f"/pip_test/in/{t.__name__}",
                                         lambda msg, name=t.__name__: pubs[name].publish(msg), STREAM_QOS)
                for t in TYPES]
        ready = node.create_publisher(Bool, "~/ready", LATCHED_QOS)
        ready.publish(Bool(data=True))
        assert subs
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
