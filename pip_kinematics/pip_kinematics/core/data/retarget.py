"""Retargeting a source take (BVH, ASF/AMC) onto OUR skeleton (docs/frames.md#retargeting).

Skeleton maps
-------------
A :class:`SkeletonMap` names, for each of our joints (and five bone tips: ``left_foot_tip``, ``right_foot_tip``,
``left_hand_tip``, ``right_hand_tip``, ``head_top``), the source point at the same place: a source joint name, or
``"Joint@end"`` for that joint's end site. Maps for the four CMU variants are registered here (``cmu_daz_bvh``
43-joint, ``cmu_motionbuilder_bvh`` 31-joint, ``cmu_3dsmax_bvh``, ``cmu_asf``; HDM05's ASF uses CMU's names, so
``cmu_asf`` serves it). To add a skeleton::

    from pip_kinematics.core.data.retarget import SkeletonMap, register_skeleton_map
    register_skeleton_map(SkeletonMap(
        name="my_rig", landmarks={"pelvis": "Hips", "left_hip": "L_Thigh", ...},   # our name -> source name
        straighten=LEGS + ARMS))                                                    # if its rest is not a T-pose

:func:`find_skeleton_map` picks the registered map whose landmark joints all exist in a file (most specific
first). Our joints missing from a map get an identity local rotation.

The mapping (directions, not local rotations)
---------------------------------------------
Source rest poses are not T-poses (the CMU ASF splays the legs ~20 deg, the 3dsMax rig hangs its arms), so local
rotations cannot be copied. Instead, for each of our joints j with a source segment (its landmark -> the landmark
of its child, or its tip), the source segment's global direction a(t) (source world, converted to z-up) and a
second direction b(t) fixing the twist -- the source's global rotation of that segment applied to a fixed axis
(knee/elbow flexion axis), or for the pelvis the hip line (primary) with the source pelvis's up axis -- give our
global rotation G_j(t) = F(a(t), b(t)) F(a_ref, b_ref)^T (F: the orthonormal frame of a vector pair), where
``ref`` is the source's REFERENCE pose: the pose that corresponds to our T-pose. That is the file's added T-pose
frame when it has one (both CMU BVH conversions), otherwise the source rest pose with the limbs listed in
``straighten`` swung onto T-pose directions (legs straight down, arms straight out). A segment of zero length in
the source (31-joint ``Spine1 -> Neck``) uses the source global rotation alone. Local rotations follow from
``global_to_local``.

Root translation, heading, floor
--------------------------------
Our pelvis is placed so that our HIP CENTRE follows the source hip centre (mean of its hip joints) scaled by the
leg-length ratio (our thigh + shank length / the source's, from its rest offsets): pelvis points differ between
rigs (the CMU ASF root is 10 cm above and 4 cm behind the hip joints, our pelvis joint 1.7 cm in front), hip
joints do not, so legs and root stay consistent (feet do not lift or sink when the pelvis tilts). The take is then
turned about z so that the pelvis faces +x at its first frame, moved so that frame 0's pelvis is at x = y = 0, and
lifted so that the floor -- a low percentile of the per-frame lowest sole point (:func:`sole_points`: heel
corners, points under the toe base) -- is z = 0. Rotations are resampled to 60 Hz (slerp) on the source before
the mapping (:mod:`.resample`).

Clean-up for marker-fitted data (per map; on for the CMU maps)
--------------------------------------------------------------
CMU's takes skate 2-5 cm per step when scaled by the bone ratio alone: the root travels 2-10 % farther than the
fitted legs explain. ``fit_translation_scale`` fits the horizontal scale of the root path that keeps planted feet
still (:func:`translation_scale`; heights keep the bone ratio); ``plant_feet`` pins each planted toe base to one
spot per step with leg IK (:func:`plant_feet_ik`; root and trunk untouched); ``flat_feet`` re-pitches the ankle
reference so that a foot standing flat in the source stands flat on ours (sources without a T-pose frame).
:class:`RetargetInfo` (``retarget(..., return_info=True)``) reports what was applied.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from pip_kinematics.core.body.skeleton import (JOINT_NAMES, NUM_JOINTS, PARENTS, TOE_BASE_HEIGHT, Skeleton, forward_kinematics,
                        global_to_local)
from pip_kinematics.core.data.errors import MotionFileError
from pip_kinematics.core.data.motion import FPS, MotionSequence
from pip_kinematics.core.data.resample import resample_linear, resample_rotations
from pip_kinematics.core.data.source import SourceMotion, axes_to_ros, source_fk

__all__ = ["SkeletonMap", "register_skeleton_map", "unregister_skeleton_map", "find_skeleton_map",
           "skeleton_maps", "retarget", "RetargetInfo", "translation_scale",
           "plant_feet_ik", "reference_pose", "TIP_NAMES", "LEGS", "ARMS", "estimate_floor",
           "sole_points"]

TIP_NAMES = ("left_foot_tip", "right_foot_tip", "left_hand_tip", "right_hand_tip", "head_top")
LANDMARK_NAMES = JOINT_NAMES + TIP_NAMES

_DOWN = (0.0, 0.0, -1.0)
_LEFT = (0.0, 1.0, 0.0)
_RIGHT = (0.0, -1.0, 0.0)
#: ``straighten`` entries for a rest pose with splayed/bent legs: thighs and shanks straight down.
LEGS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("left_hip", _DOWN), ("left_knee", _DOWN), ("right_hip", _DOWN), ("right_knee", _DOWN))
#: ``straighten`` entries for arms not straight out sideways in the rest pose.
ARMS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("left_shoulder", _LEFT), ("left_elbow", _LEFT), ("left_wrist", _LEFT),
    ("right_shoulder", _RIGHT), ("right_elbow", _RIGHT), ("right_wrist", _RIGHT))

# our segment of each joint: the first available 'to' landmark
_SEGMENT_TO: dict[str, tuple[str, ...]] = {
    "left_hip": ("left_knee",), "right_hip": ("right_knee",), "spine1": ("spine2", "spine3", "neck"),
    "left_knee": ("left_ankle",), "right_knee": ("right_ankle",), "spine2": ("spine3", "neck"),
    "left_ankle": ("left_foot", "left_foot_tip"), "right_ankle": ("right_foot", "right_foot_tip"),
    "spine3": ("neck",), "left_foot": ("left_foot_tip",), "right_foot": ("right_foot_tip",),
    "neck": ("head", "head_top"), "left_collar": ("left_shoulder",), "right_collar": ("right_shoulder",),
    "head": ("head_top",), "left_shoulder": ("left_elbow",), "right_shoulder": ("right_elbow",),
    "left_elbow": ("left_wrist",), "right_elbow": ("right_wrist",),
    "left_wrist": ("left_hand", "left_hand_tip"), "right_wrist": ("right_hand", "right_hand_tip"),
    "left_hand": ("left_hand_tip",), "right_hand": ("right_hand_tip",),
}


@dataclass(frozen=True)
class SkeletonMap:
    """How one source skeleton maps onto ours (see module docstring).

    ``landmarks``: our joint or tip name -> source joint name or ``"Joint@end"``; ``twist``: our joint -> source
    joint whose global rotation fixes the twist of our segment (default: the joint at the segment's start);
    ``straighten``: (our joint, T-pose direction in z-up axes) swings applied in order to the source rest pose to
    make the reference pose when the file has no T-pose frame; ``use_tpose_frame``: trust a detected added
    T-pose frame 0 as the reference; ``blend_frames``: frames after that T-pose that are a blend, not motion;
    ``up_axis``: source up axis; ``required``: source joints that identify the skeleton (default: every landmark
    joint). Clean-up steps for marker-fitted data (see :func:`retarget`; off for a new map, on for CMU's):
    ``fit_translation_scale`` (:func:`translation_scale`), ``plant_feet`` (:func:`plant_feet_ik`),
    ``flat_feet`` (ankle reference re-pitched to the take's flat stance; only without a T-pose frame).
    """

    name: str
    landmarks: Mapping[str, str]
    twist: Mapping[str, str] = field(default_factory=dict)
    straighten: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    use_tpose_frame: bool = True
    blend_frames: int = 0
    up_axis: str = "y"
    required: tuple[str, ...] = ()
    fit_translation_scale: bool = False
    plant_feet: bool = False
    flat_feet: bool = False

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("SkeletonMap needs a name")
        bad = [k for k in self.landmarks if k not in LANDMARK_NAMES]
        if bad:
            raise ValueError(f"SkeletonMap {self.name!r}: unknown target names {bad} (use skeleton.JOINT_NAMES or "
                             f"{TIP_NAMES})")
        for k in ("pelvis", "left_hip", "right_hip"):
            if k not in self.landmarks:
                raise ValueError(f"SkeletonMap {self.name!r}: '{k}' must be mapped (pelvis, hip line, leg length)")
        for k, v in self.landmarks.items():
            if not isinstance(v, str) or not v:
                raise ValueError(f"SkeletonMap {self.name!r}: landmark {k!r} must be a source joint name")
            if k in JOINT_NAMES and v.endswith("@end"):
                raise ValueError(f"SkeletonMap {self.name!r}: joint {k!r} must map to a source joint (end sites "
                                 f"only for the tips {TIP_NAMES})")
        bad = [k for k in self.twist if k not in JOINT_NAMES]
        if bad:
            raise ValueError(f"SkeletonMap {self.name!r}: twist keys {bad} are not our joints")
        for k, d in self.straighten:
            if k not in JOINT_NAMES or len(d) != 3 or not np.isclose(np.linalg.norm(d), 1.0):
                raise ValueError(f"SkeletonMap {self.name!r}: straighten entry ({k!r}, {d}) needs our joint + unit "
                                 "vector")
        if self.blend_frames < 0:
            raise ValueError("blend_frames must be >= 0")
        axes_to_ros(self.up_axis)  # validates
        object.__setattr__(self, "landmarks", MappingProxyType(dict(self.landmarks)))
        object.__setattr__(self, "twist", MappingProxyType(dict(self.twist)))

    @property
    def required_joints(self) -> tuple[str, ...]:
        if self.required:
            return tuple(self.required)
        names = {v.split("@", 1)[0] for v in self.landmarks.values()} | set(self.twist.values())
        return tuple(sorted(names))

    def matches(self, joint_names) -> bool:
        have = set(joint_names)
        return all(n in have for n in self.required_joints)

    def hip_to_ankle(self, src: SourceMotion) -> float:
        """Mean thigh + shank length of the source (source units, rest offsets); 0 when not mapped."""
        _, pos = source_fk(src, np.broadcast_to(np.eye(3), (1, src.num_joints, 3, 3)), {})
        total, sides = 0.0, 0
        for side in ("left", "right"):
            try:
                h, k, a = (_landmark_index(src, self.landmarks[f"{side}_{n}"]) for n in ("hip", "knee", "ankle"))
            except (KeyError, ValueError):
                continue
            ph, pk, pa = (_point(src, pos, i) for i in (h, k, a))
            total += float(np.linalg.norm(pk - ph) + np.linalg.norm(pa - pk))
            sides += 1
        return total / sides if sides else 0.0


_REGISTRY: dict[str, SkeletonMap] = {}


def register_skeleton_map(smap: SkeletonMap, *, replace_existing: bool = False) -> SkeletonMap:
    """Add a map to the registry (``find_skeleton_map`` tries maps with more required joints first)."""
    if not isinstance(smap, SkeletonMap):
        raise TypeError("register_skeleton_map needs a SkeletonMap")
    if smap.name in _REGISTRY and not replace_existing:
        raise ValueError(f"a skeleton map named {smap.name!r} is registered already (replace_existing=True)")
    _REGISTRY[smap.name] = smap
    return smap


def unregister_skeleton_map(name: str) -> None:
    _REGISTRY.pop(name, None)


def skeleton_maps() -> dict[str, SkeletonMap]:
    """A copy of the registry (name -> map)."""
    return dict(_REGISTRY)


def find_skeleton_map(joint_names) -> SkeletonMap | None:
    """The registered map whose required joints all exist in ``joint_names`` (the most specific one) or None."""
    cands = [m for m in _REGISTRY.values() if m.matches(joint_names)]
    if not cands:
        return None
    return max(cands, key=lambda m: len(m.required_joints))


# --- small vector helpers ----------------------------------------------------------------------------------

def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Orthonormal frames (..., 3, 3) with columns a, b orthogonalised, a x b."""
    a = _normalize(a)
    b = b - np.sum(a * b, axis=-1, keepdims=True) * a
    b = _normalize(b)
    return np.stack([a, b, np.cross(a, b)], axis=-1)


def _align(d: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector d onto unit vector t (3, 3)."""
    d, t = _normalize(d), _normalize(t)
    v = np.cross(d, t)
    c = float(np.dot(d, t))
    s = np.linalg.norm(v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = _normalize(np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0]))
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k * ((1 - c) / s**2)


def _perp_axis(a: np.ndarray, prefer: tuple[int, ...] = (1, 0, 2)) -> np.ndarray:
    """The coordinate axis most perpendicular to a (ties broken by ``prefer``), made exactly perpendicular."""
    a = _normalize(a)
    k = min(prefer, key=lambda i: (round(abs(a[i]), 6), prefer.index(i)))
    e = np.zeros(3)
    e[k] = 1.0
    return _normalize(e - np.dot(e, a) * a)


def _landmark_index(src: SourceMotion, spec: str) -> tuple[int, bool]:
    """(source joint index, is_end_site) of a landmark spec; ValueError if absent."""
    end = spec.endswith("@end")
    name = spec[:-4] if end else spec
    j = src.joint_names.index(name)
    if end and j not in src.end_sites:
        kids = src.children(j)
        if len(kids) != 1:
            raise ValueError(f"{name} has no end site")
    return j, end


def _point(src: SourceMotion, pos: np.ndarray, idx: tuple[int, bool], glob: np.ndarray | None = None,
           sites: dict[int, np.ndarray] | None = None):
    """Position of a landmark. ``sites``: end-site offsets in the axes/units of ``pos`` (default: the source's)."""
    j, end = idx
    if not end:
        return pos[..., j, :]
    site = (src.end_sites if sites is None else sites).get(j)
    if site is None:  # single child: its position is the tip
        return pos[..., src.children(j)[0], :]
    if glob is None:
        return pos[..., j, :] + site
    return pos[..., j, :] + np.einsum("...ab,b->...a", glob[..., j, :, :], site)


# --- reference pose -------------------------------------------------------------------------------------------

def reference_pose(src: SourceMotion, smap: SkeletonMap, *, use_tpose_frame: bool | None = None):
    """Local rotations (1, J, 3, 3) and translations of the source pose that corresponds to our T-pose.

    The file's T-pose frame (``src.reference_frame``) when there is one and the map trusts it, else the rest pose
    with ``smap.straighten`` applied (each listed segment swung, at its start joint, onto its T-pose direction).
    """
    use = smap.use_tpose_frame if use_tpose_frame is None else use_tpose_frame
    if use and src.reference_frame is not None:
        f = src.reference_frame
        return src.local_rot[f:f + 1].copy(), {j: t[f:f + 1] for j, t in src.translations.items()}
    local = np.broadcast_to(np.eye(3), (1, src.num_joints, 3, 3)).copy()
    a = axes_to_ros(smap.up_axis)
    for ours, target in smap.straighten:
        seg = _segment(src, smap, ours)
        if seg is None:
            continue
        f_idx, t_idx = seg
        glob, pos = source_fk(src, local, {})
        d = a @ (_point(src, pos, t_idx, glob)[0] - _point(src, pos, f_idx, glob)[0])
        if np.linalg.norm(d) < 1e-9:
            continue
        r_s = a.T @ _align(d, np.asarray(target, dtype=np.float64)) @ a
        f = f_idx[0]
        p = src.parents[f]
        g_p = glob[0, p] if p >= 0 else np.eye(3)
        local[0, f] = g_p.T @ r_s @ glob[0, f]
    return local, {}


def _segment(src: SourceMotion, smap: SkeletonMap, ours: str):
    """(from landmark index, to landmark index) of our joint's segment in the source, or None."""
    spec = smap.landmarks.get(ours)
    if spec is None:
        return None
    try:
        f_idx = _landmark_index(src, spec)
    except ValueError:
        return None
    for to in _SEGMENT_TO.get(ours, ()):
        if to in smap.landmarks:
            try:
                return f_idx, _landmark_index(src, smap.landmarks[to])
            except ValueError:
                continue
    return None


# --- floor ---------------------------------------------------------------------------------------------------

def sole_points(skeleton: Skeleton, global_rot: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """World sole points (N, 2, 4, 3) of the left and right foot: the two heel corners of
    ``skeleton.foot_contact_points`` (ankle frame) and two points under the toe base (foot joint frame, at the
    sole, the sole's half width apart). Toe flexion does not move them, so a toe segment tilted in the source
    cannot push them through the floor."""
    out = []
    for ankle, foot in ((7, 10), (8, 11)):
        pts = skeleton.foot_contact_points[ankle]       # ankle frame: heel, heel, toe, toe
        heel = positions[:, ankle, None] + np.einsum("nab,kb->nka", global_rot[:, ankle], pts[:2])
        half_w, h = abs(pts[0, 1]), TOE_BASE_HEIGHT * skeleton.scale
        base = np.array([[0.0, -half_w, -h], [0.0, half_w, -h]])
        toe = positions[:, foot, None] + np.einsum("nab,kb->nka", global_rot[:, foot], base)
        out.append(np.concatenate([heel, toe], axis=1))
    return np.stack(out, axis=1)


def estimate_floor(skeleton: Skeleton, global_rot: np.ndarray, positions: np.ndarray, *,
                   percentile: float = 5.0) -> float:
    """Floor height (m): ``percentile`` of the per-frame lowest sole point (robust to a few bad frames, jumps)."""
    low = sole_points(skeleton, global_rot, positions)[..., 2].reshape(len(positions), -1).min(axis=1)
    return float(np.percentile(low, percentile))


# --- the mapping ----------------------------------------------------------------------------------------------

def _leg_ratio(skeleton: Skeleton, src: SourceMotion, smap: SkeletonMap) -> float:
    ours = 0.5 * (np.linalg.norm(skeleton.offsets[4]) + np.linalg.norm(skeleton.offsets[7])
                  + np.linalg.norm(skeleton.offsets[5]) + np.linalg.norm(skeleton.offsets[8]))
    theirs = smap.hip_to_ankle(src) * src.length_unit_m
    if not theirs > 0:
        raise MotionFileError(src.path, None, "cannot measure the source leg length (hip/knee/ankle not mapped)")
    return float(ours / theirs)


def retarget(src: SourceMotion, skeleton: Skeleton | None = None, *, smap: SkeletonMap | None = None,
             keep_rest_frame: bool = False, fps: float = FPS, floor_percentile: float = 5.0,
             fit_translation_scale: bool | None = None, plant_feet: bool | None = None,
             flat_feet: bool | None = None, root_anchor: str = "hips", name: str | None = None,
             return_info: bool = False):
    """Map ``src`` onto ``skeleton`` (default: 1.75 m) at ``fps`` (see module docstring).

    ``smap``: the skeleton map (default: :func:`find_skeleton_map`); ``keep_rest_frame``: keep the source's added
    rest/blend frames (``src.rest_frames``) instead of dropping them; ``floor_percentile``: see
    :func:`estimate_floor`; ``fit_translation_scale``, ``plant_feet``, ``flat_feet``: the clean-up steps (None:
    the map's setting); ``root_anchor``: ``"hips"`` (our hip centre follows the source's) or ``"root"`` (our
    pelvis follows the source root joint); ``return_info``: return ``(sequence, RetargetInfo)``.
    Raises :class:`MotionFileError` for a skeleton no map matches.
    """
    skeleton = skeleton or Skeleton()
    smap = smap or find_skeleton_map(src.joint_names)
    if smap is None:
        raise MotionFileError(src.path, None, "unknown skeleton (no registered map matches its joint names: add one "
                                              "with retarget.register_skeleton_map)")
    ref_local, ref_trans = reference_pose(src, smap)
    ratio = _leg_ratio(skeleton, src, smap)
    take = src if keep_rest_frame or src.rest_frames == 0 else src.frames(src.rest_frames)
    if take.num_frames == 0:
        raise MotionFileError(src.path, None, "no motion frames after the rest frames")
    local_src, trans_src = take.local_rot, take.translations
    if abs(take.fps - fps) > 1e-9:
        local_src = resample_rotations(local_src, take.fps, fps)
        trans_src = {j: resample_linear(t, take.fps, fps) for j, t in trans_src.items()}
    a = axes_to_ros(smap.up_axis)
    unit = src.length_unit_m

    glob_s, pos_s = source_fk(src, local_src, trans_src)
    glob_r, pos_r = source_fk(src, ref_local, ref_trans)
    glob_s = a @ glob_s @ a.T                       # global rotations relative to the rest, z-up
    glob_r = a @ glob_r @ a.T
    pos_s = pos_s @ a.T * unit                       # metres, z-up
    pos_r = pos_r @ a.T * unit
    n = local_src.shape[0]

    sites = {j: a @ v * unit for j, v in src.end_sites.items()}   # end sites in z-up metres

    def point(spec_idx, pos, glob):
        return _point(src, pos, spec_idx, glob, sites)

    def q_rel(j: int) -> np.ndarray:              # source segment rotation relative to the reference pose
        return glob_s[:, j] @ glob_r[0, j].T

    tpose_ref = smap.use_tpose_frame and src.reference_frame is not None
    fit_translation_scale = smap.fit_translation_scale if fit_translation_scale is None else fit_translation_scale
    plant_feet = smap.plant_feet if plant_feet is None else plant_feet
    calibrate_feet = (smap.flat_feet and not tpose_ref) if flat_feet is None else bool(flat_feet)
    if root_anchor not in ("hips", "root"):
        raise ValueError("root_anchor must be 'hips' or 'root'")
    flat_feet_info: dict[str, float] = {}
    g = np.empty((n, NUM_JOINTS, 3, 3))
    for jj, ours in enumerate(JOINT_NAMES):
        parent = PARENTS[jj]
        g_parent = g[:, parent] if parent >= 0 else np.broadcast_to(np.eye(3), (n, 3, 3))
        spec = smap.landmarks.get(ours)
        if jj == 0:
            li = _landmark_index(src, smap.landmarks["left_hip"])
            ri = _landmark_index(src, smap.landmarks["right_hip"])
            pj = _landmark_index(src, spec)[0]
            a_t = point(li, pos_s, glob_s) - point(ri, pos_s, glob_s)
            a_r = point(li, pos_r, glob_r)[0] - point(ri, pos_r, glob_r)[0]
            e = _perp_axis(a_r, prefer=(2, 0, 1))
            b_t = np.einsum("nab,b->na", q_rel(pj), e)
            g[:, 0] = _frame(a_t, b_t) @ _frame(a_r, e).T
            continue
        if spec is None:
            g[:, jj] = g_parent
            continue
        try:
            f_idx = _landmark_index(src, spec)
        except ValueError:
            g[:, jj] = g_parent
            continue
        tw_name = smap.twist.get(ours)
        tw = src.joint_names.index(tw_name) if tw_name else f_idx[0]
        seg = _segment(src, smap, ours)
        a_r = None
        if seg is not None:
            a_r = point(seg[1], pos_r, glob_r)[0] - point(seg[0], pos_r, glob_r)[0]
            if np.linalg.norm(a_r) < 1e-6:
                a_r = None
        if a_r is None:                             # no usable segment: the source rotation alone
            g[:, jj] = q_rel(tw)
            continue
        a_t = point(seg[1], pos_s, glob_s) - point(seg[0], pos_s, glob_s)
        if ours in ("left_ankle", "right_ankle") and calibrate_feet:
            a_r = _flat_foot_reference(a_r, point(seg[0], pos_s, glob_s), point(seg[1], pos_s, glob_s),
                                       flat_feet_info, ours)
        e = _perp_axis(a_r)
        b_t = np.einsum("nab,b->na", q_rel(tw), e)
        g[:, jj] = _frame(a_t, b_t) @ _frame(a_r, e).T

    # root: our hip centre follows the scaled source hip centre
    li = _landmark_index(src, smap.landmarks["left_hip"])
    ri = _landmark_index(src, smap.landmarks["right_hip"])
    hipc = 0.5 * (point(li, pos_s, glob_s) + point(ri, pos_s, glob_s)) * ratio
    c_ours = 0.5 * (skeleton.offsets[1] + skeleton.offsets[2])
    local = global_to_local(g)
    _, chain = forward_kinematics(local, skeleton.offsets)          # joint positions relative to the pelvis
    if root_anchor == "hips":
        anchor = hipc
        off = -np.einsum("nab,b->na", g[:, 0], c_ours)     # pelvis relative to the anchor
    else:
        anchor = point(_landmark_index(src, smap.landmarks["pelvis"]), pos_s, glob_s) * ratio
        off = np.zeros_like(anchor)
    body = chain + off[:, None]
    # the floor first: heights do not depend on the horizontal scale or the heading
    root = anchor + off
    glob_o, pos_o = forward_kinematics(local, skeleton.offsets, root)
    floor = estimate_floor(skeleton, glob_o, pos_o, percentile=floor_percentile)
    root[:, 2] -= floor
    anchor = anchor - [0.0, 0.0, floor]
    scale = (translation_scale(anchor, body, fps, _contact_ceilings(skeleton, (7, 8, 10, 11)))
             if fit_translation_scale else 1.0)
    root[:, :2] = scale * anchor[:, :2] + off[:, :2]   # horizontal only: heights stay consistent with the legs

    # heading: pelvis forward at frame 0 -> +x; frame 0 pelvis over the origin
    fwd = g[0, 0][:, 0]
    yaw = np.arctan2(fwd[1], fwd[0]) if np.hypot(fwd[0], fwd[1]) > 1e-9 else 0.0
    c, s = np.cos(-yaw), np.sin(-yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    local[:, 0] = rz @ local[:, 0]
    root = root @ rz.T
    root[:, :2] -= root[0, :2]
    plant_info: dict[str, int] = {}
    if plant_feet:
        local, plant_info = plant_feet_ik(local, root, skeleton, fps)
    seq = MotionSequence(name=name or src.name, local_rot=local, root_translation=root, skeleton=skeleton,
                         fps=fps, source=src.path)
    if not return_info:
        return seq
    info = RetargetInfo(skeleton_map=smap.name, leg_ratio=ratio, translation_scale=scale, floor_m=floor,
                        heading_rad=float(yaw), dropped_frames=src.num_frames - take.num_frames,
                        reference="tpose_frame" if (smap.use_tpose_frame and src.reference_frame is not None)
                        else "rest" + ("+straighten" if smap.straighten else ""),
                        foot_pitch_correction_deg=dict(flat_feet_info), planted=dict(plant_info))
    return seq, info


def _pitch(v: np.ndarray) -> np.ndarray:
    """Downward pitch (rad) of vectors (..., 3) below the horizontal."""
    return np.arctan2(-v[..., 2], np.linalg.norm(v[..., :2], axis=-1))


def _flat_foot_reference(a_ref: np.ndarray, ankle: np.ndarray, toe: np.ndarray, info: dict, key: str, *,
                         band: float = 0.01, min_frames: int = 10, max_change_deg: float = 15.0) -> np.ndarray:
    """The ankle segment's reference direction re-pitched to the source's FLAT-stance pitch.

    Flat stance = frames where the ankle and the toe point are both within ``band`` (m) of their lowest heights in
    the take (heel strike and toe-off have one of them high). Their median ankle -> toe pitch replaces the
    reference pose's pitch (its heading is kept), so that a foot standing flat in the source stands flat on our
    skeleton (whose rest foot is flat). Fewer than ``min_frames`` such frames, or a change above
    ``max_change_deg``: the reference is kept.
    """
    za, zt = ankle[:, 2], toe[:, 2]
    low = (za < np.percentile(za, 3) + band) & (zt < np.percentile(zt, 3) + band)
    if low.sum() < min_frames:
        return a_ref
    flat = float(np.median(_pitch(toe[low] - ankle[low])))
    cur = float(_pitch(a_ref))
    if abs(np.degrees(flat - cur)) > max_change_deg:
        return a_ref
    info[key] = float(np.degrees(flat - cur))
    h = a_ref[:2] / max(np.linalg.norm(a_ref[:2]), 1e-12)
    return np.linalg.norm(a_ref) * np.array([np.cos(flat) * h[0], np.cos(flat) * h[1], -np.sin(flat)])


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (edge-padded), sigma in frames."""
    if sigma <= 0 or len(x) < 2:
        return x
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, axis=0), x, np.repeat(x[-1:], r, axis=0)], axis=0)
    out = np.empty_like(x)
    for c in range(x.shape[1]):
        out[:, c] = np.convolve(pad[:, c], k, mode="valid")
    return out


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) by ``angle`` (N,) about unit ``axis`` (N, 3)."""
    k = np.zeros(axis.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _align_batch(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smallest rotations (N, 3, 3) taking directions u onto v (N, 3) (both near each other here)."""
    u, v = _normalize(u), _normalize(v)
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(u * v, axis=-1)
    axis = np.where(s[..., None] > 1e-12, axis / np.maximum(s, 1e-12)[..., None], [1.0, 0.0, 0.0])
    return _rodrigues(axis, np.arctan2(s, c))


def _runs(mask: np.ndarray, merge_gap: int = 0) -> list[tuple[int, int]]:
    """[start, stop) of the runs of True in ``mask``, runs split by at most ``merge_gap`` False frames joined."""
    out: list[list[int]] = []
    k, n = 0, len(mask)
    while k < n:
        if mask[k]:
            e = k
            while e < n and mask[e]:
                e += 1
            if out and k - out[-1][1] <= merge_gap:
                out[-1][1] = e
            else:
                out.append([k, e])
            k = e
        else:
            k += 1
    return [(a, b) for a, b in out]


#: (hip, knee, ankle, toe-base) joints of the left and the right leg.
_LEGS_IK = ((1, 4, 7, 10), (2, 5, 8, 11))


def plant_feet_ik(local_rot: np.ndarray, root: np.ndarray, skeleton: Skeleton, fps: float, *,
               max_speed: float = 0.5, band: float = 0.03, cap: float = 0.08, merge_gap: int = 2,
               ramp: int = 4, path_sigma: float = 1.5, max_knee_change_deg: float = 5.0
               ) -> tuple[np.ndarray, dict[str, int]]:
    """Leg IK that pins each planted toe base to one spot per step (the ground truth must not skate).

    A toe base (joints 10/11) is planted where its smoothed path (``path_sigma`` frames: marker jitter is not
    motion) is slow (< ``max_speed`` m/s), within ``band`` of its low level and under ``cap`` above its rest
    height over the floor (z = 0; dangling feet are not planted); each run of planted frames (gaps up to
    ``merge_gap`` frames bridged) is one step, pinned horizontally at the median of its path. The correction
    (pin - smoothed path, faded out linearly over ``ramp`` frames around the step) moves the ankle
    horizontally, with the foot's global orientation kept: the
    knee flexion is changed so that the hip-ankle distance fits (by at most ``max_knee_change_deg``: near full
    extension a small lengthening needs a large knee change, and the foot may then fall a few mm short), then
    the leg is swung about the hip. Pelvis,
    trunk and the root path are untouched, so no acceleration is added to them; the legs absorb a few degrees.
    Returns the new local rotations and {"steps": pinned runs, "max_shift_mm": largest correction}.
    """
    local = local_rot.copy()
    glob, pos = forward_kinematics(local, skeleton.offsets, root)
    steps, max_shift = 0, 0.0
    max_knee = np.radians(max_knee_change_deg)
    for hip, knee, ankle, toe in _LEGS_IK:
        xs = _smooth(pos[:, toe], path_sigma)
        top = TOE_BASE_HEIGHT * skeleton.scale + cap
        planted = _planted(xs, fps, top, max_speed, band)
        n = len(xs)
        delta = np.zeros((n, 2))
        for a0, e0 in _runs(planted, merge_gap):
            if e0 - a0 < 3:
                continue
            steps += 1
            delta[a0:e0] = np.median(xs[a0:e0, :2], axis=0) - xs[a0:e0, :2]
            for r in range(1, ramp + 1):                      # fade the correction out around the step
                w = 1.0 - r / (ramp + 1)
                if e0 - 1 + r < n and not planted[e0 - 1 + r]:
                    delta[e0 - 1 + r] = w * delta[e0 - 1]
                if a0 - r >= 0 and not planted[a0 - r]:
                    delta[a0 - r] = w * delta[a0]
        if not np.any(delta):
            continue
        max_shift = max(max_shift, float(np.linalg.norm(delta, axis=1).max()))
        h, kn, a = pos[:, hip], pos[:, knee], pos[:, ankle]
        target = a.copy()
        target[:, :2] += delta
        l1, l2 = np.linalg.norm(kn - h, axis=1), np.linalg.norm(a - kn, axis=1)
        u1, u2 = h - kn, a - kn
        flex = np.cross(u1, u2)
        fallback = np.einsum("nab,b->na", glob[:, knee], [0.0, -1.0, 0.0])  # straight knee: its flexion axis
        flex = np.where(np.linalg.norm(flex, axis=1, keepdims=True) > 1e-9 * l1[:, None] * l2[:, None],
                        flex, fallback)
        flex = _normalize(flex)
        d = np.linalg.norm(a - h, axis=1)
        d_new = np.clip(np.linalg.norm(target - h, axis=1), np.abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
        theta = np.arccos(np.clip((l1 ** 2 + l2 ** 2 - d ** 2) / (2 * l1 * l2), -1.0, 1.0))
        theta_new = np.arccos(np.clip((l1 ** 2 + l2 ** 2 - d_new ** 2) / (2 * l1 * l2), -1.0, 1.0))
        dk = np.clip(theta_new - theta, -max_knee, max_knee)       # near full extension: bounded, may fall short
        r_knee = _rodrigues(flex, dk)                            # opens/closes the knee about its flexion axis
        a1 = kn + np.einsum("nab,nb->na", r_knee, u2)
        r_hip = _align_batch(a1 - h, target - h)                 # then swings the leg onto the target
        g_hip = r_hip @ glob[:, hip]
        g_knee = r_hip @ r_knee @ glob[:, knee]
        parent = glob[:, PARENTS[hip]]
        local[:, hip] = np.swapaxes(parent, -1, -2) @ g_hip
        local[:, knee] = np.swapaxes(g_hip, -1, -2) @ g_knee
        local[:, ankle] = np.swapaxes(g_knee, -1, -2) @ glob[:, ankle]   # the foot keeps its orientation
    return local, {"steps": steps, "max_shift_mm": int(round(max_shift * 1000))}


@dataclass(frozen=True)
class RetargetInfo:
    """What :func:`retarget` did: map used, leg-length ratio (ours / source bone lengths), the fitted
    translation scale (the effective ratio is their product), floor height removed (m), heading turned (rad),
    leading frames dropped (source rate), reference pose used."""

    skeleton_map: str
    leg_ratio: float
    translation_scale: float
    floor_m: float
    heading_rad: float
    dropped_frames: int
    reference: str
    foot_pitch_correction_deg: dict = field(default_factory=dict)
    planted: dict = field(default_factory=dict)

    @property
    def effective_ratio(self) -> float:
        return self.leg_ratio * self.translation_scale


def _contact_ceilings(skeleton: Skeleton, joints, cap: float = 0.08) -> dict[int, float]:
    """Height (m above the floor) that a planted joint never exceeds: its rest height above the sole + ``cap``
    (so that feet dangling from a rope or a bar are not taken for planted ones)."""
    rest = {7: skeleton.ankle_height, 8: skeleton.ankle_height,
            10: TOE_BASE_HEIGHT * skeleton.scale, 11: TOE_BASE_HEIGHT * skeleton.scale}
    return {j: rest[j] + cap for j in joints}


def _planted(x: np.ndarray, fps: float, ceiling: float, max_speed: float, band: float) -> np.ndarray:
    """Frames (N,) where the path x (N, 3) is slow (< ``max_speed`` m/s) and low: within ``band`` of its own low
    level (5th percentile: stance heights differ a little between takes and feet) and under ``ceiling``."""
    v = np.zeros(len(x))
    if len(x) > 1:
        v[1:] = np.linalg.norm(np.diff(x, axis=0), axis=1) * fps
        v[0] = v[1]
    z = x[:, 2]
    return (v < max_speed) & (z < min(np.percentile(z, 5) + band, ceiling))


def translation_scale(hip_centre: np.ndarray, body: np.ndarray, fps: float, ceilings: dict[int, float], *,
                      max_speed: float = 0.5, band: float = 0.03, bounds: tuple[float, float] = (0.85, 1.15),
                      prior_weight: float = 0.01) -> float:
    """Scale s of the HORIZONTAL (ratio-scaled) source hip-centre path that keeps planted feet still.

    In marker-fitted mocap (CMU's, all three conversions alike) the root travels a few per cent farther than the
    fitted legs' joint angles explain, so scaling by the bone leg-length ratio alone leaves the feet sliding in
    stance (CMU walks: 2-5 cm per step; best horizontal scale 0.90-0.98), while heights agree with the legs (the
    feet reach the floor). Our foot positions are s * hip_centre + body horizontally (``body``: (N, 24, 3) joint
    positions relative to our hip centre; heights relative to the floor at z = 0); over the frames where an ankle
    or toe joint (the keys of ``ceilings``) is planted at s = 1 (:func:`_planted`: slow, within ``band`` of its
    low level, under its ceiling), their horizontal velocity is minimised in least squares, with a weak prior
    towards 1 (``prior_weight``, m^2: takes with little root motion or few floor contacts -- hanging, climbing --
    keep s ~ 1), clipped to ``bounds``.
    """
    if len(hip_centre) < 3:
        return 1.0
    dh = np.diff(hip_centre[:, :2], axis=0)                # (N-1, 2) horizontal
    num, den = 0.0, 0.0
    for j, top in ceilings.items():
        mask = _planted(hip_centre + body[:, j], fps, top, max_speed, band)[1:]
        if not np.any(mask):
            continue
        dw = np.diff(body[:, j, :2], axis=0)[mask]
        num += -float(np.sum(dh[mask] * dw))
        den += float(np.sum(dh[mask] ** 2))
    s = (num + prior_weight) / (den + prior_weight)
    return float(np.clip(s, *bounds))


# --- the CMU maps ---------------------------------------------------------------------------------------------

def _both_sides(left: dict[str, str], to_right) -> dict[str, str]:
    out = {}
    for k, v in left.items():
        out[k] = v
        if k.startswith("left_"):
            out["right_" + k[5:]] = to_right(v)
    return out


def _lr_prefix(lp: str, rp: str):
    def f(v: str) -> str:
        return rp + v[len(lp):] if v.startswith(lp) else v
    return f


#: CMU's marker-fitted takes skate 2-5 cm per step with the bone ratio alone: all clean-up steps on.
_CMU_CLEANUP = dict(fit_translation_scale=True, plant_feet=True, flat_feet=True)

CMU_DAZ_BVH = SkeletonMap(
    name="cmu_daz_bvh",
    landmarks=_both_sides({
        "pelvis": "hip", "spine1": "abdomen", "spine2": "chest", "neck": "neck", "head": "head",
        "left_hip": "lThigh", "left_knee": "lShin", "left_ankle": "lFoot", "left_foot_tip": "lFoot@end",
        "left_collar": "lCollar", "left_shoulder": "lShldr", "left_elbow": "lForeArm", "left_wrist": "lHand",
        "left_hand": "lMid1", "left_hand_tip": "lMid2",
    }, _lr_prefix("l", "r")),
    use_tpose_frame=True, blend_frames=7, **_CMU_CLEANUP)

CMU_MOTIONBUILDER_BVH = SkeletonMap(
    name="cmu_motionbuilder_bvh",
    landmarks=_both_sides({
        "pelvis": "Hips", "spine1": "LowerBack", "spine2": "Spine", "spine3": "Spine1", "neck": "Neck",
        "head": "Head", "head_top": "Head@end",
        "left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot", "left_foot": "LeftToeBase",
        "left_foot_tip": "LeftToeBase@end", "left_collar": "LeftShoulder", "left_shoulder": "LeftArm",
        "left_elbow": "LeftForeArm", "left_wrist": "LeftHand", "left_hand": "LeftHandIndex1",
        "left_hand_tip": "LeftHandIndex1@end",
    }, _lr_prefix("Left", "Right")),
    twist=_both_sides({"neck": "Neck1", "left_wrist": "LeftFingerBase"}, _lr_prefix("Left", "Right")),
    straighten=LEGS + ARMS, use_tpose_frame=True, **_CMU_CLEANUP)

CMU_3DSMAX_BVH = SkeletonMap(
    name="cmu_3dsmax_bvh",
    landmarks={**_both_sides({
        "pelvis": "Hips", "spine1": "lowerback", "spine2": "Chest", "spine3": "Chest2", "neck": "lowerneck",
        "head": "Head", "head_top": "Head@end",
        "left_hip": "LeftHip", "left_knee": "LeftKnee", "left_ankle": "LeftAnkle", "left_foot": "LeftToe",
        "left_foot_tip": "LeftToe@end", "left_collar": "LeftCollar", "left_shoulder": "LeftShoulder",
        "left_elbow": "LeftElbow", "left_wrist": "LeftWrist",
    }, _lr_prefix("Left", "Right")), "left_hand": "LFingers", "right_hand": "RFingers",
        "left_hand_tip": "LFingers@end", "right_hand_tip": "RFingers@end"},
    twist={"neck": "Neck", "left_wrist": "lhand", "right_wrist": "rhand"},
    straighten=LEGS + ARMS, use_tpose_frame=False, **_CMU_CLEANUP)

CMU_ASF = SkeletonMap(
    name="cmu_asf",
    landmarks=_both_sides({
        "pelvis": "root", "spine1": "lowerback", "spine2": "upperback", "spine3": "thorax", "neck": "lowerneck",
        "head": "head", "head_top": "head@end",
        "left_hip": "lfemur", "left_knee": "ltibia", "left_ankle": "lfoot", "left_foot": "ltoes",
        "left_foot_tip": "ltoes@end", "left_collar": "lclavicle", "left_shoulder": "lhumerus",
        "left_elbow": "lradius", "left_wrist": "lwrist", "left_hand": "lhand", "left_hand_tip": "lfingers@end",
    }, _lr_prefix("l", "r")),
    twist={"neck": "upperneck"},
    straighten=LEGS + ARMS, use_tpose_frame=False, **_CMU_CLEANUP)

for _m in (CMU_DAZ_BVH, CMU_MOTIONBUILDER_BVH, CMU_3DSMAX_BVH, CMU_ASF):
    register_skeleton_map(_m)
