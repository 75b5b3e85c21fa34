"""``pip-train``: train the five kinematics networks on the dataset cache (docs/kinematics.md#training-protocol).

The command line of :mod:`pip_kinematics.core.learning.training` (its docstring has the protocol, determinism,
data parallelism, the checkpoint files and the ``--time-budget`` rule): exit 0 on success, 1 on a training failure,
2 on a usage error.

Data parallel: ``MASTER_ADDR=127.0.0.1 GLOO_SOCKET_IFNAME=lo torchrun --nproc-per-node 2 -m
pip_kinematics.tools.train --cache cache --out weights.pt`` (``--jobs`` must then stay 1; on CUDA each rank
takes the GPU of its ``LOCAL_RANK``).

Recommended shipped run (fits 60 min wall on the 2 cores by construction: ``--time-budget``; early stopping may
end sooner)::

    pip-build-cache --data ../shared/data/mocap --out cache --mirror          # ~1 min
    pip-train --cache cache --out pip_kinematics/pip_kinematics/weights/kinematics.pt --checkpoint-dir /tmp/pip-train \\
        --jobs 2 --threads 1 --batch-size 64 --epochs 150 --patience 10 --time-budget 60
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional, Tuple

from pip_kinematics.core.learning.training import (FINETUNE_NETS, TrainConfig, assemble_weights,
                                                   best_states_from_checkpoints, train_nets, training_metadata)
from pip_kinematics.core.data.imu_errors import error_model
from pip_kinematics.core.nets.networks import NET_NAMES, PAPER_NAMES, StackConfig, load_weights

PROG = "pip-train"
_ASSEMBLY_MARGIN_S = 15.0  # kept free of the --time-budget for writing the weights


def _repo_root() -> Optional[Path]:
    p = Path(__file__).resolve()
    for parent in p.parents:
        if (parent / ".git").exists():
            return parent
    return None


def _parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="pip-train", description="Train the PIP kinematics networks on a dataset "
                                 "cache (pip-build-cache) and write one weights file.")
    ap.add_argument("--cache", required=True, help="dataset cache directory (its train split is used)")
    ap.add_argument("--out", default=None, help="final weights file (written when all five nets have weights)")
    ap.add_argument("--nets", default=None, help="comma-separated subset of pl,pa,ra,va,cf (default: all; "
                    "finetune: pl,pa,ra)")
    ap.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    ap.add_argument("--max-clips", type=int, default=None, help="clips per epoch (default: ceil(N/200) per take)")
    ap.add_argument("--clip-len", type=int, default=TrainConfig.clip_len)
    ap.add_argument("--batch-size", type=int, default=TrainConfig.batch_size, help="global batch (all ranks)")
    ap.add_argument("--lr", type=float, default=None, help="Adam learning rate (default 1e-3; finetune 1e-4)")
    ap.add_argument("--patience", type=int, default=TrainConfig.patience, help="early-stopping patience (epochs)")
    ap.add_argument("--val-fraction", type=float, default=TrainConfig.val_fraction,
                    help="fraction of the TRAIN takes held out for validation")
    ap.add_argument("--leaf-noise", type=float, default=TrainConfig.leaf_noise)
    ap.add_argument("--joint-noise", type=float, default=TrainConfig.joint_noise)
    ap.add_argument("--grad-clip", type=float, default=0.0)
    ap.add_argument("--imu-noise", default="none", metavar="none|realistic|FILE",
                    help="IMU error model drawn afresh on a share of the training clips (docs/imu_errors.md)")
    ap.add_argument("--exclude", action="append", default=[], metavar="GLOB",
                    help="leave the train takes whose id matches GLOB (e.g. 'cmu_bvh_31joint/*') out, with their "
                    "augmented copies: the leave-one-source-out check (repeatable)")
    ap.add_argument("--imu-noise-share", type=float, default=0.5,
                    help="share of the training clips that get IMU errors when --imu-noise is set (0.5)")
    ap.add_argument("--augment", default="all", metavar="all|none|KIND,...",
                    help="which augmented copies of the cache to train on: mirror, hold, warp, body (default all "
                    "the cache holds; 'none': the original takes only)")
    ap.add_argument("--random-heading", action="store_true",
                    help="turn every training clip's IMU readings by a random heading about the vertical (the "
                    "labels, in the root frame, do not change)")
    ap.add_argument("--validate-with-errors", action="store_true",
                    help="validate on --imu-noise errors too (the same share of the validation clips, one fixed "
                    "draw), so that early stopping chooses for the readings of real sensors")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process (default 1)")
    ap.add_argument("--jobs", type=int, default=1, help="train groups of nets in this many processes")
    ap.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    ap.add_argument("--checkpoint-dir", default=os.path.join(tempfile.gettempdir(), "pip-train-checkpoints"),
                    help="per-net checkpoints (outside the repository)")
    ap.add_argument("--resume", action="store_true", help="continue from the checkpoints in --checkpoint-dir")
    ap.add_argument("--time-budget", type=float, default=None, metavar="MIN",
                    help="wall-clock minutes for the whole run: each process shares them among its nets by cost "
                    "and starts no epoch it cannot finish (unfinished nets can be --resume-d)")
    ap.add_argument("--finetune", action="store_true", help="fine-tune P_L, P_A, R_A of --init-weights on --cache")
    ap.add_argument("--init-weights", default=None, help="weights file to start from / take other nets from")
    ap.add_argument("--hidden", type=int, default=StackConfig.hidden)
    ap.add_argument("--contact-hidden", type=int, default=StackConfig.contact_hidden)
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap.parse_args(argv)


def _augment_kinds(text: str) -> Optional[Tuple[str, ...]]:
    if text == "all":
        return None
    return () if text == "none" else tuple(k.strip() for k in text.split(",") if k.strip())


def _configs(args) -> Tuple[TrainConfig, StackConfig]:
    lr = args.lr if args.lr is not None else (1e-4 if args.finetune else 1e-3)
    errors = error_model(args.imu_noise)
    cfg = TrainConfig(epochs=args.epochs, clip_len=args.clip_len, batch_size=args.batch_size, lr=lr,
                      max_clips=args.max_clips, val_fraction=args.val_fraction, patience=args.patience,
                      leaf_noise=args.leaf_noise, joint_noise=args.joint_noise, seed=args.seed,
                      grad_clip=args.grad_clip, imu_errors=errors.to_dict() if not errors.is_zero else None,
                      imu_error_share=args.imu_noise_share if not errors.is_zero else 0.0,
                      exclude=tuple(args.exclude), augment=_augment_kinds(args.augment),
                      random_heading=args.random_heading, val_with_errors=args.validate_with_errors)
    if args.init_weights:
        stack_config, _, _ = load_weights(args.init_weights)
    else:
        stack_config = StackConfig(hidden=args.hidden, contact_hidden=args.contact_hidden)
    return cfg, stack_config


def _rank() -> int:
    import torch.distributed as dist

    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def main(argv: Optional[List[str]] = None) -> int:
    """``pip-train``: exit 0 on success, 1 on a training failure, 2 on a usage error."""
    args = _parse(argv)
    prog = PROG
    nets = [n.strip() for n in (args.nets or ",".join(FINETUNE_NETS if args.finetune else NET_NAMES)).split(",")
            if n.strip()]
    bad = [n for n in nets if n not in NET_NAMES]
    if bad or not nets:
        print(f"{prog}: error: unknown nets {bad}; choose from {','.join(NET_NAMES)}", file=sys.stderr)
        return 2
    if args.finetune:
        if not args.init_weights:
            print(f"{prog}: error: --finetune needs --init-weights (the pretrained weights)", file=sys.stderr)
            return 2
        if set(nets) - set(FINETUNE_NETS):
            print(f"{prog}: error: --finetune trains only pl,pa,ra (V_A and C_F are not fine-tuned)",
                  file=sys.stderr)
            return 2
    repo = _repo_root()
    ck_dir = Path(args.checkpoint_dir).resolve()
    if repo is not None and (ck_dir == repo or repo in ck_dir.parents):
        print(f"{prog}: error: --checkpoint-dir {ck_dir} is inside the repository {repo}", file=sys.stderr)
        return 2
    if args.jobs < 1 or args.threads < 1:
        print(f"{prog}: error: --jobs and --threads must be >= 1", file=sys.stderr)
        return 2
    try:
        cfg, stack_config = _configs(args)
    except (ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2

    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed:
        import torch
        import torch.distributed as dist

        if args.jobs != 1:
            print(f"{prog}: error: --jobs is for single-process runs, not under torchrun", file=sys.stderr)
            return 2
        backend = "nccl" if args.device.startswith("cuda") else "gloo"
        if args.device.startswith("cuda"):
            args.device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
            torch.cuda.set_device(torch.device(args.device))
        dist.init_process_group(backend=backend)
    rank = _rank()
    t0 = time.perf_counter()
    deadline = None
    if args.time_budget is not None:
        if not args.time_budget > 0:
            print(f"{prog}: error: --time-budget must be positive", file=sys.stderr)
            return 2
        deadline = time.time() + 60.0 * args.time_budget - _ASSEMBLY_MARGIN_S
    try:
        infos = train_nets(args.cache, nets, cfg, stack_config, checkpoint_dir=args.checkpoint_dir, jobs=args.jobs,
                           threads=args.threads, device=args.device, finetune=args.finetune, resume=args.resume,
                           init_weights=args.init_weights, progress=not args.no_progress, deadline=deadline)
    except Exception as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    code = 0
    if rank == 0 and args.out:
        code = _write_out(args, cfg, stack_config, infos, wall)
    if distributed:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
    return code


def _write_out(args, cfg: TrainConfig, stack_config: StackConfig, infos, wall: float) -> int:
    """Assemble ``--out`` from the checkpoints (and ``--init-weights``); 1 when a net has no weights."""
    states, training = best_states_from_checkpoints(args.checkpoint_dir, stack_config, infos,
                                                    finetune=args.finetune)
    meta = training_metadata(args.cache, cfg, stack_config, training, wall, finetune=args.finetune,
                             init_weights=args.init_weights, threads=args.threads, jobs=args.jobs,
                             device=args.device, time_budget_min=args.time_budget)
    try:
        assemble_weights(args.out, stack_config, states, meta, base=args.init_weights)
    except ValueError as exc:
        print(f"pip-train: {exc}; {args.out} not written", file=sys.stderr)
        return 1
    print(f"[pip-train] wrote {args.out} ({', '.join(PAPER_NAMES[n] for n in states)} trained) in {wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
