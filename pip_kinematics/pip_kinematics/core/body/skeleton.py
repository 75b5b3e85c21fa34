"""The one body model of the project: SMPL-topology 24-joint skeleton, IMU sites, parametric adult skeleton.

Frames (docs/frames.md#world-frame): world is REP 103 (x forward, y left, z up), floor z = 0, metres. In the rest
pose (T-pose) every bone frame is aligned with the world frame and the subject faces +x, so a joint's rest offset
(expressed in its parent's frame) is also its world offset in the T-pose.

Bone proportions are the PIP physics skeleton's (docs/frames.md#skeleton), converted from SMPL axes (x left, y up,
z forward) to ROS axes with C = [[0,0,1],[1,0,0],[0,1,0]], made left/right symmetric (mean of both sides) and scaled
uniformly with ``height_m``. One deliberate change: the SMPL "foot" joints (10/11, toe base) are moved down to
``TOE_BASE_HEIGHT`` above the sole (the PIP skeleton puts them at ankle height), so that foot contact, skating and
penetration are measured at the ground.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pip_kinematics.core.native import _kernels

# --- topology ---------------------------------------------------------------------------------------

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand",
)
NUM_JOINTS = 24
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
_PARENT_INDEX = np.array(PARENTS[1:], dtype=np.int64)   # for _kernels.forward_kinematics
JOINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(JOINT_NAMES)}

#: Left/right mirror permutation of the joints (pelvis/spine/neck/head map to themselves).
MIRROR_JOINTS: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")] for n in JOINT_NAMES
)


def depth_first_order(parents=PARENTS) -> tuple[int, ...]:
    """Joints in depth-first pre-order (children visited in index order). Pinocchio needs joints added this way."""
    children: dict[int, list[int]] = {i: [] for i in range(len(parents))}
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    order: list[int] = []
    stack = [j for j, p in enumerate(parents) if p < 0][::-1]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    return tuple(order)


#: DEPTH_FIRST_ORDER[k] = SMPL index of the k-th joint in depth-first order.
DEPTH_FIRST_ORDER: tuple[int, ...] = depth_first_order()
#: SMPL_TO_DEPTH_FIRST[j] = position of SMPL joint j in DEPTH_FIRST_ORDER (the inverse permutation).
SMPL_TO_DEPTH_FIRST: tuple[int, ...] = tuple(int(k) for k in np.argsort(DEPTH_FIRST_ORDER))

# --- joint sets (docs/kinematics.md#joint-sets) --------------------------------------------------------

LEAF_JOINTS: tuple[int, ...] = (7, 8, 12, 20, 21)          # ankles, neck (the "head" leaf), wrists
FULL_JOINTS: tuple[int, ...] = tuple(range(1, 24))         # everything but the root
REDUCED_JOINTS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19)
IGNORED_JOINTS: tuple[int, ...] = (0, 7, 8, 10, 11, 20, 21, 22, 23)
SIP_JOINTS: tuple[int, ...] = (1, 2, 16, 17)               # upper legs and upper arms
FOOT_JOINTS: tuple[int, ...] = (10, 11)                    # left, right (contact labels, skating)

# --- IMU sites (fixed order everywhere: leaf sensors first, root last) --------------------------------

IMU_SITES: tuple[str, ...] = ("left_forearm", "right_forearm", "left_shank", "right_shank", "head", "pelvis")
#: The joint whose global rotation each IMU measures (bone it is strapped to).
IMU_JOINTS: tuple[int, ...] = (18, 19, 4, 5, 15, 0)
ROOT_SITE = 5

# --- proportions ------------------------------------------------------------------------------------

_C = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # SMPL axes -> ROS axes

# PIP physics skeleton offsets, SMPL axes (x left, y up, z forward), metres (docs/frames.md#skeleton).
_PIP_OFFSETS_SMPL = {
    1: (+0.0575, -0.0817, -0.0187), 2: (-0.0606, -0.0900, -0.0147), 3: (+0.0044, +0.1245, -0.0363),
    4: (+0.0443, -0.3881, +0.0087), 5: (-0.0440, -0.3830, -0.0042), 6: (+0.0044, +0.1360, +0.0269),
    7: (-0.0142, -0.4241, -0.0363), 8: (+0.0188, -0.4206, -0.0321), 9: (-0.0021, +0.0541, +0.0024),
    10: (+0.0022, 0.0, +0.1208), 11: (-0.0022, 0.0, +0.1206), 12: (-0.0130, +0.2101, -0.0302),
    13: (+0.0740, +0.1249, -0.0182), 14: (-0.0810, +0.1106, -0.0237), 15: (+0.0101, +0.0901, +0.0505),
    16: (+0.0609, 0.0, 0.0), 17: (-0.0611, 0.0, 0.0), 18: (+0.2580, 0.0, 0.0), 19: (-0.2600, 0.0, 0.0),
    20: (+0.2649, +0.0123, -0.0076), 21: (-0.2648, +0.0071, -0.0060), 22: (+0.0862, -0.0103, -0.0157),
    23: (-0.0882, -0.0084, -0.0101),
}

ANKLE_HEIGHT = 0.075        # ankle joint above the sole at the reference height (m)
TOE_BASE_HEIGHT = 0.02      # SMPL foot joint (toe base) above the sole (m)
HEAD_TOP_ABOVE_HEAD = 0.15  # vertex above the SMPL head joint (m)


def _reference_offsets() -> np.ndarray:
    """Symmetric ROS-axes offsets of the PIP skeleton (24, 3), foot joints lowered; root row is zero."""
    off = np.zeros((NUM_JOINTS, 3))
    for j, v in _PIP_OFFSETS_SMPL.items():
        off[j] = _C @ np.asarray(v)
    mirror = np.array([1.0, -1.0, 1.0])
    sym = off.copy()
    for j in range(1, NUM_JOINTS):
        m = MIRROR_JOINTS[j]
        if m != j:
            sym[j] = 0.5 * (off[j] + mirror * off[m])
        else:
            sym[j, 1] = 0.0  # midline joints stay on the sagittal plane
    for foot in FOOT_JOINTS:  # toe base: keep forward reach, drop to TOE_BASE_HEIGHT above the sole
        sym[foot, 2] = -(ANKLE_HEIGHT - TOE_BASE_HEIGHT)
    return sym


_REF_OFFSETS = _reference_offsets()


def _rest_positions(offsets: np.ndarray) -> np.ndarray:
    pos = np.zeros_like(offsets)
    for j in range(1, NUM_JOINTS):
        pos[j] = pos[PARENTS[j]] + offsets[j]
    return pos


_REF_REST = _rest_positions(_REF_OFFSETS)
#: Standing height (sole to vertex, m) of the unscaled reference skeleton.
REFERENCE_HEIGHT = float(-_REF_REST[7, 2] + ANKLE_HEIGHT + _REF_REST[15, 2] + HEAD_TOP_ABOVE_HEAD)


#: The bone groups whose lengths a :attr:`Skeleton.segment_scale` can change, as the offset rows (the bone ending at
#: that joint) each group scales. ``trunk``: the spine and the neck; ``head``: neck joint -> head joint;
#: ``hip_width`` / ``shoulder_width``: pelvis -> hips and spine3 -> collars -> shoulders.
SEGMENT_GROUPS: dict[str, tuple[int, ...]] = {
    "thigh": (4, 5), "shank": (7, 8), "trunk": (3, 6, 9, 12), "head": (15,),
    "upper_arm": (18, 19), "forearm": (20, 21), "hand": (22, 23), "hip_width": (1, 2),
    "shoulder_width": (13, 14, 16, 17),
}


@dataclass(frozen=True)
class Skeleton:
    """Parametric adult skeleton of standing height ``height_m`` (m), reference proportions scaled uniformly, or,
    with ``segment_scale`` (pairs ``(group, factor)`` of :data:`SEGMENT_GROUPS`), each listed bone group's length
    multiplied by its factor on top (another person's proportions; the training's body augmentation). The
    vertical height is then no longer ``height_m``; ``scale`` stays ``height_m / REFERENCE_HEIGHT``.

    Attributes derived from it (all in metres, world = REP 103 T-pose frame):
    ``offsets`` (24, 3) rest offset of each joint from its parent (root row = 0);
    ``rest_positions`` (24, 3) T-pose global joint positions with the sole at z = 0;
    ``foot_contact_points`` per foot (ankle body frame) and ``imu_mount_offsets`` per site (bone frame).
    """

    height_m: float = 1.75
    segment_scale: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if not np.isfinite(self.height_m) or not 1.0 <= self.height_m <= 2.5:
            raise ValueError(f"height_m must be in [1.0, 2.5] m, got {self.height_m}")
        names = [g for g, _ in self.segment_scale]
        if len(set(names)) != len(names) or not set(names) <= set(SEGMENT_GROUPS):
            raise ValueError(f"segment_scale: groups must be distinct names of {sorted(SEGMENT_GROUPS)}, got {names}")
        if not all(np.isfinite(f) and 0.5 <= f <= 2.0 for _, f in self.segment_scale):
            raise ValueError(f"segment_scale: factors must be in [0.5, 2.0], got {self.segment_scale}")

    @property
    def scale(self) -> float:
        return self.height_m / REFERENCE_HEIGHT

    @cached_property
    def offsets(self) -> np.ndarray:
        off = _REF_OFFSETS * self.scale
        for group, factor in self.segment_scale:
            off[list(SEGMENT_GROUPS[group])] *= factor
        return off

    @cached_property
    def rest_positions(self) -> np.ndarray:
        """T-pose joint positions (24, 3), pelvis above the origin, soles on z = 0."""
        pos = _rest_positions(self.offsets)
        pos[:, 2] += self.pelvis_height
        return pos

    @property
    def pelvis_height(self) -> float:
        """Pelvis joint height above the floor in the T-pose (m)."""
        if self.segment_scale:  # the uniform skeleton keeps its closed form (same bits as every stored figure)
            return float(-_rest_positions(self.offsets)[7, 2] + self.ankle_height)
        return float(-_REF_REST[7, 2] * self.scale + ANKLE_HEIGHT * self.scale)

    @property
    def ankle_height(self) -> float:
        return ANKLE_HEIGHT * self.scale

    @property
    def leg_length(self) -> float:
        """Hip-to-sole vertical span in the T-pose (m): the retargeting ratio uses it."""
        return float(self.rest_positions[1, 2])

    @cached_property
    def foot_contact_points(self) -> dict[int, np.ndarray]:
        """Sole contact points (4, 3) per foot, keyed by its ankle joint (7 left, 8 right), in the ankle frame.

        Heel and toe corners of a 26 x 9 cm sole (de Leva foot length ~0.148 * height), at the sole (z = -ankle height).
        Feet are rigid with the ankle because the foot joints' local rotations are fixed to identity.
        """
        s = self.scale
        foot_len = 0.148 * self.height_m
        heel_x, toe_x, half_w, z = -0.05 * s, foot_len - 0.05 * s, 0.045 * s, -self.ankle_height
        pts = np.array([[heel_x, -half_w, z], [heel_x, half_w, z], [toe_x, -half_w, z], [toe_x, half_w, z]])
        return {7: pts.copy(), 8: pts.copy()}

    @cached_property
    def imu_mount_offsets(self) -> np.ndarray:
        """Mount point of each IMU (6, 3) in its bone's frame (IMU_JOINTS), documented fixed offsets (m).

        Forearms: 60 % down the forearm, 3 cm above its axis (back of the forearm); shanks: 40 % down the shank,
        5 cm in front of the bone (shin); head: 10 cm above the head joint (top of the head); pelvis: 10 cm behind
        the pelvis joint (sacrum).
        """
        off = self.offsets
        forearm_l, forearm_r = off[20], off[21]
        shank_l, shank_r = off[7], off[8]
        s = self.scale
        return np.array([
            0.6 * forearm_l + [0.0, 0.0, 0.03 * s],
            0.6 * forearm_r + [0.0, 0.0, 0.03 * s],
            0.4 * shank_l + [0.05 * s, 0.0, 0.0],
            0.4 * shank_r + [0.05 * s, 0.0, 0.0],
            np.array([0.0, 0.0, 0.10 * s]),
            np.array([-0.10 * s, 0.0, 0.0]),
        ])


# --- kinematics -------------------------------------------------------------------------------------

def forward_kinematics(local_rot: np.ndarray, offsets: np.ndarray, root_translation: np.ndarray | None = None):
    """Batched FK (numpy in and out; the loop over the tree is the compiled ``_kernels.forward_kinematics``).

    ``local_rot`` (..., 24, 3, 3): joint rotations relative to the parent frame (root: relative to world);
    ``offsets`` (24, 3) rest offsets; ``root_translation`` (..., 3) world pelvis position (default: origin).
    Returns ``(global_rot (..., 24, 3, 3), positions (..., 24, 3))`` in world: global_rot[j] =
    global_rot[parent] local_rot[j], positions[j] = positions[parent] + global_rot[parent] offsets[j].
    """
    local_rot = np.ascontiguousarray(local_rot, dtype=np.float64)
    if local_rot.shape[-3:] != (NUM_JOINTS, 3, 3):
        raise ValueError(f"local_rot must be (..., {NUM_JOINTS}, 3, 3), got {local_rot.shape}")
    lead = local_rot.shape[:-3]
    offsets = np.ascontiguousarray(offsets, dtype=np.float64)
    if offsets.shape != (NUM_JOINTS, 3):
        raise ValueError(f"offsets must be ({NUM_JOINTS}, 3), got {offsets.shape}")
    if root_translation is None:
        root = np.zeros(lead + (3,))
    else:
        root = np.ascontiguousarray(np.broadcast_to(np.asarray(root_translation, dtype=np.float64), lead + (3,)))
    glob = np.empty(local_rot.shape)
    pos = np.empty(lead + (NUM_JOINTS, 3))
    _kernels.forward_kinematics(local_rot, offsets, _PARENT_INDEX, root, glob, pos)
    return glob, pos


def forward_kinematics_torch(local_rot, offsets, root_translation=None):
    """Batched FK (torch); same contract as :func:`forward_kinematics`. ``offsets`` may be numpy."""
    import torch

    off = torch.as_tensor(offsets, dtype=local_rot.dtype, device=local_rot.device)
    glob = [local_rot[..., 0, :, :]]
    if root_translation is None:
        pos = [torch.zeros(local_rot.shape[:-3] + (3,), dtype=local_rot.dtype, device=local_rot.device)]
    else:
        pos = [root_translation]
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        glob.append(glob[p] @ local_rot[..., j, :, :])
        pos.append(pos[p] + (glob[p] @ off[j].unsqueeze(-1)).squeeze(-1))
    return torch.stack(glob, dim=-3), torch.stack(pos, dim=-2)


def global_to_local(global_rot):
    """Inverse kinematics of rotations, R_local(j) = R_global(parent(j))^T R_global(j); numpy or torch input."""
    is_torch = hasattr(global_rot, "clone")
    local = global_rot.clone() if is_torch else np.array(global_rot, dtype=np.float64)
    for j in range(1, NUM_JOINTS):
        parent_t = global_rot[..., PARENTS[j], :, :].swapaxes(-1, -2)
        local[..., j, :, :] = parent_t @ global_rot[..., j, :, :]
    return local


def tpose(batch_shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity local rotations (..., 24, 3, 3): the rest pose."""
    return np.broadcast_to(np.eye(3), batch_shape + (NUM_JOINTS, 3, 3)).copy()


SOLE_POINT_WORDS = ("heel", "toe", "sole")
"""A contact point whose name holds one of these words and starts with its side is a sole point of that foot
(the physics names its sole corners ``left_heel_right_edge`` ... ``right_toe_left_edge``)."""


def foot_side(name: str) -> int | None:
    """0 (left) / 1 (right) for a sole contact point's name (``left_heel_right_edge``, ``r_sole``); None for any
    other contact (a non-foot joint such as ``left_knee``). The one rule the evaluation and the plots use."""
    n = name.lower()
    if not any(w in n for w in SOLE_POINT_WORDS):
        return None
    return 0 if n.startswith(("left", "l_")) else 1 if n.startswith(("right", "r_")) else None
