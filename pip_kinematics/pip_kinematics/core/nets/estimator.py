"""Online and offline kinematics estimation with the PIP RNN stack (docs/kinematics.md).

:class:`KinematicsEstimator` takes one calibrated IMU frame at a time (bone orientations in world, free
accelerations in world, m/s^2; IMU order ``skeleton.IMU_SITES``) and returns a :class:`KinematicsOutput`,
carrying the five networks' LSTM states. Initialisation (the paper's learned init, used online too):

* ``reset(init_pose_local_rot=None, init_velocity=None)``: the next frame seeds I_PL with the leaf joint
  positions of the given pose (FK on the estimator's skeleton with the root rotation set to identity, i.e. root
  frame) and I_VA with ``init_velocity`` (root frame, m/s; default zero, the paper's v(0) = 0). The default pose
  is the calibration T-pose (live use); offline processing and evaluation pass the first ground-truth frame.
* ``reseed()``: after a gap in the stream (the caller decides; :meth:`KinematicsEstimator.step` does it itself
  when given stamps and the gap exceeds ``reseed_after_gap_s``) the next frame is seeded from the LAST ESTIMATED
  pose (its leaf positions) with zero velocity, never from a T-pose.

:meth:`KinematicsEstimator.run_sequence` processes a whole take at once (``KinematicsStack.forward_sequence``
with ``nn.LSTM``) and equals frame-by-frame stepping (tested in float64 on 600 frames to 1e-6).

Inference backends (``backend=``; docs/kinematics.md#inference-backends; speeds: the README's "Accuracy and
speed", the measurements behind the choices: docs/kinematics.md#measurements):

==============  ==============================================================================================
``"script"``    **default**: the fused kernel + post-processing, TorchScript
``"int8"``      int8 LSTM matrices, the whole frame in C (:mod:`.step_int8`; the kinematics node's default)
``"eager"``     the fused kernel without TorchScript
``"module"``    reference ``nn.LSTM`` stack per frame, oneDNN disabled
==============  ==============================================================================================

The step is memory-bound: the eight 512x1024 fp32 LSTM matrices (16 MB of weights) are streamed from L3 once per
frame. Hence the default kernel (1) fuses each LSTM layer's input and recurrent weights into one GEMV with both
biases summed, (2) evaluates all four gates with one sigmoid (the cell gate's rows are scaled by 2 so that
tanh(z) = 2 sigmoid(2z) - 1), and (3) runs input vector, networks and post-processing in one TorchScript graph
without ``nn.LSTM``'s per-call overhead. It is exact (online == offline to ~1e-14 in float64). ``"int8"`` stores
the two LSTM matrices of each net as int8 with one scale per row (4x fewer bytes) and runs the whole frame in C:
the networks with float32 activations (only the weights are rounded), the input vector and the post-processing.
The product has AVX-512, AVX2 and plain C versions, picked at import. It differs from fp32 by far less than the
model's error, but is not bit-comparable with offline processing, hence not the estimator's default.
TorchScript itself is marked deprecated in torch 2.13.
"""
from __future__ import annotations

import copy
import os
import time
from pathlib import Path
import warnings
from dataclasses import dataclass, fields
from typing import Dict, List, Optional, Tuple, Union

import numpy as np
import torch
from torch import Tensor, nn

from pip_kinematics.core.nets.network_io import network_input
from pip_kinematics.core.nets.networks import INPUT_DIM, NET_NAMES, NUM_LEAF, KinematicsStack, StackConfig, load_stack
from pip_kinematics.core.body.skeleton import IGNORED_JOINTS, LEAF_JOINTS, NUM_JOINTS, PARENTS, REDUCED_JOINTS, Skeleton, \
    forward_kinematics
from pip_kinematics.core.nets.step_int8 import Int8StepKernel

__all__ = ["KinematicsOutput", "KinematicsEstimator", "StepKernel", "bench_kinematics", "BACKENDS",
           "leaf_positions_of_pose", "default_weights_path", "resolve_weights_path", "SHIPPED_WEIGHTS"]

#: The shipped weights (trained on the shared CMU train split; model card beside it), inside the package.
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[2] / "weights" / "pip_kinematics.pt"


def default_weights_path() -> Path:
    """The shipped weights file; FileNotFoundError with what to do when it is missing."""
    if not SHIPPED_WEIGHTS.is_file():
        raise FileNotFoundError(f"no shipped kinematics weights at {SHIPPED_WEIGHTS}: train them with pip-train, "
                                "or name a weights file (node: -p weights:=FILE; pip-process / pip-pipeline / "
                                "pip-demo: --weights FILE)")
    return SHIPPED_WEIGHTS


def resolve_weights_path(value: "str | os.PathLike | None") -> Path:
    """``value`` (``~`` expanded) when given and non-empty, else :func:`default_weights_path`."""
    if value:
        return Path(os.path.expanduser(os.fspath(value)))
    return default_weights_path()

BACKENDS = ("script", "eager", "module", "int8")


@dataclass(frozen=True)
class KinematicsOutput:
    """One frame (or, from ``run_sequence``, N frames with a leading axis) of estimated kinematics, float64.

    ``local_rot`` (24, 3, 3): joint rotations relative to the parent (root: pelvis in world, = pelvis IMU);
    ``joint_velocity`` (24, 3): world frame, m/s; ``joint_position`` (24, 3): root-relative positions in world
    axes (m; row 0 = 0); ``contact_probability`` (2,): left, right foot; ``leaf_position`` (5, 3): P_L's leaf
    joints (``skeleton.LEAF_JOINTS``) in the root frame (m); ``joint_position_root`` (24, 3) and
    ``velocity_root`` (24, 3): the same quantities in the root (pelvis) frame; ``root_rotation`` (3, 3).
    """

    local_rot: np.ndarray
    joint_velocity: np.ndarray
    joint_position: np.ndarray
    contact_probability: np.ndarray
    leaf_position: np.ndarray
    joint_position_root: np.ndarray
    velocity_root: np.ndarray
    root_rotation: np.ndarray


_OUTPUT_FIELDS = tuple(f.name for f in fields(KinematicsOutput))


def leaf_positions_of_pose(local_rot: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Leaf joint positions (5, 3) of a pose (24, 3, 3) in its root frame (FK with root rotation identity), m."""
    lr = np.array(local_rot, dtype=np.float64, copy=True)
    if lr.shape != (NUM_JOINTS, 3, 3):
        raise ValueError(f"pose must be (24, 3, 3) local rotations, got {lr.shape}")
    lr[0] = np.eye(3)
    _, pos = forward_kinematics(lr, skeleton.offsets)
    return pos[list(LEAF_JOINTS)] - pos[0]


# --- the per-frame kernel ------------------------------------------------------------------------------

class _Cell(nn.Module):
    """One RNN block for a single time step with fused LSTM weights (see the module docstring)."""

    def __init__(self, block: nn.Module):
        super().__init__()
        if block.num_layers != 2:
            raise ValueError("the step kernel supports the 2-layer blocks of PIP only")
        h = block.hidden
        self.w_in = nn.Parameter(block.linear_in.weight.detach().t().contiguous(), requires_grad=False)
        self.b_in = nn.Parameter(block.linear_in.bias.detach().clone(), requires_grad=False)
        ws, bs = [], []
        for layer in range(2):
            w = torch.cat([getattr(block.lstm, f"weight_ih_l{layer}"), getattr(block.lstm, f"weight_hh_l{layer}")],
                          1).detach().clone()
            b = (getattr(block.lstm, f"bias_ih_l{layer}") + getattr(block.lstm, f"bias_hh_l{layer}")).detach().clone()
            w[2 * h:3 * h] *= 2.0  # cell gate: tanh(z) = 2 sigmoid(2 z) - 1
            b[2 * h:3 * h] *= 2.0
            ws.append(nn.Parameter(w.t().contiguous(), requires_grad=False))
            bs.append(nn.Parameter(b, requires_grad=False))
        self.w0, self.w1 = ws
        self.b0, self.b1 = bs
        self.w_out = nn.Parameter(block.linear_out.weight.detach().t().contiguous(), requires_grad=False)
        self.b_out = nn.Parameter(block.linear_out.bias.detach().clone(), requires_grad=False)

    def forward(self, x: Tensor, h0: Tensor, c0: Tensor, h1: Tensor, c1: Tensor
                ) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        z = torch.relu(torch.addmm(self.b_in, x, self.w_in))
        g = torch.sigmoid(torch.addmm(self.b0, torch.cat([z, h0], 1), self.w0))
        i, f, gg, o = g.chunk(4, 1)
        c0 = torch.addcmul(f * c0, i, gg, value=2.0) - i
        h0 = o * torch.tanh(c0)
        g = torch.sigmoid(torch.addmm(self.b1, torch.cat([h0, h1], 1), self.w1))
        i, f, gg, o = g.chunk(4, 1)
        c1 = torch.addcmul(f * c1, i, gg, value=2.0) - i
        h1 = o * torch.tanh(c1)
        return torch.addmm(self.b_out, h1, self.w_out), h0, c0, h1, c1


class StepKernel(nn.Module):
    """One frame through the whole stack: (orientation (6, 3, 3), free_acceleration (6, 3), 20 state tensors)
    -> (8 outputs in ``KinematicsOutput`` order, 20 new states). States: per net (P_L, P_A, R_A, V_A, C_F)
    h0, c0, h1, c1, each (1, H). TorchScript-able; weights copied from a :class:`KinematicsStack`."""

    def __init__(self, stack: KinematicsStack):
        super().__init__()
        self.pl = _Cell(stack.nets["pl"])
        self.pa = _Cell(stack.nets["pa"])
        self.ra = _Cell(stack.nets["ra"])
        self.va = _Cell(stack.nets["va"])
        self.cf = _Cell(stack.nets["cf"])
        self.vel_scale = float(stack.config.vel_scale)
        self.register_buffer("parent_index", torch.tensor([max(p, 0) for p in PARENTS], dtype=torch.long))
        self.register_buffer("reduced_index", torch.tensor(REDUCED_JOINTS, dtype=torch.long))
        mask = torch.zeros(NUM_JOINTS, 1, 1, dtype=torch.bool)
        mask[list(IGNORED_JOINTS)] = True
        self.register_buffer("identity_mask", mask)
        self.register_buffer("eye", torch.eye(3))

    def forward(self, orientation: Tensor, acceleration: Tensor, s: List[Tensor]
                ) -> Tuple[List[Tensor], List[Tensor]]:
        r_root = orientation[5]
        a_root = acceleration[5:6]
        acc = torch.cat([acceleration[:5] - a_root, a_root], 0) @ r_root
        rel = r_root.t().unsqueeze(0) @ orientation[:5]
        x = torch.cat([acc.reshape(1, 18), rel.reshape(1, 45), r_root.reshape(1, 9)], 1)
        leaf, a0, a1, a2, a3 = self.pl(x, s[0], s[1], s[2], s[3])
        joints, b0, b1, b2, b3 = self.pa(torch.cat([leaf, x], 1), s[4], s[5], s[6], s[7])
        px = torch.cat([joints, x], 1)
        sixd, c0, c1, c2, c3 = self.ra(px, s[8], s[9], s[10], s[11])
        vel, d0, d1, d2, d3 = self.va(px, s[12], s[13], s[14], s[15])
        logits, e0, e1, e2, e3 = self.cf(px, s[16], s[17], s[18], s[19])
        # 6D -> matrices (Gram-Schmidt on the two stored columns), then IK to local rotations
        d6 = sixd.reshape(15, 6)
        ca = d6[:, 0:3]
        cb = d6[:, 3:6]
        ca = ca / torch.linalg.vector_norm(ca, dim=1, keepdim=True)
        cb = cb - (ca * cb).sum(1, keepdim=True) * ca
        cb = cb / torch.linalg.vector_norm(cb, dim=1, keepdim=True)
        rot = torch.stack([ca, cb, torch.linalg.cross(ca, cb, dim=1)], 2)
        glob = self.eye.expand(24, 3, 3).clone()
        glob[self.reduced_index] = rot
        local = glob[self.parent_index].transpose(1, 2) @ glob
        local = torch.where(self.identity_mask, self.eye, local)
        local = torch.cat([r_root.unsqueeze(0), local[1:]], 0)
        v_root = vel.reshape(24, 3) * self.vel_scale
        p_root = torch.cat([joints.new_zeros(1, 3), joints.reshape(23, 3)], 0)
        rt = r_root.t()
        outs = [local, v_root @ rt, p_root @ rt, torch.sigmoid(logits.reshape(2)), leaf.reshape(5, 3), p_root,
                v_root, r_root]
        return outs, [a0, a1, a2, a3, b0, b1, b2, b3, c0, c1, c2, c3, d0, d1, d2, d3, e0, e1, e2, e3]


def _states_to_list(states: Dict[str, Tuple[Tensor, Tensor]]) -> List[Tensor]:
    out: List[Tensor] = []
    for n in NET_NAMES:
        h, c = states[n]
        out += [h[0], c[0], h[1], c[1]]
    return out


def _list_to_states(s: List[Tensor]) -> Dict[str, Tuple[Tensor, Tensor]]:
    return {n: (torch.stack([s[4 * k], s[4 * k + 2]]), torch.stack([s[4 * k + 1], s[4 * k + 3]]))
            for k, n in enumerate(NET_NAMES)}


# --- the estimator --------------------------------------------------------------------------------------

class KinematicsEstimator:
    """PIP kinematics, one frame in, one frame out, or whole sequences (see the module docstring).

    ``source``: a weights file path or a :class:`KinematicsStack`; ``device`` "cpu" or "cuda";
    ``threads``: torch intra-op threads (process-wide ``torch.set_num_threads``; None leaves it);
    ``backend``: "script" (default: fastest exact kernel), "int8" (the C kernel, ~3.5x faster, ~0.08 deg off),
    "eager" (the kernel without TorchScript) or "module" (reference ``nn.LSTM`` stack per frame) -- see the
    module docstring; ``dtype``: torch.float32 (default) or torch.float64;
    ``skeleton``: body used for the leaf positions of initial poses (default ``Skeleton()``, 1.75 m);
    ``reseed_after_gap_s``: a stamp gap (s) longer than this re-seeds from the last estimate in :meth:`step`.
    """

    def __init__(self, source: Union[str, os.PathLike, KinematicsStack], device: str = "cpu",
                 threads: Optional[int] = 1, backend: str = "script", dtype: torch.dtype = torch.float32,
                 skeleton: Optional[Skeleton] = None, reseed_after_gap_s: float = 0.5):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        if backend == "int8" and (dtype != torch.float32 or torch.device(device).type != "cpu"):
            raise ValueError("backend 'int8' runs in float32 on the CPU only")
        if not reseed_after_gap_s > 0:
            raise ValueError(f"reseed_after_gap_s must be positive, got {reseed_after_gap_s}")
        if threads is not None:
            if threads < 1:
                raise ValueError(f"threads must be >= 1, got {threads}")
            torch.set_num_threads(int(threads))
        self.device = torch.device(device)
        self.dtype = dtype
        self.backend = backend
        self.skeleton = skeleton or Skeleton()
        self.reseed_after_gap_s = float(reseed_after_gap_s)
        if isinstance(source, KinematicsStack):
            stack = copy.deepcopy(source)   # the caller's module stays untouched (dtype, device, mode)
            self.metadata: dict = {}
        else:
            stack, self.metadata = load_stack(source)
        self.stack = stack.to(device=self.device, dtype=dtype).eval()
        for p in self.stack.parameters():
            p.requires_grad_(False)
        self.config: StackConfig = self.stack.config
        self._int8: Optional[Int8StepKernel] = None
        self._kernel = None
        if backend == "int8":
            self._int8 = Int8StepKernel(self.stack)
        elif backend != "module":
            kernel = StepKernel(self.stack).to(device=self.device, dtype=dtype).eval()
            if backend == "script":
                with warnings.catch_warnings():  # torch 2.13 marks TorchScript deprecated; still the fastest here
                    warnings.simplefilter("ignore", DeprecationWarning)
                    kernel = torch.jit.script(kernel)
            self._kernel = kernel
        self._states: Optional[list] = None   # 20 tensors (torch kernels) or 5 (4, H) arrays (int8)
        self._pending_leaf: Optional[np.ndarray] = None
        self._pending_vel: Optional[np.ndarray] = None
        self._last: Optional[KinematicsOutput] = None
        self._last_stamp: Optional[float] = None
        self.frames = 0
        self.reset()

    def warm_up(self, frames: int = 50) -> None:
        """Run ``frames`` synthetic frames (TorchScript profiling, allocations), then :meth:`reset` (T-pose)."""
        ori, acc = _random_frames(max(1, int(frames)), seed=1)
        for k in range(len(ori)):
            self.step(ori[k], acc[k])
        self.reset()

    # -- seeding -------------------------------------------------------------------------------------
    def reset(self, init_pose_local_rot: Optional[np.ndarray] = None,
              init_velocity: Optional[np.ndarray] = None) -> None:
        """Forget all state; the next frame is seeded from ``init_pose_local_rot`` (24, 3, 3) (default: T-pose)
        and ``init_velocity`` (24, 3), root frame, m/s (default zero)."""
        pose = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)) if init_pose_local_rot is None else init_pose_local_rot
        self._seed(leaf_positions_of_pose(pose, self.skeleton), init_velocity)
        self._last = None
        self._last_stamp = None
        self.frames = 0

    def reseed(self) -> None:
        """Seed the next frame from the last estimated pose (zero velocity); a T-pose if nothing was estimated."""
        if self._last is None:
            self._seed(leaf_positions_of_pose(np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)), self.skeleton), None)
        else:
            self._seed(leaf_positions_of_pose(self._last.local_rot, self.skeleton), None)

    def _seed(self, leaf: np.ndarray, velocity: Optional[np.ndarray]) -> None:
        leaf = np.asarray(leaf, dtype=np.float64).reshape(NUM_LEAF * 3)
        vel = np.zeros(NUM_JOINTS * 3) if velocity is None else np.asarray(velocity, dtype=np.float64)
        if vel.size != NUM_JOINTS * 3:
            raise ValueError(f"init_velocity must have 72 values (24, 3), got shape {vel.shape}")
        self._pending_leaf = leaf
        self._pending_vel = vel.reshape(-1) / self.config.vel_scale
        self._states = None

    def _init_tensors(self) -> Tuple[Tensor, Tensor]:
        mk = lambda a: torch.as_tensor(a, dtype=self.dtype, device=self.device).reshape(1, -1)  # noqa: E731
        return mk(self._pending_leaf), mk(self._pending_vel)

    @property
    def seeded(self) -> bool:
        """True until the first frame after reset/reseed has been processed (the learned init is pending)."""
        return self._states is None

    # -- online --------------------------------------------------------------------------------------
    def step(self, orientation: np.ndarray, free_acceleration: np.ndarray,
             stamp_s: Optional[float] = None) -> KinematicsOutput:
        """One frame: ``orientation`` (6, 3, 3) calibrated bone orientations in world, ``free_acceleration``
        (6, 3) world, m/s^2 (IMU order ``skeleton.IMU_SITES``). With ``stamp_s`` (s), a gap since the previous
        frame's stamp longer than ``reseed_after_gap_s`` first calls :meth:`reseed`."""
        if stamp_s is not None:
            if self._last_stamp is not None and stamp_s - self._last_stamp > self.reseed_after_gap_s:
                self.reseed()
            self._last_stamp = float(stamp_s)
        if np.shape(orientation) != (6, 3, 3) or np.shape(free_acceleration) != (6, 3):
            raise ValueError(f"expected orientation (6, 3, 3) and free_acceleration (6, 3), got "
                             f"{np.shape(orientation)} and {np.shape(free_acceleration)}")
        with torch.inference_mode():
            if self._states is None:
                leaf, vel = self._init_tensors()
                states = _states_to_list(self.stack.initial_states(leaf, vel, 1, leaf))
                self._states = states if self._int8 is None else self._int8.states_from_list(states)
            if self._int8 is not None:
                out = KinematicsOutput(*self._int8(orientation, free_acceleration, self._states))
            else:
                ori = torch.as_tensor(np.asarray(orientation), dtype=self.dtype, device=self.device)
                acc = torch.as_tensor(np.asarray(free_acceleration), dtype=self.dtype, device=self.device)
                if self.backend == "module":
                    outs = self._step_module(ori, acc)
                else:
                    outs, self._states = self._kernel(ori, acc, self._states)
                out = KinematicsOutput(*[o.cpu().numpy().astype(np.float64) for o in outs])
        self._last = out
        self.frames += 1
        return out

    def _step_module(self, ori: Tensor, acc: Tensor) -> List[Tensor]:
        x = network_input(ori, acc).reshape(1, 1, INPUT_DIM)
        with warnings.catch_warnings():  # flags() warns about TF32 on Intel GPUs, irrelevant here
            warnings.simplefilter("ignore", UserWarning)
            with torch.backends.mkldnn.flags(enabled=False):
                raw, st = self.stack.forward_sequence(x, state=_list_to_states(self._states))
        self._states = _states_to_list(st)
        return [raw[n][0, 0] for n in _OUTPUT_FIELDS]

    # -- offline -------------------------------------------------------------------------------------
    def run_sequence(self, orientation: np.ndarray, free_acceleration: np.ndarray,
                     init_local_rot: Optional[np.ndarray] = None,
                     init_velocity: Optional[np.ndarray] = None, learned_init: bool = True) -> KinematicsOutput:
        """A whole take at once: ``orientation`` (N, 6, 3, 3), ``free_acceleration`` (N, 6, 3) -> outputs with a
        leading N axis; seeded like ``reset(init_local_rot, init_velocity)`` (evaluation: the first ground-truth
        frame). ``learned_init=False`` starts every net from zero state instead (the released live demo's
        behaviour; for comparisons). Does not touch the online state."""
        ori = torch.as_tensor(np.asarray(orientation), dtype=self.dtype, device=self.device)
        acc = torch.as_tensor(np.asarray(free_acceleration), dtype=self.dtype, device=self.device)
        if ori.dim() != 4 or ori.shape[1:] != (6, 3, 3) or acc.shape != (ori.shape[0], 6, 3):
            raise ValueError(f"expected orientation (N, 6, 3, 3) and free_acceleration (N, 6, 3), got "
                             f"{tuple(ori.shape)} and {tuple(acc.shape)}")
        pose = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)) if init_local_rot is None else init_local_rot
        leaf = torch.as_tensor(leaf_positions_of_pose(pose, self.skeleton).reshape(1, -1), dtype=self.dtype,
                               device=self.device)
        vel = np.zeros(NUM_JOINTS * 3) if init_velocity is None else np.asarray(init_velocity, np.float64).reshape(-1)
        vel_t = torch.as_tensor(vel.reshape(1, -1) / self.config.vel_scale, dtype=self.dtype, device=self.device)
        x = network_input(ori, acc).unsqueeze(0)
        with torch.inference_mode():
            out, _ = self.stack.forward_sequence(x, leaf, vel_t) if learned_init else self.stack.forward_sequence(x)
        return KinematicsOutput(*[out[n][0].cpu().numpy().astype(np.float64) for n in _OUTPUT_FIELDS])


# --- benchmark ----------------------------------------------------------------------------------------

def _random_frames(n: int, seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    ori = Rotation.random(n * 6, random_state=seed).as_matrix().reshape(n, 6, 3, 3)
    acc = rng.normal(0.0, 3.0, size=(n, 6, 3))
    return ori, acc


def bench_kinematics(weights_path: Optional[str] = None, frames: int = 2000, warmup: int = 200,
                     threads: int = 1, backend: str = "script", device: str = "cpu") -> dict:
    """Per-frame latency of :meth:`KinematicsEstimator.step` (numpy in, numpy out, post-processing included).

    Uses the weights at ``weights_path`` or, when None, a randomly initialised full-size stack (same cost).
    Returns {"median_ms", "p99_ms", "mean_ms", "max_ms", "frames", "threads", "backend", "device"}.
    """
    torch.manual_seed(0)
    source = weights_path if weights_path is not None else KinematicsStack(StackConfig())
    est = KinematicsEstimator(source, device=device, threads=threads, backend=backend)
    ori, acc = _random_frames(min(frames + warmup, 1000))
    n_in = len(ori)
    for k in range(warmup):
        est.step(ori[k % n_in], acc[k % n_in])
    times = np.empty(frames)
    for k in range(frames):
        t0 = time.perf_counter()
        est.step(ori[k % n_in], acc[k % n_in])
        times[k] = time.perf_counter() - t0
    ms = times * 1e3
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "max_ms": float(ms.max()), "frames": int(frames),
            "threads": int(torch.get_num_threads()), "backend": backend, "device": device}
