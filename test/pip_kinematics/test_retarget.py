"""Retargeting onto our skeleton, resampling, the skeleton-map registry and load_motion on the real CMU takes.

The real-data checks need ../shared/data/mocap (skipped without it). Each take is loaded once per session
(``_load`` is cached) and only the takes a check needs are loaded.
"""
from __future__ import annotations

import functools
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data import MotionFileError, load_motion, load_source
from pip_kinematics.core.data.registry import register_reader, take_name
from pip_kinematics.core.data.resample import resample_linear, resample_rotations, resample_times
from pip_kinematics.core.data.retarget import (SkeletonMap, _runs, _smooth, find_skeleton_map, register_skeleton_map,
                                                   retarget, skeleton_maps, sole_points, unregister_skeleton_map)
from pip_kinematics.core.data.source import axes_to_ros, source_fk
from pip_kinematics.core.body.skeleton import JOINT_NAMES
from pip_kinematics.core.paths import mocap_dir  # noqa: E402

MOCAP = mocap_dir()  # $PIP_MOCAP_DIR, else the shared folder beside the checkout
needs_mocap = pytest.mark.shared_data(MOCAP)  # missing: a failure naming PIP_SHARED_DIR

WALKS = ("cmu_bvh/07_09.bvh.gz", "cmu_bvh/07_10.bvh.gz", "cmu_bvh/07_11.bvh.gz", "cmu_bvh/02_01.bvh.gz",
         "cmu_amc/35/35_05.amc.gz", "cmu_amc/39/39_03.amc.gz")
SITS = ("14_27", "14_28", "14_29", "14_30")
U_CONTACT = 0.008  # m/frame at 60 Hz: the contact label's threshold (docs/kinematics.md#training-data-synthesis)


@functools.lru_cache(maxsize=None)
def _load(rel: str, keep_rest_frame: bool = False):
    """(sequence, RetargetInfo, SourceMotion) of a shared take, loaded once per session."""
    src = load_source(MOCAP / rel)
    seq, info = retarget(src, keep_rest_frame=keep_rest_frame, return_info=True, name=take_name(rel))
    return seq, info, src


def _source_points(src, names: dict[str, str]) -> dict[str, np.ndarray]:
    """Source joint positions (N, 3) in z-up metres for {key: source joint name} (rest frames dropped)."""
    take = src.frames(src.rest_frames)
    _, pos = source_fk(take)
    pos = pos @ axes_to_ros(find_skeleton_map(src.joint_names).up_axis).T * src.length_unit_m
    return {k: pos[:, src.joint_names.index(v)] for k, v in names.items()}


def _segments(mask: np.ndarray, min_len: int, merge_gap: int) -> list[tuple[int, int]]:
    return [(a, b) for a, b in _runs(mask, merge_gap) if b - a >= min_len]


def foot_slides(seq, *, u: float = U_CONTACT, band: float = 0.025, sigma: float = 1.5, min_len: int = 4,
                merge_gap: int = 2) -> list[float]:
    """Horizontal slide (m) of each foot joint (10, 11) over each contact step.

    Contact: the foot joint's speed < ``u`` m/frame and its height within ``band`` of its low level (5th
    percentile); positions smoothed with a ``sigma``-frame Gaussian first (the CMU markers jitter by up to
    5 mm/frame, which is noise, not skating); runs split by at most ``merge_gap`` frames are one step; steps cut
    by the take's first or last frame are incomplete and left out. Slide = |end - start| horizontally.
    """
    out = []
    n = seq.num_frames
    for foot in (10, 11):
        x = _smooth(seq.positions[:, foot], sigma)
        v = np.r_[np.inf, np.linalg.norm(np.diff(x, axis=0), axis=1)]
        mask = (v < u) & (x[:, 2] < np.percentile(x[:, 2], 5) + band)
        out += [float(np.linalg.norm(x[b - 1, :2] - x[a, :2])) for a, b in _segments(mask, min_len, merge_gap)
                if a > 1 and b < n - 1]
    return out


def quiet_standing(seq, vmax: float = 0.05) -> np.ndarray:
    """Frames where pelvis and feet move < ``vmax`` m/s (smoothed) and the pelvis is at standing height."""
    p = seq.positions
    ps = _smooth(p.reshape(len(p), -1), 2.0).reshape(p.shape)
    v = np.linalg.norm(np.gradient(ps[:, [0, 10, 11]], axis=0), axis=-1).max(axis=1) * seq.fps
    z = p[:, 0, 2]
    return (v < vmax) & (z > np.percentile(z, 95) - 0.05)


def _tilt_deg(v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(-v[..., 2] / np.linalg.norm(v, axis=-1), -1.0, 1.0)))


# --- conversions of the shared folders -----------------------------------------------------------------------

@needs_mocap
@pytest.mark.parametrize("rel, kind", [
    ("cmu_bvh/07_10.bvh.gz", "cmu_daz_bvh"),
    ("cmu_bvh_31joint/06_09.bvh.gz", "cmu_motionbuilder_bvh"),
    ("cmu_bvh_3dsmax/131_01.bvh.gz", "cmu_3dsmax_bvh"),
    ("cmu_amc/14/14_21.amc.gz", "cmu_asf"),
    ("cmu_amc/14/14_27.amc.gz", "cmu_asf"),
])
def test_take_of_each_folder_converts(rel, kind):
    seq, info, src = _load(rel)
    assert info.skeleton_map == kind
    assert seq.name == take_name(rel) and seq.fps == 60.0
    n_motion = src.num_frames - src.rest_frames
    assert seq.num_frames == (n_motion - 1) // 2 + 1                     # 120 Hz -> 60 Hz grid
    assert np.all(np.isfinite(seq.positions))
    fwd = seq.global_rot[0, 0][:, 0]
    assert abs(np.degrees(np.arctan2(fwd[1], fwd[0]))) < 1e-6           # faces +x at frame 0
    assert np.allclose(seq.root_translation[0, :2], 0.0)                 # pelvis over the origin at frame 0
    low = sole_points(seq.skeleton, seq.global_rot, seq.positions)[..., 2].reshape(seq.num_frames, -1).min(1)
    assert abs(np.percentile(low, 5)) < 1e-9                             # floor at z = 0
    assert np.median(seq.positions[:, 15, 2] - seq.positions[:, 0, 2]) > 0.3   # head above pelvis
    assert 0.85 < info.translation_scale < 1.15 and 0.8 < info.leg_ratio < 1.25


@needs_mocap
def test_load_motion_public_entry_and_heights():
    seq = load_motion(MOCAP / "cmu_bvh" / "07_10.bvh.gz", height_m=1.6)
    assert seq.name == "07_10" and seq.skeleton.height_m == 1.6
    ref, _, _ = _load("cmu_bvh/07_10.bvh.gz")
    assert seq.num_frames == ref.num_frames
    err = np.degrees(rot.geodesic_angle(seq.local_rot, ref.local_rot))
    legs = [1, 2, 4, 5, 7, 8]                                             # foot planting IK works in metres
    assert np.delete(err, legs, axis=1).max() < 1e-6 and err[:, legs].max() < 6.0   # same pose, other size
    assert seq.positions[:, 15, 2].max() < ref.positions[:, 15, 2].max()
    kept = load_motion(MOCAP / "cmu_bvh" / "07_10.bvh.gz", keep_rest_frame=True)
    assert kept.num_frames == ref.num_frames + 4                          # the T-pose + 7 blend frames at 120 Hz


# --- rest poses ---------------------------------------------------------------------------------------------

@needs_mocap
def test_tpose_frame_of_31joint_bvh_is_identity():
    seq, info, _ = _load("cmu_bvh_31joint/06_09.bvh.gz", keep_rest_frame=True)
    assert info.reference == "tpose_frame" and info.dropped_frames == 0
    ang = np.degrees(np.linalg.norm(rot.matrix_to_axis_angle(seq.local_rot[0]), axis=-1))
    assert ang.max() < 2.0, dict(zip(JOINT_NAMES, ang.round(2)))


@needs_mocap
def test_straightened_rest_pose_matches_the_converters_tpose():
    """Not circular: the reference built from the 31-joint REST pose (legs swung straight down, arms out) is
    compared with the converter's own T-pose frame. Legs agree within 2 deg; arms within 10 (the converter
    lowers them 8 deg); neck/head are not straightened (the converter tilts them by 16-21 deg). (The flat-feet
    re-pitch is off here: it deliberately moves the ankle reference to the take's flat stance.)"""
    _, _, src = _load("cmu_bvh_31joint/06_09.bvh.gz", keep_rest_frame=True)
    smap = replace(find_skeleton_map(src.joint_names), use_tpose_frame=False)
    seq = retarget(src, smap=smap, keep_rest_frame=True, flat_feet=False)
    ang = dict(zip(JOINT_NAMES, np.degrees(np.linalg.norm(rot.matrix_to_axis_angle(seq.local_rot[0]), axis=-1))))
    for j in ("left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "spine1", "spine2"):
        assert ang[j] < 2.0, (j, ang[j])
    for j in ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow"):
        assert ang[j] < 10.0, (j, ang[j])


@needs_mocap
def test_quiet_standing_legs():
    """Quiet standing at the start of 14_27: the hip -> ankle lines are vertical within 5 deg in the frontal
    plane, and their total tilt equals the source's within 4 deg (the CMU fits themselves stand with the knees
    bent ~30 deg and the ankles ~12 cm behind the hip joints: 8-10 deg of sagittal tilt that is data, not
    retargeting; our rest pose adds its own 6 deg knee bend)."""
    seq, _, src = _load("cmu_amc/14/14_27.amc.gz")
    q = quiet_standing(seq)
    assert q[:10].all() and q.sum() >= 10
    sp = _source_points(src, {"lh": "lfemur", "la": "lfoot", "rh": "rfemur", "ra": "rfoot"})
    idx = np.flatnonzero(q)
    p = seq.positions[idx]
    lateral_axis = seq.global_rot[idx, 0][:, :, 1]
    for (h, a), (sh, sa) in (((1, 7), ("lh", "la")), ((2, 8), ("rh", "ra"))):
        leg = p[:, a] - p[:, h]
        lateral = np.degrees(np.arctan2(np.sum(leg * lateral_axis, axis=1), -leg[:, 2]))
        assert np.abs(lateral).max() < 5.0
        src_leg = sp[sa][2 * idx] - sp[sh][2 * idx]
        assert abs(_tilt_deg(leg).mean() - _tilt_deg(src_leg).mean()) < 4.0


# --- translation: sitting, stairs, walking ------------------------------------------------------------------

def _drop(z: np.ndarray) -> float:
    """Standing height minus seated height: 90th minus 5th percentile."""
    return float(np.percentile(z, 90) - np.percentile(z, 5))


@needs_mocap
@pytest.mark.parametrize("take", [t for t in SITS if (MOCAP / "cmu_amc" / "14" / f"{t}.amc.gz").exists()])
def test_sitting_pelvis_drop_follows_the_source(take):
    """Pelvis drop = source drop x leg-length ratio within 2 cm. The source drop is that of its hip joint
    centre (our pelvis is placed from it: pelvis joints differ between rigs -- CMU's root is 4 cm behind the
    hips, ours 1.7 cm in front -- so when the pelvis tilts back on the stool their drops differ by 2-3 cm); the
    source ROOT's drop is matched within 3.5 cm."""
    seq, info, src = _load(f"cmu_amc/14/{take}.amc.gz")
    sp = _source_points(src, {"root": "root", "lh": "lfemur", "rh": "rfemur"})
    hip_drop = _drop(0.5 * (sp["lh"][:, 2] + sp["rh"][:, 2]))
    ours = _drop(seq.root_translation[:, 2])
    assert abs(ours - info.leg_ratio * hip_drop) < 0.02, (ours, info.leg_ratio * hip_drop)
    assert abs(ours - info.leg_ratio * _drop(sp["root"][:, 2])) < 0.035
    assert hip_drop > 0.09                                                # it is a sitting take


@needs_mocap
def test_stairs_pelvis_rise_matches_stance_foot_rise():
    seq, _, _ = _load("cmu_amc/14/14_21.amc.gz")
    p = seq.positions
    z = p[:, 0, 2]
    start = slice(0, 30)
    top = z >= z.max() - 0.03
    stance = np.minimum(p[:, 10, 2], p[:, 11, 2])                         # the lower foot carries the body
    pelvis_rise = np.median(z[top]) - np.median(z[start])
    foot_rise = np.median(stance[top]) - np.median(stance[start])
    assert pelvis_rise > 0.4                                              # three steps up
    assert abs(pelvis_rise - foot_rise) < 0.05, (pelvis_rise, foot_rise)


@needs_mocap
@pytest.mark.parametrize("rel", WALKS)
def test_walking_feet_do_not_slide(rel):
    seq, info, _ = _load(rel)
    slides = foot_slides(seq)
    assert len(slides) >= 2                                               # the check is not vacuous
    assert max(slides) < 0.01, [round(s * 100, 2) for s in slides]


@needs_mocap
def test_cleanup_is_what_removes_the_source_skating():
    """Without the clean-up the CMU take skates by centimetres (so the clean-up is needed, and the check above
    would catch its loss)."""
    _, _, src = _load("cmu_amc/35/35_05.amc.gz")
    raw = retarget(src, fit_translation_scale=False, plant_feet=False)
    assert max(foot_slides(raw)) > 0.02


# --- resampling ------------------------------------------------------------------------------------------------

def test_resample_matches_scipy_slerp_and_decimates_exactly():
    rng = np.random.default_rng(0)
    n, j = 50, 3
    r = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.2, (n * j, 3)).reshape(n, j, 3), axis=0).reshape(-1, 3))
    mats = r.as_matrix().reshape(n, j, 3, 3)
    out = resample_rotations(mats, 100.0, 60.0)
    t_src = np.arange(n) / 100.0
    t_dst = resample_times(n, 100.0, 60.0) / 100.0
    assert len(out) == 30 and t_dst[-1] <= t_src[-1]
    for k in range(j):
        ref = Slerp(t_src, Rotation.from_matrix(mats[:, k]))(t_dst).as_matrix()
        assert np.allclose(out[:, k], ref, atol=1e-9)
    dec = resample_rotations(mats, 120.0, 60.0)
    assert np.array_equal(dec, mats[::2])
    x = rng.normal(size=(n, 3))
    assert np.allclose(resample_linear(x, 120.0, 60.0), x[::2])
    lin = resample_linear(np.arange(10.0)[:, None], 30.0, 60.0)
    assert np.allclose(lin[:, 0], np.arange(19) / 2.0)


# --- registry --------------------------------------------------------------------------------------------------

def test_registry_and_validation():
    names = set(skeleton_maps())
    assert {"cmu_daz_bvh", "cmu_motionbuilder_bvh", "cmu_3dsmax_bvh", "cmu_asf"} <= names
    with pytest.raises(ValueError, match="registered already"):
        register_skeleton_map(skeleton_maps()["cmu_asf"])
    with pytest.raises(ValueError, match="unknown target"):
        SkeletonMap(name="x", landmarks={"pelvis": "a", "left_hip": "b", "right_hip": "c", "tail": "d"})
    with pytest.raises(ValueError, match="must be mapped"):
        SkeletonMap(name="x", landmarks={"pelvis": "a"})
    smap = register_skeleton_map(SkeletonMap(name="tmp_rig", landmarks={"pelvis": "P", "left_hip": "LH",
                                                                         "right_hip": "RH"}))
    try:
        assert find_skeleton_map(["P", "LH", "RH", "other"]) is smap
        assert find_skeleton_map(["P", "LH"]) is None
    finally:
        unregister_skeleton_map("tmp_rig")
    assert find_skeleton_map(["P", "LH", "RH"]) is None


def test_unknown_extension_and_custom_reader(tmp_path):
    with pytest.raises(MotionFileError, match="unknown motion file type"):
        load_motion(tmp_path / "x.c3d")
    seen = {}

    def fake(path, **kw):
        seen.update(kw, path=path)
        return "ok"

    register_reader(".fake", fake, replace=True)
    assert load_motion(tmp_path / "a.fake", height_m=1.6) == "ok" and seen["height_m"] == 1.6
