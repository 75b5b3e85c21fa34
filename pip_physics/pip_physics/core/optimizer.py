"""PIP physics optimizer on Pinocchio: dual PD targets + contact QP + semi-implicit integration, per frame.

Per frame, at the current state (q, v) (docs/physics.md; our variant of PIP's):

1. Kinematics and dynamics at (q, v, ddq = 0): joint Jacobians and their time variation (WORLD frame), M (CRBA;
   Pinocchio >= 3 fills both triangles, tested against column-wise RNEA), h = C v + g (nonLinearEffects). Joint
   frames (rotations, origins) are read from the WORLD Jacobian columns. Point Jacobians are LOCAL_WORLD_ALIGNED:
   J_p = mask_b * (J_lin - [p]x J_ang) from the WORLD Jacobian, and the classical point accelerations at ddq = 0
   (J-dot v) are a_p = a_O + alpha x p + w x v_p from the WORLD spatial acceleration bias (dJ v). Both are the
   compiled kernels of kernels.py (a few thousand multiply-adds that cost less than numpy's calls for them).
2. Targets (pd.py): rotation PD on SO(3) for all 24 joints (``Humanoid.rotation_targets``; the PIP-faithful Euler
   model of pip_euler.py uses the original's Euler-angle PD instead), weighted ``weights.rotation`` and
   ``weights.rotation_ankles`` (the ankles, which the networks do not estimate; config.py), position PD for the 20
   joints 0..21 without 10/11, weighted ``weights.position`` (root, trunk, legs) and ``weights.position_arms``
   (arms).
3. Contact selection (contact.py): feet from contact probability + sole height (hysteresis), non-foot joints
   from height. Contact SLOTS are fixed: 4 sole corners per foot (8) + 14 non-foot joint origins = 22 slots.
4. QP (named blocks, qp_layout.py):  x = [ddq (75) | lambda (66) | tau (69) | tau_root (6)]

       min  1/2 sum_j w_rot_j |ddq_ang_j - dw_des_j|^2 + 1/2 w_pos sum_j |J_j ddq + dJ_j v - a_des_j|^2
            + 1/2 sum_c w_force max(d_c, d_min)^2 |lambda_c|^2 + 1/2 w_tau |tau|^2 + 1/2 w_res |tau_root|^2
       s.t. M ddq + h = S^T tau + [tau_root; 0] + J_c^T lambda                 ("dynamics", 75 rows)
            A_cone lambda_c <= 0 for active slots                                ("friction", 4 per slot)
            foot body next-step velocity boxes (both feet; a swing foot: floor only) ("foot_velocity", 6 per foot)
            non-foot contact next-step velocity boxes (in-contact joints)       ("contact_velocity", 3 per joint)
            lambda_c = 0 for inactive slots (bounds)

   Foot velocity rows, 6 per foot (full rank by construction, unlike 12 point rows on one rigid foot), with
   th(c) = -ln(min(c, cap)/cap) + 1e-6 m/s (PIP's probability-dependent bound, cap 0.75 (PIP 0.85); c >= cap
   locks the foot):
     * horizontal velocity (x, y) of the foot's ANCHOR in [-th, th]. Default anchor: the toe base (SMPL 10/11
       origin, rigid on the ankle body) -- PIP's contact joint, the point the ground-truth contact labels and the
       foot-skating metric use; ``velocity.foot_anchor`` "sole_centre" (the original choice) or "edge" (the
       sole edge the foot currently stands on) for comparison;
     * yaw rate in [-th/r, th/r] (r = sole half-diagonal), widened by up to ``foot_pivot_rate`` in the direction
       of the reference foot's heading (a held foot may pivot on its ball in a turn, as PIP's feet can);
     * vertical velocity of the three sole corners predicted lowest after the step (at the current velocity) in
       [-z_i/dt, max(th + up_i, -z_i/dt) + slack]: no corner goes below the floor (three rows keep a rigid sole
       full rank; when the solution takes the fourth corner below the floor all the same -- corner heights obey
       z0 + z3 = z1 + z2 -- its row replaces the corner with the most room and the QP is solved again, step 5),
       and a locked foot may only come down onto it -- except that it may ROLL: up_i = foot_roll_speed *
       max(0, +-roll) lets the heel corners rise when the REFERENCE foot is heel-up (toe-off) and the toe corners
       when it is toe-up (heel strike),
       roll = clip(reference heel-minus-toe height / foot_roll_height, -1, 1). Without this a held foot is welded
       flat to the floor and a walking reference cannot roll over it (measured: 1.2 m of root lag on 07_09).
     A SWING foot (not in contact, c <= contact.foot_prob_on) keeps only the lower vertical bounds (no corner
     below the floor) unless ``velocity.bound_swing_feet`` (PIP: every foot bounded by th(c); config.py).
   Next-step velocity v+ = v + dt J ddq.
   Non-foot in-contact joints: horizontal |v+| <= 0.1 m/s, vertical in [-z/dt, 100] m/s.
5. Solve (solvers.py), check (finite, |x| bounded, equation-of-motion residual, constraint violations -- for
   DAQP on the condensed rows A y, where the equation of motion holds by construction; the largest violation is
   compared first, the per-block limits only when it exceeds the smallest of them), solve once more with a
   foot's fourth sole corner swapped in if the accepted solution takes it below the floor (counter
   ``fourth_corner``; 2 of the 155 frames of the jump 13_40; the second solution replaces the first only if it
   passes the same check), and
   fall back when a check fails -- never silently:
     a. the ``solver.fallback_solver`` (default quadprog) on the same QP          -> status FALLBACK
     b. the QP with the equality only (inequalities dropped, PIP livedemo)       -> status FALLBACK
     c. kinematic step: the reference rotations at the current root position, zero velocity, zero forces
                                                                                 -> status FAILED
   An invalid input frame (non-finite, not a rotation, |v_ref| too large, probability out of [0, 1]) is replaced
   by the last valid input (status FALLBACK) or, without one, by a kinematic hold (FAILED). Every case is counted
   in ``counters`` and named in ``PhysicsOutput.status_detail``.
6. Integrate semi-implicitly: v <- v + dt ddq; q <- integrate(q, dt v) (manifold-aware, quaternions stay unit).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import pinocchio as pin

from pip_kinematics.core.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

from . import kernels
from .config import PhysicsConfig
from .contact import NONFOOT_CANDIDATES, ContactSelector
from .friction import LinearizedFrictionCone
from .humanoid import FOOT_ANKLES, Humanoid, joint_frames_from_jacobian, make_humanoid  # noqa: F401 (re-export)
from .pd import ARM_JOINTS, POSITION_PD_JOINTS, position_pd
from .qp_layout import BlockLayout, ContactQP
from .solvers import QPSolver, make_solver, solve_equality_only
from .zmp import centre_of_pressure, zmp_from_root_wrench

__all__ = ["SolverStatus", "PhysicsOutput", "PhysicsOptimizer", "run_reference", "stack_outputs"]


class SolverStatus(IntEnum):
    """Per-frame outcome (matches pip_msgs/ContactForces constants OK, FALLBACK, FAILED)."""

    OK = 0
    FALLBACK = 1
    FAILED = 2


@dataclass
class PhysicsOutput:
    """One physics frame. World = REP 103, floor z = 0; SI units. Forces in N, torques in N*m.

    Pose after the step: ``local_rotation`` (24, 3, 3) (root = pelvis in world), ``root_translation`` (3,).
    ``root_linear_velocity`` (3,) world; ``angular_velocity`` (24, 3) in Pinocchio's convention (root: pelvis frame;
    joint j: relative to its parent in joint j's frame); ``joint_positions`` (24, 3) world.
    ``joint_torque`` (24, 3): spherical-joint torques in each joint's frame (row 0, the unactuated root, is zero);
    ``root_residual`` (6,): the non-physical root force (3) and torque (3), pelvis frame (``_world``: world axes).
    ``contact_*``: per slot (22: 8 sole corners then 14 non-foot joints): names, world points, world forces,
    in-contact flags. ``foot_*``: per foot (left, right): in contact, world force, wrench [force, torque] in the
    ``l_sole``/``r_sole`` frame about its origin, and that frame's pose (4, 4) in world.
    ``centre_of_pressure`` from the contact forces and ``zmp`` from the motion (the contact wrench it requires: the
    free-flyer rows of M ddq + h, equal to the centroidal momentum rate minus gravity; zmp.py), both on
    z = 0, NaN when undefined. ``solve_time``: QP time (s, all attempts); ``step_time``: the whole step (s);
    ``core_time``: its dynamics + QP + integration part (s): the step without the input validation and the derived
    outputs above (wrenches, CoP, ZMP, this record), i.e. the kinematics and dynamics terms of the current and the
    new state, PD targets, QP assembly, solve, solution check, fallbacks and integration.
    """

    local_rotation: np.ndarray
    root_translation: np.ndarray
    root_linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    joint_positions: np.ndarray
    joint_torque: np.ndarray
    root_residual: np.ndarray
    root_residual_world: np.ndarray
    contact_names: tuple[str, ...]
    contact_points: np.ndarray
    contact_forces: np.ndarray
    in_contact: np.ndarray
    foot_in_contact: np.ndarray
    foot_force: np.ndarray
    foot_wrench_sole: np.ndarray
    sole_pose: np.ndarray
    ground_reaction_force: np.ndarray
    centre_of_pressure: np.ndarray
    zmp: np.ndarray
    status: SolverStatus
    status_detail: str
    solver_status: str
    solve_time: float
    step_time: float
    core_time: float
    q: np.ndarray
    v: np.ndarray
    joint_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(0))


_CORNER_NAMES = ("heel_right_edge", "heel_left_edge", "toe_right_edge", "toe_left_edge")


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k, 3) arrays (np.cross has a large per-call overhead)."""
    out = np.empty(a.shape)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


class PhysicsOptimizer:
    """``reset(first_pose)`` then ``step(local_rot, joint_velocity_world, contact_probability)`` per frame."""

    def __init__(self, config: PhysicsConfig | None = None, humanoid: Humanoid | None = None,
                 solver: QPSolver | None = None) -> None:
        self.config = config or PhysicsConfig()
        self.humanoid = humanoid or make_humanoid(self.config.humanoid)
        h = self.humanoid
        self.model, self.data = h.model, h.data
        self.nv = h.nv
        self.dt = self.config.dt
        self.cone = LinearizedFrictionCone(self.config.friction)
        self.selector = ContactSelector(self.config.contact)
        self.solver = solver or make_solver(self.config.solver.name, **self.config.solver.options())
        fb = self.config.solver.fallback_solver
        self.fallback_solver = (make_solver(fb, **self.config.solver.options(fb))
                                if fb is not None and fb != self.solver.name else None)
        self._build_points()
        self._build_qp()
        self.counters = {"frames": 0, "ok": 0, "fallback": 0, "failed": 0, "invalid_input": 0,
                         "fallback_solver": 0, "equality_only": 0, "kinematic": 0, "fourth_corner": 0}
        self.q = h.neutral()
        self.v = np.zeros(self.nv)
        self._last_input = None
        self._next_terms = None
        #: frames in a row that were not OK (the node escalates its diagnostics on this)
        self.consecutive_not_ok = 0

    # --- static structure ---------------------------------------------------------------------------

    def _build_points(self) -> None:
        """Tracked points: 0..23 joint origins, then 8 sole corners, 2 sole centres, 2 heel mid-points."""
        h = self.humanoid
        bodies, local = list(range(NUM_JOINTS)), [np.zeros(3)] * NUM_JOINTS
        names = []
        self.foot_corner_points = []
        for side, a in zip(("left", "right"), FOOT_ANKLES):
            idx = []
            for k, p in enumerate(h.foot_points[a]):
                idx.append(len(bodies))
                bodies.append(a)
                local.append(p)
                names.append(f"{side}_{_CORNER_NAMES[k]}")
            self.foot_corner_points.append(idx)
        self.foot_corner_points = np.array(self.foot_corner_points)               # (2, 4)
        self.sole_centre_points = np.arange(len(bodies), len(bodies) + 2)
        for a in FOOT_ANKLES:
            bodies.append(a)
            local.append(h.foot_points[a].mean(axis=0))
        self.heel_mid_points = np.arange(len(bodies), len(bodies) + 2)
        for a in FOOT_ANKLES:
            bodies.append(a)
            local.append(h.foot_points[a][:2].mean(axis=0))
        self.toe_mid_points = np.arange(len(bodies), len(bodies) + 2)
        for a in FOOT_ANKLES:
            bodies.append(a)
            local.append(h.foot_points[a][2:].mean(axis=0))
        self.ball_points = np.arange(len(bodies), len(bodies) + 2)   # toe-base (SMPL 10/11) origins, ankle body
        for a, toe in zip(FOOT_ANKLES, (10, 11)):
            bodies.append(a)
            local.append(h.skeleton.offsets[toe].copy())
        self.point_body = np.array(bodies)
        self.point_local = np.array(local)
        self.body_mask = h.support_mask.astype(float)                             # (24, nv)
        # contact slots: 8 sole corners, then the non-foot candidates' joint origins
        self.nonfoot = np.array(NONFOOT_CANDIDATES)
        self.slot_point = np.concatenate([self.foot_corner_points.ravel(), self.nonfoot])
        self.contact_names = tuple(names + [JOINT_NAMES[j] for j in NONFOOT_CANDIDATES])
        self.num_slots = len(self.slot_point)
        # foot velocity rows, 6 per foot (rows 6f .. 6f+5): pivot x, y; yaw; z at the three lowest sole corners
        corner = h.foot_points[FOOT_ANKLES[0]]
        centre = corner.mean(axis=0)
        self.yaw_radius = float(np.max(np.linalg.norm(corner[:, :2] - centre[:2], axis=1)))
        self.horizontal_rows = np.array([0, 1, 6, 7])
        self.yaw_rows = np.array([2, 8])
        self.vertical_rows = np.array([3, 4, 5, 9, 10, 11])
        # rolling: heel-mid minus toe-mid (ankle frame); its world z in the REFERENCE pose gives the roll direction
        self.heel_minus_toe = corner[:2].mean(axis=0) - corner[2:].mean(axis=0)
        self._leg_chain = np.array([[1, 4, 7], [2, 5, 8]])        # hip, knee, ankle per leg
        self.pd_joints = np.array(POSITION_PD_JOINTS)
        w = self.config.weights
        arms = np.isin(self.pd_joints, ARM_JOINTS)
        self._position_sqrt_w = np.sqrt(np.repeat(np.where(arms, w.position_arms, w.position), 3))
        self._position_pd = self.config.gains.dual and bool(self._position_sqrt_w.any())
        self.rot_idx = h.ang_v_index.ravel()
        self.foot_ankles = np.array(FOOT_ANKLES)
        rot_w = np.full(NUM_JOINTS, w.rotation)
        rot_w[self.foot_ankles] = w.rotation_ankles
        self._rotation_w = np.repeat(rot_w, 3)                  # per rot_idx row: the rotation weight of its joint
        self._parents = np.array(PARENTS[1:])

    def _build_qp(self) -> None:
        nv, ns = self.nv, self.num_slots
        rows = BlockLayout([("foot_velocity", 12), ("contact_velocity", 3 * len(self.nonfoot))])
        qp = ContactQP(nv, ns, self.cone.A, rows)
        w = self.config.weights
        qp.w_tau[:] = w.joint_torque
        qp.w_root[:3] = w.root_residual
        qp.w_root[3:] = w.root_residual_torque
        sm = self.humanoid.support_mask
        Ppat = np.eye(nv, dtype=bool)
        for m in sm[self.pd_joints]:
            Ppat |= np.outer(m, m)
        Mpat = np.zeros((nv, nv), bool)
        for m in sm:
            Mpat |= np.outer(m, m)
        Gpat = np.zeros((rows.size, nv), bool)
        fv, cv = rows["foot_velocity"], rows["contact_velocity"]
        Gpat[fv] = np.repeat(sm[self.foot_ankles], 6, axis=0)
        Gpat[cv] = np.repeat(sm[self.nonfoot], 3, axis=0)
        qp.P_pattern, qp.M_pattern, qp.G_pattern = Ppat, Mpat, Gpat
        qp.Jc_pattern = sm[self.point_body[self.slot_point]]
        self.qp = qp
        fb = self.config.fallback
        self._violation_limits = {"dynamics": fb.max_equality_residual, "friction": fb.max_friction_violation,
                                  "foot_velocity": fb.max_velocity_violation,
                                  "contact_velocity": fb.max_velocity_violation, "bounds": fb.max_bound_violation}
        self._min_violation_limit = min(self._violation_limits.values())   # below it, no block can fail
        # per-frame constants of _fill_qp and _output
        V = qp.variables
        self._tau_x_index = V["tau"].start + self.humanoid.ang_v_index[1:] - 6     # x index of joint j's torque
        self._sole_pose_template = np.zeros((2, 4, 4))
        self._sole_pose_template[:, 3, 3] = 1.0
        self._P_diag_add = np.full(self.nv, w.acceleration_regulariser)
        self._P_diag_add[self.rot_idx] += self._rotation_w
        self._corner_foot = np.repeat([0, 1], 4)
        self._ankle_mask = self.body_mask[self.foot_ankles]
        vb = self.config.velocity
        self._foot_anchor_points = self.ball_points if vb.foot_anchor == "ball" else self.sole_centre_points
        self._spare_G = np.zeros((2, self.nv))                # each foot's fourth corner row (_fill_foot_rows)
        self._spare = np.zeros((2, 4))
        self._velocity_tolerance = self.config.fallback.max_velocity_violation
        self._foot_row_params = np.array([vb.foot_probability_floor, vb.foot_probability_cap, vb.foot_lock_speed,
                                          self.yaw_radius, vb.foot_pivot_rate, vb.foot_pivot_angle,
                                          vb.foot_roll_speed, vb.foot_roll_height, vb.slack, self.dt])
        k = len(self.nonfoot)
        self._nonfoot_lo = np.tile([-vb.nonfoot_sliding_speed, -vb.nonfoot_sliding_speed, 0.0], (k, 1))
        self._nonfoot_hi = np.tile([vb.nonfoot_sliding_speed, vb.nonfoot_sliding_speed, vb.max_vertical_speed], (k, 1))

    # --- per-frame terms ------------------------------------------------------------------------------

    def _terms(self, q: np.ndarray, v: np.ndarray) -> dict:
        """Kinematics and dynamics at (q, v, ddq = 0); see the module docstring (step 1). Every array is new."""
        model, data, h = self.model, self.data, self.humanoid
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        J = data.J                                  # (6, nv) WORLD joint Jacobian: a view of Pinocchio's data
        R, pos = h.joint_frames(J, data)
        R_local, P, Jp, Vp, Vb, Ap = kernels.point_terms(J.T, data.dJ.T, v, self.body_mask, R, pos, self._parents,
                                                         self.point_body, self.point_local, self.pd_joints)
        Jang = J[3:].copy()
        M = pin.crba(model, data, q)                # a new array; Pinocchio >= 3 fills both triangles (tested)
        hvec = pin.nonLinearEffects(model, data, q, v)  # a new array
        return {"M": M, "h": hvec, "R": R, "R_local": R_local, "pos": pos, "P": P, "Vp": Vp, "Ap": Ap, "Jp": Jp,
                "Vb": Vb, "Jang": Jang, "state": (q, v)}

    def _terms_cached(self, q: np.ndarray, v: np.ndarray) -> dict:
        """``_terms(q, v)``, reusing the terms computed for the output of the previous step (same arrays)."""
        T = self._next_terms
        if T is not None and T["state"][0] is q and T["state"][1] is v:
            return T
        return self._terms(q, v)

    # --- public API ---------------------------------------------------------------------------------

    def reference_velocity(self, pose_0: np.ndarray, pose_1: np.ndarray,
                           root_linear_velocity_world: np.ndarray) -> np.ndarray:
        """Generalised velocity v (nv,) of a reference moving from ``pose_0`` to ``pose_1`` (24, 3, 3) local
        rotations in one step dt: angular parts log(R0^T R1) / dt (Pinocchio's convention, see pd.py), root linear
        velocity from the given world velocity (m/s) in the pelvis frame. For :meth:`reset` ``velocity``."""
        return self.humanoid.reference_velocity(np.asarray(pose_0, dtype=float), np.asarray(pose_1, dtype=float),
                                                root_linear_velocity_world, self.dt)

    def reset(self, first_pose: np.ndarray, root_translation: np.ndarray | None = None,
              velocity: np.ndarray | None = None) -> PhysicsOutput:
        """Start a sequence: state = ``first_pose`` (24, 3, 3) with zero velocity (PIP) or with the generalised
        ``velocity`` (nv,) (e.g. :meth:`reference_velocity`, for a reference that starts in motion). Without
        ``root_translation`` the pelvis is placed at x = y = 0 and at the height where the lowest sole corner
        touches z = 0."""
        t0 = time.perf_counter()
        first_pose = np.asarray(first_pose, dtype=float)
        if first_pose.shape != (NUM_JOINTS, 3, 3) or not np.all(np.isfinite(first_pose)):
            raise ValueError("first_pose must be a finite (24, 3, 3) array of rotation matrices")
        if velocity is not None:
            velocity = np.array(velocity, dtype=float)
            if velocity.shape != (self.nv,) or not np.all(np.isfinite(velocity)):
                raise ValueError(f"velocity must be a finite ({self.nv},) generalised velocity")
        h = self.humanoid
        q = h.pose_to_q(first_pose, np.zeros(3))
        if root_translation is None:
            T = self._terms(q, np.zeros(self.nv))
            q[2] = -T["P"][self.foot_corner_points.ravel(), 2].min()
        else:
            q[0:3] = np.asarray(root_translation, dtype=float)
        self.q = q
        self.v = np.zeros(self.nv) if velocity is None else velocity
        self.selector.reset()
        self.solver.reset()
        if self.fallback_solver is not None:
            self.fallback_solver.reset()
        self._last_input = None
        for k in self.counters:
            self.counters[k] = 0
        self.consecutive_not_ok = 0
        T = self._terms(self.q, self.v)
        # the feet that start on the floor start in contact (the hysteresis holds them from the first step on)
        feet = T["P"][self.foot_corner_points, 2].min(axis=1) <= self.config.contact.penetration_height
        self.selector.feet = feet.copy()
        return self._output(T, np.zeros(self.qp.n), np.concatenate((feet.repeat(4), np.zeros(len(self.nonfoot), bool))),
                            feet, SolverStatus.OK, "reset", "none", 0.0, t0, t0, self.q, self.v, self.q, self.v)

    def _validate(self, local_rot, joint_velocity_world, contact_probability):
        fb = self.config.fallback
        try:
            R = np.asarray(local_rot, dtype=float)
            vel = np.asarray(joint_velocity_world, dtype=float)
            c = np.asarray(contact_probability, dtype=float)
        except (TypeError, ValueError):
            return None, "input not numeric"
        if R.shape != (NUM_JOINTS, 3, 3) or vel.shape != (NUM_JOINTS, 3) or c.shape != (2,):
            return None, f"input shapes {R.shape}, {vel.shape}, {c.shape}"
        orth, det = kernels.rotation_check(R)
        if not (math.isfinite(orth) and np.isfinite(vel.sum() + c.sum())):
            return None, "non-finite input"
        if orth > fb.rotation_tolerance or det <= 0.0:
            return None, f"not rotation matrices (|R^T R - I| = {orth:.2g})"
        vmax = np.abs(vel).max()
        if vmax > fb.max_reference_speed:
            return None, f"reference speed {vmax:.3g} m/s above {fb.max_reference_speed}"
        c0, c1 = float(c[0]), float(c[1])
        if min(c0, c1) < -1e-6 or max(c0, c1) > 1.0 + 1e-6:
            return None, "contact probability outside [0, 1]"
        return (R, vel, np.array([min(max(c0, 0.0), 1.0), min(max(c1, 0.0), 1.0)])), ""

    def step(self, local_rot: np.ndarray, joint_velocity_world: np.ndarray,
             contact_probability: np.ndarray) -> PhysicsOutput:
        """One frame. ``local_rot`` (24, 3, 3) reference local rotations (root: pelvis in world),
        ``joint_velocity_world`` (24, 3) reference joint velocities (world, m/s), ``contact_probability`` (2,)
        left/right foot in [0, 1]."""
        t0 = time.perf_counter()
        self.counters["frames"] += 1
        notes: list[str] = []
        inp, why = self._validate(local_rot, joint_velocity_world, contact_probability)
        input_fallback = False
        if inp is None:
            self.counters["invalid_input"] += 1
            notes.append(f"invalid input ({why})")
            if self._last_input is None:
                return self._kinematic_step(None, t0, notes)
            inp = self._last_input
            input_fallback = True
        else:
            self._last_input = inp
        R_ref, vel_ref, prob = inp
        t_core = time.perf_counter()
        q, v = self.q, self.v
        T = self._terms_cached(q, v)
        feet = self._fill_qp(T, q, v, R_ref, vel_ref, prob)
        qp = self.qp
        x, sstat = self.solver.solve(qp)
        solve_time = self.solver.last_info.get("wall_time", 0.0)
        ok, why = self._check(x, sstat, self.solver)
        if ok and self._swap_in_fourth_corners(x):
            self.counters["fourth_corner"] += 1
            x2, sstat2 = self.solver.solve(qp)
            solve_time += self.solver.last_info.get("wall_time", 0.0)
            ok2, why2 = self._check(x2, sstat2, self.solver)
            if ok2:
                x, sstat = x2, sstat2
            else:
                notes.append(f"re-solve with the fourth sole corner rejected ({why2}); first solution kept")
        status = SolverStatus.OK
        solver_status = f"{self.solver.name}:{sstat}"
        if not ok:
            notes.append(f"{self.solver.name} rejected ({why})")
            status = SolverStatus.FALLBACK
            x = None
            if self.fallback_solver is not None:
                self.counters["fallback_solver"] += 1
                x, fstat = self.fallback_solver.solve(qp)
                solve_time += self.fallback_solver.last_info.get("wall_time", 0.0)
                ok, why = self._check(x, fstat, self.fallback_solver)
                solver_status += f",{self.fallback_solver.name}:{fstat}"
                if ok:
                    notes.append(f"solved by fallback solver {self.fallback_solver.name}")
                else:
                    notes.append(f"{self.fallback_solver.name} rejected ({why})")
                    x = None
            if x is None:
                self.counters["equality_only"] += 1
                ts = time.perf_counter()
                x, why = self._equality_only()
                solve_time += time.perf_counter() - ts
                solver_status += ",equality_only"
                if x is None:
                    notes.append(f"equality-only solve rejected ({why})")
                    return self._kinematic_step(inp, t0, notes, solve_time=solve_time)
                notes.append("equality-only solve (friction and velocity bounds dropped)")
        if input_fallback:
            status = SolverStatus.FALLBACK
        ddq = x[:self.nv]
        v_new = v + self.dt * ddq
        q_new = pin.integrate(self.model, q, v_new * self.dt)
        if not np.isfinite(q_new.sum() + v_new.sum()):
            notes.append("non-finite state after integration")
            return self._kinematic_step(inp, t0, notes, solve_time=solve_time)
        self._count(status)
        out = self._output(T, x, qp.slot_active, feet, status, "; ".join(notes) or "ok", solver_status,
                           solve_time, t0, t_core, q, v, q_new, v_new)
        self.q, self.v = q_new, v_new
        return out

    # --- QP assembly ----------------------------------------------------------------------------------

    def _fill_qp(self, T, q, v, R_ref, vel_ref, prob) -> np.ndarray:
        cfg, h, qp = self.config, self.humanoid, self.qp
        w, gains, dt, nv = cfg.weights, cfg.gains, self.dt, self.nv
        Jp, Vp, Pw = T["Jp"], T["Vp"], T["P"]
        # targets (pd.py) and the tracking cost on ddq
        rot_des = h.rotation_targets(q, v, T["R_local"], R_ref, gains)
        g = np.zeros(nv)
        g[self.rot_idx] = -self._rotation_w * rot_des.ravel()
        qp.ddq_linear = g
        qp.ddq_diag = self._P_diag_add
        if self._position_pd:
            # task rows sqrt(w) (J_j ddq + dJ_j v - a_des_j) of the position PD
            pj = self.pd_joints
            sw = self._position_sqrt_w                                      # per row: sqrt(weight)
            a_des = position_pd(Vp[pj], vel_ref[pj], dt, gains)
            qp.task_A = Jp[pj].reshape(-1, nv) * sw[:, None]
            qp.task_b = (a_des - T["Ap"]).ravel() * sw
        # contacts
        corner_z = Pw[self.foot_corner_points, 2]                                 # (2, 4)
        cand_z = Pw[self.nonfoot, 2]
        feet, joints = self.selector.update(prob, corner_z.min(axis=1), cand_z)
        qp.slot_active = np.concatenate((feet.repeat(4), joints))
        d = np.maximum(Pw[self.slot_point, 2], w.force_min_height)
        qp.w_lambda = w.force * d * d
        # equation of motion
        qp.M = T["M"]
        qp.h = T["h"]
        qp.Jc = Jp[self.slot_point]
        self._fill_foot_rows(T, R_ref, prob, corner_z, feet)
        G, lo, hi = qp.G, qp.l, qp.u
        # non-foot contact velocity boxes (in-contact joints only; the rows of the others are unbounded and their
        # G rows are not refreshed -- solvers drop rows without a finite bound)
        if joints.any():
            nf_act = self.nonfoot[joints]
            act3 = joints.repeat(3)
            G[12:][act3] = dt * Jp[nf_act].reshape(-1, nv)
            vcur = Vp[nf_act]
            lo_c = self._nonfoot_lo[joints]                                    # (a, 3): [-s, -s, .]
            lo_c[:, 2] = -cand_z[joints] / dt
            lo[12:] = -np.inf
            hi[12:] = np.inf
            lo[12:][act3] = (lo_c - vcur).ravel()
            hi[12:][act3] = (self._nonfoot_hi[joints] - vcur).ravel()
        else:
            lo[12:] = -np.inf
            hi[12:] = np.inf
        return feet

    def _fill_foot_rows(self, T, R_ref, prob, corner_z, feet) -> None:
        """Foot velocity boxes (both feet; module docstring, step 4): next-step velocity v+ = v + dt J ddq
        within [lo, hi], rows 0..11 of ``qp.G``, ``qp.l``, ``qp.u``; per foot [x, y, yaw, z, z, z]
        (``horizontal_rows``, ``yaw_rows``, ``vertical_rows``): the compiled ``kernels.foot_rows`` (a few dozen
        scalars and 12 Jacobian rows), then the "edge" anchor's horizontal rows."""
        vb, dt, nv, qp = self.config.velocity, self.dt, self.nv, self.qp
        Jp, Vp, Pw = T["Jp"], T["Vp"], T["P"]
        G = qp.G
        lo12, hi12, cur, self._spare = kernels.foot_rows(Jp, Vp, T["Vb"], T["Jang"][2], self._ankle_mask, T["R"],
                                                         R_ref, self._leg_chain, self.foot_ankles,
                                                         self.foot_corner_points, self._foot_anchor_points, prob,
                                                         corner_z, self.heel_minus_toe, self._foot_row_params,
                                                         G[:12], self._spare_G)
        if vb.foot_anchor == "edge":
            # the sole edge the foot stands on: sole centre when level, blending to the toe- (heel-) edge midpoint
            # as the heel (toe) is up by foot_edge_height in the CURRENT state
            sc = self.sole_centre_points
            dz = Pw[self.heel_mid_points, 2] - Pw[self.toe_mid_points, 2]
            e = np.clip(dz / vb.foot_edge_height, -1.0, 1.0)
            a = np.abs(e)[:, None]
            piv = np.where(e >= 0.0, self.toe_mid_points, self.heel_mid_points)
            G[self.horizontal_rows] = dt * ((1.0 - a[:, :, None]) * Jp[sc, :2] + a[:, :, None] * Jp[piv, :2]).reshape(4, nv)
            cur[self.horizontal_rows] = ((1.0 - a) * Vp[sc, :2] + a * Vp[piv, :2]).ravel()
        qp.l[:12] = lo12 - cur
        qp.u[:12] = hi12 - cur
        if not vb.bound_swing_feet:
            # a swing foot keeps only "no corner below the floor": of its rows [x, y, yaw, z, z, z] the lower
            # vertical bounds (config.VelocityBounds.bound_swing_feet)
            for f in np.flatnonzero(~feet & (prob <= self.config.contact.foot_prob_on)):
                qp.l[6 * f:6 * f + 3] = -np.inf
                qp.u[6 * f:6 * f + 6] = np.inf

    def _swap_in_fourth_corners(self, x: np.ndarray) -> bool:
        """Three corner rows fix a rigid sole's height, roll and pitch but do not keep its fourth corner above the
        floor (corner heights z0 + z3 = z1 + z2): when the solution ``x`` takes a foot's fourth corner below it
        (its next-step velocity under its lower bound by more than ``fallback.max_velocity_violation``), that
        corner's row (``kernels.foot_rows``' spare row, same bounds) replaces the foot's bounded corner that
        ``x`` leaves highest above its bound; True when a row was swapped (the QP must be solved again)."""
        ddq = x[:self.nv]
        tol = self._velocity_tolerance
        below = [rise < lo - cur - tol                   # plain floats: this runs every frame
                 for rise, (lo, _, cur, _) in zip((self._spare_G @ ddq).tolist(), self._spare.tolist())]
        if not (below[0] or below[1]):
            return False
        qp = self.qp
        for f in (0, 1):
            if not below[f]:
                continue
            lo, hi, cur, _ = self._spare[f]
            rows = self.vertical_rows[3 * f:3 * f + 3]
            r = rows[np.argmax(qp.G[rows] @ ddq - qp.l[rows])]
            qp.G[r] = self._spare_G[f]
            qp.l[r] = lo - cur
            if np.isfinite(qp.u[r]):              # a swing foot's upper vertical bounds stay free
                qp.u[r] = hi - cur
        return True

    def _check(self, x, status: str, solver: QPSolver) -> tuple[bool, str]:
        fb = self.config.fallback
        if x is None or status not in ("solved", "inaccurate"):
            return False, f"status {status}"
        nrm = np.abs(x).max()
        if not np.isfinite(nrm):
            return False, "non-finite solution"
        if nrm > fb.max_solution_norm:
            return False, f"|x| = {nrm:.3g}"
        if solver.max_violation(self.qp, x) <= self._min_violation_limit:
            return True, ""
        lim = self._violation_limits
        for key, val in solver.violations(self.qp, x).items():
            if val > lim[key]:
                return False, f"{key} violated by {val:.3g}"
        return True, ""

    def _equality_only(self) -> tuple[np.ndarray | None, str]:
        try:
            x = solve_equality_only(self.qp)
        except np.linalg.LinAlgError as exc:
            return None, str(exc)
        if not np.isfinite(x).all() or np.abs(x).max() > self.config.fallback.max_solution_norm:
            return None, "non-finite or huge solution"
        return x, ""

    def _kinematic_step(self, inp, t0, notes, solve_time=0.0) -> PhysicsOutput:
        """FAILED: hold the root position, take the reference rotations (if any), zero velocity and forces."""
        h = self.humanoid
        q_prev, v_prev = self.q, self.v
        q = h.pose_to_q(inp[0], q_prev[0:3]) if inp is not None else q_prev.copy()
        if not np.isfinite(q).all():
            q = h.neutral()
        self.counters["kinematic"] += 1
        self._count(SolverStatus.FAILED)
        notes.append("kinematic step (reference rotations, root held, zero velocity and forces)")
        T = self._terms(q_prev if np.isfinite(q_prev).all() else q, np.zeros(self.nv))
        self.q, self.v = q, np.zeros(self.nv)
        return self._output(T, np.zeros(self.qp.n), np.zeros(self.num_slots, bool), np.zeros(2, bool),
                            SolverStatus.FAILED, "; ".join(notes), "none", solve_time, t0, t0, q_prev, v_prev,
                            self.q, self.v)

    def _count(self, status: SolverStatus) -> None:
        key = {SolverStatus.OK: "ok", SolverStatus.FALLBACK: "fallback", SolverStatus.FAILED: "failed"}[status]
        self.counters[key] += 1
        self.consecutive_not_ok = 0 if status == SolverStatus.OK else self.consecutive_not_ok + 1

    # --- outputs ------------------------------------------------------------------------------------

    def _output(self, T, x, slot_active, feet, status, detail, solver_status, solve_time, t0, t_core, q_prev,
                v_prev, q_new, v_new) -> PhysicsOutput:
        """The frame's record; ``T``: the terms at (q_prev, v_prev), ``x``: the QP solution. The terms of the new
        state are computed first (the next step reuses them: dynamics, inside ``core_time`` from ``t_core``)."""
        Tn = T if (q_new is q_prev and v_new is v_prev) else self._terms(q_new, v_new)
        self._next_terms = Tn
        core_time = time.perf_counter() - t_core
        h, V, nv = self.humanoid, self.qp.variables, self.nv
        lam = x[V["lambda"]].reshape(self.num_slots, 3)
        ddq = x[V["ddq"]]
        joint_torque = np.zeros((NUM_JOINTS, 3))
        joint_torque[1:] = x[self._tau_x_index]                   # joint DoF torques, SMPL order
        R_prev = T["R"]
        q_state = T["state"][0]
        joint_torque = h.joint_torques(q_state, joint_torque)
        tau_root = np.array(h.root_wrench(q_state, R_prev[0], x[V["tau_root"]]))
        residual_world = (R_prev[0] @ tau_root.reshape(2, 3).T).T.ravel()
        Pw = T["P"]
        pts = Pw[self.slot_point]
        # per-foot force and wrench in the sole frame (origin: sole centre, axes: ankle body)
        lf = lam[:8].reshape(2, 4, 3)
        F = lf.sum(axis=1)
        centre = Pw[self.sole_centre_points]
        arm = pts[:8] - centre[self._corner_foot]
        tq = _cross(arm, lam[:8]).reshape(2, 4, 3).sum(axis=1)
        Rs = R_prev[self.foot_ankles]
        wrench = np.matmul(np.concatenate((F, tq), axis=1).reshape(2, 2, 3), Rs).reshape(2, 6)   # R^T f, R^T n
        sole_pose = self._sole_pose_template.copy()
        sole_pose[:, :3, :3] = Rs
        sole_pose[:, :3, 3] = centre
        grf = lam.sum(axis=0)
        cop = centre_of_pressure(pts, lam)
        if self.config.compute_zmp and status != SolverStatus.FAILED:
            # the contact wrench the motion requires = free-flyer rows of M ddq + h (== zmp_from_state, tested)
            zmp = zmp_from_root_wrench(R_prev[0], T["pos"][0],
                                       h.root_wrench(q_state, R_prev[0], T["M"][:6] @ ddq + T["h"][:6]))
        else:
            zmp = np.full(3, np.nan)
        # new state: pose, velocities and joint positions from the new state's terms Tn
        return PhysicsOutput(
            local_rotation=Tn["R_local"].copy(), root_translation=np.array(q_new[0:3]),
            root_linear_velocity=h.root_velocity_world(Tn["R"][0], v_new),
            angular_velocity=h.angular_velocity(q_new, v_new),
            joint_positions=Tn["pos"].copy(), joint_torque=joint_torque, root_residual=tau_root,
            root_residual_world=residual_world, contact_names=self.contact_names, contact_points=pts,
            contact_forces=lam.copy(), in_contact=np.asarray(slot_active, bool), foot_in_contact=feet,
            foot_force=F, foot_wrench_sole=wrench, sole_pose=sole_pose, ground_reaction_force=grf,
            centre_of_pressure=cop, zmp=zmp, status=SolverStatus(status), status_detail=detail,
            solver_status=solver_status, solve_time=float(solve_time), step_time=time.perf_counter() - t0,
            core_time=core_time,
            q=np.array(q_new), v=np.array(v_new), joint_acceleration=np.array(ddq))


def run_reference(local_rot: np.ndarray, joint_velocity_world: np.ndarray, contact: np.ndarray,
                  config: PhysicsConfig | None = None, optimizer: PhysicsOptimizer | None = None,
                  root_translation: np.ndarray | None = None, initial_velocity: bool = False) -> list[PhysicsOutput]:
    """Drive the optimizer with a whole reference: local_rot (N, 24, 3, 3), joint_velocity_world (N, 24, 3) m/s,
    contact (N, 2) probabilities (or 0/1 labels). Frame 0 resets (state = reference, zero velocity; with
    ``initial_velocity`` the reference's velocity between frames 0 and 1, for takes cut in mid-motion); frames
    1..N-1 step. Returns N outputs."""
    local_rot = np.asarray(local_rot, float)
    joint_velocity_world = np.asarray(joint_velocity_world, float)
    contact = np.asarray(contact, float)
    n = local_rot.shape[0]
    if joint_velocity_world.shape[0] != n or contact.shape[0] != n:
        raise ValueError("local_rot, joint_velocity_world and contact must have the same length")
    opt = optimizer or PhysicsOptimizer(config)
    v0 = None
    if initial_velocity and n >= 2:
        v0 = opt.reference_velocity(local_rot[0], local_rot[1], joint_velocity_world[1, 0])
    outs = [opt.reset(local_rot[0], root_translation, velocity=v0)]
    for t in range(1, n):
        outs.append(opt.step(local_rot[t], joint_velocity_world[t], contact[t]))
    return outs


def stack_outputs(outputs: list[PhysicsOutput]) -> dict[str, np.ndarray]:
    """Stack the array fields of a list of outputs into (N, ...) arrays (status as int)."""
    keys = ("local_rotation", "root_translation", "root_linear_velocity", "angular_velocity", "joint_positions",
            "joint_torque", "root_residual", "root_residual_world", "contact_points", "contact_forces",
            "in_contact", "foot_in_contact", "foot_force", "foot_wrench_sole", "ground_reaction_force",
            "centre_of_pressure", "zmp", "solve_time", "step_time", "core_time", "q", "v")
    out = {k: np.array([getattr(o, k) for o in outputs]) for k in keys}
    out["status"] = np.array([int(o.status) for o in outputs])
    return out
