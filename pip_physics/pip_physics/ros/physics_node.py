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
- ``physics/ready`` (``std_msgs/Bool``, transient local) once the model is built and warmed up; ``/diagnostics``.

Per frame it runs :meth:`pip_physics.core.optimizer.PhysicsOptimizer.step`. The first frame (and the first after a
stamp gap longer than ``reset_after_gap_s`` or a stamp going backwards) resets the simulation to the received pose
with zero velocity, the pelvis at its x, y (0, 0 at start) and at the height where the lowest sole point touches the
floor. Invalid input values (NaN, non-rotations, ...) reach the optimizer, which answers FALLBACK/FAILED with a safe
state (never silently: ``solver_status`` and the diagnostics say so); a message with the wrong array lengths
cannot be converted and is dropped (``drop:invalid``), bytes that are no BodyKinematics at all (the subscription
is raw, decoded by :mod:`pip_kinematics.ros.cdr`) as ``drop:malformed``.

Parameters: one per field of :class:`pip_physics.core.config.PhysicsConfig`, named ``<group>.<field>``
(``humanoid.mass_kg``, ``humanoid.height_m``, ``gains.kp_rot``, ``friction.mu``, ``solver.name``, ...; see
``config/physics.yaml``), validated by the config dataclasses themselves; plus the frames and node settings below.
All are read-only (the model is built once at start).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from pip_msgs.msg import BodyKinematics, BodyPose, ContactForces
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pip_kinematics.core import rotations as rot
from pip_kinematics.core.skeleton import JOINT_NAMES, NUM_JOINTS
from pip_kinematics.ros import cdr
from pip_kinematics.ros import msg_conversions as mc
from pip_kinematics.ros.node_common import (
    DEFAULT_NAMESPACE,
    STREAM_QOS,
    NodeHealth,
    NodeUsage,
    ParamSpec,
    declare_parameters,
    spin_node,
)
from pip_physics.core import urdf
from pip_physics.core.config import PhysicsConfig
from pip_physics.core.humanoid import JOINT_MODELS, MASS_MODELS, SOLE_FRAMES
from pip_physics.core.optimizer import PhysicsOptimizer, PhysicsOutput, SolverStatus

# ------------------------------------------------------------------------------ config <-> ROS parameters

#: Descriptions of the PhysicsConfig fields (units as in the dataclasses' docstrings).
CONFIG_DESCRIPTIONS: dict[str, str] = {
    "dt": "time step of the simulation, s (the networks run at 60 Hz)",
    "compute_zmp": "compute the ZMP from the centroidal momentum rate every frame",
    "humanoid.height_m": "subject height, m (builds the skeleton)",
    "humanoid.mass_kg": "subject mass, kg (scales de Leva's segment masses)",
    "humanoid.mass_model": "body mass distribution: de_leva (1996 segments) or pip (the original's point masses)",
    "humanoid.sex": "de Leva table: male or female",
    "humanoid.regularising_inertia": "isotropic inertia of massless bodies, kg*m^2",
    "humanoid.anthropometry_csv": "de Leva CSV file; empty: the shared data's table",
    "humanoid.joint_model": "body coordinates: spherical (singularity-free) or pip_euler (the original's Euler "
                            "angles, to compare with it)",
    "gains.kp_rot": "rotation PD stiffness, 1/s^2",
    "gains.kd_rot": "rotation PD damping, 1/s",
    "gains.kp_lin": "position PD stiffness, 1/s^2",
    "gains.kd_lin": "position PD damping, 1/s",
    "gains.dual": "dual PD (rotation + position); false: rotation PD only (the paper's single-PD ablation)",
    "weights.rotation": "QP weight of the rotation tracking term",
    "weights.position": "QP weight of the joint-position tracking term (root, trunk, legs)",
    "weights.position_arms": "QP weight of the joint-position tracking term of the arm joints",
    "weights.force": "QP weight of the height-weighted contact force penalty, 1/m^2",
    "weights.force_min_height": "smallest height used in the force penalty, m",
    "weights.root_residual": "QP weight of the non-physical root residual force/torque",
    "weights.joint_torque": "QP weight of the joint torques",
    "weights.acceleration_regulariser": "small weight on all joint accelerations (keeps the QP convex)",
    "contact.foot_prob_on": "contact probability above which a low foot enters contact",
    "contact.foot_prob_off": "contact probability below which a foot leaves contact",
    "contact.foot_height_on": "lowest sole point height below which a foot may enter contact, m",
    "contact.foot_height_off": "lowest sole point height above which a foot leaves contact, m",
    "contact.penetration_height": "a sole point at or below this height is always in contact, m",
    "contact.joint_height_on": "non-foot joint height at or below which it touches the floor, m",
    "contact.joint_height_off": "non-foot joint height above which it leaves the floor, m",
    "friction.mu": "Coulomb friction coefficient",
    "friction.num_facets": "facets of the linearised friction cone (>= 3)",
    "friction.inner": "inscribed (true) or circumscribed (false) friction pyramid",
    "friction.normal": "contact normal (x, y, z) of the floor",
    "friction.facet_offset": "rotation of the friction pyramid about the normal, rad",
    "velocity.foot_probability_cap": "contact probability at which a foot's velocity bound is smallest",
    "velocity.foot_probability_floor": "smallest contact probability used in the foot velocity bound",
    "velocity.foot_lock_speed": "foot velocity bound at full contact probability, m/s",
    "velocity.nonfoot_sliding_speed": "horizontal speed bound of non-foot contacts, m/s",
    "velocity.max_vertical_speed": "upper vertical speed bound of non-foot contacts, m/s",
    "velocity.slack": "slack added to the upper foot velocity bounds, m/s",
    "velocity.foot_anchor": "point whose horizontal velocity a foot's bound applies to: ball (toe base), sole_centre "
                            "or edge",
    "velocity.foot_edge_height": "heel-toe height difference at which the edge anchor sits fully on an edge, m",
    "velocity.foot_roll_height": "reference heel-toe height difference for a full roll of a held foot, m (0: off)",
    "velocity.foot_roll_speed": "upward speed allowed to the sole edge leaving the floor at full roll, m/s",
    "velocity.foot_pivot_rate": "yaw rate a held foot may pivot at towards the reference heading, rad/s (0: off)",
    "velocity.foot_pivot_angle": "foot heading error for the full pivot allowance, rad",
    "solver.name": "QP solver: daqp, osqp or quadprog",
    "solver.osqp_eps": "OSQP absolute and relative tolerance",
    "solver.daqp_primal_tol": "DAQP primal feasibility tolerance",
    "solver.fallback_solver": "solver tried once when the primary fails; empty: none",
    "fallback.max_solution_norm": "a QP solution with |x|_inf above this is rejected",
    "fallback.max_equality_residual": "largest accepted equation-of-motion residual, N or N*m",
    "fallback.max_friction_violation": "largest accepted friction cone violation, N",
    "fallback.max_velocity_violation": "largest accepted velocity bound violation, m/s",
    "fallback.max_bound_violation": "largest accepted force on an inactive contact, N",
    "fallback.max_reference_speed": "reference joint speeds above this are invalid input, m/s",
    "fallback.rotation_tolerance": "|R^T R - I| above this makes an input rotation invalid",
}

CONFIG_CHOICES: dict[str, tuple] = {
    "humanoid.mass_model": MASS_MODELS,
    "humanoid.sex": ("male", "female"),
    "humanoid.joint_model": JOINT_MODELS,
    "solver.name": ("daqp", "osqp", "quadprog"),
    "velocity.foot_anchor": ("ball", "sole_centre", "edge"),
    "solver.fallback_solver": ("", "daqp", "osqp", "quadprog"),
}


def _leaf_fields(config, prefix: str = ""):
    """(dotted name, value, field) of every non-dataclass field of ``config``, recursively."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield from _leaf_fields(value, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", value, f


def _to_param_value(value: Any) -> Any:
    if value is None:
        return ""          # optional strings/paths: empty = None
    if isinstance(value, tuple):
        return [float(v) for v in value]
    return value


def config_param_specs(config: PhysicsConfig | None = None) -> list[ParamSpec]:
    """One read-only :class:`ParamSpec` per PhysicsConfig field (defaults: ``config``'s values)."""
    config = config or PhysicsConfig()
    specs = []
    for name, value, _ in _leaf_fields(config):
        specs.append(ParamSpec(name, _to_param_value(value),
                               CONFIG_DESCRIPTIONS.get(name, f"PhysicsConfig.{name}"),
                               choices=CONFIG_CHOICES.get(name, ()), read_only=True))
    return specs


def config_from_params(values: dict[str, Any], base: PhysicsConfig | None = None) -> PhysicsConfig:
    """A PhysicsConfig from ``<group>.<field>`` values (missing names keep ``base``'s values). Raises ValueError
    (the dataclasses' own validation) for invalid values."""
    base = base or PhysicsConfig()

    def build(obj, prefix: str):
        changes = {}
        for f in dataclasses.fields(obj):
            cur = getattr(obj, f.name)
            name = f"{prefix}{f.name}"
            if dataclasses.is_dataclass(cur):
                changes[f.name] = build(cur, name + ".")
            elif name in values:
                v = values[name]
                if cur is None or (isinstance(v, str) and v == "" and "None" in str(f.type)):
                    v = None if v in ("", None) else v
                elif isinstance(cur, tuple):
                    v = tuple(float(x) for x in v)
                elif isinstance(cur, bool):
                    v = bool(v)
                elif isinstance(cur, float) and isinstance(v, int):
                    v = float(v)
                changes[f.name] = v
        try:
            return dataclasses.replace(obj, **changes)
        except TypeError as exc:
            raise ValueError(f"{prefix.rstrip('.') or 'config'}: {exc}") from None

    return build(base, "")


# ------------------------------------------------------------------------------------------ conversions
# The node takes and publishes CDR bytes (pip_kinematics.ros.cdr, held to msg_conversions by the tests); the
# JointState values come from pip_physics.core.urdf (the URDF's revolute layout).


def _safe_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of quaternions (n, 4) xyzw; rows that are not finite or have zero norm become NaN
    matrices (the optimizer then reports the frame as invalid input instead of this conversion crashing)."""
    out = np.full((len(q), 3, 3), np.nan)
    n = np.linalg.norm(q, axis=1)
    ok = np.all(np.isfinite(q), axis=1) & (n > 1e-9)
    if np.any(ok):
        out[ok] = rot.quat_to_matrix(q[ok] / n[ok, None])
    return out


def body_kinematics_arrays(k: mc.BodyKinematicsArrays):
    """((local_rot (24, 3, 3), joint_velocity (24, 3) m/s world, contact_probability (2,)) in JOINT_NAMES order,
    "") of a BodyKinematics' arrays, or (None, reason) when they cannot be used (wrong names or lengths).
    Non-finite VALUES pass through: the optimizer's own validation answers them with a FALLBACK/FAILED status."""
    names = list(k.joint_names) or list(JOINT_NAMES)
    if sorted(names) != sorted(JOINT_NAMES):
        return None, f"joint_names are not the {NUM_JOINTS} skeleton joints ({len(names)} names)"
    if len(k.local_rotation) != NUM_JOINTS or len(k.joint_velocity) != NUM_JOINTS:
        return None, (f"{len(k.local_rotation)} rotations and {len(k.joint_velocity)} velocities, expected "
                      f"{NUM_JOINTS}")
    if len(k.contact_probability) != 2:
        return None, f"{len(k.contact_probability)} contact probabilities, expected 2"
    order = [names.index(j) for j in JOINT_NAMES]
    return (_safe_matrices(k.local_rotation[order]), k.joint_velocity[order], k.contact_probability), ""


@dataclasses.dataclass(frozen=True)
class PhysicsFrames:
    """frame_ids of the physics outputs."""

    odom: str = "odom"
    base: str = "pelvis"
    soles: tuple[str, str] = SOLE_FRAMES


def physics_cdr(stamp: int, out: PhysicsOutput, fallback_count: int, frames: PhysicsFrames = PhysicsFrames()
                ) -> dict[str, bytes]:
    """The node's output messages of one PhysicsOutput as the CDR bytes it publishes (types
    :data:`OUTPUT_TYPES`), keyed by relative topic name, every header stamped ``stamp`` (ns; frame_ids per
    :class:`PhysicsFrames`, JointState's empty)."""
    local_q = rot.matrix_to_quat(out.local_rotation)
    js = urdf.to_joint_state(out.local_rotation, out.angular_velocity, out.joint_torque)
    msgs: dict[str, bytes] = {
        "joint_states": cdr.joint_state_cdr(stamp, js.name, js.position, js.velocity, js.effort),
        # free-flyer velocity v[0:6] = (linear, angular) of the pelvis in the PELVIS frame: the odometry twist
        "odom": cdr.odometry_cdr(stamp, out.root_translation, local_q[0], out.v[0:3], out.v[3:6],
                                 frame_id=frames.odom, child_frame_id=frames.base),
    }
    for side, frame_id, w in zip(("left", "right"), frames.soles, out.foot_wrench_sole):
        msgs[f"grf/{side}"] = cdr.wrench_cdr(stamp, w[:3], w[3:], frame_id=frame_id)
    msgs["contact_forces"] = cdr.contact_forces_cdr(
        stamp, out.contact_names, out.contact_points, out.contact_forces, out.in_contact,
        total_force=out.ground_reaction_force, center_of_pressure=out.centre_of_pressure,
        zero_moment_point=out.zmp, solver_status=int(out.status), solve_time=float(out.solve_time),
        fallback_count=int(fallback_count), frame_id=frames.odom)
    msgs["body_pose"] = cdr.body_pose_cdr(stamp, JOINT_NAMES, local_q, out.root_translation, out.joint_positions,
                                          frame_id=frames.odom)
    return msgs


#: Message type of each output topic (relative names).
OUTPUT_TYPES = {"joint_states": JointState, "odom": Odometry, "grf/left": WrenchStamped,
                "grf/right": WrenchStamped, "contact_forces": ContactForces, "body_pose": BodyPose}


# ------------------------------------------------------------------------------------------------- stage


class PhysicsStage:
    """The node's per-frame logic without ROS: reset on the first frame (and after gaps / restarts), then
    :meth:`PhysicsOptimizer.step`; counts non-OK frames (the ContactForces ``fallback_count``).

    ``reset_after_gap_s``: a stamp gap longer than this (s) restarts the simulation from the received pose at the
    current x, y. ``initial_root_xy`` (2,) m: where the pelvis starts (z: feet on the floor).
    """

    def __init__(self, optimizer: PhysicsOptimizer, reset_after_gap_s: float = 0.5,
                 initial_root_xy=(0.0, 0.0)) -> None:
        self.optimizer = optimizer
        self.reset_after_gap_s = float(reset_after_gap_s)
        self.initial_root_xy = np.asarray(initial_root_xy, dtype=np.float64).reshape(2)
        self.not_ok = 0
        self.resets = 0
        self._last_ns: int | None = None
        self._xy = self.initial_root_xy.copy()

    def restart(self) -> None:
        """Forget the stream: the next frame resets the simulation at ``initial_root_xy``."""
        self._last_ns = None
        self._xy = self.initial_root_xy.copy()

    def _reset(self, local_rot: np.ndarray, xy: np.ndarray) -> PhysicsOutput:
        opt = self.optimizer
        out = opt.reset(local_rot)        # pelvis height: lowest sole point on the floor
        if np.any(xy != 0.0):
            out = opt.reset(local_rot, np.array([xy[0], xy[1], out.root_translation[2]]))
        self.resets += 1
        return out

    def step(self, local_rot: np.ndarray, joint_velocity: np.ndarray, contact_probability: np.ndarray,
             stamp_ns: int) -> PhysicsOutput:
        """One frame; raises ValueError only when a (re)set is due and ``local_rot`` is not a finite pose."""
        stamp_ns = int(stamp_ns)
        last = self._last_ns
        due = last is None or stamp_ns < last or stamp_ns - last > self.reset_after_gap_s * 1e9
        if due:
            xy = self._xy if last is not None else self.initial_root_xy
            out = self._reset(local_rot, xy)
        else:
            out = self.optimizer.step(local_rot, joint_velocity, contact_probability)
        if out.status != SolverStatus.OK:
            self.not_ok += 1
        self._xy = np.array(out.root_translation[:2])
        self._last_ns = stamp_ns
        return out


# ---------------------------------------------------------------------------------------------- the node


def _non_empty(name: str):
    return lambda v: None if v else f"{name} must not be empty"


NODE_PARAMETERS = (
    ParamSpec("odom_frame", "odom", "world frame: header.frame_id of odom, contact_forces and body_pose",
              read_only=True, check=_non_empty("odom_frame")),
    ParamSpec("base_frame", "pelvis", "child_frame_id of odom (the root body)", read_only=True,
              check=_non_empty("base_frame")),
    ParamSpec("left_sole_frame", SOLE_FRAMES[0], "frame_id of grf/left", read_only=True,
              check=_non_empty("left_sole_frame")),
    ParamSpec("right_sole_frame", SOLE_FRAMES[1], "frame_id of grf/right", read_only=True,
              check=_non_empty("right_sole_frame")),
    ParamSpec("reset_after_gap_s", 0.5, "a stamp gap longer than this restarts the simulation from the received "
              "pose, s", min=0.001, max=3600.0, read_only=True),
    ParamSpec("warmup_frames", 10, "quiet-standing frames simulated before ready", min=0, max=10000,
              read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics messages, s", min=0.05, max=60.0,
              read_only=True),
)


def default_params_yaml() -> str:
    """The text of ``config/physics.yaml``: every parameter with its description and default. Regenerate the file
    after a default changes: ``python -c "from pip_physics.ros.physics_node import default_params_yaml as f;
    print(f(), end='')" > pip_physics/config/physics.yaml`` (a test compares the file with the defaults)."""

    def fmt(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return v if v else '""'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(float(x)) for x in v) + "]"
        if isinstance(v, float):
            text = repr(v)
            mant, _, exp = text.partition("e")
            return f"{mant}.0e{exp}" if exp and "." not in mant else text   # YAML 1.1 needs the dot
        return str(v)

    lines = ["# Parameters of the physics node (pip_physics). Values shown are the defaults; all are read-only "
             "(given at",
             "# start: ros2 run pip_physics physics --ros-args --params-file this.yaml, or -p name:=value).",
             "# The <group>.<field> parameters are the fields of pip_physics.core.config.PhysicsConfig, validated "
             "by the",
             "# config dataclasses (an invalid value: one error line, exit status 2). Generated by",
             "# pip_physics.ros.physics_node.default_params_yaml().",
             "/**/physics:", "  ros__parameters:"]
    group = None
    for s in list(NODE_PARAMETERS) + config_param_specs():
        g = s.name.split(".")[0] if "." in s.name else "node"
        if g != group:
            lines.append(f"    # --- {g}")
            group = g
        extra = []
        if s.min is not None or s.max is not None:
            extra.append(f"{s.min:g}..{s.max:g}")
        if s.choices:
            extra.append("one of " + ", ".join('""' if c == "" else str(c) for c in s.choices))
        lines.append(f"    # {s.description}" + (f" ({'; '.join(extra)})" if extra else ""))
        lines.append(f"    {s.name}: {fmt(s.default)}")
    return "\n".join(lines) + "\n"


def _config_cross_check(values: dict[str, Any]) -> str | None:
    try:
        config_from_params(values)
    except ValueError as exc:
        return str(exc)
    return None


class PhysicsNode(Node):
    """The physics node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)
        super().__init__("physics", **kwargs)
        specs = list(NODE_PARAMETERS) + config_param_specs()
        self.params = p = declare_parameters(self, specs, cross_check=_config_cross_check)
        self.health = NodeHealth(self, inputs=["in:body_kinematics"], period_s=p["diagnostics_period"])
        self.health.set_status(DiagnosticStatus.WARN, "building the model")
        t0 = time.perf_counter()
        self.config = config_from_params(p)
        try:
            optimizer = PhysicsOptimizer(self.config)
        except (ValueError, FileNotFoundError, OSError) as exc:   # e.g. the anthropometry table is missing
            self.get_logger().error(f"cannot build the physics model: {exc}")
            raise ValueError(f"cannot build the physics model: {exc}") from None
        self.stage = PhysicsStage(optimizer, reset_after_gap_s=p["reset_after_gap_s"])
        self.frames = PhysicsFrames(p["odom_frame"], p["base_frame"], (p["left_sole_frame"], p["right_sole_frame"]))
        self._warm_up(int(p["warmup_frames"]))
        self._step_ms: list[float] = []
        self.pubs = {topic: self.create_publisher(t, topic, STREAM_QOS) for topic, t in OUTPUT_TYPES.items()}
        self.kinematics_sub = self.create_subscription(BodyKinematics, "body_kinematics", self._on_kinematics,
                                                       STREAM_QOS, raw=True)
        h = optimizer.humanoid
        self.health.set_value("mass_kg", f"{h.total_mass:.2f}")
        self.health.set_value("solver", optimizer.solver.name)
        joint_model = self.config.humanoid.joint_model
        self.health.set_value("joint_model", joint_model)
        self.get_logger().info(f"model built and warmed up in {time.perf_counter() - t0:.2f} s "
                               f"({h.total_mass:.1f} kg, {self.config.humanoid.height_m:.2f} m, "
                               f"solver {optimizer.solver.name}, joints {joint_model})")
        if joint_model != "spherical":
            self.get_logger().warning(f"humanoid.joint_model={joint_model}: the original's Euler-angle coordinates, "
                                      "for comparison only (the root locks at a heading of +-90 deg)")
        self.health.set_status(DiagnosticStatus.OK, "running")
        self.health.set_ready(True)

    def _warm_up(self, frames: int) -> None:
        """Quiet standing for ``frames`` frames (solver set-up, caches), then forget the stream."""
        if frames <= 0:
            return
        opt = self.stage.optimizer
        pose = opt.humanoid.standing_pose()
        opt.reset(pose)
        for _ in range(frames):
            opt.step(pose, np.zeros((NUM_JOINTS, 3)), np.ones(2))
        self.stage.restart()

    def _on_kinematics(self, data: bytes) -> None:
        self.health.count("in:body_kinematics")
        log = self.get_logger()
        msg = self.health.decode(cdr.read_body_kinematics, data, "BodyKinematics")
        if msg is None:
            return
        arrays, why = body_kinematics_arrays(msg)
        if arrays is None:
            self.health.count("drop:invalid")
            log.warning(f"dropping BodyKinematics: {why}", throttle_duration_sec=5.0)
            return
        stage = self.stage
        resets = stage.resets
        t0 = time.perf_counter()
        try:
            stamp = msg.stamp_ns
            out = stage.step(*arrays, stamp)
        except ValueError as exc:  # a reset was due but the pose is not usable: wait for a good frame
            self.health.count("drop:invalid")
            log.warning(f"cannot start the simulation from this frame: {exc}", throttle_duration_sec=5.0)
            return
        self._step_ms.append((time.perf_counter() - t0) * 1e3)
        if stage.resets != resets:
            self.health.count("reset")
        if out.status != SolverStatus.OK:
            self.health.count(f"status:{out.status.name}")
            log.warning(f"solver status {out.status.name}: {out.status_detail}", throttle_duration_sec=5.0)
        for topic, m in physics_cdr(stamp, out, stage.not_ok, self.frames).items():
            self.pubs[topic].publish(m)
            self.health.count(f"out:{topic}")
        if len(self._step_ms) >= 120:
            ms = np.array(self._step_ms)
            self.health.set_value("step_ms_median", f"{np.median(ms):.3f}")
            self.health.set_value("step_ms_max", f"{ms.max():.3f}")
            self.health.set_value("not_ok_frames", stage.not_ok)
            self._step_ms.clear()


USAGE = NodeUsage("physics", "pip_physics", __doc__.split("\n\n")[0].replace("``", ""),
                  lambda: list(NODE_PARAMETERS) + config_param_specs(), config="physics.yaml")


def main(args: list[str] | None = None) -> int:
    """``physics [--help] [--ros-args ...]``; ``args``: the command line, program first (default sys.argv)."""
    return spin_node(PhysicsNode, args, USAGE)


if __name__ == "__main__":
    raise SystemExit(main())
