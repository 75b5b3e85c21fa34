"""PIP-faithful body model: the original's Euler-angle coordinates, kept ONLY to compare with it.

``HumanoidConfig(joint_model="pip_euler")`` (``make_humanoid``) builds this instead of the singularity-free
:class:`~.humanoid.Humanoid`; the optimizer, QP, contacts and outputs are the same
(docs/physics.md#the-originals-euler-angle-model):

* Root: ``JointModelTranslation`` (world x, y, z) then three revolutes about the ROS y, z, x axes, i.e. the
  original's intrinsic XYZ Euler angles in SMPL axes (R_root = R_y(q3) R_z(q4) R_x(q5) in ROS axes). The MIDDLE
  axis is the vertical one, so the root locks at a heading of +-90 deg.
* Every other SMPL joint: three separate revolute joints in the same order ("yzx",
  :data:`~.urdf.PIP_AXIS_ORDER`, the URDF's ``pip_faithful`` layout), with intermediate bodies as in RBDL:
  1e-5 kg with the original's 0.1 kg*m^2 isotropic inertia for ``mass_model="pip"``, massless with the
  regularising inertia otherwise. nq = nv = 75, and v holds Euler-angle RATES (not angular velocities).
* The rotation PD acts on wrapped Euler-angle differences, kp * wrap(theta_ref - theta) - kd * theta_dot, like the
  original's, instead of on SO(3).

Outputs are converted back to the default model's conventions (local rotations, angular velocities in the joint
frames, joint torques in the joint frames, the root wrench in the pelvis frame), so every consumer (node,
``pip-process``, evaluation) reads them unchanged; near a gimbal lock the rate <-> angular-velocity maps use the
damped inverse of :mod:`.urdf`.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import DEPTH_FIRST_ORDER, JOINT_NAMES, NUM_JOINTS, PARENTS

from .humanoid import Humanoid
from .pd import PDGains
from .urdf import PIP_AXIS_ORDER, _damped_solve, _rate_matrix

__all__ = ["PipEulerHumanoid", "wrap_angle"]

_REVOLUTE = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}
#: the original's intermediate DoF bodies: mass (kg), isotropic inertia (kg*m^2)
PIP_DOF_BODY = (1e-5, 0.1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


class PipEulerHumanoid(Humanoid):
    """The humanoid with the original's Euler-angle joints (see the module docstring)."""

    order = PIP_AXIS_ORDER

    def _add_joints(self) -> np.ndarray:
        c = self.config
        if c.mass_model == "pip":
            mass, inertia = PIP_DOF_BODY
            dof_body = pin.Inertia(mass, np.zeros(3), np.eye(3) * inertia)
        else:
            dof_body = pin.Inertia(0.0, np.zeros(3), np.eye(3) * c.regularising_inertia)
        root_body = pin.Inertia(0.0, np.zeros(3), np.eye(3) * c.regularising_inertia)
        joint_id = np.zeros(NUM_JOINTS, dtype=int)
        for j in DEPTH_FIRST_ORDER:
            name = JOINT_NAMES[j]
            if j == 0:
                parent = self.model.addJoint(0, pin.JointModelTranslation(), pin.SE3.Identity(), f"{name}_t")
                self.model.appendBodyToJoint(parent, root_body, pin.SE3.Identity())
                placement = pin.SE3.Identity()
            else:
                parent = int(joint_id[PARENTS[j]])
                placement = pin.SE3(np.eye(3), self.skeleton.offsets[j].copy())
            for k, (axis, suffix) in enumerate(zip(self.order, "abc")):
                jid = self.model.addJoint(parent, _REVOLUTE[axis](), placement if k == 0 else pin.SE3.Identity(),
                                          f"{name}_{suffix}")
                body = self.body_inertia[j] if suffix == "c" else (root_body if j == 0 else dof_body)
                self.model.appendBodyToJoint(jid, body, pin.SE3.Identity())
                parent = jid
            self.model.addFrame(pin.Frame(name, int(parent), pin.SE3.Identity(), pin.FrameType.BODY))
            joint_id[j] = parent
        return joint_id

    def _init_slices(self) -> None:
        """q_slice / v_slice of each SMPL joint span its three revolutes (the root: translation + three)."""
        m = self.model
        first = [1] + [int(i) - 2 for i in self.joint_id[1:]]          # the translation / the "a" revolute
        last = [int(i) for i in self.joint_id]
        self.q_slice = [slice(m.idx_qs[a], m.idx_qs[b] + 1) for a, b in zip(first, last)]
        self.v_slice = [slice(m.idx_vs[a], m.idx_vs[b] + 1) for a, b in zip(first, last)]

    # --- conversions ------------------------------------------------------------------------------------

    @property
    def ang_q_index(self) -> np.ndarray:
        """(24, 3): positions in q of each joint's Euler angles (root: q[3:6])."""
        return self.ang_v_index          # nq = nv, same layout

    def euler(self, local_rot: np.ndarray) -> np.ndarray:
        """Local rotations (..., 3, 3) -> the original's Euler angles (..., 3) (intrinsic, ``order``)."""
        return rotations.matrix_to_euler(local_rot, self.order.upper())

    def pose_to_q(self, local_rot: np.ndarray, root_translation=None, out: np.ndarray | None = None) -> np.ndarray:
        q = np.empty(self.nq) if out is None else out
        q[0:3] = 0.0 if root_translation is None else root_translation
        q[self.ang_q_index.ravel()] = self.euler(np.asarray(local_rot, dtype=float)).ravel()
        return q

    def q_to_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return rotations.euler_to_matrix(q[self.ang_q_index], self.order.upper()), np.array(q[0:3])

    def _rates_matrix(self, q: np.ndarray) -> np.ndarray:
        """E (24, 3, 3): angular velocity (joint frame, relative to the parent) = E @ Euler rates."""
        return _rate_matrix(self.order, q[self.ang_q_index])

    def velocity_to_v(self, q: np.ndarray, root_linear_velocity_world: np.ndarray,
                      angular_velocity_local: np.ndarray) -> np.ndarray:
        v = np.empty(self.nv)
        v[0:3] = np.asarray(root_linear_velocity_world, dtype=float)
        w = np.asarray(angular_velocity_local, dtype=float).reshape(NUM_JOINTS, 3)
        v[self.ang_v_index.ravel()] = _damped_solve(self._rates_matrix(q), w).ravel()
        return v

    def v_to_velocity(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.array(v[0:3]), self.angular_velocity(q, v)

    # --- what the optimizer needs ------------------------------------------------------------------------

    def joint_frames(self, J: np.ndarray, data: pin.Data) -> tuple[np.ndarray, np.ndarray]:
        placements = [data.oMi[int(i)] for i in self.joint_id]
        return (np.array([p.rotation for p in placements]), np.array([p.translation for p in placements]))

    def rotation_targets(self, q: np.ndarray, v: np.ndarray, R_local: np.ndarray, R_ref: np.ndarray,
                         gains: PDGains) -> np.ndarray:
        """The original's PD on wrapped Euler-angle differences (24, 3), rad/s^2 of the angle coordinates."""
        err = wrap_angle(self.euler(R_ref) - q[self.ang_q_index])
        return gains.kp_rot * err - gains.kd_rot * v[self.ang_v_index]

    def reference_velocity(self, pose_0: np.ndarray, pose_1: np.ndarray, root_linear_velocity_world: np.ndarray,
                           dt: float) -> np.ndarray:
        v = np.empty(self.nv)
        v[0:3] = np.asarray(root_linear_velocity_world, dtype=float)
        v[self.ang_v_index.ravel()] = (wrap_angle(self.euler(pose_1) - self.euler(pose_0)) / dt).ravel()
        return v

    def root_velocity_world(self, root_rotation: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.array(v[0:3])            # the translation joint's rate is already in world

    def angular_velocity(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.einsum("kij,kj->ki", self._rates_matrix(q), v[self.ang_v_index])

    def joint_torques(self, q: np.ndarray, tau_angular: np.ndarray) -> np.ndarray:
        """Euler-angle generalised torques tau_theta = E^T tau -> tau (joint frame), damped near a lock."""
        return _damped_solve(np.swapaxes(self._rates_matrix(q), -1, -2), np.asarray(tau_angular, dtype=float))

    def root_wrench(self, q: np.ndarray, root_rotation: np.ndarray, tau_root: np.ndarray) -> np.ndarray:
        tau_root = np.asarray(tau_root, dtype=float)
        E = _rate_matrix(self.order, q[None, 3:6])
        torque = _damped_solve(np.swapaxes(E, -1, -2), tau_root[None, 3:6])[0]
        return np.concatenate([root_rotation.T @ tau_root[0:3], torque])
