"""The estimator's int8 backend in C (pip_kinematics.core.nets.step_int8, _kernels.rnn_step / frame_input /
frame_output): against float64 numpy references, the TorchScript-able fp32 StepKernel and bad buffers, on every
int8 product this CPU has (generic always). The whole estimator on each product: test_int8_paths.py."""
from __future__ import annotations

import copy
import os
import sys

import numpy as np
import pytest
import torch

from pip_kinematics.core.nets import step_int8
from pip_kinematics.core.nets.estimator import StepKernel, _states_to_list
from pip_kinematics.core.nets.network_io import network_input
from pip_kinematics.core.nets.networks import NET_NAMES
from pip_kinematics.core.nets.step_int8 import (Int8Block, Int8StepKernel, frame_input, frame_output, quantize_rows,
                                           rnn_step)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from kinematics_fixtures import FIELDS, SMALL, TINY, imu_stream, tiny_stack  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(params=step_int8.int8_paths_available())
def int8_path(request):
    """Each int8 product this CPU has (generic always), the previous one restored afterwards (no test depends on
    the order of the others)."""
    previous = step_int8.set_int8_path(request.param)
    yield request.param
    step_int8.set_int8_path(previous)


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def _block_reference(x, w_in, b_in, layers, w_out, b_out, state):
    """The block in float64 with the dequantised matrices: (out, new state (4, h))."""
    h = b_in.size
    hs, cs = [state[0].astype(np.float64), state[2].astype(np.float64)], [state[1].astype(np.float64),
                                                                          state[3].astype(np.float64)]
    inp = np.maximum(x @ w_in + b_in, 0.0)
    for k, (w, b) in enumerate(layers):                         # w (4h, 2h) float64, PyTorch gate order
        g = w @ np.concatenate([inp, hs[k]]) + b
        i, f, gg, o = _sigmoid(g[:h]), _sigmoid(g[h:2 * h]), np.tanh(g[2 * h:3 * h]), _sigmoid(g[3 * h:])
        cs[k] = f * cs[k] + i * gg
        hs[k] = o * np.tanh(cs[k])
        inp = hs[k]
    return hs[1] @ w_out + b_out, np.stack([hs[0], cs[0], hs[1], cs[1]])


def _dequantize(q, scale, rows):
    nb, cols, _ = q.shape
    return (q.transpose(0, 2, 1).reshape(nb * 64, cols).astype(np.float64) * scale[:, None].astype(np.float64))[:rows]


def test_quantize_rows_layout_and_error():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(70, 13)) * rng.uniform(0.01, 3.0, size=(70, 1))   # rows of very different ranges
    q, scale = quantize_rows(w)
    assert q.dtype == np.int8 and q.shape == (2, 13, 64) and scale.shape == (128,) and scale.dtype == np.float32
    by_row = q.transpose(0, 2, 1).reshape(128, 13)                          # by_row[64 b + l] = q[b, :, l]
    assert np.all(scale[70:] == 0) and np.all(by_row[70:] == 0)             # rows 70..127 are padding
    assert np.all(np.abs(by_row[:70]).max(axis=1) == 127)                  # each row uses the full range
    deq = _dequantize(q, scale, 70)
    assert np.all(np.abs(deq - w) <= 0.5 * scale[:70, None] * (1 + 1e-6))
    assert q[0, 4, 9] == np.rint(w[9, 4] / scale[9])                         # q[b, c, l] is row 64 b + l


@pytest.mark.parametrize("h, n_in, n_out, gain", [(256, 141, 69, 1.0), (20, 5, 3, 1.0), (8, 3, 2, 1.0),
                                                  (16, 7, 4, 60.0)])
def test_rnn_step_matches_float64_reference(int8_path, h, n_in, n_out, gain):
    """Three steps (state carried), against numpy float64 with the dequantised matrices. 4h = 80 and 32 need
    padded row blocks; gain 60 drives the gates into saturation (pre-activations of +-100 and more)."""
    rng = np.random.default_rng(h + n_in)
    f32 = lambda *s: np.ascontiguousarray(rng.normal(size=s) * 0.3, dtype=np.float32)  # noqa: E731
    w_in, b_in, w_out, b_out = f32(n_in, h), f32(h), f32(h, n_out), f32(n_out)
    packed, ref_layers = [], []
    for _ in range(2):
        w = rng.normal(size=(4 * h, 2 * h)) * gain / np.sqrt(2 * h)
        q, scale = quantize_rows(w)
        b = np.zeros(scale.size, dtype=np.float32)
        b[:4 * h] = rng.normal(size=4 * h) * 0.3
        packed += [q, scale, b]
        ref_layers.append((_dequantize(q, scale, 4 * h), b[:4 * h].astype(np.float64)))
    state = np.ascontiguousarray(rng.uniform(-0.5, 0.5, size=(4, h)), dtype=np.float32)
    ref_state = state.astype(np.float64)
    work = np.empty(2 * h + packed[1].size, dtype=np.float32)
    out = np.empty(n_out, dtype=np.float32)
    for step in range(3):
        x = f32(n_in)
        rnn_step(x, w_in, b_in, *packed, w_out, b_out, state, work, out)
        ref_out, ref_state = _block_reference(x.astype(np.float64), w_in.astype(np.float64),
                                              b_in.astype(np.float64), ref_layers, w_out.astype(np.float64),
                                              b_out.astype(np.float64), ref_state)
        assert np.all(np.isfinite(out)) and np.all(np.isfinite(state))
        # float32 against float64 on the same weights: the states carry the gates' error (exp_f32, and float32 row
        # sums, ~sqrt(n) u sum|terms|, u = 2^-24) over 3 steps. Measured on every product: <= 4e-7 (2 % of 2e-5)
        # unsaturated; with gain 60 (terms of +-100 cancelling near zero) 2.6e-6 fused (avx2 / avx512f) and 1.3e-5
        # generic (product and sum rounded apart), the same on every CPU (the float64 side varies by ~1e-15 only).
        # The output layer sums h more float32 terms: held relative to its magnitude (measured <= 1 % of it).
        np.testing.assert_allclose(state, ref_state, atol=2e-5, err_msg=f"{int8_path} step {step} state")
        np.testing.assert_allclose(out, ref_out, atol=2e-4 * max(1.0, np.abs(ref_out).max()),
                                   err_msg=f"{int8_path} step {step} out")
    if gain > 1:
        assert np.mean(np.abs(ref_state[[1, 3]]) > 1.0) > 0.1               # the cells did saturate


def test_int8_paths_agree_on_a_block():
    paths = step_int8.int8_paths_available()
    assert "generic" in paths
    rng = np.random.default_rng(5)
    block = tiny_stack(SMALL, seed=3).nets["ra"]
    ib = Int8Block(block)
    x = np.ascontiguousarray(rng.normal(size=ib.w_in.shape[0]), dtype=np.float32)
    outs = {}
    previous = step_int8.int8_path()
    try:
        for p in paths:
            step_int8.set_int8_path(p)
            state = np.zeros((4, ib.hidden), dtype=np.float32)
            out = np.empty(ib.b_out.size, dtype=np.float32)
            ib(x, state, out)
            outs[p] = np.concatenate([out, state.ravel()])
    finally:
        step_int8.set_int8_path(previous)
    # Not bit equality: the products sum each row in the same order, but avx2 / avx512f fuse each multiply-add
    # (one rounding) where generic rounds the product, then the sum: per term at most u |x q| apart (u = 2^-24),
    # ~sqrt(2h) u = 5e-7 relative for these 64-term rows; the gates (slopes <= 1) do not amplify it. Measured: 6 %
    # of this tolerance; it still catches any wrong row, lane or block (errors of 1e-2 and more).
    for p in paths:
        np.testing.assert_allclose(outs[p], outs["generic"], rtol=1e-5, atol=1e-6, err_msg=p)


def test_frame_input_matches_network_input():
    ori, acc, _ = imu_stream(20, seed=4)
    x = np.empty(72, dtype=np.float32)
    for k in range(len(ori)):
        frame_input(np.ascontiguousarray(ori[k]), np.ascontiguousarray(acc[k]), x)
        np.testing.assert_allclose(x, network_input(ori[k], acc[k]), rtol=1e-6, atol=1e-6)


def _dequantized_stack(stack):
    """A copy of ``stack`` whose LSTM matrices are the int8 kernel's, dequantised (fp32)."""
    deq = copy.deepcopy(stack)
    for n in NET_NAMES:
        lstm = deq.nets[n].lstm
        for k in range(2):
            w_ih, w_hh = getattr(lstm, f"weight_ih_l{k}"), getattr(lstm, f"weight_hh_l{k}")
            w = torch.cat([w_ih, w_hh], 1).detach().double().numpy()
            q, scale = quantize_rows(w)
            back = torch.as_tensor(_dequantize(q, scale, w.shape[0]), dtype=torch.float32)
            with torch.no_grad():
                w_ih.copy_(back[:, :w_ih.shape[1]])
                w_hh.copy_(back[:, w_ih.shape[1]:])
    return deq


@pytest.mark.parametrize("config", [TINY, SMALL], ids=["tiny", "small"])
def test_int8_kernel_equals_fp32_kernel_on_the_dequantized_weights(int8_path, config):
    """Int8StepKernel == StepKernel (fp32, torch) run on the same int8 weights dequantised, from the same learned
    initial states, over 40 frames (states carried), on each int8 product: the network input, the wiring of the
    nets, the state order and the post-processing (6D, local rotations, output frames) agree to float32 rounding.

    Tolerance 5e-5 (outputs and states of magnitude <= ~4): the weights are identical, so only the arithmetic
    differs: float32 sums in another order and with or without fused multiply-adds (torch's blocked sgemv vs the
    kernel's row sums, ~sqrt(n) u ~ 1e-6 relative for n <= 64 terms, u = 2^-24), the kernel's exp_f32 (held to
    2e-5 on the gates in test_rnn_step_matches_float64_reference) and float64 post-processing against torch's
    float32, through 5 nets and 40 recurrent frames (measured: <= 4 % of it on every product). A wiring or
    state-order mistake is off by 1e-2 or more."""
    stack = tiny_stack(config, seed=7).eval()
    ori, acc, seq = imu_stream(40, seed=1)
    reference = StepKernel(_dequantized_stack(stack)).eval()
    kernel = Int8StepKernel(stack)
    rng = np.random.default_rng(2)
    with torch.inference_mode():
        leaf = torch.as_tensor(rng.normal(size=(1, 15)) * 0.3, dtype=torch.float32)
        vel = torch.as_tensor(rng.normal(size=(1, 72)) * 0.3, dtype=torch.float32)
        s_ref = _states_to_list(stack.initial_states(leaf, vel, 1, leaf))
    s_int8 = kernel.states_from_list(s_ref)
    assert [s.shape for s in s_int8] == [(4, stack.nets[n].hidden) for n in NET_NAMES]
    for k in range(len(ori)):
        with torch.inference_mode():
            ref, s_ref = reference(torch.as_tensor(ori[k], dtype=torch.float32),
                                   torch.as_tensor(acc[k], dtype=torch.float32), s_ref)
        got = kernel(ori[k], acc[k], s_int8)
        for name, a, b in zip(FIELDS, got, ref):
            assert a.dtype == np.float64 and a.shape == tuple(b.shape), name
            np.testing.assert_allclose(a, b.numpy(), atol=5e-5, err_msg=f"{int8_path} frame {k} {name}")
    for k, n in enumerate(NET_NAMES):
        np.testing.assert_allclose(s_int8[k], torch.cat(s_ref[4 * k:4 * k + 4]).numpy(), atol=5e-5,
                                   err_msg=f"{int8_path} {n}")


def test_outputs_are_fresh_arrays_per_frame():
    kernel = Int8StepKernel(tiny_stack(TINY, seed=1))
    ori, acc, _ = imu_stream(2)
    states = [np.zeros((4, b.hidden), dtype=np.float32) for b in kernel.blocks]
    first = kernel(ori[0], acc[0], states)
    kept = [a.copy() for a in first]
    kernel(ori[1], acc[1], states)
    for a, b in zip(first, kept):
        np.testing.assert_array_equal(a, b)                  # the next frame did not overwrite them


def test_bad_buffers_are_refused():
    ib = Int8Block(tiny_stack(TINY, seed=0).nets["pl"])
    (q0, s0, b0), (q1, s1, b1) = ib.layers
    x = np.zeros(ib.w_in.shape[0], dtype=np.float32)
    state = np.zeros((4, ib.hidden), dtype=np.float32)
    out = np.empty(ib.b_out.size, dtype=np.float32)
    args = [x, ib.w_in, ib.b_in, q0, s0, b0, q1, s1, b1, ib.w_out, ib.b_out, state, np.empty(400, np.float32), out]
    rnn_step(*args)
    for k, bad in ((0, x.astype(np.float64)), (11, state[:3]), (12, np.empty(10, np.float32)), (3, q0[:, :-1]),
                   (4, s0[:-1])):
        with pytest.raises(ValueError, match="rnn_step"):
            rnn_step(*[bad if i == k else a for i, a in enumerate(args)])
    with pytest.raises(TypeError):
        rnn_step(*args[:-1], out.tobytes())                                   # a read-only output
    ori = np.ascontiguousarray(np.broadcast_to(np.eye(3), (6, 3, 3)))
    with pytest.raises(ValueError, match="frame_input"):
        frame_input(ori.astype(np.float32), np.zeros((6, 3)), np.empty(72, np.float32))
    f = lambda n: np.zeros(n, dtype=np.float32)  # noqa: E731
    parents, red, ign = step_int8._PARENTS, step_int8._REDUCED, step_int8._IGNORED
    good = [ori, f(15), f(69), f(90), f(72), f(2), 3.0, parents, red, ign, np.empty(530)]
    frame_output(*good)
    for k, bad in ((8, np.r_[red[:-1], 24]), (7, np.r_[parents[:-1], -1]), (10, np.empty(529)), (3, f(84))):
        with pytest.raises(ValueError, match="frame_output"):
            frame_output(*[bad if i == k else a for i, a in enumerate(good)])


def test_nan_input_propagates_like_torch(int8_path):
    """A NaN input must not come out as finite numbers (the ReLU and the gates keep NaN), as with torch."""
    ib = Int8Block(tiny_stack(TINY, seed=4).nets["pa"])
    x = np.zeros(ib.w_in.shape[0], dtype=np.float32)
    x[3] = np.nan
    state = np.zeros((4, ib.hidden), dtype=np.float32)
    out = np.empty(ib.b_out.size, dtype=np.float32)
    ib(x, state, out)
    assert np.all(np.isnan(out)) and np.all(np.isnan(state))
