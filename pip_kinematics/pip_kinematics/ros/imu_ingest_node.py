"""imu_ingest node: six ``sensor_msgs/Imu`` streams -> ``pip_msgs/ImuFrame`` (SHELL).

Topics (relative names, default namespace ``/pip``):

- subscribes ``imu/<site>`` (``sensor_msgs/Imu``, REP 145, sensor-data QoS) for each site of ``sensor_names``
- publishes ``imu_frame`` (``pip_msgs/ImuFrame``, reliable keep-last 10)
- publishes ``calibrated`` (``std_msgs/Bool``, transient local), ``imu_ingest/ready`` (``std_msgs/Bool``,
  transient local) and ``/diagnostics``
- service ``imu_ingest/calibrate`` (``pip_msgs/srv/Calibrate``)

THIS IS A SHELL. It does no synchronisation beyond "one new message from every site", no resampling and no
calibration: each ImuFrame carries the header of the message that completed the set (``frame_id`` replaced by
the ``frame_id`` parameter), the RAW sensor orientations copied as they came, ``free_acceleration`` EMPTY and
``calibrated=False``. The calibration service answers ``accepted=False``. The ingest core
(``pip_kinematics.core.ingest``) replaces all of this in a later issue.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus
from pip_msgs.msg import ImuFrame
from pip_msgs.srv import Calibrate
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool

from pip_kinematics.core.skeleton import IMU_SITES
from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    LATCHED_QOS,
    STREAM_QOS,
    NodeHealth,
    ParamSpec,
    declare_parameters,
    spin_node,
)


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
    ParamSpec("imu_qos_depth", 10, "queue depth of each imu/<site> subscription (sensor-data QoS)",
              min=1, max=1000, read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics messages, s", min=0.05, max=60.0,
              read_only=True),
    ParamSpec("calibration.reference_sensor", "pelvis",
              "site held in the known orientation (x forward, z up) during the HEADING step"),
    ParamSpec("calibration.duration", 3.0, "default averaging window of a calibration step, s",
              min=0.1, max=60.0),
)


def _cross_check(values: dict) -> str | None:
    if values["calibration.reference_sensor"] not in list(values["sensor_names"]):
        return (f"calibration.reference_sensor={values['calibration.reference_sensor']!r} "
                f"is not one of sensor_names {list(values['sensor_names'])}")
    return None


class ImuIngestNode(Node):
    """Shell of the IMU ingest node (see the module docstring for what it does NOT do yet)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("imu_ingest", **kwargs)
        self.params = declare_parameters(self, PARAMETERS, cross_check=_cross_check)
        self.sensor_names = tuple(self.params["sensor_names"])
        self.health = NodeHealth(self, inputs=[f"in:imu/{s}" for s in self.sensor_names],
                                 period_s=self.params["diagnostics_period"])
        self.frame_pub = self.create_publisher(ImuFrame, "imu_frame", STREAM_QOS)
        self.calibrated_pub = self.create_publisher(Bool, "calibrated", LATCHED_QOS)
        self.calibrated_pub.publish(Bool(data=False))
        self._latest: dict[str, Imu] = {}
        self._fresh: set[str] = set()
        qos = QoSProfile(history=qos_profile_sensor_data.history, depth=int(self.params["imu_qos_depth"]),
                         reliability=qos_profile_sensor_data.reliability,
                         durability=qos_profile_sensor_data.durability)
        self.imu_subs = [
            self.create_subscription(Imu, f"imu/{site}", lambda msg, site=site: self._on_imu(site, msg), qos)
            for site in self.sensor_names
        ]
        self.calibrate_srv = self.create_service(Calibrate, "~/calibrate", self._on_calibrate)
        self.health.set_status(DiagnosticStatus.OK, "node shell: raw orientations forwarded, not calibrated")
        self.health.set_ready(True)

    def _on_imu(self, site: str, msg: Imu) -> None:
        self.health.count(f"in:imu/{site}")
        self._latest[site] = msg
        self._fresh.add(site)
        if len(self._fresh) == len(self.sensor_names):
            self._publish_frame(header_from=msg)
            self._fresh.clear()

    def _publish_frame(self, header_from: Imu) -> None:
        frame = ImuFrame()
        frame.header.stamp = header_from.header.stamp
        frame.header.frame_id = self.params["frame_id"]
        frame.sensor_names = list(self.sensor_names)
        frame.orientation = [self._latest[s].orientation for s in self.sensor_names]
        frame.free_acceleration = []
        frame.calibrated = False
        frame.resampled = False
        self.frame_pub.publish(frame)
        self.health.count("out:imu_frame")

    def _on_calibrate(self, request: Calibrate.Request, response: Calibrate.Response) -> Calibrate.Response:
        self.health.count("srv:calibrate")
        if request.step not in (Calibrate.Request.HEADING, Calibrate.Request.TPOSE):
            response.accepted = False
            response.message = f"unknown step {request.step} (HEADING=0, TPOSE=1)"
        elif request.reference_sensor and request.reference_sensor not in self.sensor_names:
            response.accepted = False
            response.message = f"unknown reference_sensor {request.reference_sensor!r}"
        else:
            response.accepted = False
            response.message = "calibration is not implemented in this node shell yet"
        return response


def main(args: list[str] | None = None) -> int:
    return spin_node(ImuIngestNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
