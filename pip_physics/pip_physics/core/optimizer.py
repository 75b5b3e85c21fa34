"""PIP physics optimizer on Pinocchio: dual PD targets + contact QP + semi-implicit integration, per frame.

Per frame, at the current state (q, v) (PIP_REFERENCE.md §3.4-3.8, our variant):

1. Kinematics and dynamics at (q, v, ddq = 0): joint Jacobians and their time variation (WORLD frame), M (CRBA,
   symmetrised), h = C v + g (nonLinearEffects). Point Jacobians are LOCAL_WORLD_ALIGNED: J_p = mask_b * (J_lin -
   [p]x J_ang) from the WORLD Jacobian, and the classical point accelerations at ddq = 0 (J-dot v) are
   a_p = a_O + alpha x p + w x v_p from the WORLD spatial acceleration bias (dJ v).
2. Targets (pd.py): rotation PD on SO(3) for all 24 joints, position PD for the 20 joints 0..21 without 10/11.
3. Contact selection (contact.py): feet from contact probability + sole height (hysteresis), non-foot joints
   from height. Contact SLOTS are fixed: 4 sole corners per foot (8) + 14 non-foot joint origins = 22 slots.
4. QP (named blocks, qp_layout.py):  x = [ddq (75) | lambda (66) | tau (69) | tau_root (6)]

       min  1/2 w_rot |ddq_ang - dw_des|^2 + 1/2 w_pos sum_j |J_j ddq + dJ_j v - a_des_j|^2
            + 1/2 sum_c w_force max(d_c, d_min)^2 |lambda_c|^2 + 1/2 w_tau |tau|^2 + 1/2 w_res |tau_root|^2
       s.t. M ddq + h = S^T tau + [tau_root; 0] + J_c^T lambda                 ("dynamics", 75 rows)
            A_cone lambda_c <= 0 for every slot                                  ("friction", 4 per slot)
            foot body next-step velocity boxes (always, both feet)              ("foot_velocity", 6 per foot)
            non-foot contact next-step velocity boxes (in-contact joints)       ("contact_velocity", 3 per joint)
            lambda_c = 0 for inactive slots (bounds)

   Foot velocity rows (full rank by construction, unlike 12 point rows on one rigid foot): sole-centre horizontal
   velocity (x, y) in [-th, th], yaw rate in [-th/r, th/r] (r = sole half-diagonal) and the vertical velocity of
   three sole points (heel centre, inner and outer toe corners) in [-z_i/dt, max(th, -z_i/dt) + slack], with
   th(c) = -ln(min(c, 0.85-)/0.85) m/s (PIP's probability-dependent bound). Next-step velocity v+ = v + dt J ddq.
   Non-foot in-contact joints: horizontal |v+| <= 0.1 m/s, vertical in [-z/dt, 100] m/s.
5. Solve (solvers.py), check (finite, |x| bounded, equation-of-motion residual, constraint violations), and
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

import time
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import pinocchio as pin

from pip_kinematics.core.skeleton import JOINT_NAMES, NUM_JOINTS

from .config import PhysicsConfig
from .contact import NONFOOT_CANDIDATES, ContactSelector
from .friction import LinearizedFrictionCone
from .humanoid import FOOT_ANKLES, Humanoid
from .pd import POSITION_PD_JOINTS, position_pd, rotation_pd
from .qp_layout import BlockLayout, QPProblem
from .solvers import QPSolver, make_solver, reduce_dense
from .zmp import centre_of_pressure, zmp_from_state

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
    ``centre_of_pressure`` from the contact forces and ``zmp`` from the motion (centroidal momentum rate), both on
    z = 0, NaN when undefined. ``solve_time``: QP time (s, all attempts); ``step_time``: the whole step (s).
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
    q: np.ndarray
    v: np.ndarray
    joint_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(0))


_CORNER_NAMES = ("heel_right_edge", "heel_left_edge", "toe_right_edge", "toe_left_edge")


class PhysicsOptimizer:
    """``reset(first_pose)`` then ``step(local_rot, joint_velocity_world, contact_probability)`` per frame."""

    def __init__(self, config: PhysicsConfig | None = None, humanoid: Humanoid | None = None,
                 solver: QPSolver | None = None) -> None:
        self.config = config or PhysicsConfig()
        self.humanoid = humanoid or Humanoid(self.config.humanoid)
        h = self.humanoid
        self.model, self.data = h.model, h.data
        self.nv = nv = h.nv
        self.dt = self.config.dt
        self.cone = LinearizedFrictionCone(self.config.friction)
        self.selector = ContactSelector(self.config.contact)
        self.solver = solver or make_solver(self.config.solver.name, **self.config.solver.options())
        fb = self.config.solver.fallback_solver
        self.fallback_solver = (make_solver(fb, **self.config.solver.options(fb))
                                if fb is not None and fb != self.solver.name else None)
        self._build_points()
        self._build_problem()
        self.counters = {"frames": 0, "ok": 0, "fallback": 0, "failed": 0, "invalid_input": 0,
                         "fallback_solver": 0, "equality_only": 0, "kinematic": 0}
        self.q = h.neutral()
        self.v = np.zeros(nv)
        self._last_input = None

    # --- static structure ---------------------------------------------------------------------------

    def _build_points(self) -> None:
        h = self.humanoid
        bodies, local = list(range(NUM_JOINTS)), [np.zeros(3)] * NUM_JOINTS   # 0..23: joint origins
        names = []
        self.foot_corner_points = []     # point indices per foot (4)
        for side, a in zip(("left", "right"), FOOT_ANKLES):
            idx = []
            for k, p in enumerate(h.foot_points[a]):
                idx.append(len(bodies))
                bodies.append(a)
                local.append(p)
                names.append(f"{side}_{_CORNER_NAMES[k]}")
            self.foot_corner_points.append(idx)
        self.sole_centre_points = []
        for a in FOOT_ANKLES:
            self.sole_centre_points.append(len(bodies))
            bodies.append(a)
            local.append(h.foot_points[a].mean(axis=0))
        self.heel_mid_points = []
        for a in FOOT_ANKLES:
            self.heel_mid_points.append(len(bodies))
            bodies.append(a)
            local.append(h.foot_points[a][:2].mean(axis=0))
        self.point_body = np.array(bodies)
        self.point_local = np.array(local)
        self.point_mask = h.support_mask[self.point_body].astype(float)      # (k, nv)
        self.body_mask = h.support_mask.astype(float)                        # (24, nv)
        # contact slots: 8 sole corners, then the non-foot candidates' joint origins
        self.slot_point = np.array(sum(self.foot_corner_points, []) + list(NONFOOT_CANDIDATES))
        self.contact_names = tuple(names + [JOINT_NAMES[j] for j in NONFOOT_CANDIDATES])
        self.num_slots = len(self.slot_point)
        self.num_foot_slots = 8
        # foot velocity rows: for each foot, sole centre x, y; yaw; z at heel-mid, toe corner (idx 2), (idx 3)
        corner = h.foot_points[FOOT_ANKLES[0]]
        centre = corner.mean(axis=0)
        self.yaw_radius = float(np.max(np.linalg.norm(corner[:, :2] - centre[:2], axis=1)))
        self.foot_vertical_points = [(self.heel_mid_points[f], self.foot_corner_points[f][2],
                                      self.foot_corner_points[f][3]) for f in range(2)]
        self.pd_joints = np.array(POSITION_PD_JOINTS)
        # rotation PD selection: angular components of v (root angular + every spherical joint)
        self.rot_idx = h.ang_v_index.ravel()
        self.rot_mask = np.zeros(self.nv)
        self.rot_mask[self.rot_idx] = 1.0

    def _build_problem(self) -> None:
        nv, ns = self.nv, self.num_slots
        self.vars = BlockLayout([("ddq", nv), ("lambda", 3 * ns), ("tau", nv - 6), ("tau_root", 6)])
        nf = self.cone.num_rows
        self.eq_rows = BlockLayout([("dynamics", nv)])
        self.ineq_rows = BlockLayout([("friction", nf * ns), ("foot_velocity", 12),
                                      ("contact_velocity", 3 * len(NONFOOT_CANDIDATES))])
        pb = QPProblem.allocate(self.vars, self.eq_rows, self.ineq_rows)
        V, E, I = self.vars, self.eq_rows, self.ineq_rows
        w = self.config.weights
        # constant parts
        pb.P[V["tau"], V["tau"]] = np.eye(nv - 6) * w.joint_torque
        pb.P[V["tau_root"], V["tau_root"]] = np.eye(6) * w.root_residual
        pb.A_eq[6:, V["tau"]] = -np.eye(nv - 6)
        pb.A_eq[:6, V["tau_root"]] = -np.eye(6)
        slack = np.empty(nv, dtype=int)
        slack[:6] = V.indices("tau_root")
        slack[6:] = V.indices("tau")
        pb.slack_of_eq_row = slack
        pb.G[I["friction"], V["lambda"]] = self.cone.block(ns)
        pb.u[I["friction"]] = 0.0
        self.lam_diag = V.indices("lambda")
        # structural patterns (for sparse solvers' fixed sparsity)
        n = V.size
        Ppat = np.zeros((n, n), bool)
        pd_masks = self.humanoid.support_mask[self.pd_joints]
        for m in pd_masks:
            Ppat[:nv, :nv] |= np.outer(m, m)
        Ppat |= np.eye(n, dtype=bool)
        m_rows = E.size + I.size + n
        Apat = np.zeros((m_rows, n), bool)
        sm = self.humanoid.support_mask
        for m in sm:
            Apat[:nv, :nv] |= np.outer(m, m)
        lam = V.indices("lambda").reshape(ns, 3)
        for s, pidx in enumerate(self.slot_point):
            Apat[:nv, lam[s]] |= self.point_mask[pidx].astype(bool)[:, None]
        Apat[:nv, V["tau"]] |= pb.A_eq[:, V["tau"]] != 0
        Apat[:nv, V["tau_root"]] |= pb.A_eq[:, V["tau_root"]] != 0
        off = E.size
        fr = I["friction"]
        Apat[off + fr.start: off + fr.stop, V["lambda"]] = np.kron(np.eye(ns), np.ones((nf, 3))) > 0
        fv = I["foot_velocity"]
        for f, a in enumerate(FOOT_ANKLES):
            Apat[off + fv.start + 6 * f: off + fv.start + 6 * f + 6, :nv] = sm[a]
        cv = I["contact_velocity"]
        for k, j in enumerate(NONFOOT_CANDIDATES):
            Apat[off + cv.start + 3 * k: off + cv.start + 3 * k + 3, :nv] = sm[j]
        Apat[E.size + I.size:, :] = np.eye(n, dtype=bool)
        pb.P_pattern, pb.A_pattern = Ppat, Apat
        self.problem = pb
        self._tril = np.tril_indices(nv, -1)

    # --- per-frame terms ------------------------------------------------------------------------------

    def _terms(self, q: np.ndarray, v: np.ndarray) -> dict:
        model, data = self.model, self.data
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        Jw = np.array(data.J)
        dJ = np.array(data.dJ)
        homog = np.array([M.homogeneous for M in data.oMi])[self.humanoid.joint_id]   # (24, 4, 4), SMPL order
        R, pos = homog[:, :3, :3], homog[:, :3, 3]
        M = pin.crba(model, data, q)
        M = np.array(M)
        M[self._tril] = M.T[self._tril]
        hvec = np.array(pin.nonLinearEffects(model, data, q, v))
        b = self.point_body
        P = pos[b] + np.einsum("kij,kj->ki", R[b], self.point_local)
        mv = self.body_mask * v                         # (24, nv)
        Vb = mv @ Jw.T                                  # (24, 6) WORLD spatial velocities
        Ab = mv @ dJ.T                                  # (24, 6) WORLD spatial acceleration bias (ddq = 0)
        w = Vb[b, 3:]
        Vp = Vb[b, :3] + np.cross(w, P)
        Ap = Ab[b, :3] + np.cross(Ab[b, 3:], P) + np.cross(w, Vp)
        Jlin, Jang = Jw[:3], Jw[3:]
        # J_p = J_lin - [p]x J_ang, masked to the point's support
        Jp = Jlin[None] - np.cross(P[:, :, None], Jang[None], axis=1)
        Jp *= self.point_mask[:, None, :]
        return {"M": M, "h": hvec, "R": R, "pos": pos, "P": P, "Vp": Vp, "Ap": Ap, "Jp": Jp,
                "Vb": Vb, "Jang": Jang}

    # --- public API ---------------------------------------------------------------------------------

    def reset(self, first_pose: np.ndarray, root_translation: np.ndarray | None = None) -> PhysicsOutput:
        """Start a sequence: state = ``first_pose`` (24, 3, 3) with zero velocity. Without ``root_translation``
        the pelvis is placed at x = y = 0 and at the height where the lowest sole corner touches z = 0."""
        t0 = time.perf_counter()
        first_pose = np.asarray(first_pose, dtype=float)
        if first_pose.shape != (NUM_JOINTS, 3, 3) or not np.all(np.isfinite(first_pose)):
            raise ValueError("first_pose must be a finite (24, 3, 3) array of rotation matrices")
        h = self.humanoid
        q = h.pose_to_q(first_pose, np.zeros(3))
        if root_translation is None:
            pin.forwardKinematics(self.model, self.data, q)
            corners = np.array([self.data.oMi[int(h.joint_id[a])].act(p)
                                for a in FOOT_ANKLES for p in h.foot_points[a]])
            q[2] = -corners[:, 2].min()
        else:
            q[0:3] = root_translation
        self.q = q
        self.v = np.zeros(self.nv)
        self.selector.reset()
        self.solver.reset()
        if self.fallback_solver is not None:
            self.fallback_solver.reset()
        self._last_input = None
        self._x_prev = None
        for k in self.counters:
            self.counters[k] = 0
        terms = self._terms(self.q, self.v)
        return self._output(terms, np.zeros(self.vars.size), np.zeros(self.num_slots, bool), np.zeros(2, bool),
                            SolverStatus.OK, "reset", "none", 0.0, t0, np.zeros(self.nv))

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
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(c))):
            return None, "non-finite input"
        orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max()
        if orth > fb.rotation_tolerance or np.any(np.linalg.det(R) <= 0.0):
            return None, f"not rotation matrices (|R^T R - I| = {orth:.2g})"
        if np.abs(vel).max() > fb.max_reference_speed:
            return None, f"reference speed {np.abs(vel).max():.3g} m/s above {fb.max_reference_speed}"
        if np.any(c < -1e-6) or np.any(c > 1.0 + 1e-6):
            return None, "contact probability outside [0, 1]"
        return (R, vel, np.clip(c, 0.0, 1.0)), ""

    def step(self, local_rot: np.ndarray, joint_velocity_world: np.ndarray,
             contact_probability: np.ndarray) -> PhysicsOutput:
        """One frame. ``local_rot`` (24, 3, 3) reference local rotations (root: pelvis in world),
        ``joint_velocity_world`` (24, 3) reference joint velocities (world, m/s), ``contact_probability`` (2,)
        left/right foot in [0, 1]."""
        t0 = time.perf_counter()
        cfg = self.config
        self.counters["frames"] += 1
        notes = []
        inp, why = self._validate(local_rot, joint_velocity_world, contact_probability)
        input_fallback = False
        if inp is None:
            self.counters["invalid_input"] += 1
            notes.append(f"invalid input ({why})")
            if self._last_input is None:
                return self._kinematic_step(None, t0, notes, count=True)
            inp = self._last_input
            input_fallback = True
        else:
            self._last_input = inp
        R_ref, vel_ref, prob = inp
        q, v = self.q, self.v
        terms = self._terms(q, v)
        slot_active, feet = self._fill_problem(terms, q, v, R_ref, vel_ref, prob)
        pb = self.problem
        solve_time = 0.0
        x, sstat = self.solver.solve(pb)
        solve_time += self.solver.last_info.get("wall_time", 0.0)
        ok, why = self._check(x, sstat)
        status = SolverStatus.OK
        solver_status = f"{self.solver.name}:{sstat}"
        if not ok:
            notes.append(f"{self.solver.name} rejected ({why})")
            status = SolverStatus.FALLBACK
            x = None
            if self.fallback_solver is not None:
                self.counters["fallback_solver"] += 1
                x, fstat = self.fallback_solver.solve(pb)
                solve_time += self.fallback_solver.last_info.get("wall_time", 0.0)
                ok, why = self._check(x, fstat)
                solver_status += f",{self.fallback_solver.name}:{fstat}"
                if not ok:
                    notes.append(f"{self.fallback_solver.name} rejected ({why})")
                    x = None
            if x is None:
                self.counters["equality_only"] += 1
                ts = time.perf_counter()
                x, why = self._solve_equality_only()
                solve_time += time.perf_counter() - ts
                solver_status += ",equality_only"
                if x is None:
                    notes.append(f"equality-only rejected ({why})")
                    return self._kinematic_step(inp, t0, notes, count=True, solve_time=solve_time)
                notes.append("equality-only solve (inequalities dropped)")
        if input_fallback:
            status = max(status, SolverStatus.FALLBACK)
        ddq = x[self.vars["ddq"]]
        v_new = v + self.dt * ddq
        q_new = pin.integrate(self.model, q, v_new * self.dt)
        if not (np.all(np.isfinite(q_new)) and np.all(np.isfinite(v_new))):
            notes.append("non-finite state after integration")
            return self._kinematic_step(inp, t0, notes, count=True, solve_time=solve_time)
        self._count(status)
        out = self._output(terms, x, slot_active, feet, status, "; ".join(notes) or "ok", solver_status,
                           solve_time, t0, ddq, q_prev=q, v_prev=v, q_new=q_new, v_new=v_new)
        self.q, self.v = q_new, v_new
        return out

    # --- QP assembly ----------------------------------------------------------------------------------

    def _fill_problem(self, T, q, v, R_ref, vel_ref, prob):
        cfg, h, pb = self.config, self.humanoid, self.problem
        V, I = self.vars, self.ineq_rows
        w, gains, vb, dt, nv = cfg.weights, cfg.gains, cfg.velocity, self.dt, self.nv
        # --- targets
        q_ref = h.pose_to_q(R_ref, q[0:3])
        rot_des = rotation_pd(self.model, q, v, q_ref, h.ang_v_index, gains)       # (24, 3)
        target = np.zeros(nv)
        target[self.rot_idx] = rot_des.ravel()
        P_ddq = np.diag(w.rotation * self.rot_mask + w.acceleration_regulariser)
        g_ddq = -w.rotation * target
        if gains.dual and w.position > 0.0:
            pj = self.pd_joints
            Jpd = T["Jp"][pj].reshape(-1, nv)
            a_des = position_pd(T["Vp"][pj], vel_ref[pj], dt, gains)
            rhs = (a_des - T["Ap"][pj]).ravel()
            P_ddq += w.position * (Jpd.T @ Jpd)
            g_ddq -= w.position * (Jpd.T @ rhs)
        pb.P[:nv, :nv] = P_ddq
        pb.g[:nv] = g_ddq
        # --- contacts
        P = T["P"]
        corner_z = P[np.array(self.foot_corner_points), 2]                        # (2, 4)
        cand_z = P[np.array(NONFOOT_CANDIDATES), 2]
        feet, joints = self.selector.update(prob, corner_z.min(axis=1), cand_z)
        slot_active = np.concatenate([np.repeat(feet, 4), joints])
        slot_z = P[self.slot_point, 2]
        d = np.maximum(slot_z, w.force_min_height)
        lam_w = np.repeat(w.force * d * d, 3)
        pb.P[self.lam_diag, self.lam_diag] = lam_w
        act3 = np.repeat(slot_active, 3)
        pb.lb[V["lambda"]] = np.where(act3, -np.inf, 0.0)
        pb.ub[V["lambda"]] = np.where(act3, np.inf, 0.0)
        # --- equation of motion
        Jc = T["Jp"][self.slot_point].reshape(-1, nv)                              # (66, nv)
        pb.A_eq[:, :nv] = T["M"]
        pb.A_eq[:, V["lambda"]] = -Jc.T
        pb.b_eq[:] = -T["h"]
        # --- foot velocity boxes (always)
        c = np.clip(prob, vb.foot_probability_floor, vb.foot_probability_cap * (1.0 - 1e-5))
        th = -np.log(c / vb.foot_probability_cap)
        fv = I["foot_velocity"]
        rows = np.empty((12, nv))
        cur = np.empty(12)
        lo = np.empty(12)
        hi = np.empty(12)
        Jp, Vp = T["Jp"], T["Vp"]
        Jang, Vb = T["Jang"], T["Vb"]
        for f, a in enumerate(FOOT_ANKLES):
            r = 6 * f
            sc = self.sole_centre_points[f]
            rows[r:r + 2] = Jp[sc, :2]
            cur[r:r + 2] = Vp[sc, :2]
            lo[r:r + 2], hi[r:r + 2] = -th[f], th[f]
            rows[r + 2] = Jang[2] * self.body_mask[a]
            cur[r + 2] = Vb[a, 5]
            lo[r + 2], hi[r + 2] = -th[f] / self.yaw_radius, th[f] / self.yaw_radius
            vp = list(self.foot_vertical_points[f])
            rows[r + 3:r + 6] = Jp[vp, 2]
            cur[r + 3:r + 6] = Vp[vp, 2]
            thz = -P[vp, 2] / dt
            lo[r + 3:r + 6] = thz
            hi[r + 3:r + 6] = np.maximum(th[f], thz) + vb.slack
        pb.G[fv, :nv] = dt * rows
        pb.l[fv] = lo - cur
        pb.u[fv] = hi - cur
        # --- non-foot contact velocity boxes
        cv = I["contact_velocity"]
        cand = np.array(NONFOOT_CANDIDATES)
        pb.G[cv, :nv] = dt * Jp[cand].reshape(-1, nv)
        vcur = Vp[cand]                                                            # (14, 3)
        s = vb.nonfoot_sliding_speed
        lo_c = np.column_stack([np.full(len(cand), -s), np.full(len(cand), -s), -cand_z / dt]) - vcur
        hi_c = np.column_stack([np.full(len(cand), s), np.full(len(cand), s),
                                np.full(len(cand), vb.max_vertical_speed)]) - vcur
        act = np.repeat(joints, 3)
        pb.l[cv] = np.where(act, lo_c.ravel(), -np.inf)
        pb.u[cv] = np.where(act, hi_c.ravel(), np.inf)
        return slot_active, feet

    def _check(self, x, status: str) -> tuple[bool, str]:
        fb = self.config.fallback
        if x is None or status not in ("solved", "inaccurate"):
            return False, f"status {status}"
        if not np.all(np.isfinite(x)):
            return False, "non-finite solution"
        nrm = np.abs(x).max()
        if nrm > fb.max_solution_norm:
            return False, f"|x| = {nrm:.3g}"
        pb = self.problem
        eq = pb.equality_residual(x)
        if eq > fb.max_equality_residual:
            return False, f"equation-of-motion residual {eq:.3g}"
        viol = pb.inequality_violation(x)
        lim = {"friction": fb.max_friction_violation, "foot_velocity": fb.max_velocity_violation,
               "contact_velocity": fb.max_velocity_violation, "bounds": fb.max_bound_violation}
        for k, val in viol.items():
            if val > lim[k]:
                return False, f"{k} violated by {val:.3g}"
        return True, ""

    def _solve_equality_only(self) -> tuple[np.ndarray | None, str]:
        pb = self.problem
        saved = pb.l.copy(), pb.u.copy()
        try:
            pb.l[:] = -np.inf
            pb.u[:] = np.inf
            red = reduce_dense(pb, condense=True)
            y = np.linalg.solve(red.H, -red.f)
            x = red.expand(y)
        except np.linalg.LinAlgError as exc:
            return None, str(exc)
        finally:
            pb.l[:], pb.u[:] = saved
        if not np.all(np.isfinite(x)) or np.abs(x).max() > self.config.fallback.max_solution_norm:
            return None, "non-finite or huge"
        return x, ""

    def _kinematic_step(self, inp, t0, notes, count=True, solve_time=0.0) -> PhysicsOutput:
        """FAILED: hold the root position, take the reference rotations (if any), zero velocity and forces."""
        h = self.humanoid
        q = self.q.copy()
        if inp is not None:
            q_ref = h.pose_to_q(inp[0], q[0:3])
            q = q_ref
        if not np.all(np.isfinite(q)):
            q = h.neutral()
        self.q, self.v = q, np.zeros(self.nv)
        self.counters["kinematic"] += 1
        if count:
            self._count(SolverStatus.FAILED)
        notes.append("kinematic step (reference rotations, root held, zero forces)")
        terms = self._terms(self.q, self.v)
        return self._output(terms, np.zeros(self.vars.size), np.zeros(self.num_slots, bool), np.zeros(2, bool),
                            SolverStatus.FAILED, "; ".join(notes), "none", solve_time, t0, np.zeros(self.nv))

    def _count(self, status: SolverStatus) -> None:
        key = {SolverStatus.OK: "ok", SolverStatus.FALLBACK: "fallback", SolverStatus.FAILED: "failed"}[status]
        self.counters[key] += 1

    # --- outputs ------------------------------------------------------------------------------------

    def _output(self, T, x, slot_active, feet, status, detail, solver_status, solve_time, t0, ddq,
                q_prev=None, v_prev=None, q_new=None, v_new=None) -> PhysicsOutput:
        h, V, nv = self.humanoid, self.vars, self.nv
        q_prev = self.q if q_prev is None else q_prev
        v_prev = self.v if v_prev is None else v_prev
        q_new = q_prev if q_new is None else q_new
        v_new = v_prev if v_new is None else v_new
        lam = x[V["lambda"]].reshape(self.num_slots, 3)
        tau_v = np.zeros(nv)
        tau_v[6:] = x[V["tau"]]
        joint_torque = tau_v[h.ang_v_index]
        tau_root = np.array(x[V["tau_root"]])
        R_root_prev = T["R"][0]
        residual_world = np.concatenate([R_root_prev @ tau_root[:3], R_root_prev @ tau_root[3:]])
        pts = T["P"][self.slot_point]
        foot_force = np.zeros((2, 3))
        wrench = np.zeros((2, 6))
        sole_pose = np.zeros((2, 4, 4))
        for f, a in enumerate(FOOT_ANKLES):
            Rs = T["R"][a]
            ps = T["P"][self.sole_centre_points[f]]
            sl = slice(4 * f, 4 * f + 4)
            F = lam[sl].sum(axis=0)
            tq = np.cross(pts[sl] - ps, lam[sl]).sum(axis=0)
            foot_force[f] = F
            wrench[f, :3] = Rs.T @ F
            wrench[f, 3:] = Rs.T @ tq
            sole_pose[f, :3, :3] = Rs
            sole_pose[f, :3, 3] = ps
            sole_pose[f, 3, 3] = 1.0
        grf = lam.sum(axis=0)
        cop = centre_of_pressure(pts, lam)
        if self.config.compute_zmp and status != SolverStatus.FAILED:
            zmp = zmp_from_state(self.model, self.data, q_prev, v_prev, ddq, h.total_mass)
        else:
            zmp = np.full(3, np.nan)
        local_rot, trans = h.q_to_pose(q_new)
        lin_w, ang = h.v_to_velocity(q_new, v_new)
        pin.forwardKinematics(self.model, self.data, q_new)
        joints = h.joint_positions()
        return PhysicsOutput(
            local_rotation=local_rot, root_translation=trans, root_linear_velocity=lin_w, angular_velocity=ang,
            joint_positions=joints, joint_torque=joint_torque, root_residual=tau_root,
            root_residual_world=residual_world, contact_names=self.contact_names, contact_points=pts,
            contact_forces=lam.copy(), in_contact=slot_active.copy(), foot_in_contact=feet.copy(),
            foot_force=foot_force, foot_wrench_sole=wrench, sole_pose=sole_pose, ground_reaction_force=grf,
            centre_of_pressure=cop, zmp=zmp, status=SolverStatus(status), status_detail=detail,
            solver_status=solver_status, solve_time=float(solve_time), step_time=time.perf_counter() - t0,
            q=q_new.copy(), v=v_new.copy(), joint_acceleration=np.array(ddq))


def run_reference(local_rot: np.ndarray, joint_velocity_world: np.ndarray, contact: np.ndarray,
                  config: PhysicsConfig | None = None, optimizer: PhysicsOptimizer | None = None,
                  root_translation: np.ndarray | None = None) -> list[PhysicsOutput]:
    """Drive the optimizer with a whole reference: local_rot (N, 24, 3, 3), joint_velocity_world (N, 24, 3) m/s,
    contact (N, 2) probabilities (or 0/1 labels). Frame 0 resets (state = reference, zero velocity); frames
    1..N-1 step. Returns N outputs."""
    local_rot = np.asarray(local_rot, float)
    n = local_rot.shape[0]
    if joint_velocity_world.shape[0] != n or contact.shape[0] != n:
        raise ValueError("local_rot, joint_velocity_world and contact must have the same length")
    opt = optimizer or PhysicsOptimizer(config)
    outs = [opt.reset(local_rot[0], root_translation)]
    for t in range(1, n):
        outs.append(opt.step(local_rot[t], joint_velocity_world[t], contact[t]))
    return outs


def stack_outputs(outputs: list[PhysicsOutput]) -> dict[str, np.ndarray]:
    """Stack the array fields of a list of outputs into (N, ...) arrays (status as int)."""
    keys = ("local_rotation", "root_translation", "root_linear_velocity", "angular_velocity", "joint_positions",
            "joint_torque", "root_residual", "root_residual_world", "contact_points", "contact_forces",
            "in_contact", "foot_in_contact", "foot_force", "foot_wrench_sole", "ground_reaction_force",
            "centre_of_pressure", "zmp", "solve_time", "step_time", "q", "v")
    out = {k: np.array([getattr(o, k) for o in outputs]) for k in keys}
    out["status"] = np.array([int(o.status) for o in outputs])
    return out
