"""Training of the five kinematics networks on the dataset cache (docs/kinematics.md#training-protocol); the
command line, ``pip-train``, is :mod:`pip_kinematics.tools.train` (the ``--options`` below are its).

Protocol (PIP supplementary A; TransPose §4.2-4.3 where PIP gives no value):

* every network is trained SEPARATELY with teacher forcing: P_L gets x; P_A gets [ground-truth leaf positions
  + N(0, 0.04 m), x]; R_A, V_A and C_F get [ground-truth joint positions + N(0, 0.025 m), x] (TransPose's
  noise values; PIP states none). The nets are therefore independent and can train in parallel processes;
* 200-frame clips at random offsets (each take contributes ceil(N / 200) clips per epoch; takes shorter than a
  clip become one padded, masked clip), batch 256, Adam, lr 1e-3;
* losses: mean squared error on root-frame positions (P_L, P_A) and on the 90 6D values (R_A); BCE-with-logits
  summed over the two feet (C_F); the TransPose cumulative velocity loss for V_A,
  L = sum_{n in 1,3,9,27} sum_windows |sum_{t in window} (v_hat(t) - v(t))|^2, normalised by (frames x 72) so
  that its n = 1 term equals the MSE (windows of n frames, a clip's remainder dropped, as in the paper);
* the learned initialisers I_PL / I_VA are fed each clip's ground-truth first-frame label (leaf positions;
  velocity / vel_scale) and trained jointly with their RNN;
* validation: held-out TRAIN takes (``--val-fraction``, chosen by seed; the test split is never loaded), tiled
  into clips; early stopping after ``--patience`` epochs without improvement; the best epoch's weights are kept;
* ``--finetune``: a second dataset cache (e.g. DIP-IMU train), only P_L (with I_PL), P_A and R_A, starting from
  ``--init-weights``, at a lower learning rate (default 1e-4); V_A and C_F are copied.

Determinism: the model of net k is initialised from ``seed``; the clip list and every epoch's noise/dropout RNG
derive from (seed, net, epoch[, rank]), so a run is reproducible on a given thread count and ``--resume``
continues exactly where a checkpoint left off.

Data parallel: under ``torchrun`` (or any initialised ``torch.distributed`` process group) each net is wrapped in
``DistributedDataParallel`` (gloo on CPU, nccl on CUDA); a ``DistributedSampler`` splits each epoch's clip list,
the per-rank batch is ``batch_size / world_size`` (the global batch stays 256); validation is split and
all-reduced, so every rank takes the same early-stopping decision; rank 0 writes checkpoints and the weights
(the ``torchrun`` command: :mod:`pip_kinematics.tools.train`).

Parallel processes on one machine (no DDP): ``--jobs N`` (:func:`train_nets`) trains disjoint groups of nets in N
processes with ``--threads`` threads each (balanced by cost: P_L, P_A, R_A, V_A cost about the same, C_F ~10 %).

Files: ``--checkpoint-dir`` (outside the repository) holds ``<net>.ckpt`` per net (model, optimizer, best
weights, history; written atomically after every epoch; ``weights_only``-loadable). The final ``--out`` file
(:func:`networks.save_weights`, :func:`assemble_weights`) is assembled from the finished checkpoints of all five
nets (:func:`best_states_from_checkpoints`; or ``--init-weights`` for nets not trained) with a metadata dict of the
training (:func:`training_metadata`).

Throughput and batch size: measured figures (clips/s per net, the batch-size comparison behind the shipped run's
batch 64) are in docs/kinematics.md#measurements. Batch 64 suits the 43-minute CMU split (only a few Adam steps per
epoch at 256); PIP's 256 suits AMASS (~25x more clips per epoch).

The recommended shipped run: :mod:`pip_kinematics.tools.train`.

Augmented copies (``mirror_of`` / ``augmented_from`` in the cache index) are trained on and held out with their
take; mirrors are never validated on, still-hold copies are (:func:`split_validation`). ``--imu-noise`` draws the
IMU error model afresh on a share of the training clips (:func:`make_batch`); validation stays clean unless
``--validate-with-errors`` (the same share of the validation clips, one fixed draw: the model is then chosen for
the readings it will get).
``--exclude`` leaves takes (and their copies) out of training: the leave-one-source-out check. ``--augment`` picks
the kinds of copy trained on (mirror, hold, warp, body; default every kind the cache holds); ``--random-heading``
turns each training clip's readings by a random yaw (:func:`make_batch`).

``--time-budget`` (the ``deadline`` of :func:`train_group`) splits each process's minutes among its nets by cost
and never starts an epoch that would overrun; an unfinished net keeps its best epoch and ``--resume`` continues it
later. On a GPU: ``--device cuda`` (batch 256 is then cheap).
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pip_kinematics.core.body.rotations import rot_z
from pip_kinematics.core.data.cache import augmentation_kind
from pip_kinematics.core.data.imu_errors import ImuErrorModel, apply_imu_errors
from pip_kinematics.core.data.motion import FPS as _FPS
from pip_kinematics.core.nets.network_io import network_input
from pip_kinematics.core.nets.networks import (NET_NAMES, PAPER_NAMES, KinematicsStack, RNNBlock, StackConfig, WEIGHTS_VERSION,
                       load_weights, save_weights)

__all__ = ["TrainConfig", "TrainTake", "prepare_takes", "split_validation", "sample_clips",
           "tile_clips", "make_batch", "net_loss", "cumulative_velocity_loss", "train_net", "NetResult",
           "assemble_weights", "load_checkpoint", "CHECKPOINT_FORMAT", "train_group", "train_nets",
           "best_states_from_checkpoints", "training_metadata"]

CHECKPOINT_FORMAT = "pip_ros2.kinematics_checkpoint"
#: The kinds of augmented copy a cache can hold (``pip-build-cache --mirror --holds --time-warp --bodies``).
AUGMENTATIONS = ("mirror", "hold", "warp", "body")
CHECKPOINT_VERSION = 1
FINETUNE_NETS = ("pl", "pa", "ra")
#: Relative training cost per net (full size), for balancing ``--jobs`` groups.
NET_COST = {"pl": 1.0, "pa": 0.97, "ra": 1.0, "va": 1.03, "cf": 0.12}
VEL_WINDOWS = (1, 3, 9, 27)

# what each net reads (upstream ground truth, then x), predicts, and seeds its initialiser with
_NET_UPSTREAM = {"pl": None, "pa": "leaf", "ra": "joints", "va": "joints", "cf": "joints"}
_NET_TARGET = {"pl": "leaf", "pa": "joints", "ra": "sixd", "va": "vel", "cf": "contact"}
_NET_INIT = {"pl": "leaf", "va": "vel"}


@dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters of one net (defaults: PIP / TransPose, see the module docstring)."""

    epochs: int = 40
    clip_len: int = 200
    batch_size: int = 256
    lr: float = 1e-3
    max_clips: Optional[int] = None       # clips per epoch (None: every take's share)
    val_fraction: float = 0.1
    patience: int = 6
    leaf_noise: float = 0.04              # m, on the leaf positions fed to P_A
    joint_noise: float = 0.025            # m, on the joint positions fed to R_A, V_A, C_F
    seed: int = 0
    min_frames: int = 13                  # shorter takes are skipped (PIP drops <= 12 frames)
    grad_clip: float = 0.0                # max gradient norm, 0 = off (PIP: none)
    imu_errors: Optional[dict] = None     # ImuErrorModel fields drawn on a share of the clips (None: clean IMUs)
    imu_error_share: float = 0.0          # share of the training clips that get a fresh draw of imu_errors
    exclude: Tuple[str, ...] = ()         # globs on take ids left out of training with their copies (hold-out)
    augment: Optional[Tuple[str, ...]] = None  # augmented copies of the cache trained on (None: all it holds)
    random_heading: bool = False          # each training clip's IMU readings turned by a random yaw
    val_with_errors: bool = False         # validation clips get the IMU errors too (same share, fixed draw)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.clip_len < 2 or self.batch_size < 1:
            raise ValueError("epochs, clip_len and batch_size must be positive (clip_len >= 2)")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.max_clips is not None and self.max_clips < 1:
            raise ValueError(f"max_clips must be >= 1, got {self.max_clips}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.patience < 1:
            raise ValueError(f"patience must be >= 1, got {self.patience}")
        if self.leaf_noise < 0 or self.joint_noise < 0 or self.grad_clip < 0:
            raise ValueError("noise levels and grad_clip must be >= 0")
        if self.min_frames < 2:
            raise ValueError(f"min_frames must be >= 2, got {self.min_frames}")
        if not 0.0 <= self.imu_error_share <= 1.0:
            raise ValueError(f"imu_error_share must be in [0, 1], got {self.imu_error_share}")
        if self.imu_errors is not None:
            ImuErrorModel.from_dict(self.imu_errors)  # validates the fields
        if self.augment is not None and not set(self.augment) <= set(AUGMENTATIONS):
            raise ValueError(f"augment: unknown kinds {sorted(set(self.augment) - set(AUGMENTATIONS))}; "
                             f"expected some of {AUGMENTATIONS}")

    def excludes(self, entry: Mapping) -> bool:
        """Whether the cache index entry ``entry`` (or the take it was augmented from) matches ``exclude``."""
        import fnmatch

        ids = [entry.get("id", ""), entry.get("mirror_of") or "", entry.get("augmented_from") or ""]
        return any(fnmatch.fnmatchcase(i, g) for g in self.exclude for i in ids if i)

    def uses(self, entry: Mapping) -> bool:
        """Whether training reads the cache index entry ``entry``: not excluded, and an original take or a copy
        of a kind in ``augment``."""
        kind = augmentation_kind(entry)
        return not self.excludes(entry) and (not kind or self.augment is None or kind in self.augment)

    def error_model(self) -> Optional[ImuErrorModel]:
        """The IMU error model of the training augmentation, or None when no clip gets errors."""
        if self.imu_errors is None or self.imu_error_share == 0.0:
            return None
        model = ImuErrorModel.from_dict(self.imu_errors)
        return None if model.is_zero else model

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# --- data ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class TrainTake:
    """One take as the trainer reads it, float32, N frames: ``x`` (N, 72) network input; ``leaf`` (N, 15) and
    ``joints`` (N, 69) root-frame positions (m); ``sixd`` (N, 90); ``vel`` (N, 72) root-frame velocity / vel_scale;
    ``contact`` (N, 2). ``name`` and ``activity`` for reporting; ``group``: the original take's id, shared by a
    take and its augmented copies (``pip-build-cache --mirror --holds``), so that validation holds out all.
    ``orientation`` (N, 6, 3, 3) / ``free_acceleration`` (N, 6, 3): the IMU readings behind ``x``, kept when the
    training draws IMU errors (:attr:`TrainConfig.imu_errors`), else None."""

    name: str
    activity: str
    x: np.ndarray
    leaf: np.ndarray
    joints: np.ndarray
    sixd: np.ndarray
    vel: np.ndarray
    contact: np.ndarray
    group: str = ""
    orientation: Optional[np.ndarray] = None
    free_acceleration: Optional[np.ndarray] = None
    augmentation: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.x.shape[0])

    @property
    def is_augmented(self) -> bool:
        return bool(self.group) and self.group != self.name


def prepare_takes(takes: Iterable, vel_scale: float = 3.0, keep_imu: bool = False) -> List[TrainTake]:
    """:class:`TrainTake` list from cached takes (``cache.CachedTake`` or any mapping with the cache's arrays:
    orientation, free_acceleration, leaf_pos, full_pos, reduced_6d, velocity, contact; optional name, activity,
    mirror_of, augmented_from). ``keep_imu`` keeps the IMU arrays (for IMU-error augmentation)."""
    out = []
    for k, t in enumerate(takes):
        get = (lambda key, t=t: np.asarray(t[key]))
        n = get("orientation").shape[0]
        name = getattr(t, "id", None) or (t.get("name") if isinstance(t, Mapping) else None) or f"take{k}"
        activity = getattr(t, "activity", None) or (t.get("activity", "") if isinstance(t, Mapping) else "")
        entry = getattr(t, "entry", None) or (t if isinstance(t, Mapping) else {})
        group = entry.get("mirror_of") or entry.get("augmented_from") or name
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
        out.append(TrainTake(
            name=str(name), activity=str(activity),
            x=f32(network_input(get("orientation"), get("free_acceleration"))),
            leaf=f32(get("leaf_pos").reshape(n, 15)), joints=f32(get("full_pos").reshape(n, 69)),
            sixd=f32(get("reduced_6d").reshape(n, 90)), vel=f32(get("velocity").reshape(n, 72) / vel_scale),
            contact=f32(get("contact").reshape(n, 2)), group=str(group),
            orientation=f32(get("orientation")) if keep_imu else None,
            free_acceleration=f32(get("free_acceleration")) if keep_imu else None,
            augmentation=augmentation_kind(entry)))
    return out


def split_validation(takes: Sequence[TrainTake], fraction: float, seed: int
                     ) -> Tuple[List[TrainTake], List[TrainTake]]:
    """(train, validation) by whole takes: ``ceil(fraction * n)`` of the n original takes, chosen by ``seed``, are
    held out together with their augmented copies. Mirrors are dropped rather than validated on; hold copies (a
    still T-pose or stand into or out of the take) are validated on, since every live session starts from a
    calibration T-pose. No validation when fewer than 2 original takes or ``fraction`` = 0 (early stopping then
    watches the training loss)."""
    groups = sorted({t.group or t.name for t in takes})
    n = len(groups)
    k = 0 if fraction <= 0 or n < 2 else min(n - 1, max(1, math.ceil(fraction * n)))
    held = set(np.random.default_rng([seed, 9176]).permutation(groups)[:k].tolist())
    train = [t for t in takes if (t.group or t.name) not in held]
    val = [t for t in takes if (t.group or t.name) in held and t.augmentation in ("", "hold")]
    return train, val


Clip = Tuple[int, int, int]  # (take index, start frame, length)


def sample_clips(lengths: Sequence[int], clip_len: int, rng: np.random.Generator, max_clips: Optional[int] = None,
                 min_frames: int = 13) -> List[Clip]:
    """One epoch's clips: ceil(N / clip_len) clips at uniform random offsets per take of N >= clip_len frames,
    one whole (padded) clip per shorter take of >= ``min_frames`` frames; shuffled; at most ``max_clips``."""
    clips: List[Clip] = []
    for i, n in enumerate(lengths):
        if n < min_frames:
            continue
        if n <= clip_len:
            clips.append((i, 0, n))
            continue
        for s in rng.integers(0, n - clip_len + 1, size=math.ceil(n / clip_len)):
            clips.append((i, int(s), clip_len))
    order = rng.permutation(len(clips))
    clips = [clips[j] for j in order]
    return clips[:max_clips] if max_clips is not None else clips


def tile_clips(lengths: Sequence[int], clip_len: int, min_frames: int = 13) -> List[Clip]:
    """Deterministic non-overlapping clips covering every take (validation); remainders >= min_frames kept."""
    clips: List[Clip] = []
    for i, n in enumerate(lengths):
        for s in range(0, n, clip_len):
            m = min(clip_len, n - s)
            if m >= min_frames:
                clips.append((i, s, m))
    return clips


def make_batch(takes: Sequence[TrainTake], clips: Sequence[Clip], net: str, clip_len: int,
               errors: Optional[Tuple[ImuErrorModel, float, np.random.Generator]] = None,
               heading: Optional[np.random.Generator] = None) -> Dict[str, np.ndarray]:
    """Padded arrays of one batch for ``net``: ``upstream`` (B, T, 15|69) ground truth fed upstream (absent for
    P_L), ``x`` (B, T, 72), ``target`` (B, T, out), ``init`` (B, d) first-frame label (P_L, V_A), ``mask`` (B, T).
    ``errors`` = (model, share, rng): each clip, with probability ``share``, gets ``x`` from a fresh draw of the
    IMU error model on its readings; ``heading`` (an rng): each clip's readings (after the errors) are turned
    about the world z axis by a yaw uniform in [-pi, pi) (the targets are root-frame, so they stay). Both need
    the takes' IMU readings (:func:`prepare_takes` ``keep_imu=True``)."""
    b, tlen = len(clips), max(c[2] for c in clips) if clips else clip_len
    up_key, tgt_key, init_key = _NET_UPSTREAM[net], _NET_TARGET[net], _NET_INIT.get(net)
    t0 = takes[clips[0][0]]
    out = {"x": np.zeros((b, tlen, 72), np.float32), "mask": np.zeros((b, tlen), np.float32),
           "target": np.zeros((b, tlen, getattr(t0, tgt_key).shape[1]), np.float32)}
    if up_key:
        out["upstream"] = np.zeros((b, tlen, getattr(t0, up_key).shape[1]), np.float32)
    if init_key:
        out["init"] = np.zeros((b, getattr(t0, init_key).shape[1]), np.float32)
    for j, (i, s, m) in enumerate(clips):
        t = takes[i]
        with_errors = errors is not None and errors[2].random() < errors[1]
        if (with_errors or heading is not None) and (t.orientation is None or t.free_acceleration is None):
            raise ValueError(f"{t.name}: IMU augmentation needs prepare_takes(..., keep_imu=True)")
        ori = acc = None
        if with_errors:
            ori, acc = apply_imu_errors(t.orientation[s:s + m], t.free_acceleration[s:s + m], errors[0],
                                        fps=_FPS, rng=errors[2])
        if heading is not None:
            if ori is None:
                ori, acc = t.orientation[s:s + m], t.free_acceleration[s:s + m]
            rz = rot_z(heading.uniform(-math.pi, math.pi)).astype(np.float32)
            ori, acc = rz @ ori, acc @ rz.T
        out["x"][j, :m] = t.x[s:s + m] if ori is None else network_input(ori, acc)
        out["mask"][j, :m] = 1.0
        out["target"][j, :m] = getattr(t, tgt_key)[s:s + m]
        if up_key:
            out["upstream"][j, :m] = getattr(t, up_key)[s:s + m]
        if init_key:
            out["init"][j] = getattr(t, init_key)[s]
    return out


# --- losses ---------------------------------------------------------------------------------------------

def masked_mse(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Mean squared error over valid frames and all output values."""
    err = (pred - target) ** 2 * mask.unsqueeze(-1)
    return err.sum() / (mask.sum().clamp_min(1.0) * pred.shape[-1])


def cumulative_velocity_loss(pred: Tensor, target: Tensor, mask: Tensor,
                             windows: Sequence[int] = VEL_WINDOWS) -> Tensor:
    """TransPose cumulative velocity loss sum_n L_vel(n), normalised by (valid frames x values); see module doc."""
    err = (pred - target) * mask.unsqueeze(-1)
    b, t, d = err.shape
    total = err.new_zeros(())
    for n in windows:
        m = t // n
        if m == 0:
            continue
        acc = err[:, :m * n].reshape(b, m, n, d).sum(2)
        total = total + (acc ** 2).sum()
    return total / (mask.sum().clamp_min(1.0) * d)


def masked_bce(logits: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """BCE-with-logits summed over the two feet, mean over valid frames."""
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none").sum(-1)
    return (bce * mask).sum() / mask.sum().clamp_min(1.0)


def net_loss(net: str, pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """The paper's loss of ``net`` (docs/kinematics.md#losses)."""
    if net == "va":
        return cumulative_velocity_loss(pred, target, mask)
    if net == "cf":
        return masked_bce(pred, target, mask)
    return masked_mse(pred, target, mask)


# --- model wrapper (what DDP wraps) ------------------------------------------------------------------------

class _TrainModule(nn.Module):
    """RNN block + its learned initialiser as one module: (input (B, T, n_in), init (B, d) | None) -> (B, T, out)."""

    def __init__(self, block: RNNBlock):
        super().__init__()
        self.block = block

    def forward(self, inp: Tensor, init: Optional[Tensor] = None) -> Tensor:
        state = self.block.initial_state(init, inp.shape[0], inp) if init is not None else None
        y, _ = self.block(inp, state)
        return y


def _batch_tensors(batch: Dict[str, np.ndarray], net: str, cfg: TrainConfig, device: torch.device,
                   noise: bool, gen: Optional[torch.Generator]) -> Tuple[Tensor, Optional[Tensor], Tensor, Tensor]:
    x = torch.from_numpy(batch["x"]).to(device)
    if "upstream" in batch:
        up = torch.from_numpy(batch["upstream"])
        sigma = cfg.leaf_noise if net == "pa" else cfg.joint_noise
        if noise and sigma > 0:
            up = up + sigma * torch.randn(up.shape, generator=gen)
        inp = torch.cat([up.to(device), x], -1)
    else:
        inp = x
    init = torch.from_numpy(batch["init"]).to(device) if "init" in batch else None
    return inp, init, torch.from_numpy(batch["target"]).to(device), torch.from_numpy(batch["mask"]).to(device)


# --- distributed helpers ------------------------------------------------------------------------------------

def _dist():
    import torch.distributed as dist

    return dist if dist.is_available() and dist.is_initialized() else None


def _rank_world() -> Tuple[int, int]:
    d = _dist()
    return (d.get_rank(), d.get_world_size()) if d else (0, 1)


class _Indices(torch.utils.data.Dataset):
    def __init__(self, n: int):
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> int:
        return i


def _rank_share(n: int, rank: int, world: int, seed: int, epoch: int) -> List[int]:
    if world == 1:
        return list(range(n))
    from torch.utils.data.distributed import DistributedSampler

    sampler = DistributedSampler(_Indices(n), num_replicas=world, rank=rank, shuffle=False, seed=seed)
    sampler.set_epoch(epoch)
    return list(sampler)


# --- checkpoints -------------------------------------------------------------------------------------------

def _atomic_save(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def checkpoint_path(checkpoint_dir: os.PathLike | str, net: str, prefix: str = "") -> Path:
    return Path(checkpoint_dir) / f"{prefix}{net}.ckpt"


def load_checkpoint(path: os.PathLike | str) -> dict:
    """Read a net checkpoint (``weights_only``) and check its format; raises ValueError on a foreign file."""
    ck = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT or ck.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} v{CHECKPOINT_VERSION} file")
    return ck


# --- training one net -----------------------------------------------------------------------------------

@dataclass
class NetResult:
    """Outcome of :func:`train_net`: the best ``state_dict`` of the RNN block (keys as in ``RNNBlock``),
    ``info`` (plain data: epochs, losses, throughput, wall time) for the weights' metadata, the per-epoch
    ``history`` and the last epoch's weights ``final_state``."""

    net: str
    state_dict: Dict[str, Tensor]
    info: dict
    history: List[dict]
    final_state: Dict[str, Tensor] = dataclasses.field(default_factory=dict)


def _seed_for(*parts: int) -> int:
    return int(np.random.default_rng(list(parts)).integers(0, 2**62))


def _evaluate(model: nn.Module, net: str, takes: Sequence[TrainTake], clips: Sequence[Clip], cfg: TrainConfig,
              device: torch.device, rank: int, world: int) -> float:
    """Mean validation loss (no label noise, eval mode), split over ranks and all-reduced. With
    ``cfg.val_with_errors`` the training's IMU errors on the same share of the validation clips, one fixed draw
    (the same every epoch)."""
    model.eval()
    mine = list(clips[rank::world])
    total = torch.zeros(2, dtype=torch.float64)
    err_model = cfg.error_model() if cfg.val_with_errors else None
    with torch.no_grad():
        for k in range(0, len(mine), cfg.batch_size):
            errors = None if err_model is None else (
                err_model, cfg.imu_error_share, np.random.default_rng([cfg.seed, NET_NAMES.index(net), 4, rank, k]))
            batch = make_batch(takes, mine[k:k + cfg.batch_size], net, cfg.clip_len, errors)
            inp, init, target, mask = _batch_tensors(batch, net, cfg, device, noise=False, gen=None)
            loss = net_loss(net, model(inp, init), target, mask)
            frames = float(mask.sum())
            total += torch.tensor([float(loss) * frames, frames], dtype=torch.float64)
    d = _dist()
    if d is not None:
        d.all_reduce(total)
    model.train()
    return float(total[0] / total[1]) if total[1] > 0 else float("nan")


def train_net(net: str, train_takes: Sequence[TrainTake], val_takes: Sequence[TrainTake], cfg: TrainConfig,
              stack_config: StackConfig = StackConfig(), *, device: str = "cpu",
              checkpoint_dir: Optional[os.PathLike | str] = None, checkpoint_prefix: str = "",
              resume: bool = False, init_state: Optional[Dict[str, Tensor]] = None, progress: bool = True,
              log: Callable[[str], None] = print, position: int = 0,
              deadline: Optional[float] = None) -> NetResult:
    """Train one net (``pl``, ``pa``, ``ra``, ``va`` or ``cf``) and return its best weights (module docstring).

    ``init_state``: start from these RNN-block weights (fine-tuning). With ``checkpoint_dir`` a checkpoint is
    written after every epoch (rank 0) and, with ``resume``, an existing one is continued (a finished one is
    returned as is). Runs data-parallel when a ``torch.distributed`` process group is initialised.
    ``deadline`` (``time.time()`` seconds): no epoch is started that would end after it (judged by the last
    epoch's duration; at least one epoch always runs); the checkpoint then stays unfinished, so ``resume``
    can continue it later.
    """
    if net not in NET_NAMES:
        raise ValueError(f"unknown net {net!r}; expected one of {NET_NAMES}")
    if not train_takes:
        raise ValueError("no training takes")
    dev = torch.device(device)
    rank, world = _rank_world()
    net_idx = NET_NAMES.index(net)
    torch.manual_seed(_seed_for(cfg.seed, net_idx))
    block = RNNBlock(stack_config.specs()[net], stack_config.num_layers, stack_config.dropout,
                     stack_config.init_widths)
    if init_state is not None:
        block.load_state_dict(init_state)
    model = _TrainModule(block).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)

    state = {"epoch": 0, "best_val": float("inf"), "best_epoch": 0, "bad_epochs": 0, "history": [],
             "wall_s": 0.0, "clips_seen": 0, "done": False, "initial_val": float("nan")}
    best_state = {k: v.detach().cpu().clone() for k, v in block.state_dict().items()}
    ck_path = checkpoint_path(checkpoint_dir, net, checkpoint_prefix) if checkpoint_dir is not None else None
    if resume and ck_path is not None and ck_path.is_file():
        ck = load_checkpoint(ck_path)
        if ck["stack_config"] != stack_config.to_dict() or ck["net"] != net:
            raise ValueError(f"{ck_path}: checkpoint of another configuration ({ck['net']}, {ck['stack_config']})")
        block.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        best_state = ck["best_state"]
        state.update({k: ck[k] for k in state})
        if state["done"] and state["epoch"] < cfg.epochs and state["bad_epochs"] < cfg.patience:
            state["done"] = False  # more epochs were asked for than the finished run had
        log(f"[pip-train] {net}: resumed {ck_path} at epoch {state['epoch']} (best val {state['best_val']:.5g} "
            f"at {state['best_epoch']})")
    ddp_model: nn.Module = model
    d = _dist()
    if d is not None:
        from torch.nn.parallel import DistributedDataParallel

        ddp_model = DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)

    lengths = [t.num_frames for t in train_takes]
    val_src = val_takes if val_takes else train_takes
    val_clips = tile_clips([t.num_frames for t in val_src], cfg.clip_len, cfg.min_frames)
    per_rank_batch = max(1, cfg.batch_size // world)

    from tqdm import tqdm

    if state["epoch"] == 0:  # the starting weights are the first candidate (fine-tuning never gets worse)
        state["initial_val"] = _evaluate(model, net, val_src, val_clips, cfg, dev, rank, world)
        if math.isfinite(state["initial_val"]):
            state["best_val"] = state["initial_val"]
    last_wall, out_of_time = 0.0, False
    while not state["done"] and state["epoch"] < cfg.epochs:
        if deadline is not None and state["epoch"] >= 1:
            flag = torch.tensor([1.0 if time.time() + last_wall > deadline else 0.0])
            if d is not None:
                d.all_reduce(flag, op=d.ReduceOp.MAX)   # every rank stops at the same epoch
            if flag.item() > 0:
                out_of_time = True
                if rank == 0:
                    log(f"[pip-train] {PAPER_NAMES[net]}: time budget reached after epoch {state['epoch']} "
                        f"(best val {state['best_val']:.5g} at epoch {state['best_epoch']}); --resume continues")
                break
        epoch = state["epoch"] + 1
        t_start = time.perf_counter()
        rng = np.random.default_rng([cfg.seed, net_idx, epoch])
        clips = sample_clips(lengths, cfg.clip_len, rng, cfg.max_clips, cfg.min_frames)
        mine = [clips[i] for i in _rank_share(len(clips), rank, world, cfg.seed, epoch)]
        torch.manual_seed(_seed_for(cfg.seed, net_idx, epoch, rank))
        gen = torch.Generator().manual_seed(_seed_for(cfg.seed, net_idx, epoch, rank, 1))
        err_model = cfg.error_model()
        errors = None if err_model is None else (err_model, cfg.imu_error_share,
                                                  np.random.default_rng([cfg.seed, net_idx, epoch, rank, 2]))
        heading = np.random.default_rng([cfg.seed, net_idx, epoch, rank, 3]) if cfg.random_heading else None
        model.train()
        run_loss, run_frames = 0.0, 0.0
        steps = range(0, len(mine), per_rank_batch)
        bar = tqdm(steps, desc=f"{PAPER_NAMES[net]} epoch {epoch}/{cfg.epochs}", unit="batch", leave=False,
                   disable=not progress or rank != 0, position=position, dynamic_ncols=True)
        for k in bar:
            batch = make_batch(train_takes, mine[k:k + per_rank_batch], net, cfg.clip_len, errors, heading)
            inp, init, target, mask = _batch_tensors(batch, net, cfg, dev, noise=True, gen=gen)
            loss = net_loss(net, ddp_model(inp, init), target, mask)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            frames = float(mask.sum())
            run_loss += float(loss.detach()) * frames
            run_frames += frames
            bar.set_postfix(loss=f"{run_loss / max(run_frames, 1.0):.5f}")
        bar.close()
        train_loss = run_loss / max(run_frames, 1.0)
        if d is not None:
            t = torch.tensor([run_loss, run_frames], dtype=torch.float64)
            d.all_reduce(t)
            train_loss = float(t[0] / t[1].clamp_min(1.0))
        t_train = time.perf_counter() - t_start
        val_loss = _evaluate(model, net, val_src, val_clips, cfg, dev, rank, world)
        wall = time.perf_counter() - t_start
        last_wall = wall
        state["wall_s"] += wall
        state["clips_seen"] += len(clips)
        state["epoch"] = epoch
        improved = val_loss < state["best_val"]
        if improved:
            state.update(best_val=val_loss, best_epoch=epoch, bad_epochs=0)
            best_state = {k: v.detach().cpu().clone() for k, v in block.state_dict().items()}
        else:
            state["bad_epochs"] += 1
        if state["bad_epochs"] >= cfg.patience or epoch >= cfg.epochs:
            state["done"] = True
        rec = {"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss, "clips": len(clips),
               "train_s": round(t_train, 3), "wall_s": round(wall, 3),
               "clips_per_s": round(len(clips) / t_train, 3) if t_train > 0 else 0.0}
        state["history"] = list(state["history"]) + [rec]
        if rank == 0:
            log(f"[pip-train] {PAPER_NAMES[net]} epoch {epoch}: train {train_loss:.5g} val {val_loss:.5g}"
                f"{' *' if improved else ''}  {len(clips)} clips in {t_train:.1f} s "
                f"({rec['clips_per_s']:.1f} clips/s, {world} rank(s))")
            if ck_path is not None:
                _atomic_save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "net": net,
                              "stack_config": stack_config.to_dict(), "train_config": cfg.to_dict(),
                              "model": {k: v.detach().cpu() for k, v in block.state_dict().items()},
                              "optimizer": opt.state_dict(), "best_state": best_state, **state}, ck_path)
        if d is not None:
            d.barrier()
    info = {"net": PAPER_NAMES[net], "epochs": int(state["epoch"]), "best_epoch": int(state["best_epoch"]),
            "best_val_loss": float(state["best_val"]), "wall_s": round(float(state["wall_s"]), 1),
            "clips_seen": int(state["clips_seen"]), "world_size": world, "train_takes": len(train_takes),
            "val_takes": len(val_takes), "train_frames": int(sum(lengths)), "lr": cfg.lr,
            "stopped_early": bool(state["bad_epochs"] >= cfg.patience),
            "stopped_by_time_budget": out_of_time,
            "initial_val_loss": float(state["initial_val"])}
    if state["history"]:
        info["final_train_loss"] = float(state["history"][-1]["train_loss"])
        info["clips_per_s"] = float(np.median([h["clips_per_s"] for h in state["history"]]))
    final = {k: v.detach().cpu().clone() for k, v in block.state_dict().items()}
    return NetResult(net, best_state, info, list(state["history"]), final)


# --- assembling the weights file ------------------------------------------------------------------------

def assemble_weights(out: os.PathLike | str, stack_config: StackConfig, nets: Mapping[str, Dict[str, Tensor]],
                     metadata: dict, base: Optional[os.PathLike | str] = None) -> KinematicsStack:
    """Write ``out`` from per-net block state dicts; nets missing from ``nets`` come from the ``base`` weights.

    Raises ValueError when a net has no source."""
    stack = KinematicsStack(stack_config)
    full: Dict[str, Tensor] = {}
    if base is not None:
        base_cfg, base_state, _ = load_weights(base)
        if base_cfg != stack_config:
            raise ValueError(f"{base}: base weights have config {base_cfg}, expected {stack_config}")
        full.update(base_state)
    for n, sd in nets.items():
        full.update({f"nets.{n}.{k}": v for k, v in sd.items()})
    missing = [n for n in NET_NAMES if not any(k.startswith(f"nets.{n}.") for k in full)]
    if missing:
        raise ValueError(f"no weights for {', '.join(PAPER_NAMES[n] for n in missing)}: train them (--nets) or "
                         f"give --init-weights")
    stack.load_state_dict(full, strict=True)
    save_weights(stack, out, metadata)
    return stack


# --- training several nets (what ``pip-train`` runs) ------------------------------------------------------

def _partition(nets: Sequence[str], jobs: int) -> List[List[str]]:
    """Greedy longest-first split of ``nets`` into ``jobs`` groups of similar total cost."""
    groups: List[List[str]] = [[] for _ in range(min(jobs, len(nets)))]
    load = [0.0] * len(groups)
    for n in sorted(nets, key=lambda n: -NET_COST[n]):
        g = int(np.argmin(load))
        groups[g].append(n)
        load[g] += NET_COST[n]
    return [sorted(g, key=NET_NAMES.index) for g in groups if g]


def _keep_freed_memory() -> None:
    """glibc: serve every allocation from the heap and never trim it, so the ~200 MB activation buffers of a
    256-clip LSTM batch are reused instead of mmap-ed and page-faulted anew each step (measured: ~1.3 s of system
    time per step without it, ~0 with it; ~10 % faster). No-op elsewhere."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-4, 0)          # M_MMAP_MAX = 0
        libc.mallopt(-1, 2 ** 30)    # M_TRIM_THRESHOLD = 1 GiB
    except (OSError, AttributeError):
        pass


def _base_states(path) -> Dict[str, Dict[str, Tensor]]:
    _, state, _ = load_weights(path)
    out: Dict[str, Dict[str, Tensor]] = {n: {} for n in NET_NAMES}
    for k, v in state.items():
        _, n, rest = k.split(".", 2)
        out[n][rest] = v
    return out


def train_group(cache: os.PathLike | str, nets: Sequence[str], cfg: TrainConfig, stack_config: StackConfig, *,
                checkpoint_dir: os.PathLike | str, device: str = "cpu", threads: int = 1, finetune: bool = False,
                resume: bool = False, init_weights: Optional[os.PathLike | str] = None, progress: bool = True,
                position: int = 0, deadline: Optional[float] = None) -> Dict[str, dict]:
    """Train ``nets`` one after the other in this process on the train split of ``cache``; returns each net's
    :attr:`NetResult.info`.

    ``threads``: torch threads of this process. ``finetune``: checkpoints are named ``finetune_<net>.ckpt``.
    ``init_weights``: weights file the nets start from. ``deadline`` (``time.time()`` seconds): shared among the
    nets by cost (:data:`NET_COST`; time a net leaves unused by stopping early goes to the next ones).
    """
    torch.set_num_threads(threads)
    _keep_freed_memory()
    from pip_kinematics.core.data.cache import load_cache

    takes = prepare_takes([t for t in load_cache(cache, split="train") if cfg.uses(t.entry)],
                          stack_config.vel_scale, keep_imu=cfg.error_model() is not None or cfg.random_heading)
    if not takes:
        raise ValueError(f"no training takes left in {cache} after --exclude {' '.join(cfg.exclude)}")
    train, val = split_validation(takes, cfg.val_fraction, cfg.seed)
    init_states = _base_states(init_weights) if init_weights else {}
    prefix = "finetune_" if finetune else ""
    infos = {}
    for i, n in enumerate(nets):
        net_deadline = None
        if deadline is not None:   # share what is left by cost; early stops hand time on
            left = deadline - time.time()
            net_deadline = time.time() + left * NET_COST[n] / sum(NET_COST[m] for m in nets[i:])
        res = train_net(n, train, val, cfg, stack_config, device=device, checkpoint_dir=checkpoint_dir,
                        checkpoint_prefix=prefix, resume=resume, init_state=init_states.get(n),
                        progress=progress, position=position, deadline=net_deadline)
        infos[n] = res.info
    return infos


def _worker(kwargs: dict, nets: List[str], position: int, queue) -> None:
    """Entry point of one :func:`train_nets` process."""
    try:
        queue.put((position, train_group(nets=nets, position=position, **kwargs), None))
    except BaseException as exc:  # reported to the parent, which raises
        queue.put((position, {}, f"{type(exc).__name__}: {exc}"))


def train_nets(cache: os.PathLike | str, nets: Sequence[str], cfg: TrainConfig, stack_config: StackConfig, *,
               checkpoint_dir: os.PathLike | str, jobs: int = 1, threads: int = 1, device: str = "cpu",
               finetune: bool = False, resume: bool = False, init_weights: Optional[os.PathLike | str] = None,
               progress: bool = True, deadline: Optional[float] = None,
               log: Callable[[str], None] = print) -> Dict[str, dict]:
    """:func:`train_group` of all ``nets`` in this process (``jobs`` = 1 or one net), or of disjoint groups of
    similar cost in ``jobs`` spawned processes with ``threads`` threads each; each net's info. Raises
    RuntimeError with the processes' errors when one of them failed."""
    kwargs = dict(cache=cache, cfg=cfg, stack_config=stack_config, checkpoint_dir=checkpoint_dir, device=device,
                  threads=threads, finetune=finetune, resume=resume, init_weights=init_weights, progress=progress,
                  deadline=deadline)
    if jobs == 1 or len(nets) == 1:
        return train_group(nets=list(nets), position=0, **kwargs)
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    groups = _partition(nets, jobs)
    log(f"[pip-train] {len(groups)} processes x {threads} thread(s): " + "; ".join(",".join(g) for g in groups))
    procs = [ctx.Process(target=_worker, args=(kwargs, g, i, queue)) for i, g in enumerate(groups)]
    for p in procs:
        p.start()
    infos: Dict[str, dict] = {}
    errors = []
    for _ in procs:
        _, inf, err = queue.get()
        infos.update(inf)
        if err:
            errors.append(err)
    for p in procs:
        p.join()
    if errors:
        raise RuntimeError("; ".join(errors))
    return infos


def best_states_from_checkpoints(checkpoint_dir: os.PathLike | str, stack_config: StackConfig,
                                 infos: Mapping[str, dict], *, finetune: bool = False,
                                 log: Callable[[str], None] = print) -> Tuple[Dict[str, Dict[str, Tensor]],
                                                                             Dict[str, dict]]:
    """(best block state per net, training info per net) from the checkpoints in ``checkpoint_dir`` of
    ``stack_config`` (others are skipped); an unfinished checkpoint gives its best epoch so far (logged). A net's
    info is ``infos[net]`` when it was trained in this run, else read from its checkpoint."""
    prefix = "finetune_" if finetune else ""
    states: Dict[str, Dict[str, Tensor]] = {}
    training: Dict[str, dict] = {}
    for n in NET_NAMES:
        p = checkpoint_path(checkpoint_dir, n, prefix)
        if p.is_file():
            ck = load_checkpoint(p)
            if ck["stack_config"] != stack_config.to_dict():
                continue
            if not ck["done"]:
                log(f"[pip-train] {PAPER_NAMES[n]}: {p} is unfinished (epoch {ck['epoch']}); using its best "
                    f"epoch so far ({ck['best_epoch']})")
            states[n] = ck["best_state"]
            training[n] = infos.get(n, {"net": PAPER_NAMES[n], "epochs": int(ck["epoch"]),
                                        "best_epoch": int(ck["best_epoch"]), "best_val_loss": float(ck["best_val"]),
                                        "wall_s": round(float(ck["wall_s"]), 1), "from_checkpoint": True})
    return states, training


def training_metadata(cache: os.PathLike | str, cfg: TrainConfig, stack_config: StackConfig,
                      nets: Mapping[str, dict], wall_s: float, *, finetune: bool = False,
                      init_weights: Optional[os.PathLike | str] = None, threads: int = 1, jobs: int = 1,
                      device: str = "cpu", time_budget_min: Optional[float] = None) -> dict:
    """The metadata dict of a trained weights file: hyper-parameters, the cache's train split, the run (``nets``:
    per-net training info, :func:`best_states_from_checkpoints`) and, when fine-tuning, the base's training."""
    base_meta: dict = {}
    if init_weights:
        _, _, base_meta = load_weights(init_weights)
    from pip_kinematics.core.data.cache import read_index

    index = read_index(cache)
    train_entries = [t for t in index["takes"] if t["split"] == "train" and cfg.uses(t)]
    originals = [t for t in train_entries if not (t.get("mirror_of") or t.get("augmented_from"))]
    meta = {
        "version": WEIGHTS_VERSION,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "hyperparameters": {"stack": stack_config.to_dict(), "train": cfg.to_dict()},
        "vel_scale": stack_config.vel_scale,
        "input": "network_io.network_input: root-relative accelerations (m/s^2, unscaled) and orientations",
        "training": {
            "mode": "finetune" if finetune else "pretrain",
            "cache": os.path.basename(os.path.abspath(cache)),
            "skeleton_height_m": index.get("skeleton_height_m"),
            "train_takes": len(originals),
            "train_minutes": round(sum(int(t["frames"]) for t in originals) / 60.0 / 60.0, 2),
            "train_minutes_per_class": {c: round(sum(int(t["frames"]) for t in originals if t["activity"] == c)
                                                 / 3600.0, 2) for c in sorted({t["activity"] for t in originals})},
            "mirrored_takes": sum(1 for t in train_entries if t.get("mirror_of")),
            "hold_takes": sum(1 for t in train_entries if t.get("augmentation") == "hold"),
            "augmented_minutes": round(sum(int(t["frames"]) for t in train_entries if t.get("augmentation"))
                                       / 3600.0, 2),
            "data_root": index.get("data_root"),
            "wall_s": round(wall_s, 1), "threads": threads, "jobs": jobs,
            "device": device, "time_budget_min": time_budget_min, "nets": dict(nets),
        },
    }
    if finetune and base_meta:
        meta["pretraining"] = base_meta.get("training", {})
    return meta
