"""The PIP kinematics networks (pip_kinematics.core.nets.networks): shapes, parameter counts, learned init,
post-processing and the weights file."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import torch

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.nets.networks import (NET_NAMES, KinematicsStack, StackConfig, WeightsFileError, count_parameters,
                                          load_stack, load_weights, reduced_global_to_local, save_weights)
from pip_kinematics.core.body.skeleton import IGNORED_JOINTS, PARENTS, REDUCED_JOINTS, global_to_local

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from kinematics_fixtures import TINY, tiny_stack  # noqa: E402

torch.set_num_threads(1)


def _random_rot(rng, shape):
    return rot.axis_angle_to_matrix(rng.normal(0, 1.0, shape + (3,)))


def test_full_size_parameter_counts_and_shapes():
    torch.manual_seed(0)
    stack = KinematicsStack(StackConfig()).eval()
    counts = {n: count_parameters(stack[n]) for n in NET_NAMES}
    # Linear(in,256) + 2x LSTM(256) + Linear(256,out) [+ FCN d-256-512-1024]; C_F: H = 64, no FCN
    lstm256 = 2 * 4 * (2 * 256 * 256 + 2 * 256)
    fcn = lambda d: d * 256 + 256 + 256 * 512 + 512 + 512 * 1024 + 1024  # noqa: E731
    assert counts["pl"] == 72 * 256 + 256 + lstm256 + 256 * 15 + 15 + fcn(15)
    assert counts["pa"] == 87 * 256 + 256 + lstm256 + 256 * 69 + 69
    assert counts["ra"] == 141 * 256 + 256 + lstm256 + 256 * 90 + 90
    assert counts["va"] == 141 * 256 + 256 + lstm256 + 256 * 72 + 72 + fcn(72)
    assert counts["cf"] == 141 * 64 + 64 + 2 * 4 * (2 * 64 * 64 + 2 * 64) + 64 * 2 + 2
    assert count_parameters(stack) == sum(counts.values()) == 5_800_184
    assert stack["pl"].lstm.num_layers == 2 and stack["pl"].lstm.dropout == pytest.approx(0.4)
    assert stack["pl"].dropout.p == pytest.approx(0.4)
    assert stack["cf"].lstm.hidden_size == 64 and stack["pa"].init_net is None and stack["cf"].init_net is None
    assert stack["pl"].init_net[-1].out_features == 1024 == stack["va"].init_net[-1].out_features

    x = torch.randn(2, 5, 72)
    with torch.inference_mode():
        out, state = stack.forward_sequence(x, torch.randn(2, 15), torch.randn(2, 72))
    shapes = {k: tuple(v.shape) for k, v in out.items()}
    assert shapes["leaf"] == (2, 5, 15) and shapes["joints"] == (2, 5, 69) and shapes["sixd"] == (2, 5, 90)
    assert shapes["velocity"] == (2, 5, 72) and shapes["contact_logits"] == (2, 5, 2)
    assert shapes["local_rot"] == (2, 5, 24, 3, 3) and shapes["joint_velocity"] == (2, 5, 24, 3)
    assert shapes["joint_position"] == (2, 5, 24, 3) and shapes["contact_probability"] == (2, 5, 2)
    assert shapes["leaf_position"] == (2, 5, 5, 3)
    assert tuple(state["pl"][0].shape) == (2, 2, 256) and tuple(state["cf"][1].shape) == (2, 2, 64)


def test_config_validation_and_roundtrip():
    with pytest.raises(ValueError):
        StackConfig(hidden=0)
    with pytest.raises(ValueError):
        StackConfig(dropout=1.0)
    with pytest.raises(ValueError):
        StackConfig(vel_scale=0.0)
    with pytest.raises(ValueError):
        StackConfig.from_dict({"hidden": 8, "bogus": 1})
    assert StackConfig.from_dict(TINY.to_dict()) == TINY


def test_learned_init_is_used_on_the_first_frame():
    stack = tiny_stack()
    x = torch.randn(1, 3, 72)
    leaf = torch.randn(1, 15)
    vel = torch.randn(1, 72)
    with torch.inference_mode():
        seeded, _ = stack.forward_sequence(x, leaf, vel)
        zero, _ = stack.forward_sequence(x)                      # no init inputs: zero state for every net
        zero_state = {n: stack[n].initial_state(None, 1, x) for n in NET_NAMES}
        zero2, _ = stack.forward_sequence(x, state=zero_state)
    assert torch.equal(zero["leaf"], zero2["leaf"])
    assert (seeded["leaf"][0, 0] - zero["leaf"][0, 0]).abs().max() > 1e-4           # I_PL
    assert (seeded["velocity"][0, 0] - zero["velocity"][0, 0]).abs().max() > 1e-4   # I_VA
    # the state really comes from the FCN: (h, c) of both layers
    h, c = stack["pl"].initial_state(leaf, 1, x)
    flat = stack["pl"].init_net(leaf).view(2, 2, 16)
    assert torch.allclose(h[:, 0], flat[0]) and torch.allclose(c[:, 0], flat[1])


def test_reduced_global_to_local_matches_skeleton_ik():
    rng = np.random.default_rng(1)
    red = _random_rot(rng, (4, 15))
    root = _random_rot(rng, (4,))
    local = reduced_global_to_local(torch.from_numpy(red), torch.from_numpy(root)).numpy()
    glob = np.broadcast_to(np.eye(3), (4, 24, 3, 3)).copy()
    glob[:, list(REDUCED_JOINTS)] = red
    ref = global_to_local(glob)
    ref[:, list(IGNORED_JOINTS)] = np.eye(3)
    ref[:, 0] = root
    np.testing.assert_allclose(local, ref, atol=1e-12)
    assert PARENTS[0] == -1


def test_postprocess_frames_and_units():
    stack = tiny_stack(dtype=torch.float64)
    rng = np.random.default_rng(2)
    x = torch.randn(1, 4, 72, dtype=torch.float64)
    r_root = _random_rot(rng, (4,))
    x[0, :, 63:72] = torch.from_numpy(r_root.reshape(4, 9))
    with torch.inference_mode():
        out, _ = stack.forward_sequence(x, torch.zeros(1, 15, dtype=torch.float64),
                                        torch.zeros(1, 72, dtype=torch.float64))
    v_out = out["velocity"][0].numpy().reshape(4, 24, 3)
    np.testing.assert_allclose(out["joint_velocity"][0].numpy(), np.einsum("nij,nkj->nki", r_root, v_out) * 3.0,
                               atol=1e-12)
    p = out["joints"][0].numpy().reshape(4, 23, 3)
    np.testing.assert_allclose(out["joint_position"][0, :, 1:].numpy(), np.einsum("nij,nkj->nki", r_root, p),
                               atol=1e-12)
    assert np.all(out["joint_position"][0, :, 0].numpy() == 0.0)
    np.testing.assert_allclose(out["local_rot"][0, :, 0].numpy(), r_root, atol=1e-12)
    np.testing.assert_allclose(out["contact_probability"].numpy(), torch.sigmoid(out["contact_logits"]).numpy())
    lr = out["local_rot"][0].numpy()
    np.testing.assert_allclose(lr @ np.swapaxes(lr, -1, -2), np.broadcast_to(np.eye(3), lr.shape), atol=1e-12)
    np.testing.assert_allclose(lr[:, list(IGNORED_JOINTS[1:])], np.broadcast_to(np.eye(3), (4, 8, 3, 3)))
    # the 6D decoding is the project's (rotations.torch_sixd_to_matrix == numpy sixd_to_matrix)
    d6 = out["sixd"][0].numpy().reshape(4, 15, 6)
    glob = np.broadcast_to(np.eye(3), (4, 24, 3, 3)).copy()
    glob[:, list(REDUCED_JOINTS)] = rot.sixd_to_matrix(d6)
    ref = global_to_local(glob)
    np.testing.assert_allclose(lr[:, list(REDUCED_JOINTS)], ref[:, list(REDUCED_JOINTS)],
                               atol=1e-10)


def test_weights_roundtrip_weights_only(tmp_path):
    stack = tiny_stack()
    path = tmp_path / "w.pt"
    meta = {"note": "test", "epochs": 3, "loss": 0.5, "nets": {"pl": [1, 2.0, "x"]}, "tuple": (1, 2)}
    save_weights(stack, path, meta)
    raw = torch.load(path, weights_only=True)        # plain data only
    assert raw["format"] == "pip_ros2.kinematics_weights" and raw["metadata"]["tuple"] == [1, 2]
    config, state, metadata = load_weights(path)
    assert config == TINY and metadata["nets"]["pl"] == [1, 2.0, "x"]
    loaded, _ = load_stack(path)
    x = torch.randn(1, 6, 72)
    with torch.inference_mode():
        a, _ = stack.forward_sequence(x, torch.ones(1, 15), torch.ones(1, 72))
        b, _ = loaded.forward_sequence(x, torch.ones(1, 15), torch.ones(1, 72))
    for k in a:
        assert torch.equal(a[k], b[k]), k
    with pytest.raises(TypeError):
        save_weights(stack, tmp_path / "bad.pt", {"obj": object()})


def test_malformed_weights_are_rejected(tmp_path):
    stack = tiny_stack()
    good = tmp_path / "good.pt"
    save_weights(stack, good, {})
    payload = torch.load(good, weights_only=True)

    def write(name, obj):
        p = tmp_path / name
        torch.save(obj, p)
        return p

    cases = {
        "garbage": None,
        "not_dict": write("list.pt", [1, 2, 3]),
        "format": write("fmt.pt", dict(payload, format="something_else")),
        "version": write("ver.pt", dict(payload, version=99)),
        "config": write("cfg.pt", dict(payload, config={"hidden": -1})),
        "missing_key": write("miss.pt", dict(payload, state_dict=dict(list(payload["state_dict"].items())[1:]))),
        "shape": write("shape.pt", dict(payload, state_dict=dict(payload["state_dict"], **{
            "nets.pl.linear_out.bias": torch.zeros(3)}))),
        "mismatched_config": write("mm.pt", dict(payload, config=dict(payload["config"], hidden=32))),
        "nan": write("nan.pt", dict(payload, state_dict=dict(payload["state_dict"], **{
            "nets.pa.linear_out.bias": torch.full((69,), float("nan"))}))),
        "pickled_module": write("module.pt", {"format": "pip_ros2.kinematics_weights", "model": stack}),
    }
    (tmp_path / "garbage.pt").write_bytes(b"\x00not a torch file at all")
    cases["garbage"] = tmp_path / "garbage.pt"
    for name, path in cases.items():
        with pytest.raises(WeightsFileError):
            load_weights(path)
        with pytest.raises(WeightsFileError):
            load_stack(path)
    with pytest.raises(FileNotFoundError):
        load_weights(tmp_path / "absent.pt")
