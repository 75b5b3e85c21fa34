"""Helpers for the networks / training / estimator tests: tiny stacks, an IMU stream, tiny dataset caches, the
DDP worker.

Imported by the test modules beside it, which put this folder on sys.path (pytest runs in importlib mode); the
spawned DDP workers find it through the sys.path that multiprocessing hands to its children.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_motion import standing_motion, walking_motion  # noqa: E402

from pip_kinematics.core.nets.networks import KinematicsStack, StackConfig  # noqa: E402

TINY = StackConfig(hidden=16, contact_hidden=8, init_widths=(8, 16))
SMALL = StackConfig(hidden=32, contact_hidden=8, init_widths=(16, 32))


#: KinematicsOutput's fields, in order
FIELDS = ("local_rot", "joint_velocity", "joint_position", "contact_probability", "leaf_position",
          "joint_position_root", "velocity_root", "root_rotation")


def tiny_stack(config: StackConfig = TINY, seed: int = 0, dtype=torch.float32) -> KinematicsStack:
    torch.manual_seed(seed)
    return KinematicsStack(config).to(dtype).eval()


def imu_stream(n: int, seed: int = 0):
    """Smooth, realistic-ish IMU input: a synthetic walk's bone orientations and mount accelerations."""
    from pip_kinematics.core.data.synthesis import synthesize_imu

    seq = walking_motion(n, seed=seed)
    imu = synthesize_imu(seq)
    return imu.orientation, imu.free_acceleration, seq


def motion_for(name: str, height_m: float = 1.75):
    """Deterministic synthetic take keyed on a file name ``<kind>_<k>[.ext]``: walking or standing, varied lengths."""
    stem = name.replace("\\", "/").split("/")[-1].split(".")[0]
    k = int(stem.split("_")[-1])
    if stem.startswith("stand"):
        return standing_motion(90 + 17 * k, sway_m=0.01 * (1 + k % 3), yaw=0.3 * k, height_m=height_m, name=stem)
    return walking_motion(150 + 37 * k, speed=0.8 + 0.15 * k, yaw_rate=0.1 * (k % 4) - 0.15, seed=k,
                          height_m=height_m, name=stem)


def tiny_loader(path: str, asf, height_m: float):
    return motion_for(path, height_m)


def build_tiny_cache(root: Path, n_walk: int = 4, n_stand: int = 2, mirror: bool = False) -> Path:
    """A dataset cache (cache.build_cache with a synthetic loader) of ``n_walk + n_stand`` train takes
    (``mirror``: plus their mirrored copies)."""
    from pip_kinematics.core.data.cache import build_cache

    data = root / "mocap"
    (data / "cmu_bvh").mkdir(parents=True, exist_ok=True)
    for k in range(n_walk):
        (data / "cmu_bvh" / f"walk_{k}.bvh").write_bytes(b"x")
    for k in range(n_stand):
        (data / "cmu_bvh" / f"stand_{k}.bvh").write_bytes(b"x")
    out = root / "cache"
    build_cache(data, out, loader=tiny_loader, progress=False, mirror_train=mirror)
    return out


def ddp_worker(rank: int, world: int, port: int, cache_dir: str, out_dir: str) -> None:
    """One rank of the two-process gloo test: train P_L for one epoch, save the final parameters."""
    import torch.distributed as dist

    from pip_kinematics.core.data.cache import load_cache
    from pip_kinematics.core.learning.training import TrainConfig, prepare_takes, split_validation, train_net

    os.environ.setdefault("GLOO_SOCKET_IFNAME", "lo")
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        takes = prepare_takes(load_cache(cache_dir, split="train"))
        train, val = split_validation(takes, 0.2, 0)
        cfg = TrainConfig(epochs=2, clip_len=40, batch_size=8, patience=5, seed=3)
        res = train_net("pl", train, val, cfg, TINY, progress=False, log=lambda s: None)
        # the trained module's live parameters (not only the best copy) must agree across ranks
        torch.save({"final": res.final_state, "best": res.state_dict, "info": res.info, "history": res.history},
                   os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()
