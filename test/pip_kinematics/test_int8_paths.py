"""Every int8 product on every machine: the estimator's whole int8 frame (backend "int8", the shipped weights, states
carried) on each product this CPU has and on the plain-C one always, against one fp32 reference and against each
other; ``int8_paths_available`` against the CPU's flags; ``PIP_INT8_PATH`` at import (subprocesses)."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from pip_kinematics.core.nets import step_int8
from pip_kinematics.core.nets.estimator import KinematicsEstimator, default_weights_path
from pip_kinematics.core.nets.networks import load_stack

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from kinematics_fixtures import FIELDS, imu_stream  # noqa: E402

torch.set_num_threads(1)

PATHS = step_int8.int8_paths_available()
N_FRAMES = 60

# |int8 - fp32| allowed per output (units: rotation-matrix entries, m, m/s, probability), with the shipped weights.
# Per-row symmetric quantisation rounds each LSTM weight by at most s / 2 = max|w_row| / 254, with random signs, so
# a gate pre-activation of 2H = 1024 terms moves by ~sqrt(2H) s |x| / sqrt(12): a few 1e-3 of its scale; no useful
# a-priori bound survives five recurrent nets, so the bounds are measured ones with a margin: over the 20 takes of
# the shared test split (9811 frames) int8 differs from fp32 by 0.93 deg at most in joint rotations (0.016 in matrix
# entries), 0.66 mm mean in positions, 3.1 mm/s mean in velocities (estimator docstring); on this stream (60
# frames) by 0.008 (rotations), 2.3 mm, 0.012 m/s, 0.006 (contact). The bounds are 3-4x those maxima: a wrong row
# scale, a lost lane or a swapped state is off by 0.1 and more.
QUANTISATION_ATOL = {"local_rot": 0.03, "joint_velocity": 0.05, "joint_position": 0.01, "contact_probability": 0.03,
                     "leaf_position": 0.01, "joint_position_root": 0.01, "velocity_root": 0.05,
                     "root_rotation": 1e-6}


@pytest.fixture(params=PATHS)
def int8_path(request):
    """Each int8 product this CPU has (generic always), the previous one restored afterwards."""
    previous = step_int8.set_int8_path(request.param)
    yield request.param
    step_int8.set_int8_path(previous)


@pytest.fixture(scope="module")
def stream():
    ori, acc, seq = imu_stream(N_FRAMES, seed=3)
    return ori, acc, seq.local_rot[0]


@pytest.fixture(scope="module")
def shipped():
    return load_stack(default_weights_path())[0]   # FileNotFoundError = the shipped weights are missing: a failure


def _run(stack, backend, stream) -> dict[str, np.ndarray]:
    ori, acc, init = stream
    est = KinematicsEstimator(stack, backend=backend)
    est.reset(init)
    outs = [est.step(ori[k], acc[k]) for k in range(len(ori))]
    return {f: np.stack([getattr(o, f) for o in outs]) for f in FIELDS}


@pytest.fixture(scope="module")
def fp32_reference(shipped, stream):
    """The fp32 estimator (TorchScript kernel) on the same weights and frames: the one reference of every path."""
    return _run(shipped, "script", stream)


@pytest.fixture(scope="module")
def generic_outputs(shipped, stream):
    previous = step_int8.set_int8_path("generic")
    try:
        return _run(shipped, "int8", stream)
    finally:
        step_int8.set_int8_path(previous)


def test_int8_paths_available_are_the_cpus():
    """generic always; avx2 exactly when the CPU has AVX2 and FMA, avx512f when it has AVX-512F (x86-64 Linux:
    /proc/cpuinfo); widest first. Asking for none changes the product in use."""
    before = step_int8.int8_path()
    assert PATHS[-1] == "generic" and list(PATHS) == [p for p in ("avx512f", "avx2", "generic") if p in PATHS]
    assert step_int8.int8_path() == before
    flags = set()
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    if os.uname().machine == "x86_64":
        assert ("avx512f" in PATHS) == ("avx512f" in flags)
        assert ("avx2" in PATHS) == ({"avx2", "fma"} <= flags)
    else:
        assert PATHS == ("generic",)
    with pytest.raises(ValueError, match="available: " + ", ".join(PATHS)):
        step_int8.set_int8_path("neon")
    assert step_int8.int8_path() == before


def test_whole_int8_frame_on_each_path_is_within_the_quantisation_error(int8_path, shipped, stream, fp32_reference):
    """The estimator with backend "int8" (input vector, the five nets with their states carried over 60 frames,
    post-processing) on this product, against the fp32 estimator: within the quantisation bounds above."""
    got = _run(shipped, "int8", stream)
    assert step_int8.int8_path() == int8_path
    for f in FIELDS:
        assert np.all(np.isfinite(got[f])), f
        err = np.abs(got[f] - fp32_reference[f]).max()
        assert err <= QUANTISATION_ATOL[f], f"{int8_path} {f}: {err:.3g} > {QUANTISATION_ATOL[f]}"
    assert np.abs(got["local_rot"] - fp32_reference["local_rot"]).max() > 1e-5     # really the int8 weights


def test_whole_int8_frame_agrees_across_paths(int8_path, shipped, stream, generic_outputs):
    """Each product against the plain-C one, same weights and frames. Not bit equality: the products sum each row
    in the same order, but avx2 / avx512f fuse each multiply-add (one rounding) where generic rounds the product,
    then the sum, so a 1024-term gate differs by ~sqrt(1024) u |terms| ~ 2e-6 relative (u = 2^-24) at most ~n u;
    the gates' slopes are <= 1 and the LSTM states forget, so it does not grow over frames (measured: <= 1.4e-6 on
    outputs up to 4 over 300 frames). 2e-5 (+ 2e-5 relative) is a >10x margin and 1000x below a real fault."""
    got = _run(shipped, "int8", stream)
    for f in FIELDS:
        np.testing.assert_allclose(got[f], generic_outputs[f], rtol=2e-5, atol=2e-5, err_msg=f"{int8_path} {f}")


def _import_with(value: str | None) -> subprocess.CompletedProcess:
    """A fresh interpreter importing the kernels with PIP_INT8_PATH = ``value`` (None: unset); prints the product
    in use. Only the kernels are imported (no torch), so each run takes a fraction of a second."""
    env = {k: v for k, v in os.environ.items() if k != "PIP_INT8_PATH"}
    if value is not None:
        env["PIP_INT8_PATH"] = value
    code = "from pip_kinematics.core.native import _kernels; print(_kernels.int8_path())"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("value", [None, ""] + list(PATHS))
def test_pip_int8_path_forces_the_product_at_import(value):
    r = _import_with(value)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == (value or PATHS[0])     # unset or empty: the widest the CPU has


def test_pip_int8_path_refuses_unknown_and_unavailable_values():
    """An unknown value (and, on a CPU without them, avx2 / avx512f) fails the import with one ValueError line
    naming the available products, never a silent fallback."""
    for value in ["foo", "AVX2", "generic "] + [p for p in ("avx512f", "avx2") if p not in PATHS]:
        r = _import_with(value)
        last = r.stderr.strip().splitlines()[-1]
        assert r.returncode != 0 and r.stdout == "", value
        assert last == f"ValueError: PIP_INT8_PATH={value} is not an int8 product of this CPU (available: " \
                       f"{', '.join(PATHS)})", last
