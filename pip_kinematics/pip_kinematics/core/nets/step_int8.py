"""The estimator's ``"int8"`` backend: one frame through the RNN stack with int8 LSTM matrices, in C.

The per-frame step is bound by the bytes of weights it reads: the eight 1024 x 512 LSTM matrices of P_L, P_A,
R_A and V_A (16 MB in float32) do not fit in L2 and are streamed from L3 on every frame. Here each LSTM layer's
fused ``[W_ih W_hh]`` (4H, 2H) is stored transposed as int8 with one float32 scale per gate row (symmetric:
scale = max |w| / 127), 4x fewer bytes, and widened to float32 inside the C loop
(``_kernels.rnn_step``). Inputs, states, the input/output layers and all the arithmetic stay float32: only the
weights are rounded (weight-only quantisation), no activation is.

The frame's network input and the post-processing (6D -> rotation matrices, local rotations, the output frames)
are C too (``_kernels.frame_input`` / ``frame_output``, float64 arithmetic), formula by formula those of
:class:`~.estimator.StepKernel` and :func:`~.network_io.network_input`; the tests compare them.

The int8 product has three versions: ``avx512f`` (AVX-512F), ``avx2`` (AVX2 + FMA) and ``generic`` (plain C, any
x86-64 or other CPU); :func:`int8_paths_available` lists those this CPU has, widest first. At import the
kernels take the one the environment variable ``PIP_INT8_PATH`` names (``generic``, ``avx2`` or ``avx512f``; unset
or empty: the widest available), for the whole process and the processes it starts; a value that is not one of
these, or that this CPU lacks, fails the import with a ValueError naming the available ones (never ignored).
``PIP_INT8_PATH=generic`` runs the slowest path on any machine. :func:`set_int8_path` switches it later, in this
process only (tests, benchmarks); :func:`int8_path` says which one runs. All three sum each row in the same order;
avx2 and avx512f fuse each multiply-add (one rounding), generic rounds product and sum apart, so the outputs
agree to float32 rounding, not bit for bit (~1e-6 on the shipped weights; test/pip_kinematics/test_int8_paths.py).
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
from torch import Tensor, nn

from pip_kinematics.core.native import _kernels
from pip_kinematics.core.nets.network_io import INPUT_DIM
from pip_kinematics.core.nets.networks import NET_NAMES, KinematicsStack
from pip_kinematics.core.body.skeleton import IGNORED_JOINTS, PARENTS, REDUCED_JOINTS

__all__ = ["Int8Block", "Int8StepKernel", "quantize_rows", "int8_path", "set_int8_path", "int8_paths_available"]

frame_input, frame_output, rnn_step = _kernels.frame_input, _kernels.frame_output, _kernels.rnn_step
int8_path, set_int8_path = _kernels.int8_path, _kernels.set_int8_path


def int8_paths_available() -> tuple[str, ...]:
    """The int8 products this CPU (and build) has, widest first, out of ``("avx512f", "avx2", "generic")``
    (``"generic"`` always). Selects nothing: :func:`int8_path` is unchanged."""
    return _kernels.int8_paths()


ROW_BLOCK = 64  # gate rows per block of the kernel's int8 layout (_kernels.c)
_PARENTS = np.array([max(p, 0) for p in PARENTS], dtype=np.int64)
_REDUCED = np.array(REDUCED_JOINTS, dtype=np.int64)
_IGNORED = np.array(IGNORED_JOINTS, dtype=np.int64)
_OUT_SHAPES = ((24, 3, 3), (24, 3), (24, 3), (2,), (5, 3), (24, 3), (24, 3), (3, 3))   # KinematicsOutput order
_OUT_ENDS = np.cumsum([int(np.prod(s)) for s in _OUT_SHAPES]).tolist()
_OUT_PARTS = tuple(zip([0] + _OUT_ENDS[:-1], _OUT_ENDS, _OUT_SHAPES))
_OUT_SIZE = _OUT_ENDS[-1]


def _f32(t: Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)


def quantize_rows(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row int8 quantisation of w (rows, cols) in the kernel's layout: (q (nb, cols, 64) int8, scale (64 nb,)
    float32) with nb = ceil(rows / 64), scale = max |w| / 127 per row, q[b, c, l] = round(w[64 b + l, c] / scale);
    padded rows are zero (scale 0). w[r, c] ~= scale[r] q[r // 64, c, r % 64]."""
    w = np.asarray(w, dtype=np.float64)
    rows, cols = w.shape
    nb = -(-rows // ROW_BLOCK)
    scale = np.zeros(nb * ROW_BLOCK)
    scale[:rows] = np.maximum(np.abs(w).max(axis=1) / 127.0, 1e-12)
    padded = np.zeros((nb * ROW_BLOCK, cols))
    padded[:rows] = w / scale[:rows, None]
    q = np.clip(np.rint(padded), -127, 127).astype(np.int8)
    return np.ascontiguousarray(q.reshape(nb, ROW_BLOCK, cols).transpose(0, 2, 1)), scale.astype(np.float32)


class Int8Block:
    """One RNN block's weights in the layout of ``_kernels.rnn_step`` (from an ``RNNBlock`` of 2 LSTM layers)."""

    def __init__(self, block: nn.Module):
        if block.num_layers != 2:
            raise ValueError("the int8 kernel supports the 2-layer blocks of PIP only")
        self.hidden = h = int(block.hidden)
        self.w_in = _f32(block.linear_in.weight.t())
        self.b_in = _f32(block.linear_in.bias)
        self.layers = []
        for k in range(2):
            w = np.concatenate([_f32(getattr(block.lstm, f"weight_ih_l{k}")),
                                _f32(getattr(block.lstm, f"weight_hh_l{k}"))], axis=1)     # (4h, 2h)
            b = _f32(getattr(block.lstm, f"bias_ih_l{k}")) + _f32(getattr(block.lstm, f"bias_hh_l{k}"))
            q, scale = quantize_rows(w)
            bias = np.zeros(scale.size, dtype=np.float32)
            bias[:b.size] = b
            self.layers.append((q, scale, bias))
        self.w_out = _f32(block.linear_out.weight.t())
        self.b_out = _f32(block.linear_out.bias)
        self._work = np.empty(2 * h + self.layers[0][1].size, dtype=np.float32)

    def __call__(self, x: np.ndarray, state: np.ndarray, out: np.ndarray) -> None:
        """``out`` (n_out,) float32 = the block's output for ``x`` (n_in,) float32; ``state`` (4, h) float32
        [h0, c0, h1, c1] is updated in place. All three are C-contiguous."""
        (q0, s0, b0), (q1, s1, b1) = self.layers
        rnn_step(x, self.w_in, self.b_in, q0, s0, b0, q1, s1, b1, self.w_out, self.b_out, state, self._work, out)


class Int8StepKernel:
    """One frame through the whole stack, like :class:`~.estimator.StepKernel`: ``(orientation (6, 3, 3),
    free_acceleration (6, 3), states)`` -> the 8 outputs in ``KinematicsOutput`` order (float64, fresh arrays).
    ``states``: per net (P_L, P_A, R_A, V_A, C_F) one (4, H) float32 array [h0, c0, h1, c1], updated in place."""

    def __init__(self, stack: KinematicsStack):
        self.blocks = [Int8Block(stack.nets[n]) for n in NET_NAMES]
        self.vel_scale = float(stack.config.vel_scale)
        n_leaf, n_joint, n_sixd, n_vel, n_contact = (b.b_out.size for b in self.blocks)
        # the networks' inputs, each output written straight into the next input: [leaf, x] and [joints, x]
        self._x = np.empty(INPUT_DIM, dtype=np.float32)
        self._leaf_x = np.empty(n_leaf + INPUT_DIM, dtype=np.float32)
        self._joint_x = np.empty(n_joint + INPUT_DIM, dtype=np.float32)
        self._leaf, self._joints = self._leaf_x[:n_leaf], self._joint_x[:n_joint]
        self._sixd = np.empty(n_sixd, dtype=np.float32)
        self._vel = np.empty(n_vel, dtype=np.float32)
        self._logits = np.empty(n_contact, dtype=np.float32)

    @staticmethod
    def states_from_list(s: Sequence[Tensor]) -> List[np.ndarray]:
        """The estimator's 20 state tensors (per net h0, c0, h1, c1, each (1, H)) as 5 (4, H) float32 arrays."""
        return [np.ascontiguousarray(np.concatenate([_f32(t) for t in s[4 * k:4 * k + 4]]), dtype=np.float32)
                for k in range(len(NET_NAMES))]

    def __call__(self, orientation: np.ndarray, acceleration: np.ndarray, states: List[np.ndarray]):
        ori = np.ascontiguousarray(orientation, dtype=np.float64)
        frame_input(ori, np.ascontiguousarray(acceleration, dtype=np.float64), self._x)
        self._leaf_x[self._leaf.size:] = self._x
        self._joint_x[self._joints.size:] = self._x
        pl, pa, ra, va, cf = self.blocks
        pl(self._x, states[0], self._leaf)
        pa(self._leaf_x, states[1], self._joints)
        ra(self._joint_x, states[2], self._sixd)
        va(self._joint_x, states[3], self._vel)
        cf(self._joint_x, states[4], self._logits)
        out = np.empty(_OUT_SIZE)
        frame_output(ori, self._leaf, self._joints, self._sixd, self._vel, self._logits, self.vel_scale, _PARENTS,
                     _REDUCED, _IGNORED, out)
        return [out[a:b].reshape(shape) for a, b, shape in _OUT_PARTS]
