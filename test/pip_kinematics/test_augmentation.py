"""Training augmentation beyond mirrors and holds: time warping, other bodies (segment proportions), random heading;
the cache copies they make and the training's choice of them (docs/kinematics.md#augmentation)."""
from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

from pip_kinematics.core.body.skeleton import IMU_JOINTS, SEGMENT_GROUPS, Skeleton
from pip_kinematics.core.data import body_variants
from pip_kinematics.core.data.cache import build_cache, load_cache
from pip_kinematics.core.data.synthesis import (TIME_WARP_RANGE, draw_time_warp, make_labels, synthesize_imu,
                                                time_warp, with_body)
from pip_kinematics.core.learning.training import TrainConfig, make_batch, prepare_takes
from pip_kinematics.core.nets.network_io import network_input

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_motion import fake_loader, standing_motion, walking_motion  # noqa: E402
from test_cache import make_data_root  # noqa: E402


def test_segment_scale_changes_only_its_bones_and_keeps_the_soles_on_the_floor():
    ours = Skeleton(1.75)
    long_legs = Skeleton(1.75, (("thigh", 1.1), ("shank", 1.05)))
    assert long_legs != ours and long_legs.scale == ours.scale
    changed = np.flatnonzero(np.any(long_legs.offsets != ours.offsets, axis=1))
    assert set(changed) == set(SEGMENT_GROUPS["thigh"] + SEGMENT_GROUPS["shank"])
    np.testing.assert_allclose(long_legs.offsets[4], 1.1 * ours.offsets[4])
    for sk in (ours, long_legs, Skeleton(1.6, (("trunk", 0.95), ("hip_width", 1.08)))):
        rest = sk.rest_positions                   # ankle at the ankle height, toe bases above the sole
        np.testing.assert_allclose(rest[[7, 8], 2], sk.ankle_height, atol=1e-12)
    assert long_legs.pelvis_height > ours.pelvis_height + 0.04
    assert Skeleton(1.75, ()).pelvis_height == ours.pelvis_height      # the uniform rule is unchanged
    for bad in ((("tail", 1.0),), (("thigh", 1.0), ("thigh", 1.1)), (("thigh", 3.0),), (("thigh", float("nan")),)):
        with pytest.raises(ValueError, match="segment_scale"):
            Skeleton(1.75, bad)


def test_body_draws_are_seeded_and_within_the_stated_ranges():
    fm = body_variants.sex_proportions()
    assert 0.85 < fm["thigh"] < 0.9                    # de Leva: female thigh 21.2 % of stature, male 24.3 %
    assert all(0.85 < v < 1.05 for v in fm.values())
    draws = [body_variants.draw_body(np.random.default_rng(k), fm) for k in range(200)]
    again = body_variants.draw_body(np.random.default_rng(7), fm)
    assert again[0] == draws[7][0] and again[1] == draws[7][1]
    heights = np.array([d["height_m"] for _, d in draws])
    assert body_variants.HEIGHT_RANGE_M[0] <= heights.min() < 1.55 and 1.9 < heights.max() <= 1.95
    for sk, d in draws:
        assert set(d["segment_scale"]) == set(SEGMENT_GROUPS) and sk.height_m == d["height_m"]
        for g, f in d["segment_scale"].items():
            sd = body_variants.INDIVIDUAL_SD if g in body_variants.GROUP_ROWS else body_variants.WIDTH_SD
            sex = 1.0 + d["sex_blend"] * (fm[g] - 1.0) if g in fm else 1.0
            assert np.exp(-2 * sd) - 1e-6 <= f / sex <= np.exp(2 * sd) + 1e-6
    json.dumps([d for _, d in draws])                  # plain data for the cache index


def test_with_body_keeps_orientations_and_moves_the_sensors_with_the_bones():
    seq = walking_motion(240)
    tall = Skeleton(1.9, (("thigh", 1.05), ("forearm", 1.08)))
    other = with_body(seq, tall)
    np.testing.assert_array_equal(other.local_rot, seq.local_rot)
    np.testing.assert_allclose(other.root_translation, seq.root_translation * tall.pelvis_height / seq.skeleton.pelvis_height)
    a, b = synthesize_imu(seq), synthesize_imu(other)
    np.testing.assert_allclose(b.orientation, a.orientation, atol=1e-12)     # same bone orientations
    ratio = np.linalg.norm(b.free_acceleration, axis=-1).mean(0) / np.linalg.norm(a.free_acceleration, axis=-1).mean(0)
    assert np.all(ratio > 1.02) and np.all(ratio < 1.3)                     # a bigger body: bigger accelerations
    low = make_labels(seq).contact.mean()
    assert abs(make_labels(other).contact.mean() - low) < 0.25               # the same gait on the floor


def test_time_warp_replays_the_motion_faster_or_slower():
    seq = walking_motion(241)
    fast = time_warp(seq, 2.0)
    assert fast.num_frames == 121
    np.testing.assert_allclose(fast.local_rot, seq.local_rot[::2], atol=1e-12)
    np.testing.assert_allclose(fast.root_translation, seq.root_translation[::2], atol=1e-12)
    slow = time_warp(seq, 0.8)
    assert slow.num_frames == 301
    v = np.linalg.norm(np.diff(seq.root_translation[:, :2], axis=0), axis=1).mean()
    v_slow = np.linalg.norm(np.diff(slow.root_translation[:, :2], axis=0), axis=1).mean()
    assert v_slow == pytest.approx(0.8 * v, rel=0.01)
    same = time_warp(seq, 1.0)
    np.testing.assert_allclose(same.local_rot, seq.local_rot, atol=1e-12)
    for bad in (0.0, -1.0, float("inf"), 10.0):
        with pytest.raises(ValueError, match="speed"):
            time_warp(seq, bad)
    speeds = np.array([draw_time_warp(np.random.default_rng(k)) for k in range(300)])
    assert TIME_WARP_RANGE[0] <= speeds.min() < 0.83 and 1.2 < speeds.max() <= TIME_WARP_RANGE[1]
    assert np.all(np.abs(np.log(speeds)) >= np.log(1.05) - 1e-9)
    assert (speeds < 1).mean() == pytest.approx(0.5, abs=0.1)


def test_cache_copies_by_kind_and_the_training_picks_them(tmp_path):
    data = make_data_root(tmp_path / "mocap")
    for k in range(2, 12):
        (data / "cmu_amc" / "35" / f"35_{k:02d}.amc.gz").write_bytes(b"x")
    out = tmp_path / "cache"
    build_cache(data, out, loader=fake_loader, progress=False, warp_train=True, bodies_train=True)
    index = json.loads((out / "index.json").read_text())
    assert index["warp_train"] is True and index["bodies_train"] is True and not index["failed"]
    by_kind = {k: [t for t in index["takes"] if t.get("augmentation") == k] for k in ("warp", "body")}
    assert all(2 <= len(v) <= 9 for v in by_kind.values())
    assert not any(t["id"].startswith("cmu_bvh/07_10~") for t in index["takes"])       # no copies of test takes
    takes = {t.id: t for t in load_cache(out, split="train")}
    for w in by_kind["warp"]:
        orig = takes[w["augmented_from"]]
        assert w["id"] == orig.id + "~warp" and 0.8 <= w["speed"] <= 1.25
        assert w["frames"] == pytest.approx(orig.num_frames / w["speed"], abs=1.5)
    for b in by_kind["body"]:
        orig, copy = takes[b["augmented_from"]], takes[b["id"]]
        for k in ("local_rot", "leaf_pos", "full_pos", "reduced_6d", "velocity", "contact", "orientation"):
            np.testing.assert_array_equal(copy[k], orig[k], err_msg=k)       # labels on our skeleton
        assert not np.array_equal(copy["free_acceleration"], orig["free_acceleration"])
        assert set(b["body"]["segment_scale"]) == set(SEGMENT_GROUPS)
    again = build_cache(data, out, loader=fake_loader, progress=False, warp_train=True, bodies_train=True)
    assert not again.built
    entries = [t.entry for t in load_cache(out, split="train")]
    for augment, kinds in ((None, {"", "warp", "body"}), (("warp",), {"", "warp"}), ((), {""})):
        cfg = TrainConfig(augment=augment)
        assert {e.get("augmentation", "") for e in entries if cfg.uses(e)} == kinds
    assert not TrainConfig(augment=("body",), exclude=("cmu_amc/35_02",)).uses(
        next(e for e in entries if e["id"].startswith("cmu_amc/35_02")))
    with pytest.raises(ValueError, match="augment"):
        TrainConfig(augment=("twist",))


def test_random_heading_turns_only_the_world_yaw_of_the_input():
    seq = walking_motion(120)
    imu = synthesize_imu(seq)
    lab = make_labels(seq)
    take = {"orientation": imu.orientation, "free_acceleration": imu.free_acceleration, "local_rot": seq.local_rot,
            "leaf_pos": lab.leaf_pos, "full_pos": lab.full_pos, "reduced_6d": lab.reduced_6d,
            "velocity": lab.velocity, "contact": lab.contact.astype(np.float32), "name": "w"}
    kept = prepare_takes([take], keep_imu=True)
    clips = [(0, 0, 100)] * 8
    plain = make_batch(kept, clips, "pl", 100)
    turned = make_batch(kept, clips, "pl", 100, heading=np.random.default_rng(3))
    np.testing.assert_array_equal(turned["target"], plain["target"])
    # root-relative accelerations and orientations are heading-invariant; the root's world orientation is not
    np.testing.assert_allclose(turned["x"][..., :63], plain["x"][..., :63], atol=2e-5)
    r_root = turned["x"][..., 63:].reshape(8, 100, 3, 3)
    r_plain = plain["x"][..., 63:].reshape(8, 100, 3, 3)
    np.testing.assert_allclose(r_root[..., 2, :], r_plain[..., 2, :], atol=2e-6)    # tilt unchanged
    yaws = [np.arctan2(r_root[j, 0, 1, 0], r_root[j, 0, 0, 0]) - np.arctan2(r_plain[j, 0, 1, 0], r_plain[j, 0, 0, 0])
            for j in range(8)]
    assert len({round(float(np.mod(y, 2 * np.pi)), 3) for y in yaws}) == 8      # a fresh yaw per clip
    again = make_batch(kept, clips, "pl", 100, heading=np.random.default_rng(3))
    np.testing.assert_array_equal(again["x"], turned["x"])
    with pytest.raises(ValueError, match="keep_imu"):
        make_batch(prepare_takes([take]), clips, "pl", 100, heading=np.random.default_rng(3))
    # network_input of a turned stream equals the stream's own input but for the root rotation
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    x0, x1 = network_input(imu.orientation, imu.free_acceleration), network_input(rz @ imu.orientation,
                                                                                   imu.free_acceleration @ rz.T)
    np.testing.assert_allclose(x1[:, :63], x0[:, :63], atol=2e-5)


def test_evaluation_with_imu_errors_is_seeded(tmp_path, untrained_weights):
    from kinematics_fixtures import build_tiny_cache
    from pip_kinematics.core.data.imu_errors import REALISTIC
    from pip_kinematics.core.learning.evaluation import evaluate_split

    cache = str(build_tiny_cache(tmp_path / "c", n_walk=1, n_stand=1))
    clean = evaluate_split(cache, untrained_weights, split="train", baseline=False)
    noisy = evaluate_split(cache, untrained_weights, split="train", baseline=False, imu_errors=REALISTIC, seed=1)
    again = evaluate_split(cache, untrained_weights, split="train", baseline=False, imu_errors=REALISTIC, seed=1)
    other = evaluate_split(cache, untrained_weights, split="train", baseline=False, imu_errors=REALISTIC, seed=2)
    sip = lambda r: r["classes"]["all"]["networks"]["sip_error_deg"]  # noqa: E731
    assert sip(noisy) == sip(again) and sip(noisy) != sip(clean) and sip(other) != sip(noisy)
    assert noisy["imu_errors"]["seed"] == 1 and clean["imu_errors"] is None


def test_validation_with_imu_errors_is_one_fixed_draw(tmp_path):
    import torch

    from kinematics_fixtures import build_tiny_cache
    from pip_kinematics.core.data.imu_errors import REALISTIC
    from pip_kinematics.core.learning.training import _TrainModule, _evaluate, tile_clips
    from pip_kinematics.core.nets.networks import RNNBlock, StackConfig

    takes = prepare_takes(load_cache(build_tiny_cache(tmp_path / "c", n_walk=2, n_stand=1), split="train"),
                          keep_imu=True)
    clips = tile_clips([t.num_frames for t in takes], 200)
    sc = StackConfig()
    torch.manual_seed(0)
    model = _TrainModule(RNNBlock(sc.specs()["pl"], sc.num_layers, sc.dropout, sc.init_widths))
    loss = lambda cfg: _evaluate(model, "pl", takes, clips, cfg, torch.device("cpu"), 0, 1)  # noqa: E731
    base = dict(imu_errors=REALISTIC.to_dict(), imu_error_share=1.0, batch_size=2)
    clean = loss(TrainConfig(**base))
    noisy = loss(TrainConfig(**base, val_with_errors=True))
    assert noisy != clean and loss(TrainConfig(**base, val_with_errors=True)) == noisy   # the same draw each time
    assert loss(TrainConfig(val_with_errors=True, batch_size=2)) == clean               # no error model: clean
