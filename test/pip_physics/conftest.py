"""Fixtures shared by the physics tests."""
import copy

import numpy as np
import pytest

from pip_physics.core.benchmark import synthetic_reference
from pip_physics.core.optimizer import PhysicsOptimizer


@pytest.fixture(scope="module")
def standing_opt():
    """An optimizer after 5 frames of quiet standing (standing pose, arms down, both feet in contact)."""
    opt = PhysicsOptimizer()
    pose = opt.humanoid.standing_pose()
    opt.reset(pose)
    for _ in range(5):
        opt.step(pose, np.zeros((24, 3)), np.ones(2))
    return opt


@pytest.fixture(scope="module")
def qps(standing_opt):
    """A standing QP and a few QPs of a contact-rich synthetic reference (weight shifts, squats)."""
    standing = copy.deepcopy(standing_opt.qp)
    opt = PhysicsOptimizer()
    R, vel, c = synthetic_reference(opt, 150, seed=1)
    opt.reset(R[0])
    moving = []
    for k in range(1, 150):
        opt.step(R[k], vel[k], c[k])
        if k % 30 == 0:
            moving.append(copy.deepcopy(opt.qp))
    return standing, moving
