"""The PIP network input vector x in R^72: the one definition (docs/kinematics.md#network-input). numpy or torch.

Inputs are the calibrated IMU quantities in world (REP 103), sites in ``IMU_SITES`` order (root = index 5, last):
``orientation`` R_i (..., 6, 3, 3) and ``free_acceleration`` a_i (..., 6, 3) in m/s^2 (gravity removed).

Layout of x (PIP ``normalize_and_concat``; **no** acceleration scaling, unlike TransPose's /30):

========  ======================================================================================
x[0:15]   root-relative leaf accelerations ``R_root^T (a_i - a_root)``, i = 0..4, 3 values each
x[15:18]  root acceleration in the root frame ``R_root^T a_root``
x[18:63]  root-relative leaf orientations ``R_root^T R_i``, i = 0..4, each 3x3 flattened ROW-major
x[63:72]  root orientation ``R_root`` (global), flattened row-major
========  ======================================================================================
"""
from __future__ import annotations

import numpy as np

__all__ = ["INPUT_DIM", "ACC_SLICE", "ORI_SLICE", "network_input", "split_network_input"]

INPUT_DIM = 72
ACC_SLICE = slice(0, 18)
ORI_SLICE = slice(18, 72)
_ROOT = 5


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


def network_input(orientation, free_acceleration):
    """x (..., 72) from R (..., 6, 3, 3) and a (..., 6, 3); float32 for numpy input, the input dtype for torch."""
    if _is_torch(orientation) or _is_torch(free_acceleration):
        import torch as xp

        cat = xp.cat
        ori, acc = orientation, free_acceleration
    else:
        xp, cat = np, np.concatenate
        ori = np.asarray(orientation, dtype=np.float64)
        acc = np.asarray(free_acceleration, dtype=np.float64)
    if tuple(ori.shape[-3:]) != (6, 3, 3) or tuple(acc.shape[-2:]) != (6, 3) or ori.shape[:-3] != acc.shape[:-2]:
        raise ValueError(f"network_input: expected (..., 6, 3, 3) and (..., 6, 3), got {tuple(ori.shape)} "
                         f"and {tuple(acc.shape)}")
    lead = tuple(ori.shape[:-3])
    r_root = ori[..., _ROOT, :, :]
    a_root = acc[..., _ROOT, :]
    acc_leaf = xp.einsum("...ji,...kj->...ki", r_root, acc[..., :_ROOT, :] - a_root[..., None, :])
    acc_root = xp.einsum("...ji,...j->...i", r_root, a_root)
    ori_leaf = xp.einsum("...ji,...kjl->...kil", r_root, ori[..., :_ROOT, :, :])
    x = cat([acc_leaf.reshape(lead + (15,)), acc_root.reshape(lead + (3,)),
             ori_leaf.reshape(lead + (45,)), r_root.reshape(lead + (9,))], -1)
    return x.astype(np.float32) if xp is np else x


def split_network_input(x):
    """Inverse view of :func:`network_input`: (root-frame accelerations (..., 6, 3), orientations (..., 6, 3, 3)).

    Row i < 5 holds ``R_root^T (a_i - a_root)`` and ``R_root^T R_i``; row 5 holds ``R_root^T a_root`` and ``R_root``.
    """
    lead = tuple(x.shape[:-1])
    return x[..., ACC_SLICE].reshape(lead + (6, 3)), x[..., ORI_SLICE].reshape(lead + (6, 3, 3))
