"""Singularity-free Pinocchio humanoid built from THE skeleton (``pip_kinematics.core.body.skeleton``).

Model (docs/physics.md#body-model):

* World REP 103 (x forward, y left, z up), gravity (0, 0, -9.81) m/s^2, floor z = 0, metres.
* Root (SMPL 0, pelvis): ``JointModelFreeFlyer`` (nq 7 = translation + quaternion xyzw, nv 6 = linear then angular
  velocity, both in the PELVIS frame, Pinocchio's convention). The other 23 joints: ``JointModelSpherical``
  (nq 4 quaternion xyzw = the joint's LOCAL rotation, nv 3 = angular velocity of the child relative to its parent,
  expressed in the child frame). nq = 7 + 23*4 = 99, nv = 6 + 23*3 = 75.
* Joints are added in ``DEPTH_FIRST_ORDER`` (Pinocchio needs depth-first; SMPL's index order is not), with the rest
  offsets of ``Skeleton.offsets`` as placements. The explicit SMPL <-> Pinocchio map is ``joint_id[j]`` (Pinocchio
  joint id of SMPL joint j), ``q_slice[j]`` / ``v_slice[j]`` (its configuration / velocity slices); callers never
  assume SMPL index order in q or v.
* ``joint_model="pip_euler"`` (:func:`make_humanoid`) builds the original's Euler-angle coordinates instead, only
  to compare with it (:mod:`pip_physics.core.pip_euler`); everything below describes the default.
* Body inertias: ``mass_model="de_leva"`` (default; de Leva 1996 segments on our bone lengths for ``mass_kg``,
  mapping in :mod:`pip_physics.core.anthropometry`) or ``"pip"`` (the original's 40 kg of point masses with
  0.1 kg*m^2 isotropic inertias, for comparison; ``mass_kg`` is then ignored). A body with no segment (neck,
  collars, toe bases, hand ends for de Leva) gets zero mass and an isotropic ``regularising_inertia`` so that M
  stays positive definite (its joint would otherwise have a zero-inertia leaf or a degenerate subtree).
* Foot contact geometry: ``Skeleton.foot_contact_points`` -- 4 sole corners per foot (heel and toe, +-4.5 cm wide,
  at the sole z = -ankle height) rigidly on the ANKLE bodies (7 left, 8 right; the toe-base joints 10/11 are held
  at identity by the kinematics). Frames ``l_sole``/``r_sole`` (REP 120) sit at the centre of those four points,
  with the ankle body's orientation (x forward, z up in the T-pose).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import DEPTH_FIRST_ORDER, JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton

from . import kernels
from .anthropometry import Segment, de_leva_segments, pip_segments
from .pd import PDGains, rotation_error, rotation_pd

__all__ = ["HumanoidConfig", "Humanoid", "make_humanoid", "joint_frames_from_jacobian", "GRAVITY", "FOOT_ANKLES",
           "SOLE_FRAMES", "JOINT_MODELS", "MASS_MODELS"]

GRAVITY = np.array([0.0, 0.0, -9.81])
#: Ankle bodies that carry the sole contact points, (left, right), SMPL indices.
FOOT_ANKLES: tuple[int, int] = (7, 8)
SOLE_FRAMES: tuple[str, str] = ("l_sole", "r_sole")
MASS_MODELS = ("de_leva", "pip")
#: "spherical": the singularity-free model (default); "pip_euler": the original's Euler-angle coordinates
#: (:mod:`pip_physics.core.pip_euler`), only to compare with it.
JOINT_MODELS = ("spherical", "pip_euler")


@dataclass(frozen=True)
class HumanoidConfig:
    """Body model parameters. ``height_m`` (m) builds the skeleton; ``mass_kg`` (kg) scales de Leva's masses."""

    height_m: float = 1.75
    mass_kg: float = 70.0
    mass_model: str = "de_leva"
    sex: str = "male"
    regularising_inertia: float = 1e-4   # kg*m^2, isotropic, on bodies without a segment
    anthropometry_csv: str | None = None  # None: anthropometry.default_table_path()
    joint_model: str = "spherical"       # "spherical" | "pip_euler" (make_humanoid)

    def __post_init__(self) -> None:
        if self.joint_model not in JOINT_MODELS:
            raise ValueError(f"joint_model must be one of {JOINT_MODELS}, got {self.joint_model!r}")
        if self.mass_model not in MASS_MODELS:
            raise ValueError(f"mass_model must be one of {MASS_MODELS}, got {self.mass_model!r}")
        if not np.isfinite(self.mass_kg) or not 20.0 <= self.mass_kg <= 250.0:
            raise ValueError(f"mass_kg must be in [20, 250] kg, got {self.mass_kg}")
        if not np.isfinite(self.height_m) or not 1.0 <= self.height_m <= 2.5:
            raise ValueError(f"height_m must be in [1.0, 2.5] m, got {self.height_m}")
        if self.sex not in ("male", "female"):
            raise ValueError(f"sex must be 'male' or 'female', got {self.sex!r}")
        if not 0.0 < self.regularising_inertia <= 1e-2:
            raise ValueError(f"regularising_inertia must be in (0, 1e-2] kg*m^2, got {self.regularising_inertia}")


def joint_frames_from_jacobian(J: np.ndarray, ang_v_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (24, 3, 3) and positions (24, 3) of the joint frames from the WORLD joint Jacobian (6, nv).

    For a spherical joint (and the free-flyer's angular part) the WORLD Jacobian columns are
    [p x R; R] (R: the joint frame's world rotation, p: its origin), so R = J_ang[:, cols] and
    [p]x = J_lin[:, cols] R^T (the compiled ``kernels.joint_frames``; one call instead of 24 Python accesses to
    ``data.oMi``).
    """
    return kernels.joint_frames(np.ascontiguousarray(J.T), ang_v_index)


def make_humanoid(config: "HumanoidConfig | None" = None) -> "Humanoid":
    """The body model of ``config.joint_model``: :class:`Humanoid` or the PIP-faithful Euler model."""
    config = config or HumanoidConfig()
    if config.joint_model == "pip_euler":
        from .pip_euler import PipEulerHumanoid

        return PipEulerHumanoid(config)
    return Humanoid(config)


class Humanoid:
    """Pinocchio model + one reusable Data, index maps and state conversions. Build once, reuse every frame.

    The optimizer reaches the joint parametrisation only through the methods under "what the optimizer needs"
    (joint frames, rotation PD targets, velocity and effort conversions), so :class:`~.pip_euler.PipEulerHumanoid`
    can swap the coordinates."""

    def __init__(self, config: HumanoidConfig | None = None) -> None:
        self.config = config or HumanoidConfig()
        c = self.config
        self.skeleton = Skeleton(c.height_m)
        if c.mass_model == "de_leva":
            self.segments: list[Segment] = de_leva_segments(self.skeleton, c.mass_kg, c.sex, c.anthropometry_csv)
        else:
            self.segments = pip_segments(self.skeleton)
        self.model = pin.Model()
        self.model.name = "pip_humanoid"
        self.model.gravity = pin.Motion(GRAVITY.copy(), np.zeros(3))
        self.body_inertia: list[pin.Inertia] = self._body_inertias()
        joint_id = self._add_joints()
        self._total_mass = float(sum(i.mass for i in self.model.inertias))
        #: joint_id[j] = Pinocchio joint id of SMPL joint j (universe = 0): the joint whose body carries segment j.
        self.joint_id = joint_id
        #: smpl_of_joint_id[jid] = SMPL index (entry 0, the universe, is -1).
        self.smpl_of_joint_id = np.full(self.model.njoints, -1, dtype=int)
        self.smpl_of_joint_id[joint_id] = np.arange(NUM_JOINTS)
        #: q_slice[j] / v_slice[j]: SMPL joint j's configuration / velocity slices
        self._init_slices()
        #: ang_v_index (24, 3): positions in v of each joint's angular velocity (root: v[3:6], pelvis frame).
        self.ang_v_index = np.array([np.arange(s.stop - 3, s.stop) for s in self.v_slice])
        self.root_lin_v = slice(0, 3)
        #: subtree_mask[j] (nv,) bool: DoFs that move body j (its support chain, root included).
        self.support_mask = np.zeros((NUM_JOINTS, self.model.nv), dtype=bool)
        for j in range(NUM_JOINTS):
            k = j
            while k >= 0:
                self.support_mask[j, self.v_slice[k]] = True
                k = PARENTS[k]
        # sole frames and contact points (ankle-body frame)
        self.foot_points = {a: self.skeleton.foot_contact_points[a].copy() for a in FOOT_ANKLES}
        self.sole_frame_id = []
        for name, a in zip(SOLE_FRAMES, FOOT_ANKLES):
            centre = self.foot_points[a].mean(axis=0)
            fid = self.model.addFrame(pin.Frame(name, int(joint_id[a]), pin.SE3(np.eye(3), centre),
                                                pin.FrameType.OP_FRAME))
            self.sole_frame_id.append(fid)
        self.data = self.model.createData()

    # --- mass properties ---------------------------------------------------------------------------

    def _add_joints(self) -> np.ndarray:
        """Add the joints and bodies in DEPTH_FIRST_ORDER; returns the Pinocchio joint id of each SMPL joint."""
        joint_id = np.zeros(NUM_JOINTS, dtype=int)
        for j in DEPTH_FIRST_ORDER:
            parent = 0 if PARENTS[j] < 0 else int(joint_id[PARENTS[j]])
            jm = pin.JointModelFreeFlyer() if j == 0 else pin.JointModelSpherical()
            placement = pin.SE3(np.eye(3), np.zeros(3) if j == 0 else self.skeleton.offsets[j].copy())
            jid = self.model.addJoint(parent, jm, placement, JOINT_NAMES[j])
            self.model.appendBodyToJoint(jid, self.body_inertia[j], pin.SE3.Identity())
            self.model.addFrame(pin.Frame(JOINT_NAMES[j], jid, pin.SE3.Identity(), pin.FrameType.BODY))
            joint_id[j] = jid
        return joint_id

    def _init_slices(self) -> None:
        m = self.model
        self.q_slice = [slice(m.idx_qs[int(i)], m.idx_qs[int(i)] + m.nqs[int(i)]) for i in self.joint_id]
        self.v_slice = [slice(m.idx_vs[int(i)], m.idx_vs[int(i)] + m.nvs[int(i)]) for i in self.joint_id]
        #: quat_q_index (24, 4): positions in q of each joint's quaternion (x, y, z, w) (root: q[3:7]).
        self.quat_q_index = np.array([np.arange(s.stop - 4, s.stop) for s in self.q_slice])

    def _body_inertias(self) -> list[pin.Inertia]:
        rest = self.skeleton.rest_positions
        out = []
        for j in range(NUM_JOINTS):
            segs = [s for s in self.segments if s.body == j]
            inertia = pin.Inertia.Zero()
            for s in segs:
                inertia += pin.Inertia(s.mass, s.com - rest[j], s.inertia)
            if not segs or inertia.mass <= 0.0:
                inertia = pin.Inertia(0.0, np.zeros(3), np.eye(3) * self.config.regularising_inertia)
            out.append(inertia)
        return out

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def nv(self) -> int:
        return self.model.nv

    @property
    def total_mass(self) -> float:
        """Sum of the body masses (kg)."""
        return self._total_mass

    def anthropometric_com_tpose(self) -> np.ndarray:
        """Mass-weighted mean of the segment CoMs in the T-pose (world, m): the model's CoM must equal this."""
        m = np.array([s.mass for s in self.segments])
        return (m[:, None] * np.array([s.com for s in self.segments])).sum(0) / m.sum()

    # --- configurations and conversions --------------------------------------------------------------

    def pose_to_q(self, local_rot: np.ndarray, root_translation=None, out: np.ndarray | None = None) -> np.ndarray:
        """(24 local rotations (24, 3, 3), root translation (3,) world m) -> q (nq,).

        local_rot[0] is the pelvis orientation in world; local_rot[j] is joint j relative to its parent.
        """
        q = np.empty(self.nq) if out is None else out
        q[0:3] = 0.0 if root_translation is None else root_translation
        q[self.quat_q_index.ravel()] = rotations.matrix_to_quat(local_rot).ravel()
        return q

    def q_to_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q (nq,) -> (local rotations (24, 3, 3), root translation (3,) world m)."""
        quat = q[self.quat_q_index]
        return rotations.quat_to_matrix(quat), np.array(q[0:3])

    def velocity_to_v(self, q: np.ndarray, root_linear_velocity_world: np.ndarray,
                      angular_velocity_local: np.ndarray) -> np.ndarray:
        """(root linear velocity (3,) world m/s, angular velocities (24, 3) rad/s) -> v (nv,).

        angular_velocity_local[0] is the pelvis angular velocity in the PELVIS frame; [j] is joint j's angular
        velocity relative to its parent, in joint j's frame (Pinocchio's spherical-joint velocity).
        """
        v = np.empty(self.nv)
        r_root = rotations.quat_to_matrix(q[3:7])
        v[0:3] = r_root.T @ np.asarray(root_linear_velocity_world, dtype=float)
        v[self.ang_v_index.ravel()] = np.asarray(angular_velocity_local, dtype=float).ravel()
        return v

    def v_to_velocity(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v (nv,) -> (root linear velocity (3,) world m/s, angular velocities (24, 3) local rad/s; see above)."""
        r_root = rotations.quat_to_matrix(q[3:7])
        return r_root @ v[0:3], np.array(v[self.ang_v_index])

    def joint_efforts(self, tau_v: np.ndarray) -> np.ndarray:
        """Generalised forces (nv,) -> per-joint (24, 3): row 0 = root torque (pelvis frame, N*m), row j = the
        spherical joint torque in joint j's frame (N*m). The root force is tau_v[0:3] (pelvis frame)."""
        return np.array(tau_v[self.ang_v_index])

    # --- what the optimizer needs (overridden by the Euler model) ------------------------------------------

    def joint_frames(self, J: np.ndarray, data: pin.Data) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (24, 3, 3) and origins (24, 3) of the SMPL joint frames, after
        ``computeJointJacobiansTimeVariation`` filled ``data`` and gave the WORLD Jacobian ``J`` (6, nv)."""
        return joint_frames_from_jacobian(J, self.ang_v_index)

    def rotation_targets(self, q: np.ndarray, v: np.ndarray, R_local: np.ndarray, R_ref: np.ndarray,
                         gains: PDGains) -> np.ndarray:
        """Desired accelerations (24, 3) of the angular DoFs ``v[ang_v_index]``: the SO(3) rotation PD."""
        return rotation_pd(R_local, v[self.ang_v_index], R_ref, gains)

    def reference_velocity(self, pose_0: np.ndarray, pose_1: np.ndarray, root_linear_velocity_world: np.ndarray,
                           dt: float) -> np.ndarray:
        """v (nv,) of a reference moving from ``pose_0`` to ``pose_1`` (local rotations) in ``dt`` s."""
        return self.velocity_to_v(self.pose_to_q(pose_0), root_linear_velocity_world,
                                  rotation_error(pose_0, pose_1) / dt)

    def root_velocity_world(self, root_rotation: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Pelvis linear velocity (3,) in world from v (``root_rotation``: the pelvis' world rotation)."""
        return root_rotation @ v[0:3]

    def angular_velocity(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Angular velocities (24, 3) rad/s: root in the pelvis frame, joint j relative to its parent in its frame."""
        return v[self.ang_v_index]

    def joint_torques(self, q: np.ndarray, tau_angular: np.ndarray) -> np.ndarray:
        """Generalised forces of the angular DoFs (24, 3) -> torques (24, 3) N*m in each joint's frame (root row:
        pelvis frame)."""
        return tau_angular

    def root_wrench(self, q: np.ndarray, root_rotation: np.ndarray, tau_root: np.ndarray) -> np.ndarray:
        """Generalised forces of the root DoFs (6,) -> [force, torque] (6,) on the pelvis, pelvis frame."""
        return tau_root

    def neutral(self) -> np.ndarray:
        """T-pose standing on the floor: q with the pelvis at its rest height."""
        q = pin.neutral(self.model)
        q[2] = self.skeleton.pelvis_height
        return q

    def standing_pose(self, arm_down_deg: float = 80.0) -> np.ndarray:
        """Local rotations (24, 3, 3) of a quiet standing pose: T-pose with the arms lowered by ``arm_down_deg``
        about x (left arm -x rotation lowers it, right +x)."""
        rot = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
        a = np.deg2rad(arm_down_deg)
        rot[16] = rotations.rot_x(-a)
        rot[17] = rotations.rot_x(a)
        return rot

    def joint_positions(self, data: pin.Data | None = None) -> np.ndarray:
        """World joint positions (24, 3) in SMPL order from ``data`` after forwardKinematics."""
        d = self.data if data is None else data
        return np.array([d.oMi[int(i)].translation for i in self.joint_id])
