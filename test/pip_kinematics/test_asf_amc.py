"""ASF/AMC reader/writer (pip_kinematics.core.data.asf_amc): conventions, round trips, strict errors."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data import MotionFileError, load_motion
from pip_kinematics.core.data.asf_amc import (AmcMotion, AsfBone, AsfSkeleton, asf_amc_to_source, parse_amc,
                                                  parse_asf, read_amc, read_asf, read_asf_amc, write_amc,
                                                  write_asf)
from pip_kinematics.core.data.retarget import (SkeletonMap, register_skeleton_map, retarget,
                                                   unregister_skeleton_map)
from pip_kinematics.core.data.source import ASF_UNIT_M, axes_to_ros, source_fk
from pip_kinematics.core.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton, forward_kinematics
from pip_kinematics.core.paths import mocap_dir  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tiny_mocap import TINY_AMC, TINY_ASF  # noqa: E402

MOCAP = mocap_dir()  # $PIP_MOCAP_DIR, else the shared folder beside the checkout
needs_mocap = pytest.mark.shared_data(MOCAP)  # missing: a failure naming PIP_SHARED_DIR

A = axes_to_ros("y")
SCALE = 1.1 / ASF_UNIT_M           # our metres -> ASF units of a subject 1.1x our size
LEAVES = ("left_foot", "right_foot", "head", "left_hand", "right_hand")
TIPS = {"left_foot": (0.06, 0, 0), "right_foot": (0.06, 0, 0), "head": (0, 0, 0.15), "left_hand": (0, 0.08, 0),
        "right_hand": (0, -0.08, 0)}
AXIS_ORDERS = ("XYZ", "ZYX", "YZX", "XZY")
DOFS = {"left_knee": ("rx",), "right_knee": ("rx",), "left_ankle": ("rx", "rz"), "right_ankle": ("rz", "rx"),
        "left_wrist": ("ry",)}  # keyed by OUR joint whose rotation the bone carries; others rx ry rz


def _children(j):
    return [k for k, p in enumerate(PARENTS) if p == j]


def rig_asf(skeleton: Skeleton, seed: int = 5) -> AsfSkeleton:
    """An ASF whose rest pose is our T-pose (1.1x, y up), with random non-zero bone axes in several orders.

    Bone ``to_J`` runs from our joint parent(J) to J and carries the rotation of parent(J); ``tip_J`` carries
    leaf J's rotation. Bones hanging from the root have no dof (CMU's hipjoints); the chest's three child bones
    share axis and dofs (the AMC gives them equal values) so that they turn together like our spine3.
    """
    rng = np.random.default_rng(seed)
    bones, hier = [], {}
    shared_axis = rng.uniform(-60, 60, 3)
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        d = A.T @ skeleton.offsets[j]
        carrier = JOINT_NAMES[p]
        axis, order = rng.uniform(-90, 90, 3), AXIS_ORDERS[j % 4]
        if p == JOINT_NAMES.index("spine3"):
            axis, order = shared_axis, "ZYX"
        dof = () if p == 0 else DOFS.get(carrier, ("rx", "ry", "rz"))
        bones.append(AsfBone(f"to_{JOINT_NAMES[j]}", d / np.linalg.norm(d), float(np.linalg.norm(d) * SCALE),
                             axis, order, dof))
        hier.setdefault("root" if p == 0 else f"to_{JOINT_NAMES[p]}", []).append(f"to_{JOINT_NAMES[j]}")
    for leaf in LEAVES:
        d = A.T @ np.asarray(TIPS[leaf], dtype=float)
        bones.append(AsfBone(f"tip_{leaf}", d / np.linalg.norm(d), float(np.linalg.norm(d) * SCALE),
                             rng.uniform(-90, 90, 3), "YZX", DOFS.get(leaf, ("rx", "ry", "rz"))))
        hier.setdefault(f"to_{leaf}", []).append(f"tip_{leaf}")
    return AsfSkeleton(bones=tuple(bones), hierarchy={k: tuple(v) for k, v in hier.items()}, units_length=0.45,
                       angle_unit="deg", root_order=("TX", "TY", "TZ", "RZ", "RY", "RX"), root_axis_order="ZYX",
                       root_orientation=np.array([10.0, -20.0, 30.0]), name="rig", path="rig.asf")


def rig_amc(asf: AsfSkeleton, n: int = 240, first: int = 37, seed: int = 6) -> AmcMotion:
    """Smooth random dof values (degrees) for every bone, the chest's children equal; root walking forward."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 120.0
    values = {}
    chest_kids = {f"to_{JOINT_NAMES[k]}" for k in _children(JOINT_NAMES.index("spine3"))}
    shared = None
    for b in asf.bones:
        if not b.dof:
            continue
        k = len(b.dof)
        v = rng.uniform(-35, 35, k) * np.sin(2 * np.pi * rng.uniform(0.3, 1.0, k) * t[:, None] + rng.uniform(0, 6, k))
        if b.name in chest_kids:
            shared = v if shared is None else shared
            v = shared
        values[b.name] = v
    root_t = np.stack([0.02 * np.sin(2 * np.pi * 0.5 * t), 0.95 + 0.02 * np.sin(2 * np.pi * t), 0.7 * t], axis=1)
    # root rotation: zero at frame 0 in OUR heading sense is not needed: the test compares after normalisation
    root_r = 20 * np.sin(2 * np.pi * 0.4 * t[:, None] + np.array([0.0, 1.0, 2.0]))
    values["root"] = np.concatenate([root_t * SCALE, root_r], axis=1)
    return AmcMotion(frame_numbers=np.arange(first, first + n), values=values, angle_unit="deg", path="rig.amc")


def expected_local(asf: AsfSkeleton, amc: AmcMotion) -> tuple[np.ndarray, np.ndarray]:
    """Our local rotations / root translation (m) that the rig take encodes, from the ASF convention
    (L = C M C^-1, C and M rotations about fixed axes in the listed orders), computed here independently."""
    def fixed(order, ang):
        return Rotation.from_euler(order.lower(), ang, degrees=True).as_matrix()

    bones = {b.name: b for b in asf.bones}
    n = amc.num_frames
    ours = np.broadcast_to(np.eye(3), (n, NUM_JOINTS, 3, 3)).copy()
    rv = amc.values["root"]
    c_root = fixed(asf.root_axis_order, asf.root_orientation)
    m_root = fixed("zyx", rv[:, [3, 4, 5]])          # order RZ RY RX
    ours[:, 0] = A @ (c_root @ m_root @ c_root.T) @ A.T
    for j in range(1, NUM_JOINTS):
        name = f"to_{JOINT_NAMES[j]}"
        b = bones[name]
        if not b.dof or PARENTS[j] == JOINT_NAMES.index("spine3") and JOINT_NAMES[j] != "neck":
            continue
        c = fixed(b.axis_order, b.axis)
        m = fixed("".join(d[1] for d in b.dof), amc.values[name])
        ours[:, PARENTS[j]] = A @ (c @ m @ c.T) @ A.T
    for leaf in LEAVES:
        b = bones[f"tip_{leaf}"]
        c = fixed(b.axis_order, b.axis)
        m = fixed("".join(d[1] for d in b.dof), amc.values[b.name])
        ours[:, JOINT_NAMES.index(leaf)] = A @ (c @ m @ c.T) @ A.T
    return ours, (rv[:, :3] / SCALE) @ A.T


@pytest.fixture(scope="module")
def rig_map():
    lm = {}
    for j, name in enumerate(JOINT_NAMES):
        kids = _children(j)
        lm[name] = "root" if j == 0 else (f"to_{JOINT_NAMES[kids[0]]}" if kids else f"tip_{name}")
    lm["spine3"] = "to_neck"
    lm.update({"left_foot_tip": "tip_left_foot@end", "right_foot_tip": "tip_right_foot@end",
               "head_top": "tip_head@end", "left_hand_tip": "tip_left_hand@end",
               "right_hand_tip": "tip_right_hand@end"})
    smap = register_skeleton_map(SkeletonMap(name="test_rig_asf", landmarks=lm, required=("to_spine1", "tip_head")),
                                 replace_existing=True)
    yield smap
    unregister_skeleton_map(smap.name)


def test_axis_convention_by_hand():
    """A bone whose axis frame is turned +90 deg about y (local x = global -z): dof rx = +90 turns its direction
    (0, -1, 0) about global -z, to (-1, 0, 0)."""
    bone = AsfBone("b", np.array([0.0, -1.0, 0.0]), 1.0, np.array([0.0, 90.0, 0.0]), "XYZ", ("rx",))
    asf = AsfSkeleton(bones=(bone,),
                      hierarchy={"root": ("b",)}, root_order=("TX", "TY", "TZ", "RX", "RY", "RZ"))
    amc = AmcMotion(frame_numbers=np.array([1]), values={"root": np.zeros((1, 6)), "b": np.array([[90.0]])})
    src = asf_amc_to_source(asf, amc)
    glob, pos = source_fk(src)
    tip = pos[0, 1] + glob[0, 1] @ src.end_sites[1]
    assert np.allclose(tip, [-1.0, 0.0, 0.0], atol=1e-12)


def test_asf_amc_write_read_round_trip(tmp_path):
    """Written ASF/AMC (gz, non-zero axes in four orders, 1- and 2-dof bones, permuted root order, frames from
    37) parse back to the same skeleton and values, and the local rotations follow L = C M C^-1."""
    sk = Skeleton()
    asf = rig_asf(sk)
    amc = rig_amc(asf, n=20)
    write_asf(tmp_path / "rig.asf", asf)
    write_amc(tmp_path / "rig_01.amc.gz", asf, amc)
    asf2 = read_asf(tmp_path / "rig.asf")
    assert [b.name for b in asf2.bones] == [b.name for b in asf.bones]
    for b1, b2 in zip(asf.bones, asf2.bones):
        assert np.allclose(b1.direction, b2.direction) and b1.length == pytest.approx(b2.length)
        assert np.allclose(b1.axis, b2.axis) and b1.axis_order == b2.axis_order and b1.dof == b2.dof
    assert asf2.root_order == asf.root_order and asf2.root_axis_order == "ZYX"
    assert asf2.length_unit_m == pytest.approx(0.0254 / 0.45)
    amc2 = read_amc(tmp_path / "rig_01.amc.gz", asf2)
    assert list(amc2.frame_numbers) == list(range(37, 57))
    for k, v in amc.values.items():
        assert np.allclose(amc2.values[k], v, atol=1e-8)
    src = read_asf_amc(tmp_path / "rig_01.amc.gz", tmp_path / "rig.asf")
    assert src.fps == 120.0 and src.name == "rig_01" and src.num_frames == 20
    want, _ = expected_local(asf, amc)
    glob, _ = source_fk(src)
    g_ours, _ = forward_kinematics(want, sk.offsets)
    # our joint parent(J)'s global rotation is the global rotation of bone to_J
    for j in range(1, NUM_JOINTS):
        bj = src.joint_names.index(f"to_{JOINT_NAMES[j]}")
        assert np.allclose(A @ glob[:, bj] @ A.T, g_ours[:, PARENTS[j]], atol=1e-9)


def test_known_pose_round_trip_through_retargeting(tmp_path, rig_map):
    """An AMC written with a known pose (non-zero ASF axes) gives that pose back on our skeleton at 60 Hz."""
    sk = Skeleton()
    asf = rig_asf(sk)
    amc = rig_amc(asf)
    write_asf(tmp_path / "77.asf", asf)
    write_amc(tmp_path / "77_01.amc", asf, amc)
    seq = load_motion(tmp_path / "77_01.amc")                # finds 77.asf beside it
    assert seq.name == "77_01" and seq.num_frames == 120
    want, root = expected_local(asf, amc)
    want, root = want[::2], root[::2]                         # 60 Hz (the rig is 1.1x: ratio already in root)
    # the loader turned the take to face +x at frame 0 and put frame 0 over the origin: undo that here
    fwd = (want[0, 0] @ [1.0, 0.0, 0.0])
    yaw = np.arctan2(fwd[1], fwd[0])
    rz = rot.rot_z(-yaw)
    want[:, 0] = rz @ want[:, 0]
    root = root @ rz.T
    root[:, :2] -= root[0, :2]
    assert rot.geodesic_angle(seq.local_rot, want).max() < 1e-6
    got = seq.root_translation
    assert np.abs(got[:, :2] - root[:, :2]).max() < 1e-6
    assert np.abs((got[:, 2] - got[0, 2]) - (root[:, 2] - root[0, 2])).max() < 1e-6


# --- strict parsing -------------------------------------------------------------------------------------

ASF_TEXT, AMC_TEXT = TINY_ASF, TINY_AMC


@pytest.mark.parametrize("mutate, line, words", [
    (lambda s: s.split(":hierarchy")[0], 32, "hierarchy"),
    (lambda s: s.replace("     direction 0.34202 -0.939693 0\n     length 7.5", "     length 7.5"), 14, "direction"),
    (lambda s: s.replace("length 7.5", "length seven"), 18, "not numeric"),
    (lambda s: s.replace("dof rx ry rz", "dof rx tx"), 20, "not supported"),
    (lambda s: s.replace("axis 0 0 20  XYZ", "axis 0 0 20  XYW"), 19, "permutation of XYZ"),
    (lambda s: s.replace("order TX TY TZ RX RY RZ", "order TX TY TZ RX RY QQ"), 9, "root order"),
    (lambda s: s.replace("angle deg", "angle grad"), 7, "angle"),
    (lambda s: s.rsplit("  end", 1)[0], 36, "truncated"),
])
def test_malformed_asf_names_file_and_line(tmp_path, mutate, line, words):
    p = tmp_path / "bad.asf"
    p.write_text(mutate(ASF_TEXT))
    with pytest.raises(MotionFileError) as exc:
        read_asf(p)
    assert exc.value.line == line and str(exc.value).startswith(f"{p}:{line}: "), str(exc.value)
    assert words in str(exc.value)


def test_asf_unknown_bone_in_hierarchy_names_field(tmp_path):
    p = tmp_path / "bad.asf"
    p.write_text(ASF_TEXT.replace("femur tibia\n", "femur tibia fibula\n"))
    with pytest.raises(MotionFileError) as exc:
        read_asf(p)
    assert exc.value.field == "hierarchy" and str(exc.value).startswith(f"{p}:hierarchy: ")


@pytest.fixture(scope="module")
def tiny_asf():
    return parse_asf(ASF_TEXT, "tiny.asf")


@pytest.mark.parametrize("mutate, line, words", [
    (lambda s: s.rsplit("\n", 2)[0] + "\n", 10, "missing"),                 # last frame lacks tibia
    (lambda s: s.replace("tibia 34", "tibia 34 1"), 11, "expected 1 values"),
    (lambda s: s.replace("tibia 34", "tibia x"), 11, "not a finite number"),
    (lambda s: s.replace("tibia 34", "fibula 34"), 11, "unknown bone"),
    (lambda s: s.replace("\n6\n", "\n8\n"), 8, "consecutive"),
    (lambda s: s.replace("femur -14 -1 21\ntibia 34", "femur -14 -1 21\nfemur -14 -1 21"), 11, "twice"),
    (lambda s: s.replace("5\nroot", "root", 1), 4, "frame number"),
    (lambda s: s.split("5\n")[0], 3, "no frames"),
])
def test_malformed_amc_names_file_and_line(tmp_path, tiny_asf, mutate, line, words):
    p = tmp_path / "bad.amc"
    p.write_text(mutate(AMC_TEXT))
    with pytest.raises(MotionFileError) as exc:
        read_amc(p, tiny_asf)
    assert exc.value.line == line and str(exc.value).startswith(f"{p}:{line}: "), str(exc.value)
    assert words in str(exc.value)


def test_good_tiny_amc_frame_numbers_not_from_one(tiny_asf):
    amc = parse_amc(AMC_TEXT, tiny_asf, "tiny.amc")
    assert list(amc.frame_numbers) == [5, 6]
    assert np.allclose(amc.values["tibia"][:, 0], [33, 34])


@settings(max_examples=20, deadline=None)
@given(cut=st.integers(min_value=0, max_value=len(AMC_TEXT.rstrip()) - 1))
def test_fuzz_amc_truncation(cut):
    """A cut AMC gives MotionFileError or (AMC declares no frame count) the frames that are complete; a frame cut
    before its last line never passes."""
    tiny = parse_asf(ASF_TEXT, "tiny.asf")
    full = parse_amc(AMC_TEXT, tiny, "full.amc")
    try:
        amc = parse_amc(AMC_TEXT[:cut], tiny, "cut.amc")
    except MotionFileError as err:
        assert str(err).startswith("cut.amc:")
    else:
        k = amc.num_frames
        assert 1 <= k <= full.num_frames
        assert np.allclose(amc.values["femur"], full.values["femur"][:k])   # the last number may be cut short
        assert np.allclose(amc.values["root"], full.values["root"][:k])


@settings(max_examples=20, deadline=None)
@given(cut=st.integers(min_value=0, max_value=ASF_TEXT.index("  end\n", ASF_TEXT.index(":hierarchy"))))
def test_fuzz_asf_truncation(cut):
    with pytest.raises(MotionFileError):
        parse_asf(ASF_TEXT[:cut], "cut.asf")


# --- the real CMU files -------------------------------------------------------------------------------------

@needs_mocap
def test_real_cmu_asf():
    asf = read_asf(MOCAP / "cmu_amc" / "14" / "14.asf")
    assert len(asf.bones) == 30 and asf.length_unit_m == pytest.approx(0.056444, abs=1e-6)
    assert asf.bone("lfemur").axis_order == "XYZ" and np.allclose(asf.bone("lfemur").axis, [0, 0, 20])
    assert asf.bone("lfemur").dof == ("rx", "ry", "rz") and asf.bone("lhipjoint").dof == ()


@needs_mocap
def test_real_trimmed_amc_starts_late():
    src = read_asf_amc(MOCAP / "cmu_amc" / "35" / "35_05.amc.gz")     # 35.asf found beside it
    amc = read_amc(MOCAP / "cmu_amc" / "35" / "35_05.amc.gz", read_asf(MOCAP / "cmu_amc" / "35" / "35.asf"))
    assert amc.frame_numbers[0] == 10 and src.num_frames == len(amc.frame_numbers)
    assert src.kind == "cmu_asf" and src.fps == 120.0


@needs_mocap
def test_real_amc_with_wrong_asf_fails_cleanly(tmp_path):
    with pytest.raises(MotionFileError):
        read_asf_amc(MOCAP / "cmu_amc" / "14" / "14_27.amc.gz", parse_asf(ASF_TEXT, "tiny.asf"))
    (tmp_path / "99_01.amc").write_text(AMC_TEXT)
    with pytest.raises(MotionFileError, match="99.asf"):
        load_motion(tmp_path / "99_01.amc")


def test_retarget_of_tiny_rig_is_refused(tiny_asf):
    amc = parse_amc(AMC_TEXT, tiny_asf, "tiny.amc")
    with pytest.raises(MotionFileError, match="unknown skeleton"):
        retarget(asf_amc_to_source(tiny_asf, amc))
