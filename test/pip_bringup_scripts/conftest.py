"""Fixtures shared by the tools' tests."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pip_kinematics.core.nets.networks import KinematicsStack, StackConfig, save_weights


@pytest.fixture(scope="module")
def untrained_weights(tmp_path_factory) -> Path:
    """UNTRAINED test fixture: a tiny random kinematics stack (tmp dir only)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "untrained_tiny_fixture.pt"
    save_weights(KinematicsStack(StackConfig(hidden=16, contact_hidden=8, init_widths=(8, 16))), path,
                 {"note": "UNTRAINED random test fixture, not for use"})
    return path
