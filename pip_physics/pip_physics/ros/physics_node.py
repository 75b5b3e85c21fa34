"""physics node: ``pip_msgs/BodyKinematics`` -> joint states, odometry, ground reaction forces, contacts, pose.

Topics (relative names, default namespace ``/pip``):

- subscribes ``body_kinematics`` (``pip_msgs/BodyKinematics``, reliable keep-last 60)
- publishes, every output with the header STAMP of the BodyKinematics (= of the IMU frame) it came from:

  * ``joint_states`` (``sensor_msgs/JointState``): the 69 revolute joints of the URDF (23 spherical joints x 3,
    URDF order): positions (rad), velocities (rad/s), efforts = joint torques (N*m);
  * ``odom`` (``nav_msgs/Odometry``): ``odom_frame`` -> ``base_frame`` (pelvis) pose; twist = body velocities in
    the pelvis frame (linear m/s, angular rad/s); covariances zero (unknown);
  * ``grf/left``, ``grf/right`` (``geometry_msgs/WrenchStamped``): the ground reaction wrench on each foot, in
    ``l_sole`` / ``r_sole`` about the sole frame's origin (N, N*m);
  * ``contact_forces`` (``pip_msgs/ContactForces``): every contact slot (8 sole corners named
    ``left_heel_right_edge`` ... ``right_toe_left_edge``, then the 14 non-foot joints by joint name), total force,
    centre of pressure, ZMP (centroidal momentum), solver status (OK / FALLBACK / FAILED), solve time, cumulative
    count of non-OK frames;
  * ``body_pose`` (``pip_msgs/BodyPose``): the simulated pose, root translation and global joint positions;
  * ``/tf`` (``tf2_msgs/TFMessage``, with ``publish_tf``): ``odom`` -> ``pelvis`` (the odometry pose) and the
    transform of every joint of the URDF (what robot_state_publisher would broadcast from ``joint_states``);
- once, latched (transient local): ``robot_description`` (``std_msgs/String``: the URDF of the simulated body,
  link names as in ``joint_states``, with visuals) and ``/tf_static`` (the sole frames below the ankles);
  every frame_id (TF included) carries ``frame_prefix`` (docs/frames.md#tf);
- ``physics/ready`` (``std_msgs/Bool``, transient local) once the model is built and warmed up; ``/diagnostics``.

Per frame it runs :class:`pip_physics.runtime.physics_stage.PhysicsStage` (the stage ``pip-process`` runs too). The first frame (and the first after a
stamp gap longer than ``reset_after_gap_s`` or a stamp going backwards) resets the simulation to the received pose
with zero velocity, the pelvis at its x, y (0, 0 at start) and at the height where the lowest sole point touches the
floor. Invalid input values (NaN, non-rotations, ...) reach the optimizer, which answers FALLBACK/FAILED with a safe
state (never silently: ``solver_status`` and the diagnostics say so); a message with the wrong array lengths
cannot be converted and is dropped (``drop:invalid``), bytes that are no BodyKinematics at all (the subscription
is raw, decoded by the stage) as ``drop:malformed``.

Parameters: one per field of :class:`pip_physics.core.config.PhysicsConfig`, named ``<group>.<field>``
(``humanoid.mass_kg``, ``humanoid.height_m``, ``gains.kp_rot``, ``friction.mu``, ``solver.name``, ...; see
``config/physics.yaml``), validated by the config dataclasses themselves; plus the frames and node settings below.
All are read-only (the model is built once at start).
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from pip_kinematics.runtime.graph import GRAPH
from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    NodeHealth,
    NodeReporter,
    NodeUsage,
    StageCallback,
    create_endpoints,
    declare_parameters,
    spin_node,
    wait_for_peers,
)
from pip_physics.runtime.physics_stage import all_parameters, cross_check, stage_from_params

SPEC = GRAPH.node("physics")


class PhysicsNode(Node):
    """The physics node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__(SPEC.name, **kwargs)
        self.params = p = declare_parameters(self, all_parameters(), cross_check=cross_check)
        self.health = NodeHealth(self, inputs=["in:body_kinematics"], period_s=p["diagnostics_period"])
        self.health.set_status(DiagnosticStatus.WARN, "building the model")
        self.report = NodeReporter(self, self.health)
        t0 = time.perf_counter()
        try:
            self.stage = stage_from_params(p)
        except ValueError as exc:
            self.get_logger().error(str(exc))
            raise
        self.config = optimizer_config = self.stage.optimizer.config
        self._on_kinematics = StageCallback(self, "in:body_kinematics",
                                            extra=self._solver_values)
        self.pubs, self.subs = create_endpoints(self, SPEC, {"body_kinematics": self._on_kinematics})
        for topic, message in self.stage.latched_cdr().items():
            self.pubs[topic].publish(message)
        optimizer = self.stage.optimizer
        h = optimizer.humanoid
        self.health.set_value("mass_kg", f"{h.total_mass:.2f}")
        self.health.set_value("solver", optimizer.solver.name)
        joint_model = optimizer_config.humanoid.joint_model
        self.health.set_value("joint_model", joint_model)
        self.get_logger().info(f"model built and warmed up in {time.perf_counter() - t0:.2f} s "
                               f"({h.total_mass:.1f} kg, {optimizer_config.humanoid.height_m:.2f} m, "
                               f"solver {optimizer.solver.name}, joints {joint_model})")
        if joint_model != "spherical":
            self.get_logger().warning(f"humanoid.joint_model={joint_model}: the original's Euler-angle coordinates, "
                                      "for comparison only (the root locks at a heading of +-90 deg)")
        unmatched = wait_for_peers(self, SPEC, self.pubs, self.subs)
        if unmatched:
            self.get_logger().info(f"ready; no peer matched yet ({', '.join(unmatched)})")
        self.health.set_status(DiagnosticStatus.OK, "running")
        self.health.set_ready(True)

    def _solver_values(self) -> dict[str, int]:
        """Frames not OK, and the optimizer's counters as ``qp:<name>`` (``PhysicsStage.solver_counts``)."""
        return {"not_ok_frames": self.stage.not_ok,
                **{f"qp:{k}": v for k, v in self.stage.solver_counts().items()}}


USAGE = NodeUsage(SPEC.name, SPEC.package, __doc__.split("\n\n")[0].replace("``", ""), all_parameters,
                  config="physics.yaml")


def main(args: list[str] | None = None) -> int:
    """``physics [--help] [--ros-args ...]``; ``args``: the command line, program first (default sys.argv)."""
    return spin_node(PhysicsNode, args, USAGE)


if __name__ == "__main__":
    raise SystemExit(main())
