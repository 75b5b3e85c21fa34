"""Training dataset cache (pip_kinematics.core.data.cache)."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from pip_kinematics.core.data import cache as cache_mod
from pip_kinematics.tools import build_cache as build_cache_tool
from pip_kinematics.core.data.cache import (ACTIVITY_CLASSES, ARRAY_SHAPES, README_TEST_TAKES, CacheError, activity_class,
                                       build_cache, discover_takes, load_cache, read_take, summarize, take_arrays,
                                       write_take)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # importlib mode: the helper beside this file
from synthetic_motion import fake_loader, walking_motion  # noqa: E402
from pip_kinematics.core.paths import mocap_dir, mocap_dirs  # noqa: E402

MOCAP = mocap_dir()  # $PIP_MOCAP_DIR, else the shared folder beside the checkout
EXTRA = mocap_dirs()[-1] if len(mocap_dirs()) > 1 else MOCAP.parent / "mocap_extra"


def make_data_root(root: Path, broken: bool = False) -> Path:
    """A mocap-like folder: two (fake) takes, one per split, plus a manifest; the loader is fake_loader."""
    (root / "cmu_bvh").mkdir(parents=True)
    (root / "cmu_amc" / "35").mkdir(parents=True)
    (root / "cmu_bvh" / "07_10.bvh.gz").write_bytes(b"x")           # README test take (walk)
    (root / "cmu_amc" / "35" / "35_01.amc.gz").write_bytes(b"x")    # manifest: train
    (root / "cmu_amc" / "35" / "35.asf").write_text("x")
    manifest = "path\tseconds\tactivity\tsplit\ncmu_amc/35/35_01.amc.gz\t1.25\tslow walk, stop\ttrain\n"
    if broken:
        (root / "cmu_amc" / "35" / "35_broken.amc.gz").write_bytes(b"x")
        manifest += "cmu_amc/35/35_broken.amc.gz\t1.0\tdrink soda\ttrain\n"
    (root / "MANIFEST_extra.tsv").write_text(manifest)
    return root


def test_build_and_reload_two_takes(tmp_path):
    data = make_data_root(tmp_path / "mocap")
    out = tmp_path / "cache"
    rep = build_cache(data, out, loader=fake_loader, progress=False)
    assert sorted(rep.built) == ["cmu_amc/35_01", "cmu_bvh/07_10"] and not rep.failed
    index = json.loads((out / "index.json").read_text())
    assert index["version"] == 1 and index["fps"] == 60.0 and index["skeleton_height_m"] == 1.75
    by_id = {t["id"]: t for t in index["takes"]}
    assert by_id["cmu_bvh/07_10"]["split"] == "test" and by_id["cmu_bvh/07_10"]["activity"] == "walk"
    assert by_id["cmu_amc/35_01"]["split"] == "train" and by_id["cmu_amc/35_01"]["asf"] == "cmu_amc/35/35.asf"
    assert by_id["cmu_amc/35_01"]["description"] == "slow walk, stop"

    test = load_cache(out, split="test")
    assert [t.id for t in test] == ["cmu_bvh/07_10"]
    take = test[0]
    expect = take_arrays(fake_loader(str(data / "cmu_bvh" / "07_10.bvh.gz"), None, 1.75))
    assert set(take.arrays) == set(ARRAY_SHAPES)
    for k, v in expect.items():
        assert take[k].dtype == np.float32 and take[k].shape == (take.num_frames,) + ARRAY_SHAPES[k]
        np.testing.assert_array_equal(take[k], v, err_msg=k)
    seq = take.motion()
    np.testing.assert_allclose(seq.root_translation, expect["root_translation"], atol=0)
    assert len(load_cache(out, split=None)) == 2 and len(load_cache(out, split="train", activity="run")) == 0

    again = build_cache(data, out, loader=fake_loader, progress=False)   # up to date: nothing rebuilt
    assert not again.built and sorted(again.reused) == ["cmu_amc/35_01", "cmu_bvh/07_10"]
    only_test = build_cache(data, out, split="test", loader=fake_loader, progress=False, force=True)
    assert only_test.built == ("cmu_bvh/07_10",)
    assert len(load_cache(out, split=None)) == 2   # the train entry of the compatible cache is kept


def test_failures_are_counted_not_fatal_and_cli(tmp_path, monkeypatch, capsys):
    data = make_data_root(tmp_path / "mocap", broken=True)
    out = tmp_path / "cache"
    monkeypatch.setattr(cache_mod, "_default_loader", fake_loader)
    rc = build_cache_tool.main(["--data", str(data), "--out", str(out), "--quiet"])
    printed = capsys.readouterr()
    assert rc == 1
    assert "2 built, 0 reused, 1 failed" in printed.out
    assert "FAILED cmu_amc/35/35_broken.amc.gz: ValueError:" in printed.out
    assert "test   walk" in printed.out and "train  all" in printed.out
    index = json.loads((out / "index.json").read_text())
    assert index["failed"][0]["file"] == "cmu_amc/35/35_broken.amc.gz"
    assert build_cache_tool.main(["--data", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


def test_parallel_build_matches_serial(tmp_path):
    data = make_data_root(tmp_path / "mocap")
    a = build_cache(data, tmp_path / "a", loader=fake_loader, progress=False)
    b = build_cache(data, tmp_path / "b", loader=fake_loader, progress=False, jobs=2)
    assert sorted(a.built) == sorted(b.built)
    for ta, tb in zip(load_cache(tmp_path / "a", split=None), load_cache(tmp_path / "b", split=None)):
        for k in ARRAY_SHAPES:
            np.testing.assert_array_equal(ta[k], tb[k])


def test_garbage_archives_are_refused(tmp_path):
    data = make_data_root(tmp_path / "mocap")
    out = tmp_path / "cache"
    build_cache(data, out, loader=fake_loader, progress=False)
    npz = out / "cmu_bvh" / "07_10.npz"
    npz.write_bytes(os.urandom(300))
    with pytest.raises(CacheError, match=r"07_10\.npz: not a readable take archive"):
        load_cache(out, split="test")
    np.savez(npz, orientation=np.zeros((3, 6, 3, 3), np.float32))
    with pytest.raises(CacheError, match="missing arrays"):
        read_take(npz)
    arrays = take_arrays(walking_motion(20))
    np.savez(npz, **dict(arrays, contact=np.array([{"evil": 1}] * 20, dtype=object)))
    with pytest.raises(CacheError, match="not a readable take archive"):   # object arrays need pickles: refused
        read_take(npz)
    with pytest.raises(CacheError, match="dtype float64"):
        write_take(npz, dict(arrays, velocity=arrays["velocity"].astype(np.float64)))
    with pytest.raises(CacheError, match="non-finite"):
        write_take(npz, dict(arrays, free_acceleration=arrays["free_acceleration"] * np.nan))
    np.savez(npz, **dict(arrays, free_acceleration=arrays["free_acceleration"] * np.nan))   # written raw
    with pytest.raises(CacheError, match="non-finite"):
        read_take(npz)
    bad = dict(arrays)
    bad["free_acceleration"] = arrays["free_acceleration"][:-1]
    with pytest.raises(CacheError, match="shape"):
        write_take(npz, bad)
    write_take(npz, arrays)
    with pytest.raises(CacheError, match="shape"):            # frames disagree with the index
        load_cache(out, split="test")
    (out / "index.json").write_text("{not json")
    with pytest.raises(CacheError, match="index.json: not valid JSON"):
        load_cache(out)
    with pytest.raises(CacheError, match="no cache index"):
        load_cache(tmp_path / "empty")


def test_activity_classes():
    assert activity_class("cmu_amc", "16_17", "walk, 90-degree left turn") == "turn"
    assert activity_class("cmu_amc", "14_27", "sit on high stool, stand up") == "sit_stand"
    assert activity_class("cmu_amc", "14_30", "sit on stepstool, stand up, swing legs") == "sit_stand"
    assert activity_class("cmu_amc", "14_20", "climb 3 steps") == "stairs"
    assert activity_class("cmu_amc", "127_03", "Run") == "run"
    assert activity_class("cmu_amc", "13_01", "forward jump") == "jump"
    assert activity_class("cmu_amc", "14_01", "mop floor") == "other"
    assert activity_class("cmu_amc", "14_06", "jumping jacks, jog, squats, side twists, stretches") == "exercise"
    assert activity_class("cmu_bvh_3dsmax", "14_03", "exercise: stretching, jumping jacks, squats") == "exercise"
    assert activity_class("cmu_amc", "13_31") == "exercise"
    assert activity_class("cmu_bvh", "dance_salsa_01") == "dance"
    assert activity_class("cmu_bvh", "07_05") == "walk"
    assert activity_class("cmu_bvh_31joint", "06_11", "basketball - forward dribble, 90-degree right turns") == "turn"


@pytest.mark.shared_data(MOCAP / "MANIFEST_extra.tsv", EXTRA / "MANIFEST_extra.tsv")
def test_split_of_the_shared_data():
    takes = discover_takes([MOCAP, EXTRA])
    by_source: dict[str, int] = {}
    for t in takes:
        by_source[t.source] = by_source.get(t.source, 0) + 1
        assert t.activity in ACTIVITY_CLASSES
        if t.source == "cmu_amc":
            assert t.asf is not None and t.asf.endswith(".asf")
    assert by_source == {"cmu_amc": 180 + 8, "cmu_bvh": 67, "cmu_bvh_31joint": 54, "cmu_bvh_3dsmax": 3 + 1}
    test = {(t.source, t.stem): t.activity for t in takes if t.split == "test"}
    assert test == README_TEST_TAKES   # manifests and README agree, nothing else is test (13_31: mocap_extra)
    s = summarize([{"split": t.split, "activity": t.activity, "frames": 60} for t in takes])
    assert s["test"]["all"]["takes"] == 21 and s["train"]["all"]["takes"] == len(takes) - 21
    assert s["train"]["exercise"]["takes"] >= 5 and s["test"]["exercise"]["takes"] == 1
    assert [t for t in discover_takes(MOCAP) if t.split == "test"].__len__() == 20   # the old folder alone
    with pytest.raises(CacheError, match="in two data roots"):
        discover_takes([MOCAP, MOCAP])


def test_real_takes_build(tmp_path):
    if not (MOCAP / "cmu_bvh" / "07_10.bvh.gz").is_file():
        pytest.fail(f"shared mocap data not found at {MOCAP} (set PIP_SHARED_DIR)", pytrace=False)
    rep = build_cache(MOCAP, tmp_path / "cache", only="cmu_bvh/07_1[01]*", progress=False)
    assert sorted(rep.built) == ["cmu_bvh/07_10", "cmu_bvh/07_11"] and not rep.failed
    takes = load_cache(tmp_path / "cache", split="test")
    assert {t.activity for t in takes} == {"walk"}
    for t in takes:
        assert t.num_frames > 100 and np.abs(t["free_acceleration"]).max() < 200.0


def test_hold_copies_of_train_takes(tmp_path):
    data = make_data_root(tmp_path / "mocap")
    for k in range(2, 12):   # more train takes, so that the seeded HOLD_FRACTION picks some
        (data / "cmu_amc" / "35" / f"35_{k:02d}.amc.gz").write_bytes(b"x")
    out = tmp_path / "cache"
    rep = build_cache(data, out, loader=fake_loader, progress=False, holds_train=True, mirror_train=True)
    index = json.loads((out / "index.json").read_text())
    holds = [t for t in index["takes"] if t.get("augmentation") == "hold"]
    assert 1 <= len(holds) <= 8 and index["holds_train"] is True
    for h in holds:
        assert h["id"].endswith("~hold") and h["split"] == "train" and h["augmented_from"] + "~hold" == h["id"]
        assert h["frames"] == h["hold"]["hold_frames"] + h["hold"]["blend_frames"] + h["hold"]["motion_frames"]
    assert not any(t["id"].startswith("cmu_bvh/07_10~") for t in index["takes"])   # test takes: no copies
    again = build_cache(data, out, loader=fake_loader, progress=False, holds_train=True, mirror_train=True)
    assert not again.built and {t["id"] for t in again.index["takes"]} == {t["id"] for t in index["takes"]}
    from pip_kinematics.core.learning.training import prepare_takes, split_validation

    takes = prepare_takes(load_cache(out, split="train"))
    held = holds[0]["augmented_from"]
    assert {t.group for t in takes if t.name == holds[0]["id"]} == {held}
    for seed in range(20):   # a held-out take's copies are held out with it; its hold copy is validated on
        train, val = split_validation(takes, 0.3, seed)
        names, val_names = {t.name for t in train}, {t.name for t in val}
        assert (held in names) == (holds[0]["id"] in names)
        assert (held in val_names) == (holds[0]["id"] in val_names)
        assert not any(t.name.endswith("~mirror") for t in val)
