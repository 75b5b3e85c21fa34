"""Training of the kinematics networks (pip_kinematics.core.learning.training; the CLI pip_kinematics.tools.train):
losses, clips, one epoch, CLI, DDP."""
from __future__ import annotations

import os
import socket
import sys
import time

import numpy as np
import pytest
import torch

from pip_kinematics.core.data.cache import load_cache
from pip_kinematics.core.nets.networks import NET_NAMES, load_stack, load_weights
from pip_kinematics.core.learning.training import (TrainConfig, cumulative_velocity_loss, load_checkpoint, make_batch,
                                          masked_mse, prepare_takes, sample_clips, split_validation, tile_clips,
                                          train_net)
from pip_kinematics.tools.train import main

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from kinematics_fixtures import TINY, build_tiny_cache, ddp_worker  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    return build_tiny_cache(tmp_path_factory.mktemp("kin_cache"))


@pytest.fixture(scope="module")
def tiny_takes(tiny_cache):
    return prepare_takes(load_cache(tiny_cache, split="train"))


def test_cumulative_velocity_loss_by_hand():
    # one clip, 27 frames, 1 value, constant error e: windows n give (T/n) windows of (n e)^2 -> T n e^2
    e = 0.1
    pred = torch.full((1, 27, 1), e)
    target = torch.zeros(1, 27, 1)
    mask = torch.ones(1, 27)
    loss = cumulative_velocity_loss(pred, target, mask)
    assert float(loss) == pytest.approx(27 * (1 + 3 + 9 + 27) * e * e / 27)
    # n = 1 alone is the MSE; alternating errors cancel in longer windows
    assert float(cumulative_velocity_loss(pred, target, mask, windows=(1,))) == pytest.approx(
        float(masked_mse(pred, target, mask)))
    alt = torch.tensor([1.0, -1.0] * 13 + [1.0]).reshape(1, 27, 1)
    # n=1: 27; n=3: 9 windows of +-1 -> 9; n=9: 3 windows of +1 -> 3; n=27: 1 -> 1
    assert float(cumulative_velocity_loss(alt, target, mask)) == pytest.approx((27 + 9 + 3 + 1) / 27)
    # padded frames do not count
    mask2 = mask.clone()
    mask2[0, 20:] = 0
    assert float(cumulative_velocity_loss(pred, target, mask2, windows=(1,))) == pytest.approx(e * e)


def test_clip_sampling_and_batches(tiny_takes):
    rng = np.random.default_rng(0)
    lengths = [450, 200, 120, 10]
    clips = sample_clips(lengths, 200, rng)
    per_take = {i: [c for c in clips if c[0] == i] for i in range(4)}
    assert len(per_take[0]) == 3 and all(c[2] == 200 and 0 <= c[1] <= 250 for c in per_take[0])
    assert per_take[1] == [(1, 0, 200)] and per_take[2] == [(2, 0, 120)] and per_take[3] == []
    assert len(sample_clips(lengths, 200, np.random.default_rng(0), max_clips=2)) == 2
    assert sample_clips(lengths, 200, np.random.default_rng(5)) == sample_clips(lengths, 200, np.random.default_rng(5))
    assert tile_clips([450, 12, 30], 200) == [(0, 0, 200), (0, 200, 200), (0, 400, 50), (2, 0, 30)]
    t = tiny_takes
    b = make_batch(t, [(0, 5, 40), (1, 0, 20)], "va", 40)
    assert b["x"].shape == (2, 40, 72) and b["upstream"].shape == (2, 40, 69) and b["target"].shape == (2, 40, 72)
    assert b["mask"][1].sum() == 20 and np.all(b["x"][1, 20:] == 0)
    np.testing.assert_array_equal(b["init"][0], t[0].vel[5])
    assert "upstream" not in make_batch(t, [(0, 0, 40)], "pl", 40)
    assert "init" not in make_batch(t, [(0, 0, 40)], "ra", 40)


def test_imu_error_augmentation_draws_fresh_errors_on_a_share_of_the_clips(tiny_cache):
    from pip_kinematics.core.data.imu_errors import REALISTIC

    clean = prepare_takes(load_cache(tiny_cache, split="train"))
    kept = prepare_takes(load_cache(tiny_cache, split="train"), keep_imu=True)
    clips = [(0, 0, 40)] * 40
    np.testing.assert_array_equal(make_batch(kept, clips, "pl", 40)["x"], make_batch(clean, clips, "pl", 40)["x"])
    b = make_batch(kept, clips, "pl", 40, (REALISTIC, 0.5, np.random.default_rng(1)))
    changed = [not np.array_equal(b["x"][j], clean[0].x[:40]) for j in range(40)]
    assert 10 <= sum(changed) <= 30                       # about half of the clips
    noisy = [j for j in range(40) if changed[j]]
    assert not np.array_equal(b["x"][noisy[0]], b["x"][noisy[1]])   # a fresh draw per clip
    again = make_batch(kept, clips, "pl", 40, (REALISTIC, 0.5, np.random.default_rng(1)))
    np.testing.assert_array_equal(again["x"], b["x"])
    with pytest.raises(ValueError, match="keep_imu"):
        make_batch(clean, clips, "pl", 40, (REALISTIC, 1.0, np.random.default_rng(1)))
    cfg = TrainConfig(imu_errors=REALISTIC.to_dict(), imu_error_share=0.5)
    assert cfg.error_model() == REALISTIC and TrainConfig(imu_errors=REALISTIC.to_dict()).error_model() is None
    with pytest.raises(ValueError, match="imu_error_share"):
        TrainConfig(imu_error_share=1.5)


def test_validation_split_is_by_take_and_seeded(tiny_takes, tmp_path):
    tr, va = split_validation(tiny_takes, 0.3, seed=0)
    assert len(va) == 2 and len(tr) == len(tiny_takes) - 2
    assert not {t.name for t in tr} & {t.name for t in va}
    tr2, va2 = split_validation(tiny_takes, 0.3, seed=0)
    assert [t.name for t in va2] == [t.name for t in va]
    assert split_validation(tiny_takes[:1], 0.5, 0)[1] == []
    # a mirrored cache: a held-out take's mirror is neither trained nor validated on
    mirrored = prepare_takes(load_cache(build_tiny_cache(tmp_path, mirror=True), split="train"))
    assert len(mirrored) == 12 and sum(t.is_augmented for t in mirrored) == 6
    tr, va = split_validation(mirrored, 0.3, seed=0)
    assert len(va) == 2 and not any(t.is_augmented for t in va) and len(tr) == 12 - 4
    assert not {t.group for t in tr} & {t.group for t in va}


def test_one_epoch_lowers_the_loss_fast_and_is_deterministic(tiny_takes):
    cfg = TrainConfig(epochs=1, clip_len=40, batch_size=8, seed=1)
    t0 = time.perf_counter()
    results = {n: train_net(n, tiny_takes, tiny_takes, cfg, TINY, progress=False, log=lambda s: None)
               for n in NET_NAMES}
    assert time.perf_counter() - t0 < 60.0
    for n, r in results.items():
        assert r.history[-1]["val_loss"] < r.info["initial_val_loss"], n
        assert np.isfinite(r.history[-1]["train_loss"])
        assert r.info["clips_seen"] == r.history[-1]["clips"] > 8
    again = train_net("va", tiny_takes, tiny_takes, cfg, TINY, progress=False, log=lambda s: None)
    for k, v in results["va"].final_state.items():
        assert torch.equal(v, again.final_state[k]), k


def test_time_budget_stops_between_epochs_and_resume_continues(tiny_takes, tmp_path):
    cfg = TrainConfig(epochs=3, clip_len=40, batch_size=8, seed=1)
    r = train_net("cf", tiny_takes, tiny_takes[:1], cfg, TINY, progress=False, log=lambda s: None,
                  checkpoint_dir=tmp_path, deadline=time.time())           # already over: one epoch only
    assert r.info["epochs"] == 1 and r.info["stopped_by_time_budget"]
    ck = load_checkpoint(tmp_path / "cf.ckpt")
    assert not ck["done"] and ck["epoch"] == 1
    r2 = train_net("cf", tiny_takes, tiny_takes[:1], cfg, TINY, progress=False, log=lambda s: None,
                   checkpoint_dir=tmp_path, resume=True)
    assert r2.info["epochs"] == 3 and load_checkpoint(tmp_path / "cf.ckpt")["done"]
    full = train_net("cf", tiny_takes, tiny_takes[:1], cfg, TINY, progress=False, log=lambda s: None)
    for k, v in full.final_state.items():                 # resume is exact: same as an uninterrupted run
        assert torch.equal(v, r2.final_state[k]), k


def test_cli_train_resume_finetune(tiny_cache, tmp_path, capsys):
    ck = tmp_path / "ck"
    out = tmp_path / "w.pt"
    common = ["--cache", str(tiny_cache), "--checkpoint-dir", str(ck), "--hidden", "16", "--contact-hidden", "8",
              "--clip-len", "40", "--batch-size", "8", "--no-progress", "--seed", "2"]
    assert main(common + ["--epochs", "1", "--out", str(out), "--jobs", "2"]) == 0
    stack, meta = load_stack(out)
    assert stack.config.hidden == 16 and meta["vel_scale"] == 3.0
    assert set(meta["training"]["nets"]) == set(NET_NAMES) and meta["training"]["mode"] == "pretrain"
    assert meta["hyperparameters"]["train"]["clip_len"] == 40
    assert torch.load(out, weights_only=True)["format"] == "pip_ros2.kinematics_weights"
    assert load_checkpoint(ck / "pl.ckpt")["epoch"] == 1
    assert meta["hyperparameters"]["train"]["imu_errors"] is None

    noisy = tmp_path / "noisy.pt"   # IMU-error augmentation from the command line: recorded in the metadata
    assert main(common + ["--epochs", "1", "--nets", "pl", "--out", str(noisy), "--init-weights", str(out),
                          "--imu-noise", "realistic", "--checkpoint-dir", str(tmp_path / "ck_noisy")]) == 0
    train_meta = load_stack(noisy)[1]["hyperparameters"]["train"]
    assert train_meta["imu_error_share"] == 0.5 and train_meta["imu_errors"]["tilt_std_deg"] == 1.0

    # resume one net to a second epoch: continues from the checkpoint
    out2 = tmp_path / "w2.pt"
    assert main(common + ["--epochs", "2", "--nets", "pl", "--resume", "--out", str(out2)]) == 0
    assert load_checkpoint(ck / "pl.ckpt")["epoch"] == 2
    assert "resumed" in capsys.readouterr().out

    # fine-tune: only P_L, P_A, R_A change; V_A and C_F are the base's
    out3 = tmp_path / "ft.pt"
    assert main(["--cache", str(tiny_cache), "--checkpoint-dir", str(ck), "--clip-len", "40", "--batch-size", "8",
                 "--no-progress", "--finetune", "--init-weights", str(out), "--epochs", "1", "--out", str(out3)]) == 0
    _, base, _ = load_weights(out)
    _, tuned, meta3 = load_weights(out3)
    assert meta3["training"]["mode"] == "finetune" and meta3["hyperparameters"]["train"]["lr"] == 1e-4
    for k in base:
        same = torch.equal(base[k], tuned[k])
        assert same == (k.split(".")[1] in ("va", "cf")), k

    # leave-one-source-out: excluded takes and their copies are not trained on, and the metadata says so
    cfg = TrainConfig(exclude=("cmu_amc/*",))
    assert cfg.excludes({"id": "cmu_amc/35_01"}) and cfg.excludes({"id": "x~mirror", "mirror_of": "cmu_amc/35_01"})
    assert cfg.excludes({"id": "x~hold", "augmented_from": "cmu_amc/35_01"}) and not cfg.excludes({"id": "cmu_bvh/1"})
    assert main(common + ["--epochs", "1", "--nets", "cf", "--exclude", "*", "--out", str(tmp_path / "x.pt"),
                          "--checkpoint-dir", str(tmp_path / "ck_x")]) == 1
    assert "no training takes left" in capsys.readouterr().err

    # usage errors
    assert main(common + ["--nets", "xx"]) == 2
    assert main(common + ["--finetune", "--nets", "va", "--init-weights", str(out)]) == 2
    assert main(["--cache", str(tiny_cache), "--checkpoint-dir", os.path.dirname(__file__)]) == 2


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_gloo_ddp_ranks_agree(tiny_cache, tmp_path, monkeypatch):
    import torch.multiprocessing as mp

    monkeypatch.setenv("GLOO_SOCKET_IFNAME", "lo")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    mp.spawn(ddp_worker, args=(2, _free_port(), str(tiny_cache), str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0["info"]["world_size"] == 2 and r0["info"]["epochs"] == 2
    for k, v in r0["final"].items():
        assert torch.equal(v, r1["final"][k]), k
    assert r0["history"][-1]["val_loss"] == r1["history"][-1]["val_loss"]
    assert r0["history"][-1]["val_loss"] < r0["info"]["initial_val_loss"]


def test_torchrun_two_cpu_processes_cli(tiny_cache, tmp_path):
    """``torchrun --nproc-per-node 2 -m pip_kinematics.tools.train`` on gloo: both ranks train, rank 0 writes."""
    import subprocess

    base = tmp_path / "base.pt"
    assert main(["--cache", str(tiny_cache), "--checkpoint-dir", str(tmp_path / "ck0"), "--hidden", "16",
                 "--contact-hidden", "8", "--clip-len", "40", "--batch-size", "8", "--epochs", "1",
                 "--no-progress", "--nets", "pa,ra,va,cf", "--out", str(tmp_path / "none.pt")]) == 1  # P_L missing
    assert main(["--cache", str(tiny_cache), "--checkpoint-dir", str(tmp_path / "ck0"), "--hidden", "16",
                 "--contact-hidden", "8", "--clip-len", "40", "--batch-size", "8", "--epochs", "1",
                 "--no-progress", "--nets", "pl", "--out", str(base)]) == 0                           # assembles all
    pkg_root = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                            "pip_kinematics")
    env = dict(os.environ, MASTER_ADDR="127.0.0.1", GLOO_SOCKET_IFNAME="lo", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([pkg_root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                                                        if p]))
    out = tmp_path / "ddp.pt"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc-per-node", "2",
           "--master-addr", "127.0.0.1", "--master-port", str(_free_port()), "-m", "pip_kinematics.tools.train",
           "--cache", str(tiny_cache), "--checkpoint-dir", str(tmp_path / "ck"), "--init-weights", str(base),
           "--nets", "pl", "--clip-len", "40", "--batch-size", "8", "--epochs", "1", "--no-progress",
           "--out", str(out)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    _, state, meta = load_weights(out)
    assert meta["training"]["nets"]["pl"]["world_size"] == 2
    _, base_state, _ = load_weights(base)
    assert torch.equal(state["nets.va.linear_out.bias"], base_state["nets.va.linear_out.bias"])
    assert not torch.equal(state["nets.pl.linear_out.bias"], base_state["nets.pl.linear_out.bias"])


def test_evaluate_split_takes_several_splits_and_globs_never_copies(tmp_path, untrained_weights):
    from pip_kinematics.core.learning.evaluation import evaluate_split

    cache = build_tiny_cache(tmp_path / "c", n_walk=2, n_stand=1, mirror=True)
    res = evaluate_split(str(cache), untrained_weights, split=("train", "test"), baseline=False)
    ids = sorted(t["take"] for t in res["takes"])
    assert len(ids) == 3 and not any("~" in i for i in ids)        # the mirrors are not evaluated
    one = evaluate_split(str(cache), untrained_weights, split="train", baseline=False, only=[ids[0], "x/*"])
    assert [t["take"] for t in one["takes"]] == [ids[0]]
    with pytest.raises(ValueError, match="matching"):
        evaluate_split(str(cache), untrained_weights, split="train", baseline=False, only="nothing/*")
