"""URDF export of the humanoid and JointState conversion (RViz / robot_state_publisher; REP 120 sole frames).

Every SMPL joint but the root becomes three revolute joints ``<joint>_a``, ``<joint>_b``, ``<joint>_c`` (in that
chain order) about the axes of :data:`JOINT_AXIS_ORDER`, so that the joint's local rotation is the INTRINSIC
product R = R_a(theta_a) R_b(theta_b) R_c(theta_c) (axes of the joint frame, REP 103: x forward, y left, z up in
the T-pose). Euler coordinates lock when the MIDDLE angle reaches +-90 deg, so the middle axis of every joint is one
that rarely gets there, and never the joint's main flexion axis:

===========================================  ======  ===========================================================
joints                                       order   reason
===========================================  ======  ===========================================================
hips, knees, ankles, toe bases, spine1-3,    y x z   flexion (y) first; the small ab/adduction or lateral bend
neck, head                                           (x) in the middle; twist (z) last
collars, shoulders                           x y z   arms lie along y: abduction (x, arms down = 80 deg) and
                                                     flexion (z, arm forward = 90 deg) stay OUT of the middle;
                                                     the axial twist (y) is the middle
elbows                                       z x y   flexion (z) first, carrying angle (x) middle, twist (y)
wrists, hand ends                            x z y   flexion (x) first, radial/ulnar deviation (z) middle
===========================================  ======  ===========================================================

(The original PIP uses intrinsic XYZ in SMPL axes, i.e. "y z x" in ROS axes, for every joint and for the root:
its middle axis is vertical, so its root locks at a heading of +-90 deg. ``pip_faithful=True`` writes that
layout, with the root as 3 prismatic + 3 revolute joints, ONLY for comparison; the physics runs on the same
coordinates with ``HumanoidConfig(joint_model="pip_euler")`` (:mod:`.pip_euler`). By default the physics runs on
the singularity-free model.)

The root link is ``pelvis`` (the odometry child frame, REP 105/120); ``l_sole``/``r_sole`` hang from the ankle
links at the centre of the four sole contact points (z at the sole). Each body link carries the humanoid's body
inertia and a visual (a sphere at the joint, a cylinder along each bone to a child joint, a box under each foot
spanning its sole points) so that RViz's RobotModel shows the body; the intermediate ``<joint>_a_link`` /
``<joint>_b_link`` are massless (no inertial element, no visual).

TF (:class:`TransformTree`): the transforms parent link -> child link of every URDF joint, what
robot_state_publisher computes from a JointState: a revolute joint's translation is its origin and its rotation
the elementary rotation about its axis by its position; the two fixed sole joints are constant (``/tf_static``).

JointState: 69 names in URDF order = ``DEPTH_FIRST_ORDER`` without the root, each as (a, b, c). Positions are the
Euler angles (rad), velocities the Euler rates from the joint's angular velocity (child frame, relative to the
parent: Pinocchio's spherical-joint velocity), efforts the generalised torques E^T tau (N*m) with E the map from
Euler rates to angular velocity. Near a lock (|middle| -> 90 deg) rates and efforts are computed with a damped
inverse and stay finite.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from pip_kinematics.core.body import rotations
from pip_kinematics.core.body.skeleton import DEPTH_FIRST_ORDER, JOINT_NAMES, NUM_JOINTS, PARENTS

from . import kernels
from .humanoid import FOOT_ANKLES, SOLE_FRAMES, Humanoid

__all__ = ["JOINT_AXIS_ORDER", "PIP_AXIS_ORDER", "URDF_JOINT_NAMES", "urdf_joint_names", "humanoid_urdf",
           "TransformTree", "JointStateArrays", "to_joint_state", "from_joint_state_positions"]

#: Per SMPL joint (1..23) the chain order of its three revolute axes (joint-frame axes). ONE table.
JOINT_AXIS_ORDER: dict[int, str] = {
    **{j: "yxz" for j in (1, 2, 4, 5, 7, 8, 10, 11, 3, 6, 9, 12, 15)},
    **{j: "xyz" for j in (13, 14, 16, 17)},
    **{j: "zxy" for j in (18, 19)},
    **{j: "xzy" for j in (20, 21, 22, 23)},
}
#: The original's order for every joint: intrinsic XYZ in SMPL axes = intrinsic YZX in ROS axes.
PIP_AXIS_ORDER = "yzx"
_AXIS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
_URDF_ORDER = tuple(j for j in DEPTH_FIRST_ORDER if j != 0)


def urdf_joint_names() -> tuple[str, ...]:
    """The 69 revolute joint names in URDF (= JointState) order."""
    return tuple(f"{JOINT_NAMES[j]}_{s}" for j in _URDF_ORDER for s in "abc")


URDF_JOINT_NAMES: tuple[str, ...] = urdf_joint_names()


def _axis_orders(pip_faithful: bool) -> dict[int, str]:
    return {j: PIP_AXIS_ORDER for j in range(1, NUM_JOINTS)} if pip_faithful else dict(JOINT_AXIS_ORDER)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


def _inertial(parent: ET.Element, inertia) -> None:
    m = float(inertia.mass)
    el = ET.SubElement(parent, "inertial")
    ET.SubElement(el, "origin", xyz=_fmt(inertia.lever), rpy="0 0 0")
    ET.SubElement(el, "mass", value=f"{max(m, 1e-6):.9g}")
    I = np.asarray(inertia.inertia)
    ET.SubElement(el, "inertia", ixx=f"{I[0, 0]:.9g}", ixy=f"{I[0, 1]:.9g}", ixz=f"{I[0, 2]:.9g}",
                  iyy=f"{I[1, 1]:.9g}", iyz=f"{I[1, 2]:.9g}", izz=f"{I[2, 2]:.9g}")


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: ``name``, ``parent`` and ``child`` links, ``origin`` (3,) m in the parent link frame,
    ``axis`` 0/1/2 = x/y/z of a revolute joint (-1: fixed)."""

    name: str
    parent: str
    child: str
    origin: np.ndarray
    axis: int


def _link_name(j: int, s: str) -> str:
    """The child link of revolute ``<joint>_<s>`` (s = a, b, c): the body link itself after the last one."""
    return JOINT_NAMES[j] if s == "c" else f"{JOINT_NAMES[j]}_{s}_link"


#: Every link of the URDF below the root (the 23 body links and their intermediate a/b links), soles excepted.
URDF_BODY_LINKS: frozenset[str] = frozenset(_link_name(j, s) for j in _URDF_ORDER for s in "abc")


def urdf_joints(h: Humanoid, pip_faithful: bool = False, root_link: str = "pelvis",
                sole_links: tuple[str, str] = SOLE_FRAMES) -> list[UrdfJoint]:
    """The body's URDF joints below ``root_link`` (the pelvis): the 69 revolutes in URDF (= JointState) order,
    then the two fixed sole joints to ``sole_links``. The one table behind :func:`humanoid_urdf` and
    :class:`TransformTree`."""
    orders = _axis_orders(pip_faithful)
    joints = []
    for j in _URDF_ORDER:
        name_j = JOINT_NAMES[j]
        prev = root_link if PARENTS[j] == 0 else JOINT_NAMES[PARENTS[j]]
        for k, s in enumerate("abc"):
            child = _link_name(j, s)
            origin = np.array(h.skeleton.offsets[j] if k == 0 else np.zeros(3), dtype=np.float64)
            joints.append(UrdfJoint(f"{name_j}_{s}", prev, child, origin, "xyz".index(orders[j][k])))
            prev = child
    for sole, a in zip(sole_links, FOOT_ANKLES):
        joints.append(UrdfJoint(f"{sole}_fixed", JOINT_NAMES[a], sole, h.foot_points[a].mean(axis=0), -1))
    return joints


#: Visual sizes, m: joint sphere radius, bone cylinder radius, head sphere radius, sole box thickness.
_JOINT_RADIUS, _BONE_RADIUS, _HEAD_RADIUS, _SOLE_THICKNESS = 0.035, 0.022, 0.1, 0.02


def _visual(link: ET.Element, geometry: str, xyz, rpy=(0.0, 0.0, 0.0), material: str = "body", **size) -> None:
    el = ET.SubElement(link, "visual")
    ET.SubElement(el, "origin", xyz=_fmt(xyz), rpy=_fmt(rpy))
    ET.SubElement(ET.SubElement(el, "geometry"), geometry, **{k: _fmt(v) for k, v in size.items()})
    ET.SubElement(el, "material", name=material)


def _body_visuals(link: ET.Element, h: Humanoid, j: int) -> None:
    """Sphere at joint ``j``, a cylinder to each child joint, a sole box under an ankle."""
    _visual(link, "sphere", np.zeros(3), radius=_HEAD_RADIUS if JOINT_NAMES[j] == "head" else _JOINT_RADIUS)
    for c in np.flatnonzero(np.asarray(PARENTS) == j):
        d = np.asarray(h.skeleton.offsets[c], dtype=np.float64)
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            continue
        pitch, yaw = np.arctan2(np.hypot(d[0], d[1]), d[2]), np.arctan2(d[1], d[0])  # local z along the bone
        _visual(link, "cylinder", d / 2, (0.0, pitch, yaw), radius=_BONE_RADIUS, length=length)
    if j in h.foot_points:
        pts = h.foot_points[j]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, pts[:, 2].mean() + _SOLE_THICKNESS / 2])
        size = np.array([max(hi[0] - lo[0], 0.05), max(hi[1] - lo[1], 0.04), _SOLE_THICKNESS])
        _visual(link, "box", centre, material="sole", size=size)


def humanoid_urdf(humanoid: Humanoid | None = None, pip_faithful: bool = False, name: str = "pip_humanoid",
                  joint_limit: float = 2 * np.pi, root_link: str = "pelvis",
                  sole_links: tuple[str, str] = SOLE_FRAMES) -> str:
    """URDF (XML string) of ``humanoid`` (default: a default-config Humanoid); ``root_link`` and ``sole_links``
    name the pelvis and sole links (the physics node's ``base_frame`` and sole frames)."""
    h = humanoid or Humanoid()
    robot = ET.Element("robot", name=name)
    if pip_faithful:
        # Euler root as in PIP: translation x, y, z then intrinsic y, z, x (SMPL XYZ) rotations, from "world"
        ET.SubElement(robot, "link", name="world")
        prev = "world"
        for k, (kind, ax) in enumerate((("prismatic", "x"), ("prismatic", "y"), ("prismatic", "z"),
                                        ("revolute", "y"), ("revolute", "z"), ("revolute", "x"))):
            child = f"root_{k}_link"
            ET.SubElement(robot, "link", name=child)
            j = ET.SubElement(robot, "joint", name=f"root_{k}", type=kind)
            ET.SubElement(j, "parent", link=prev)
            ET.SubElement(j, "child", link=child)
            ET.SubElement(j, "origin", xyz="0 0 0", rpy="0 0 0")
            ET.SubElement(j, "axis", xyz=_fmt(_AXIS[ax]))
            lim = 100.0 if kind == "prismatic" else joint_limit
            ET.SubElement(j, "limit", lower=f"{-lim:.9g}", upper=f"{lim:.9g}", effort="1000", velocity="100")
            prev = child
        fj = ET.SubElement(robot, "joint", name="root_fixed", type="fixed")
        ET.SubElement(fj, "parent", link=prev)
        ET.SubElement(fj, "child", link=root_link)
        ET.SubElement(fj, "origin", xyz="0 0 0", rpy="0 0 0")
    for material, rgba in (("body", "0.85 0.6 0.35 1"), ("sole", "0.2 0.2 0.25 1")):
        ET.SubElement(ET.SubElement(robot, "material", name=material), "color", rgba=rgba)
    pel = ET.SubElement(robot, "link", name=root_link)
    _inertial(pel, h.body_inertia[0])
    _body_visuals(pel, h, 0)
    body_of = {JOINT_NAMES[j]: j for j in range(NUM_JOINTS)}
    for uj in urdf_joints(h, pip_faithful, root_link, sole_links):
        link = ET.SubElement(robot, "link", name=uj.child)
        if uj.child in body_of:
            _inertial(link, h.body_inertia[body_of[uj.child]])
            _body_visuals(link, h, body_of[uj.child])
        jt = ET.SubElement(robot, "joint", name=uj.name, type="fixed" if uj.axis < 0 else "revolute")
        ET.SubElement(jt, "parent", link=uj.parent)
        ET.SubElement(jt, "child", link=uj.child)
        ET.SubElement(jt, "origin", xyz=_fmt(uj.origin), rpy="0 0 0")
        if uj.axis >= 0:
            ET.SubElement(jt, "axis", xyz=_fmt(_AXIS["xyz"[uj.axis]]))
            ET.SubElement(jt, "limit", lower=f"{-joint_limit:.9g}", upper=f"{joint_limit:.9g}", effort="1000",
                          velocity="100")
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


# --- JointState conversion ------------------------------------------------------------------------------

@dataclass
class JointStateArrays:
    """JointState content: ``name`` (69), ``position`` (rad), ``velocity`` (rad/s), ``effort`` (N*m)."""

    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def _elementary(axis: str, angle: np.ndarray) -> np.ndarray:
    return {"x": rotations.rot_x, "y": rotations.rot_y, "z": rotations.rot_z}[axis](angle)


def _rate_matrix(order: str, angles: np.ndarray) -> np.ndarray:
    """E (k, 3, 3): angular velocity in the child frame = E @ Euler rates, for intrinsic ``order``."""
    e = {a: np.array(_AXIS[a]) for a in "xyz"}
    Rb = _elementary(order[1], angles[:, 1])
    Rc = _elementary(order[2], angles[:, 2])
    RcT = np.swapaxes(Rc, -1, -2)
    col0 = np.einsum("kij,kjl,l->ki", RcT, np.swapaxes(Rb, -1, -2), e[order[0]])
    col1 = np.einsum("kij,j->ki", RcT, e[order[1]])
    col2 = np.broadcast_to(e[order[2]], col0.shape)
    return np.stack([col0, col1, col2], axis=-1)


def _damped_solve(E: np.ndarray, b: np.ndarray, damping: float = 1e-6, min_det: float = 1e-3) -> np.ndarray:
    """Solve E x = b per joint; exactly where |det E| = |cos(middle angle)| >= min_det, with Tikhonov damping
    (finite) closer to the gimbal lock."""
    x = np.empty_like(b)
    good = np.abs(np.linalg.det(E)) >= min_det
    if good.any():
        x[good] = np.linalg.solve(E[good], b[good][..., None])[..., 0]
    if (~good).any():
        Eb = E[~good]
        Et = np.swapaxes(Eb, -1, -2)
        x[~good] = np.linalg.solve(Et @ Eb + damping * np.eye(3), np.einsum("kij,kj->ki", Et, b[~good])[..., None])[..., 0]
    return x


def _joint_axes(pip_faithful: bool) -> np.ndarray:
    """(23, 3) int64: the intrinsic axes (0 = x, 1 = y, 2 = z) of each URDF joint's three revolutes."""
    orders = _axis_orders(pip_faithful)
    return np.array([["xyz".index(c) for c in orders[j]] for j in _URDF_ORDER], dtype=np.int64)


_URDF_JOINTS = np.array(_URDF_ORDER, dtype=np.int64)
_JOINT_AXES = {False: _joint_axes(False), True: _joint_axes(True)}
_NO_RATES = np.zeros((NUM_JOINTS, 3))            # stands in for absent angular velocities / torques (read only)
_NO_RATES.flags.writeable = False


def to_joint_state(local_rot: np.ndarray, angular_velocity: np.ndarray | None = None,
                   joint_torque: np.ndarray | None = None, pip_faithful: bool = False) -> JointStateArrays:
    """(24 local rotations, optional (24, 3) angular velocities (child frame, rad/s), optional (24, 3) joint
    torques (joint frame, N*m)) -> 69 revolute positions / velocities / efforts in URDF order (root row unused).

    Per joint (the compiled ``kernels.joint_state``): intrinsic Euler angles of its axis order (middle angle in
    [-pi/2, pi/2], the third 0 at gimbal lock), velocities E^-1 w with E the Euler-rate matrix (``_rate_matrix``;
    damped like ``_damped_solve`` where |det E| = |cos(middle)| < 1e-3), efforts E^T tau."""
    pos, vel, eff = kernels.joint_state(local_rot, _NO_RATES if angular_velocity is None else angular_velocity,
                                        _NO_RATES if joint_torque is None else joint_torque, _URDF_JOINTS,
                                        _JOINT_AXES[bool(pip_faithful)], 1e-6, 1e-3)
    return JointStateArrays(URDF_JOINT_NAMES, pos.ravel(), vel.ravel(), eff.ravel())


def from_joint_state_positions(position: np.ndarray, root_rotation: np.ndarray | None = None,
                               pip_faithful: bool = False) -> np.ndarray:
    """69 URDF positions -> local rotations (24, 3, 3) (root: ``root_rotation`` or identity)."""
    orders = _axis_orders(pip_faithful)
    ang = np.asarray(position, dtype=float).reshape(len(_URDF_ORDER), 3)
    out = np.empty((NUM_JOINTS, 3, 3))
    out[0] = np.eye(3) if root_rotation is None else root_rotation
    for k, j in enumerate(_URDF_ORDER):
        out[j] = rotations.euler_to_matrix(ang[k], orders[j].upper())
    return out


# --- TF -------------------------------------------------------------------------------------------------


class TransformTree:
    """The transforms parent link -> child link of the URDF's joints (REP 103 axes, m), as robot_state_publisher
    computes them from a JointState, plus the root (``odom`` -> ``pelvis``, the odometry pose).

    ``revolute_parents`` / ``revolute_children`` (69, URDF order), ``fixed_parents`` / ``fixed_children`` /
    ``fixed_translations`` (the soles: constant, for ``/tf_static``). A revolute transform's translation is its
    joint origin (constant, ``revolute_translations`` (69, 3)), its rotation the rotation about the joint axis by
    its JointState position.
    """

    def __init__(self, humanoid: Humanoid | None = None, root_link: str = "pelvis",
                 sole_links: tuple[str, str] = SOLE_FRAMES) -> None:
        joints = urdf_joints(humanoid or Humanoid(), root_link=root_link, sole_links=sole_links)
        revolute = [j for j in joints if j.axis >= 0]
        fixed = [j for j in joints if j.axis < 0]
        self.revolute_parents = tuple(j.parent for j in revolute)
        self.revolute_children = tuple(j.child for j in revolute)
        self.revolute_translations = np.array([j.origin for j in revolute])
        self._axes = np.array([j.axis for j in revolute], dtype=np.int64)
        self.fixed_parents = tuple(j.parent for j in fixed)
        self.fixed_children = tuple(j.child for j in fixed)
        self.fixed_translations = np.array([j.origin for j in fixed])

    def revolute_rotations(self, position: np.ndarray) -> np.ndarray:
        """(69, 4) quaternions (x, y, z, w) of the revolute joints at JointState ``position`` (69,) rad."""
        half = 0.5 * np.asarray(position, dtype=np.float64).reshape(len(self._axes))
        q = np.zeros((len(half), 4))
        q[np.arange(len(half)), self._axes] = np.sin(half)
        q[:, 3] = np.cos(half)
        return q
