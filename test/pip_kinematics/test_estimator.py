"""Online / offline kinematics estimator (pip_kinematics.core.nets.estimator)."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import torch

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.nets.estimator import (BACKENDS, KinematicsEstimator, KinematicsOutput, StepKernel,
                                           bench_kinematics, leaf_positions_of_pose)
from pip_kinematics.core.nets.network_io import network_input
from pip_kinematics.core.nets.networks import KinematicsStack, StackConfig, save_weights
from pip_kinematics.core.body.skeleton import LEAF_JOINTS, Skeleton, forward_kinematics, tpose

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from kinematics_fixtures import FIELDS, SMALL, TINY, imu_stream, tiny_stack  # noqa: E402

torch.set_num_threads(1)

def _stack_outputs(outs):
    return {f: np.stack([getattr(o, f) for o in outs]) for f in FIELDS}


@pytest.mark.parametrize("backend", [b for b in BACKENDS if b != "int8"])  # int8: see below
def test_online_equals_offline_float64_600_frames(backend):
    ori, acc, seq = imu_stream(600)
    if backend == "script":                                   # the shipped backend: full size
        torch.manual_seed(5)
        stack = KinematicsStack(StackConfig()).eval()
    else:
        stack = tiny_stack(SMALL, seed=1)
    est = KinematicsEstimator(stack, backend=backend, dtype=torch.float64)
    init = seq.local_rot[0]
    est.reset(init)
    online = _stack_outputs([est.step(ori[k], acc[k]) for k in range(600)])
    offline = est.run_sequence(ori, acc, init_local_rot=init)
    for f in FIELDS:
        assert getattr(offline, f).shape == online[f].shape, f
        np.testing.assert_allclose(online[f], getattr(offline, f), atol=1e-6, rtol=0, err_msg=f)
    assert est.frames == 600


def test_output_fields_and_frames():
    est = KinematicsEstimator(tiny_stack(), threads=1)
    ori, acc, _ = imu_stream(3)
    out = est.step(ori[0], acc[0])
    assert isinstance(out, KinematicsOutput)
    assert out.local_rot.shape == (24, 3, 3) and out.joint_velocity.shape == (24, 3)
    assert out.joint_position.shape == (24, 3) and out.contact_probability.shape == (2,)
    assert out.leaf_position.shape == (5, 3) and out.local_rot.dtype == np.float64
    np.testing.assert_allclose(out.local_rot[0], ori[0, 5], atol=1e-6)           # root = pelvis IMU
    np.testing.assert_allclose(out.joint_velocity, out.velocity_root @ ori[0, 5].T, atol=1e-5)
    assert np.all((out.contact_probability > 0) & (out.contact_probability < 1))
    with pytest.raises(ValueError):
        est.step(ori[0, :5], acc[0])
    with pytest.raises(ValueError):
        KinematicsEstimator(tiny_stack(), backend="onnx")


def test_kernel_input_vector_matches_network_io():
    """The fused kernel builds x itself: it must be network_io.network_input exactly (P_L's input)."""
    stack = tiny_stack(dtype=torch.float64)
    ori, acc, _ = imu_stream(5)
    kernel = StepKernel(stack).double()
    x = network_input(torch.from_numpy(ori[2]), torch.from_numpy(acc[2]))
    states = [torch.zeros(1, 16, dtype=torch.float64)] * 16 + [torch.zeros(1, 8, dtype=torch.float64)] * 4
    with torch.inference_mode():
        outs, _ = kernel(torch.from_numpy(ori[2]), torch.from_numpy(acc[2]), states)
        raw, _ = stack.forward_sequence(x.reshape(1, 1, 72), state={
            n: stack[n].initial_state(None, 1, x) for n in ("pl", "pa", "ra", "va", "cf")})
    np.testing.assert_allclose(outs[4].numpy().reshape(-1), raw["leaf"].numpy().reshape(-1), atol=1e-12)


def test_learned_init_seeds_first_frame_from_pose():
    ori, acc, seq = imu_stream(10)
    est = KinematicsEstimator(tiny_stack(), dtype=torch.float64)
    sk = Skeleton()
    # default reset = T-pose leaf positions from the rest offsets, root identity
    tp_leaf = leaf_positions_of_pose(tpose(), sk)
    _, rest = forward_kinematics(tpose(), sk.offsets)
    np.testing.assert_allclose(tp_leaf, rest[list(LEAF_JOINTS)] - rest[0])
    est.reset()
    a = est.step(ori[0], acc[0])
    est.reset(tpose())
    b = est.step(ori[0], acc[0])
    np.testing.assert_array_equal(a.leaf_position, b.leaf_position)
    est.reset(seq.local_rot[0])
    c = est.step(ori[0], acc[0])
    assert np.abs(c.leaf_position - a.leaf_position).max() > 1e-5
    # the pose's root rotation does not matter (root frame)
    pose = seq.local_rot[0].copy()
    pose[0] = rot.rot_z(1.0) @ pose[0]
    est.reset(pose)
    d = est.step(ori[0], acc[0])
    np.testing.assert_allclose(d.leaf_position, c.leaf_position, atol=1e-12)
    # a non-zero initial velocity changes V_A's first output
    est.reset(seq.local_rot[0], init_velocity=np.full((24, 3), 0.5))
    e = est.step(ori[0], acc[0])
    assert np.abs(e.velocity_root - c.velocity_root).max() > 1e-5
    assert np.abs(e.leaf_position - c.leaf_position).max() == 0.0
    # offline: learned init (first GT frame) vs zero state differ on the first frame
    seeded = est.run_sequence(ori, acc, init_local_rot=seq.local_rot[0])
    zero = est.run_sequence(ori, acc, learned_init=False)
    np.testing.assert_allclose(seeded.leaf_position[0], c.leaf_position, atol=1e-12)
    assert np.abs(seeded.leaf_position[0] - zero.leaf_position[0]).max() > 1e-5
    assert np.abs(seeded.velocity_root[0] - zero.velocity_root[0]).max() > 1e-5


def test_reseed_uses_last_estimated_pose_and_gap():
    ori, acc, _ = imu_stream(40)
    stack = tiny_stack(dtype=torch.float64)
    est = KinematicsEstimator(stack, dtype=torch.float64, reseed_after_gap_s=0.2)
    for k in range(20):
        last = est.step(ori[k], acc[k])
    est.reseed()
    assert est.seeded
    got = est.step(ori[20], acc[20])
    ref = KinematicsEstimator(stack, dtype=torch.float64)
    ref.reset(last.local_rot)                     # the last estimate, zero velocity
    want = ref.step(ori[20], acc[20])
    np.testing.assert_allclose(got.local_rot, want.local_rot, atol=1e-12)
    tpose_est = KinematicsEstimator(stack, dtype=torch.float64)
    assert np.abs(tpose_est.step(ori[20], acc[20]).leaf_position - got.leaf_position).max() > 1e-6

    # stamps: 1/60 s steps carry the state; a 0.5 s gap re-seeds from the last estimate
    est.reset()
    carried = KinematicsEstimator(stack, dtype=torch.float64)
    for k in range(10):
        out = est.step(ori[k], acc[k], stamp_s=k / 60.0)
        carried.step(ori[k], acc[k])
    assert not est.seeded
    after_gap = est.step(ori[10], acc[10], stamp_s=9 / 60.0 + 0.5)
    ref.reset(out.local_rot)
    np.testing.assert_allclose(after_gap.local_rot, ref.step(ori[10], acc[10]).local_rot, atol=1e-12)
    assert np.abs(after_gap.leaf_position - carried.step(ori[10], acc[10]).leaf_position).max() > 1e-9


def test_weights_file_source_and_bench(tmp_path):
    path = tmp_path / "w.pt"
    save_weights(tiny_stack(), path, {"note": "tiny"})
    est = KinematicsEstimator(str(path))
    assert est.metadata == {"note": "tiny"} and est.config == TINY
    ori, acc, _ = imu_stream(2)
    first = est.step(ori[0], acc[0])
    est.warm_up(5)                                  # leaves a freshly reset (T-pose seeded) estimator
    assert est.seeded and est.frames == 0
    np.testing.assert_array_equal(est.step(ori[0], acc[0]).local_rot, first.local_rot)
    r = bench_kinematics(str(path), frames=30, warmup=5)
    assert set(r) >= {"median_ms", "p99_ms", "threads", "backend"} and r["threads"] == 1
    assert 0 < r["median_ms"] <= r["p99_ms"]


def test_int8_backend_is_close_to_fp32():
    ori, acc, seq = imu_stream(60)
    stack = tiny_stack(SMALL, seed=2)
    outs = {}
    for backend in ("script", "int8"):
        est = KinematicsEstimator(stack, backend=backend)
        est.reset(seq.local_rot[0])
        outs[backend] = _stack_outputs([est.step(ori[k], acc[k]) for k in range(60)])
    for f in ("local_rot", "joint_position", "contact_probability"):
        np.testing.assert_allclose(outs["int8"][f], outs["script"][f], atol=0.05, err_msg=f)
    assert np.abs(outs["int8"]["local_rot"] - outs["script"]["local_rot"]).max() > 0     # really quantised
    with pytest.raises(ValueError):
        KinematicsEstimator(stack, backend="int8", dtype=torch.float64)
