"""Body segment inertial parameters of the humanoid: de Leva (1996) on OUR skeleton, or PIP's point masses.

Both distributions are returned as a list of :class:`Segment`, each a rigid mass attached to ONE body of the
Pinocchio model (a body = the SMPL joint it rotates with), with its centre of mass and its inertia tensor about the
centre of mass, both in the T-pose world frame (REP 103, metres; ``Skeleton.rest_positions``). In the T-pose every
body frame is aligned with the world frame, so ``humanoid.py`` only subtracts the body origin.

de Leva (1996, Table 4; file ``de_leva_1996.csv`` in the shared anthropometry folder, read by
:mod:`pip_kinematics.core.body.anthropometry`) gives, per segment, the mass
as % of body mass, the CoM as % of the segment length from its first-named endpoint, and radii of gyration about
the CoM as % of the segment length about the sagittal (antero-posterior, x), transverse (left-right, y) and
longitudinal (segment) axes. Segment LENGTHS come from our skeleton (scaled with ``height_m``); only percentages
come from the table. Mapping (``sex`` row set, default male):

=================  ======================================  ========================  =============================
segment            endpoints on our skeleton (T-pose)      body (SMPL joint)         table row
=================  ======================================  ========================  =============================
head + neck        vertex (head joint + 0.15 m * scale,    head (15)                 ``head_alt`` (vertex-C7; the
                   skeleton.HEAD_TOP_ABOVE_HEAD) -> neck                             head rows include the neck)
                   joint (12) taken as C7
upper trunk        suprasternale -> xiphoid                spine3 (9)                ``upper_trunk``
mid trunk          xiphoid -> omphalion                    spine2 (6) and spine1     ``mid_trunk``; half the mass
                                                           (3)                       and inertia on each body (same
                                                                                     CoM), so T-pose sums are exact
lower trunk        omphalion -> mid hip joint centre       pelvis (0)                ``lower_trunk``
upper arm          shoulder (16/17) -> elbow (18/19)       shoulder (16/17)          ``upper_arm``
forearm            elbow (18/19) -> wrist (20/21)          elbow (18/19)             ``forearm``
hand               wrist (20/21) -> hand joint (22/23,     wrist (20/21)             ``hand``
                   ~3rd metacarpale)
thigh              hip (1/2) -> knee (4/5)                 hip (1/2)                 ``thigh``
shank              knee (4/5) -> ankle (7/8)               knee (4/5)                ``shank_alt`` (knee-ankle jc)
foot               heel -> toe tip, at half ankle height   ankle (7/8)               ``foot``
                   (x extent of Skeleton.foot_contact_points)
=================  ======================================  ========================  =============================

The trunk line runs from the mid hip joint centre (mean of joints 1 and 2) to the neck joint (12, = C7). The
suprasternale lies on it at the fraction trunk/trunk_alt (531.9/603.3 mm for males) from the hips; the three
sub-segments split the hip-suprasternale span in proportion to their table lengths. The neck (12), collars (13/14),
toe bases (10/11) and hand ends (22/23) carry no segment (humanoid.py gives them a small regularising inertia).

Principal axes: e_long = unit segment vector; e_sag = the nominal antero-posterior axis (world x; for the foot,
whose long axis is x, world z) orthogonalised against e_long; e_trans = e_long x e_sag. So in the T-pose the arms
(long axis y) have r_sag about x and r_trans about z; legs, trunk and head (long axis ~z) have r_sag about x and
r_trans about y; the foot has r_long about x, r_trans about y and r_sag about z (the table's two non-longitudinal
foot radii differ by 5 %).

``pip_segments`` reproduces the original PIP body (docs/physics.md#body-model): 40 kg of point masses, each with a
0.1 kg*m^2 isotropic inertia about its CoM, CoM offsets converted from SMPL to ROS axes with C and scaled by
``skeleton.scale``; plus, for every non-root joint, its three DoF links' 1e-5 kg and 3 x 0.1 kg*m^2 isotropic
inertia lumped at the joint origin (a spherical joint cannot reproduce the three-revolute chain's M(q) exactly).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from pip_kinematics.core.body.anthropometry import (ANTHROPOMETRY_ENV, SegmentRow, default_table_path,
                                                    load_de_leva)
from pip_kinematics.core.body.skeleton import HEAD_TOP_ABOVE_HEAD, Skeleton

__all__ = ["SegmentRow", "Segment", "load_de_leva", "default_table_path", "de_leva_segments", "pip_segments",
           "ANTHROPOMETRY_ENV"]


@dataclass(frozen=True)
class Segment:
    """A rigid mass on one body: T-pose world CoM (3,) in m and inertia about the CoM (3, 3) in kg*m^2."""

    name: str
    body: int             # SMPL joint index of the body it moves with
    mass: float           # kg
    com: np.ndarray       # (3,) T-pose world position of the CoM (m)
    inertia: np.ndarray   # (3, 3) about the CoM, world (= body, T-pose) axes (kg*m^2)


def _principal_inertia(mass: float, length: float, e_long: np.ndarray, sag_axis: np.ndarray,
                       row: SegmentRow) -> np.ndarray:
    e_long = e_long / np.linalg.norm(e_long)
    e_sag = sag_axis - np.dot(sag_axis, e_long) * e_long
    e_sag /= np.linalg.norm(e_sag)
    e_trans = np.cross(e_long, e_sag)
    basis = np.column_stack([e_sag, e_trans, e_long])
    diag = mass * (length * np.array([row.r_sag, row.r_trans, row.r_long])) ** 2
    return basis @ np.diag(diag) @ basis.T


def _segment(name: str, body: int, row: SegmentRow, mass_kg: float, first: np.ndarray, second: np.ndarray,
             sag_axis=(1.0, 0.0, 0.0), mass_share: float = 1.0) -> Segment:
    vec = second - first
    length = float(np.linalg.norm(vec))
    mass = mass_kg * row.mass_fraction
    inertia = _principal_inertia(mass, length, vec, np.asarray(sag_axis, float), row)
    return Segment(name, body, mass * mass_share, first + row.com_fraction * vec, inertia * mass_share)


def de_leva_segments(skeleton: Skeleton, mass_kg: float = 70.0, sex: str = "male",
                     path: str | os.PathLike | None = None) -> list[Segment]:
    """de Leva segments on ``skeleton`` for a body of ``mass_kg`` (see the module docstring for the mapping)."""
    t = load_de_leva(sex, path)
    p = skeleton.rest_positions
    segs: list[Segment] = []
    # head + neck: vertex -> C7 (neck joint)
    vertex = p[15] + np.array([0.0, 0.0, HEAD_TOP_ABOVE_HEAD * skeleton.scale])
    segs.append(_segment("head_neck", 15, t["head_alt"], mass_kg, vertex, p[12]))
    # trunk: mid hip -> suprasternale on the mid hip -> C7 line
    mid_hip = 0.5 * (p[1] + p[2])
    sup = mid_hip + (t["trunk"].length_m / t["trunk_alt"].length_m) * (p[12] - mid_hip)
    lu, lm, ll = (t[n].length_m for n in ("upper_trunk", "mid_trunk", "lower_trunk"))
    total = lu + lm + ll
    xiphoid = sup + (lu / total) * (mid_hip - sup)
    omphalion = sup + ((lu + lm) / total) * (mid_hip - sup)
    segs.append(_segment("upper_trunk", 9, t["upper_trunk"], mass_kg, sup, xiphoid))
    segs.append(_segment("mid_trunk_upper_half", 6, t["mid_trunk"], mass_kg, xiphoid, omphalion, mass_share=0.5))
    segs.append(_segment("mid_trunk_lower_half", 3, t["mid_trunk"], mass_kg, xiphoid, omphalion, mass_share=0.5))
    segs.append(_segment("lower_trunk", 0, t["lower_trunk"], mass_kg, omphalion, mid_hip))
    for side, (sh, el, wr, ha, hip, kn, an) in (("left", (16, 18, 20, 22, 1, 4, 7)),
                                                ("right", (17, 19, 21, 23, 2, 5, 8))):
        segs.append(_segment(f"{side}_upper_arm", sh, t["upper_arm"], mass_kg, p[sh], p[el]))
        segs.append(_segment(f"{side}_forearm", el, t["forearm"], mass_kg, p[el], p[wr]))
        segs.append(_segment(f"{side}_hand", wr, t["hand"], mass_kg, p[wr], p[ha]))
        segs.append(_segment(f"{side}_thigh", hip, t["thigh"], mass_kg, p[hip], p[kn]))
        segs.append(_segment(f"{side}_shank", kn, t["shank_alt"], mass_kg, p[kn], p[an]))
        pts = skeleton.foot_contact_points[an]
        z = -0.5 * skeleton.ankle_height
        heel = p[an] + np.array([pts[:, 0].min(), 0.0, z])
        toe = p[an] + np.array([pts[:, 0].max(), 0.0, z])
        segs.append(_segment(f"{side}_foot", an, t["foot"], mass_kg, heel, toe, sag_axis=(0.0, 0.0, 1.0)))
    return segs


# The original PIP body's mass table (docs/physics.md#body-model): (link, kg, SMPL body, CoM offset from that
# joint in SMPL axes (m)).
_PIP_MASSES = (
    ("root", 15.0, 0, (0.0, 0.0, 0.0)), ("spine_2_limb", 2.0, 0, (0.0022, 0.0607, -0.0182)),
    ("left_knee_limb", 2.0, 1, (0.0221, -0.1940, 0.0043)), ("right_knee_limb", 2.0, 2, (-0.0220, -0.1929, -0.0021)),
    ("spine_3_limb", 2.0, 3, (0.0022, 0.0683, 0.0125)),
    ("left_ankle_limb", 2.0, 4, (-0.0072, -0.2070, -0.0182)), ("right_ankle_limb", 2.0, 5, (0.0094, -0.2053, -0.0165)),
    ("spine_4_limb", 2.0, 6, (-0.0011, 0.0271, 0.0012)),
    ("left_foot_limb", 1.0, 7, (0.0, 0.0, 0.0600)), ("right_foot_limb", 1.0, 8, (0.0, 0.0, 0.0649)),
    ("neck_limb", 1.0, 9, (-0.0067, 0.1045, -0.0158)), ("head_limb", 1.0, 12, (0.0050, 0.0441, 0.0240)),
    ("left_shoulder_limb", 1.0, 13, (0.0604, 0.0227, -0.0090)), ("right_shoulder_limb", 1.0, 14, (-0.0484, 0.0, 0.0)),
    ("left_elbow_limb", 1.0, 16, (0.0880, 0.0, 0.0)), ("right_elbow_limb", 1.0, 17, (-0.0881, 0.0, 0.0)),
    ("left_lowarm_limb", 1.0, 18, (0.1205, 0.0, 0.0)), ("right_lowarm_limb", 1.0, 19, (-0.1305, 0.0, 0.0)),
    ("left_hand_limb", 0.5, 20, (0.0416, -0.0053, -0.0078)), ("right_hand_limb", 0.5, 21, (-0.0441, -0.0042, -0.0050)),
)
_C = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # SMPL axes -> ROS axes (docs/frames.md)
PIP_POINT_INERTIA = 0.1     # kg*m^2, isotropic, every PIP link
PIP_DOF_LINK_MASS = 1e-5    # kg, each of the three DoF links per joint
PIP_BASE_MASS = 1e-4        # kg (and 1e-4 kg*m^2), the URDF base link


def pip_segments(skeleton: Skeleton) -> list[Segment]:
    """The original PIP mass distribution (40 kg of point masses) on ``skeleton`` (see the module docstring)."""
    p = skeleton.rest_positions
    segs = [Segment("base", 0, PIP_BASE_MASS, p[0].copy(), np.eye(3) * PIP_BASE_MASS)]
    for name, kg, body, off in _PIP_MASSES:
        com = p[body] + skeleton.scale * (_C @ np.asarray(off))
        segs.append(Segment(name, body, kg, com, np.eye(3) * PIP_POINT_INERTIA))
    for j in range(1, 24):
        segs.append(Segment(f"dof_links_{j}", j, 3 * PIP_DOF_LINK_MASS, p[j].copy(),
                            np.eye(3) * 3 * PIP_POINT_INERTIA))
    return segs
