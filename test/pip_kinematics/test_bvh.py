"""BVH reader/writer (pip_kinematics.core.data.bvh): round trips, strict errors, rest-frame detection, units."""
from __future__ import annotations

import gzip
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data import MotionFileError, load_motion
from pip_kinematics.core.data.bvh import detect_rest_frames, parse_bvh, read_bvh, write_bvh
from pip_kinematics.core.data.retarget import (SkeletonMap, register_skeleton_map, retarget, sole_points,
                                                   unregister_skeleton_map)
from pip_kinematics.core.data.source import ASF_UNIT_M, SourceMotion, axes_to_ros
from pip_kinematics.core.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton
from pip_kinematics.core.paths import mocap_dir  # noqa: E402

MOCAP = mocap_dir()  # $PIP_MOCAP_DIR, else the shared folder beside the checkout
needs_mocap = pytest.mark.shared_data(MOCAP)  # missing: a failure naming PIP_SHARED_DIR

A = axes_to_ros("y")  # source (x left, y up, z forward) -> ours

# --- a rig that is NOT ours: other names, an extra leaf and an extra zero-offset joint, y up, centimetres --------

RIG_NAMES = {
    "pelvis": "Root", "left_hip": "L_Thigh", "right_hip": "R_Thigh", "spine1": "Spine_A", "left_knee": "L_Calf",
    "right_knee": "R_Calf", "spine2": "Spine_B", "left_ankle": "L_Foot", "right_ankle": "R_Foot", "spine3": "Chest",
    "left_foot": "L_Toe", "right_foot": "R_Toe", "neck": "Neck_", "left_collar": "L_Clav", "right_collar": "R_Clav",
    "head": "Head_", "left_shoulder": "L_UpperArm", "right_shoulder": "R_UpperArm", "left_elbow": "L_Forearm",
    "right_elbow": "R_Forearm", "left_wrist": "L_Hand", "right_wrist": "R_Hand", "left_hand": "L_Fingers",
    "right_hand": "R_Fingers",
}
RIG_SCALE_CM = 110.0  # the rig's subject is 1.1x our skeleton, lengths in cm
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation")
ZYX = ("Zrotation", "Yrotation", "Xrotation")
YXZ = ("Yrotation", "Xrotation", "Zrotation")


def rig_source(local_ours: np.ndarray, root_ours: np.ndarray, skeleton: Skeleton, fps: float = 120.0) -> SourceMotion:
    """Our pose (local rotations, root translation in m) expressed on the test rig (y up, cm, other names).

    The rig's rest pose is our T-pose geometry scaled by 1.1 (so its reference pose is its rest), plus two extra
    leaves: ``Jaw`` (no channels) under the head and a zero-offset ``Chest_Twist`` under the chest; bone tips are
    end sites (the head has both a child joint and an end site).
    """
    names = [RIG_NAMES[n] for n in JOINT_NAMES] + ["Jaw", "Chest_Twist"]
    parents = list(PARENTS) + [JOINT_NAMES.index("head"), JOINT_NAMES.index("spine3")]
    offsets = np.zeros((NUM_JOINTS + 2, 3))
    offsets[:NUM_JOINTS] = (skeleton.offsets @ A) * RIG_SCALE_CM  # A^T v, row-wise
    offsets[NUM_JOINTS] = np.array([0.0, -3.0, 8.0])              # jaw
    n = len(local_ours)
    local = np.empty((n, NUM_JOINTS + 2, 3, 3))
    local[:, :NUM_JOINTS] = A.T @ local_ours @ A
    local[:, NUM_JOINTS:] = np.eye(3)
    channels = [ZYX if k % 2 else YXZ for k in range(NUM_JOINTS + 2)]
    channels[0] = ROOT_CHANNELS
    channels[NUM_JOINTS] = ()
    tips_twist = {NUM_JOINTS + 1: np.array([0.0, 5.0, 0.0])}
    lc = JOINT_NAMES.index("left_collar")                         # position channels on a non-root joint
    channels[lc] = ("Xposition", "Yposition", "Zposition") + ZYX
    translations = {0: (root_ours @ A) * RIG_SCALE_CM, lc: np.broadcast_to(offsets[lc], (n, 3)).copy()}
    tips = {JOINT_NAMES.index(j): (np.asarray(v) @ A) * RIG_SCALE_CM for j, v in
            (("left_foot", (0.06, 0.0, 0.0)), ("right_foot", (0.06, 0.0, 0.0)), ("head", (0.0, 0.0, 0.15)),
             ("left_hand", (0.0, 0.08, 0.0)), ("right_hand", (0.0, -0.08, 0.0)))}
    tips.update(tips_twist)
    return SourceMotion(name="rig", path="<rig>", joint_names=tuple(names), parents=tuple(parents), offsets=offsets,
                        local_rot=local, translations=translations, frame_time=1.0 / fps, length_unit_m=0.01,
                        end_sites=tips, channels=tuple(channels), up_axis="y", format="bvh")


def known_pose(n: int = 240, fps: float = 120.0, seed: int = 3):
    """A smooth pose sequence on our skeleton: every joint swings (up to ~0.5 rad), the pelvis walks forward;
    at frame 0 the pelvis is unrotated (faces +x) and at x = y = 0."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    amp = rng.uniform(-0.5, 0.5, (NUM_JOINTS, 3))
    freq = rng.uniform(0.3, 1.2, (NUM_JOINTS, 3))
    phase = rng.uniform(0, 2 * np.pi, (NUM_JOINTS, 3))
    rv = amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    rv[:, 0] = amp[0] * np.sin(2 * np.pi * freq[0] * t[:, None])            # zero at t = 0
    local = rot.axis_angle_to_matrix(rv)
    root = np.stack([0.6 * t, 0.05 * np.sin(2 * np.pi * 0.5 * t), 0.95 + 0.03 * np.sin(2 * np.pi * t)], axis=1)
    return local, root


@pytest.fixture(scope="module")
def rig_map():
    smap = SkeletonMap(
        name="test_rig_bvh",
        landmarks={**RIG_NAMES, "left_foot_tip": "L_Toe@end", "right_foot_tip": "R_Toe@end",
                   "head_top": "Head_@end", "left_hand_tip": "L_Fingers@end", "right_hand_tip": "R_Fingers@end"},
        required=("Root", "L_Thigh", "R_Thigh", "Chest_Twist"))
    register_skeleton_map(smap, replace_existing=True)
    yield smap
    unregister_skeleton_map(smap.name)


def test_write_read_round_trip_any_channel_order(tmp_path):
    """Local rotations and translations come back (ZYX / YXZ orders, positions in cm, a joint with position
    channels, a joint without channels, gzip by name)."""
    sk = Skeleton()
    local, root = known_pose(n=30)
    src = rig_source(local, root, sk)
    for name in ("rig.bvh", "rig.bvh.gz"):
        path = tmp_path / name
        write_bvh(path, src, precision=12)
        back = read_bvh(path, length_unit_m=0.01)
        perm = [back.joint_names.index(nm) for nm in src.joint_names]   # the file is in depth-first order
        assert sorted(back.joint_names) == sorted(src.joint_names)
        parent_name = {nm: (back.joint_names[p] if p >= 0 else None) for nm, p in zip(back.joint_names, back.parents)}
        assert all(parent_name[nm] == (src.joint_names[p] if p >= 0 else None)
                   for nm, p in zip(src.joint_names, src.parents))
        assert [back.channels[k] for k in perm] == list(src.channels)
        assert np.allclose(back.offsets[perm], src.offsets)
        assert np.allclose(back.local_rot[:, perm], src.local_rot, atol=1e-9)
        assert {src.joint_names[j] for j in src.translations} == {back.joint_names[j] for j in back.translations}
        for j in src.translations:
            assert np.allclose(back.translations[perm[j]], src.translations[j], atol=1e-8)
        assert back.frame_time == pytest.approx(src.frame_time)
        assert back.rest_frames == 0 and back.reference_frame is None
    assert (tmp_path / "rig.bvh.gz").read_bytes()[:2] == b"\x1f\x8b"


def test_gzip_detected_by_magic_bytes_not_name(tmp_path):
    src = rig_source(*known_pose(n=5), Skeleton())
    write_bvh(tmp_path / "a.bvh", src)
    data = (tmp_path / "a.bvh").read_bytes()
    (tmp_path / "zipped_but_named.bvh").write_bytes(gzip.compress(data))
    (tmp_path / "plain_but_named.bvh.gz").write_bytes(data)
    a = read_bvh(tmp_path / "zipped_but_named.bvh")
    b = read_bvh(tmp_path / "plain_but_named.bvh.gz")
    assert np.allclose(a.local_rot, b.local_rot)


def test_known_pose_round_trip_through_retargeting(tmp_path, rig_map):
    """A take written on another rig (y up, cm, 1.1x taller, ZYX/YXZ, 120 Hz) gives our pose back at 60 Hz:
    rotations to 1e-6 rad, translation scaled by the leg-length ratio (1/1.1) to 1e-6 m."""
    sk = Skeleton()
    local, root = known_pose()
    path = tmp_path / "take_07.bvh"
    write_bvh(path, rig_source(local, root, sk), precision=12)
    seq = load_motion(path)
    assert seq.name == "take_07" and seq.fps == 60.0
    assert seq.num_frames == 120                                  # 240 frames at 120 Hz -> every second one
    err = rot.geodesic_angle(seq.local_rot, local[::2])
    assert err.max() < 1e-6
    want = root[::2]
    got = seq.root_translation
    assert np.abs(got[:, :2] - want[:, :2]).max() < 1e-6        # heading 0 and x = y = 0 at frame 0 already
    assert np.abs((got[:, 2] - got[0, 2]) - (want[:, 2] - want[0, 2])).max() < 1e-6
    # the floor: the lowest sole points are at z = 0 (5th percentile)
    low = sole_points(sk, seq.global_rot, seq.positions)[..., 2].reshape(seq.num_frames, -1).min(axis=1)
    assert abs(np.percentile(low, 5)) < 1e-9


def test_other_height_scales_translation(tmp_path, rig_map):
    local, root = known_pose(n=60)
    path = tmp_path / "tall.bvh"
    write_bvh(path, rig_source(local, root, Skeleton()), precision=12)
    tall = load_motion(path, height_m=1.9)
    ratio = 1.9 / 1.75
    assert np.allclose(tall.local_rot, local[::2], atol=1e-6)
    d = tall.root_translation[-1, :2] - tall.root_translation[0, :2]
    assert np.allclose(d, ratio * (root[-2, :2] - root[0, :2]), atol=1e-6)


# --- strict parsing ---------------------------------------------------------------------------------------

SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Leg
  {
    OFFSET 0 -40 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 1 2 3
1 90 0 0 1 0 2 3 4
2 90 0 0 2 0 3 4 5
"""


def _write(tmp_path: Path, text: str, name: str = "bad.bvh") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("mutate, line, words", [
    (lambda s: s.split("MOTION")[0], 15, "no MOTION"),                                   # missing MOTION
    (lambda s: s.rsplit("\n", 2)[0] + "\n", 20, "truncated"),                             # a frame short
    (lambda s: s.replace("1 90 0 0 1 0 2 3 4", "1 90 0 0 1 0 2 3"), 20, "expected 9 values"),
    (lambda s: s.replace("1 90 0 0 1 0 2 3 4", "1 90 0 0 1 0 2 3 x4"), 20, "not a finite number"),
    (lambda s: s.replace("1 90 0 0 1 0 2 3 4", "1 90 0 0 1 0 2 3 nan"), 20, "not a finite number"),
    (lambda s: s.replace("Frame Time: 0.0333333", "Frame Time: -1"), 18, "positive"),
    (lambda s: s.replace("Frames: 3", "Frames: three"), 17, "not an integer"),
    (lambda s: s.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"), 9, "unknown channel"),
    (lambda s: s.replace("OFFSET 0 -40 0\n    CHANNELS", "OFFSET 0 -4o 0\n    CHANNELS"), 8, "not a number"),
    (lambda s: s.replace("  }\n}\nMOTION", "  }\nMOTION"), 15, "unexpected end"),        # unbalanced braces
    (lambda s: s.replace("ROOT Hips", "ROOT"), 2, "name"),
    (lambda s: s + "3 90 0 0 3 0 4 5 6\n", 22, "more data lines"),
])
def test_malformed_bvh_names_file_and_line(tmp_path, mutate, line, words):
    p = _write(tmp_path, mutate(SMALL))
    with pytest.raises(MotionFileError) as exc:
        read_bvh(p)
    err = exc.value
    assert err.path == str(p) and err.line == line, str(err)
    assert str(err).startswith(f"{p}:{line}: ")
    assert words in str(err)
    assert "\n" not in str(err)


def test_good_small_bvh_and_blank_lines(tmp_path):
    src = read_bvh(_write(tmp_path, SMALL.replace("MOTION", "MOTION", 1) + "\n\n", "ok.bvh"))
    assert src.num_frames == 3 and src.fps == pytest.approx(30.0, rel=1e-4)
    # Zrotation Xrotation Yrotation = intrinsic ZXY
    want = rot.euler_to_matrix(np.radians([2.0, 3.0, 4.0]), "ZXY")
    assert np.allclose(src.local_rot[1, 1], want)
    assert np.allclose(src.translations[0][2], [2, 90, 0])


def test_truncated_gzip_and_garbage(tmp_path):
    data = gzip.compress(SMALL.encode())
    (tmp_path / "cut.bvh.gz").write_bytes(data[: len(data) // 2])
    with pytest.raises(MotionFileError, match="gzip"):
        read_bvh(tmp_path / "cut.bvh.gz")
    (tmp_path / "bin.bvh").write_bytes(bytes(range(256)))
    with pytest.raises(MotionFileError):
        read_bvh(tmp_path / "bin.bvh")
    with pytest.raises(MotionFileError, match="cannot read"):
        read_bvh(tmp_path / "missing.bvh")


@settings(max_examples=25, deadline=None)
@given(cut=st.integers(min_value=0, max_value=len(SMALL.rstrip()) - 1))
def test_fuzz_truncation_raises_motion_file_error(cut):
    """Any truncation gives MotionFileError (never another exception); a cut before the last frame's line
    always does (a cut inside the last number cannot be told from a shorter number)."""
    text = SMALL[:cut]
    last_line_start = SMALL.rstrip().rfind("\n") + 1
    try:
        parse_bvh(text, "cut.bvh")
    except MotionFileError as err:
        assert str(err).startswith("cut.bvh:")
    else:
        assert cut > last_line_start


@settings(max_examples=25, deadline=None)
@given(data=st.binary(max_size=300) | st.text(max_size=300))
def test_fuzz_garbage_raises_motion_file_error(data):
    text = data.decode("latin-1") if isinstance(data, bytes) else data
    with pytest.raises(MotionFileError):
        parse_bvh(text, "garbage.bvh")


# --- rest frames and units ----------------------------------------------------------------------------------

def test_detect_added_tpose_frame_and_blend():
    local, root = known_pose(n=200)
    src = rig_source(local, root, Skeleton())
    assert detect_rest_frames(src) == (0, None)
    lr = src.local_rot.copy()
    lr[0] = np.eye(3)                                            # an added T-pose frame
    assert detect_rest_frames(replace(src, local_rot=lr)) == (1, 0)
    k = 5                                                        # plus a fast blend into frame k
    w = np.linspace(0.0, 1.0, k + 1)[1:-1]
    rv0 = rot.matrix_to_axis_angle(src.local_rot[k])
    for i, wi in enumerate(w, start=1):
        lr[i] = rot.axis_angle_to_matrix(wi * rv0)
    rest, ref = detect_rest_frames(replace(src, local_rot=lr))
    assert ref == 0 and k - 2 <= rest <= k


@needs_mocap
@pytest.mark.parametrize("rel, kind, unit, rest, ref", [
    ("cmu_bvh/07_10.bvh.gz", "cmu_daz_bvh", 0.01, 8, 0),
    ("cmu_bvh_31joint/06_09.bvh.gz", "cmu_motionbuilder_bvh", ASF_UNIT_M, 1, 0),
    ("cmu_bvh_3dsmax/131_01.bvh.gz", "cmu_3dsmax_bvh", ASF_UNIT_M, 0, None),
])
def test_real_bvh_variants(rel, kind, unit, rest, ref):
    src = read_bvh(MOCAP / rel)
    assert src.kind == kind
    assert src.length_unit_m == pytest.approx(unit)              # inferred from the leg length
    assert (src.rest_frames, src.reference_frame) == (rest, ref)
    assert src.fps == 120.0


def test_unit_inference_for_metres_and_millimetres(tmp_path, rig_map):
    src = rig_source(*known_pose(n=5), Skeleton())
    for unit, factor in ((1.0, 0.01), (0.001, 10.0)):
        scaled = replace(src, offsets=src.offsets * factor, end_sites={j: v * factor for j, v in src.end_sites.items()},
                         translations={j: t * factor for j, t in src.translations.items()})
        write_bvh(tmp_path / "u.bvh", scaled, precision=12)
        assert read_bvh(tmp_path / "u.bvh").length_unit_m == unit


def test_retarget_rejects_unknown_skeleton(tmp_path):
    p = _write(tmp_path, SMALL, "tiny.bvh")
    with pytest.raises(MotionFileError, match="unknown skeleton"):
        retarget(read_bvh(p))


def test_motion_file_error_is_one_line_and_picklable():
    import pickle

    e = MotionFileError("a/b.bvh", 12, "bad\nvalue")
    assert str(e) == "a/b.bvh:12: bad value" and isinstance(e, ValueError)
    f = MotionFileError("x.npz", None, "missing", field="poses")
    assert str(f) == "x.npz:poses: missing" and str(MotionFileError("y.pkl", problem="empty")) == "y.pkl: empty"
    for err in (e, f):
        back = pickle.loads(pickle.dumps(err))
        assert str(back) == str(err) and back.field == err.field and back.line == err.line


# --- hostile input (issue 14): absurd values and non-regular files, refused with the line ------------------

@pytest.mark.parametrize("old, new, line, words", [
    ("Frame Time: 0.0333333", "Frame Time: 1e-300", 18, r"outside \[1/2000, 1\] s"),
    ("Frame Time: 0.0333333", "Frame Time: 2", 18, r"outside \[1/2000, 1\] s"),
    ("1 90 0 0 1 0 2 3 4", "1e308 90 0 0 1 0 2 3 4", 20, "beyond the physical bound"),
    ("1 90 0 0 1 0 2 3 4", "1 90 0 0 1 0 2 3 1e6", 20, "beyond the bound of 100000 deg"),
    ("OFFSET 0 -40 0\n    CHANNELS", "OFFSET 0 -4e9 0\n    CHANNELS", 8, "beyond any physical bone"),
    ("Frames: 3", "Frames: 1000000000", 17, "joint-frames"),
])
def test_absurd_values_are_refused_with_the_line(tmp_path, old, new, line, words):
    p = _write(tmp_path, SMALL.replace(old, new))
    with pytest.raises(MotionFileError, match=words) as info:
        read_bvh(p)
    assert info.value.line == line and "\n" not in str(info.value)


def test_position_bound_applies_after_the_unit(tmp_path):
    """2e5 cm = 2 km passes; 2e6 cm = 20 km is beyond MAX_TRANSLATION_M (the unit is cm for this 0.8 m leg)."""
    ok = read_bvh(_write(tmp_path, SMALL.replace("1 90 0 0 1 0", "2e5 90 0 0 1 0"), "ok.bvh"), length_unit_m=0.01)
    assert ok.translations[0][1, 0] == 2e5
    with pytest.raises(MotionFileError, match="2e\\+06 cm|20000 m"):
        read_bvh(_write(tmp_path, SMALL.replace("1 90 0 0 1 0", "2e6 90 0 0 1 0")), length_unit_m=0.01)


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "directory"])
def test_non_regular_file_is_refused_without_reading(tmp_path, kind):
    p = tmp_path / "x.bvh"
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "dev_zero":
        p.symlink_to("/dev/zero")
    else:
        p.mkdir()
    with pytest.raises(MotionFileError, match="not a regular file"):
        read_bvh(p)
