"""The physics stage: ``pip_msgs/BodyKinematics`` bytes in, joint states, odometry, ground reaction forces,
contacts and the simulated pose out (CDR bytes), with its state (the simulated body, the stream's last stamp).
No ROS: the ``physics`` node and ``pip-process`` run this same object (docs/runtime.md).

Per frame it runs :meth:`pip_physics.core.optimizer.PhysicsOptimizer.step`. The first frame (and the first after a
stamp gap longer than ``reset_after_gap_s`` or a stamp going backwards) resets the simulation to the received pose
with zero velocity, the pelvis at its x, y (``initial_root_xy`` at start) and at the height where the lowest sole
point touches the floor. Invalid values (NaN, non-rotations, ...) reach the optimizer, which answers
FALLBACK/FAILED with a safe state (``status:<name>`` counted); a message with the wrong array lengths is dropped
(``drop:invalid``), bytes that are no BodyKinematics at all as ``drop:malformed``.

Parameters: one per field of :class:`pip_physics.core.config.PhysicsConfig`, named ``<group>.<field>``
(:func:`config_param_specs`, validated by the config dataclasses themselves), plus :data:`NODE_PARAMETERS`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.body.skeleton import JOINT_NAMES, NUM_JOINTS
from pip_kinematics.runtime import cdr
from pip_kinematics.runtime.messages import BodyKinematicsArrays
from pip_kinematics.runtime.params import ConfigError, ParamSpec
from pip_kinematics.runtime.report import Reporter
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
    "weights.rotation_ankles": "QP weight of the rotation tracking term of the ankles (the networks do not "
                               "estimate them)",
    "weights.position": "QP weight of the joint-position tracking term (root, trunk, legs)",
    "weights.position_arms": "QP weight of the joint-position tracking term of the arm joints",
    "weights.force": "QP weight of the height-weighted contact force penalty, 1/m^2",
    "weights.force_min_height": "smallest height used in the force penalty, m",
    "weights.root_residual": "QP weight of the non-physical root residual force",
    "weights.root_residual_torque": "QP weight of the non-physical root residual torque",
    "weights.joint_torque": "QP weight of the joint torques",
    "weights.acceleration_regulariser": "small weight on all joint accelerations (keeps the QP convex)",
    "contact.foot_prob_on": "contact probability above which a low foot enters contact",
    "contact.foot_prob_off": "contact probability below which a foot leaves contact",
    "contact.foot_height_on": "lowest sole point height below which a foot may enter contact, m",
    "contact.foot_height_off": "lowest sole point height above which a foot leaves contact, m",
    "contact.penetration_height": "a sole point at or below this height is always in contact, m",
    "contact.joint_height_on": "non-foot joint height at or below which it touches the floor, m",
    "contact.joint_height_off": "non-foot joint height above which it leaves the floor, m",
    "contact.start_hold_frames": "frames after a (re)start in which a foot in contact leaves only by height",
    "contact.hand_over": "a foot whose probability fell keeps supporting the body until the other foot, whose "
                         "probability is above foot_prob_on, is down",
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
    "velocity.bound_swing_feet": "bound the velocity of a foot in the air by its contact probability too (the "
                                 "original); false: a swing foot is only kept above the floor",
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
            raise ConfigError(f"{prefix.rstrip('.') or 'config'}: {exc}") from None

    return build(base, "")


# ------------------------------------------------------------------------------------------ conversions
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


def body_kinematics_arrays(k: BodyKinematicsArrays):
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
    """frame_ids of the physics outputs: the world (``odom``), the root link (``base``, the URDF's pelvis), the
    sole links; ``prefix`` goes before every frame_id published, TF included (several bodies in one TF tree:
    "alice/" gives alice/odom -> alice/pelvis -> ...; the URDF keeps the plain names, as robot_state_publisher's
    frame_prefix does)."""

    odom: str = "odom"
    base: str = "pelvis"
    soles: tuple[str, str] = SOLE_FRAMES
    prefix: str = ""

    def tf(self, name: str) -> str:
        return self.prefix + name


class BodyTf:
    """The simulated body's TF (docs/frames.md#tf): per frame ``odom`` -> ``base`` (the odometry pose) and the
    transform of every revolute joint of the URDF (robot_state_publisher's), constant sole frames on
    ``/tf_static``; every frame_id with the prefix."""

    def __init__(self, humanoid, frames: PhysicsFrames) -> None:
        self.tree = tree = urdf.TransformTree(humanoid, frames.base, frames.soles)
        self._moving = cdr.TfMessageEncoder([frames.tf(frames.odom)] + [frames.tf(n) for n in tree.revolute_parents],
                                            [frames.tf(frames.base)] + [frames.tf(n) for n in tree.revolute_children])
        self._static = cdr.TfMessageEncoder([frames.tf(n) for n in tree.fixed_parents],
                                            [frames.tf(n) for n in tree.fixed_children])
        self._translations = np.vstack([np.zeros((1, 3)), tree.revolute_translations])
        self._rotations = np.zeros((len(self._translations), 4))

    def moving(self, stamp: int, root_translation: np.ndarray, root_quaternion: np.ndarray,
               joint_position: np.ndarray) -> bytes:
        """``/tf`` of one frame: root pose (m, quaternion x, y, z, w in ``odom``), JointState positions (rad)."""
        self._translations[0] = root_translation
        self._rotations[0] = root_quaternion
        self._rotations[1:] = self.tree.revolute_rotations(joint_position)
        return self._moving.encode(stamp, self._translations, self._rotations)

    def static(self) -> bytes:
        """``/tf_static``: the sole frames below the ankles (stamp 0: valid at all times)."""
        n = len(self.tree.fixed_children)
        return self._static.encode(0, self.tree.fixed_translations, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))


def physics_cdr(stamp: int, out: PhysicsOutput, fallback_count: int, frames: PhysicsFrames = PhysicsFrames(),
                tf: BodyTf | None = None) -> dict[str, bytes]:
    """The node's output messages of one PhysicsOutput as the CDR bytes it publishes (types: the physics node's
    topics in pip_kinematics.runtime.graph), keyed by topic name (relative, ``/tf`` absolute), every header
    stamped ``stamp`` (ns; frame_ids per :class:`PhysicsFrames`, JointState's empty); ``/tf`` when ``tf`` is
    given."""
    local_q = rot.matrix_to_quat(out.local_rotation)
    js = urdf.to_joint_state(out.local_rotation, out.angular_velocity, out.joint_torque)
    odom, f = frames.tf(frames.odom), frames.tf
    msgs: dict[str, bytes] = {
        "joint_states": cdr.joint_state_cdr(stamp, js.name, js.position, js.velocity, js.effort),
        # free-flyer velocity v[0:6] = (linear, angular) of the pelvis in the PELVIS frame: the odometry twist
        "odom": cdr.odometry_cdr(stamp, out.root_translation, local_q[0], out.v[0:3], out.v[3:6],
                                 frame_id=odom, child_frame_id=f(frames.base)),
    }
    for side, frame_id, w in zip(("left", "right"), frames.soles, out.foot_wrench_sole):
        msgs[f"grf/{side}"] = cdr.wrench_cdr(stamp, w[:3], w[3:], frame_id=f(frame_id))
    msgs["contact_forces"] = cdr.contact_forces_cdr(
        stamp, out.contact_names, out.contact_points, out.contact_forces, out.in_contact,
        total_force=out.ground_reaction_force, center_of_pressure=out.centre_of_pressure,
        zero_moment_point=out.zmp, solver_status=int(out.status), solve_time=float(out.solve_time),
        fallback_count=int(fallback_count), frame_id=odom)
    msgs["body_pose"] = cdr.body_pose_cdr(stamp, JOINT_NAMES, local_q, out.root_translation, out.joint_positions,
                                          frame_id=odom)
    if tf is not None:
        msgs["/tf"] = tf.moving(stamp, out.root_translation, local_q[0], js.position)
    return msgs


# ------------------------------------------------------------------------------------------------- stage


class PhysicsStage:
    """Reset on the first frame (and after gaps / restarts), then :meth:`PhysicsOptimizer.step`; counts non-OK
    frames (the ContactForces ``fallback_count``); :meth:`step` on arrays, :meth:`handle` on message bytes.

    ``reset_after_gap_s``: a stamp gap longer than this (s) restarts the simulation from the received pose at the
    current x, y, with the received root velocity (joints at rest; a velocity that is not finite or faster than
    ``fallback.max_reference_speed`` is not used). ``initial_root_xy`` (2,) m: where the pelvis starts (z: feet on
    the floor). ``publish_tf``: every frame also gives ``/tf`` (:class:`BodyTf`).
    """

    def __init__(self, optimizer: PhysicsOptimizer, reset_after_gap_s: float = 0.5,
                 initial_root_xy=(0.0, 0.0), frames: PhysicsFrames = PhysicsFrames(),
                 publish_tf: bool = True) -> None:
        self.optimizer = optimizer
        self.frames = frames
        self.tf = BodyTf(optimizer.humanoid, frames) if publish_tf else None
        self.reset_after_gap_s = float(reset_after_gap_s)
        self.initial_root_xy = np.asarray(initial_root_xy, dtype=np.float64).reshape(2)
        self.not_ok = 0
        self.resets = 0
        self._counts_before_reset: dict[str, int] = {}
        self._last_ns: int | None = None
        self._xy = self.initial_root_xy.copy()

    def restart(self) -> None:
        """Forget the stream: the next frame resets the simulation at ``initial_root_xy``."""
        self._last_ns = None
        self._xy = self.initial_root_xy.copy()

    def solver_counts(self) -> dict[str, int]:
        """The optimizer's counters (``PhysicsOptimizer.counters``: frames, OK / FALLBACK / FAILED, invalid inputs,
        fallback solver, equality-only, kinematic steps, fourth-corner re-solves) summed over every (re)start since
        the warm-up; the optimizer's own counters restart with each reset."""
        before = self._counts_before_reset
        return {k: before.get(k, 0) + v for k, v in self.optimizer.counters.items()}

    def _reset(self, local_rot: np.ndarray, joint_velocity: np.ndarray, xy: np.ndarray) -> PhysicsOutput:
        opt = self.optimizer
        self._counts_before_reset = self.solver_counts()
        out = opt.reset(local_rot)        # pelvis height: lowest sole point on the floor
        v0 = np.asarray(joint_velocity[0], dtype=np.float64)
        usable = np.all(np.isfinite(v0)) and 0.0 < np.linalg.norm(v0) <= opt.config.fallback.max_reference_speed
        velocity = opt.reference_velocity(local_rot, local_rot, v0) if usable else None
        if np.any(xy != 0.0) or velocity is not None:
            out = opt.reset(local_rot, np.array([xy[0], xy[1], out.root_translation[2]]), velocity=velocity)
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
            out = self._reset(local_rot, joint_velocity, xy)
        else:
            out = self.optimizer.step(local_rot, joint_velocity, contact_probability)
        if out.status != SolverStatus.OK:
            self.not_ok += 1
        self._xy = np.array(out.root_translation[:2])
        self._last_ns = stamp_ns
        return out

    def latched_cdr(self) -> dict[str, bytes]:
        """The messages published once, latched (transient local): ``robot_description`` (the URDF of the
        simulated body, :func:`pip_physics.core.urdf.humanoid_urdf`, as ``std_msgs/String``) and, with TF,
        ``/tf_static``."""
        f = self.frames
        msgs = {"robot_description": cdr.string_cdr(urdf.humanoid_urdf(self.optimizer.humanoid, root_link=f.base,
                                                                        sole_links=f.soles))}
        if self.tf is not None:
            msgs["/tf_static"] = self.tf.static()
        return msgs

    def warm_up(self, frames: int) -> None:
        """Quiet standing for ``frames`` frames (solver set-up, caches), then forget the stream."""
        if frames <= 0:
            return
        opt = self.optimizer
        pose = opt.humanoid.standing_pose()
        opt.reset(pose)
        for _ in range(frames):
            opt.step(pose, np.zeros((NUM_JOINTS, 3)), np.ones(2))
        opt.reset(pose)     # the warm-up frames are not the stream's: its counters start at zero
        self._counts_before_reset = {}
        self.restart()

    def handle(self, data: bytes, report: Reporter) -> tuple[dict[str, bytes], PhysicsOutput | None]:
        """One BodyKinematics as CDR bytes -> ({relative topic: CDR bytes} to publish, the output or None when
        the message was dropped); what happened is counted and said on ``report``."""
        try:
            msg = cdr.read_body_kinematics(data)
        except cdr.CdrError as exc:
            report.count("drop:malformed")
            report.warning(f"dropping a malformed BodyKinematics: {exc}", key="malformed")
            return {}, None
        arrays, why = body_kinematics_arrays(msg)
        if arrays is None:
            report.count("drop:invalid")
            report.warning(f"dropping BodyKinematics: {why}", key="invalid")
            return {}, None
        resets = self.resets
        try:
            out = self.step(*arrays, msg.stamp_ns)
        except ValueError as exc:  # a reset was due but the pose is not usable: wait for a good frame
            report.count("drop:invalid")
            report.warning(f"cannot start the simulation from this frame: {exc}", key="reset")
            return {}, None
        if self.resets != resets:
            report.count("reset")
        if out.status != SolverStatus.OK:
            report.count(f"status:{out.status.name}")
            report.warning(f"solver status {out.status.name}: {out.status_detail}", key="status")
        messages = physics_cdr(msg.stamp_ns, out, self.not_ok, self.frames, self.tf)
        for topic in messages:
            report.count(f"out:{topic}")
        return messages, out


# ---------------------------------------------------------------------------------------------- parameters


def _non_empty(name: str):
    return lambda v: None if v else f"{name} must not be empty"


def _frame_prefix(v: str) -> str | None:
    if v.startswith("/") or any(c.isspace() for c in v):
        return "frame_prefix must not start with '/' nor contain spaces (tf2 frame names)"
    return None


NODE_PARAMETERS = (
    ParamSpec("odom_frame", "odom", "world frame: header.frame_id of odom, contact_forces and body_pose",
              read_only=True, check=_non_empty("odom_frame")),
    ParamSpec("base_frame", "pelvis", "child_frame_id of odom (the root body)", read_only=True,
              check=_non_empty("base_frame")),
    ParamSpec("left_sole_frame", SOLE_FRAMES[0], "frame_id of grf/left", read_only=True,
              check=_non_empty("left_sole_frame")),
    ParamSpec("right_sole_frame", SOLE_FRAMES[1], "frame_id of grf/right", read_only=True,
              check=_non_empty("right_sole_frame")),
    ParamSpec("frame_prefix", "", "prefix of every frame_id published, TF included (e.g. 'alice/' for one of "
              "several bodies in one TF tree; the URDF keeps the plain link names)", read_only=True, check=_frame_prefix),
    ParamSpec("publish_tf", True, "publish the body on /tf (odom -> pelvis and every URDF joint) and the sole "
              "frames on /tf_static", read_only=True),
    ParamSpec("reset_after_gap_s", 0.5, "a stamp gap longer than this restarts the simulation from the received "
              "pose, s", min=0.001, max=3600.0, read_only=True),
    ParamSpec("warmup_frames", 10, "quiet-standing frames simulated before ready", min=0, max=10000,
              read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics messages, s", min=0.05, max=60.0,
              read_only=True),
)



def all_parameters() -> list[ParamSpec]:
    """Every parameter of the physics node: :data:`NODE_PARAMETERS`, then one per PhysicsConfig field."""
    return list(NODE_PARAMETERS) + config_param_specs()


def _frame_clash(values: dict[str, Any]) -> str | None:
    """Why the frame names would break the TF tree (a frame with two parents), or None."""
    names = [values[k] for k in ("odom_frame", "base_frame", "left_sole_frame", "right_sole_frame")]
    if len(set(names)) < len(names):
        return f"odom_frame, base_frame and the sole frames must differ: {names}"
    used = sorted(set(names) & urdf.URDF_BODY_LINKS)
    return f"frame names {used} are links of the body's URDF" if used else None


def cross_check(values: dict[str, Any]) -> str | None:
    try:
        config_from_params(values)
    except ValueError as exc:
        return str(exc)
    return _frame_clash(values)



def stage_from_params(values: dict[str, Any]) -> PhysicsStage:
    """The stage the node builds from its parameter ``values``: model built, warmed up; :class:`ConfigError` when
    the model cannot be built (e.g. the anthropometry table is missing)."""
    config = config_from_params(values)
    if (clash := _frame_clash(values)) is not None:
        raise ConfigError(clash)
    try:
        optimizer = PhysicsOptimizer(config)
    except (ValueError, FileNotFoundError, OSError) as exc:
        raise ConfigError(f"cannot build the physics model: {exc}") from None
    frames = PhysicsFrames(values["odom_frame"], values["base_frame"],
                           (values["left_sole_frame"], values["right_sole_frame"]), values["frame_prefix"])
    stage = PhysicsStage(optimizer, reset_after_gap_s=values["reset_after_gap_s"], frames=frames,
                         publish_tf=bool(values["publish_tf"]))
    stage.warm_up(int(values["warmup_frames"]))
    return stage
