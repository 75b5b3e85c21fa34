"""Physics driven by the SHIPPED networks on the six walking test takes (issue 5, the paper's "physics helps").

Per take: synthetic IMUs of the take (no noise) -> ``KinematicsEstimator.run_sequence`` seeded from the first
ground-truth frame (the offline protocol) -> the physics on the estimated rotations, joint velocities and contact
probabilities (``run_reference``: reset to the first estimated pose, feet on the floor). The kinematics-only
motion integrates the estimated root velocity from the first ground-truth root position (the node's rule).
Absolute jitter (``metrics.absolute_jitter``) and foot skating (``metrics.foot_skating`` on the ground truth's
contact labels) of the physics motion must be below those of the kinematics-only motion; the figures are printed
(``pytest -s``). ``pip-process`` + ``pip-evaluate`` give the same comparison from bags (README).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from pip_kinematics.core.learning import metrics
from pip_kinematics.core.data import load_motion
from pip_kinematics.core.nets.estimator import KinematicsEstimator, default_weights_path
from pip_kinematics.core.paths import mocap_dir
from pip_kinematics.core.body.skeleton import forward_kinematics
from pip_kinematics.core.data.synthesis import synthesize_imu
from pip_physics.core.optimizer import PhysicsOptimizer, SolverStatus, run_reference, stack_outputs

WALKS = {"07_09": "cmu_bvh/07_09.bvh.gz", "07_10": "cmu_bvh/07_10.bvh.gz", "07_11": "cmu_bvh/07_11.bvh.gz",
         "02_01": "cmu_bvh/02_01.bvh.gz", "35_05": "cmu_amc/35/35_05.amc.gz", "39_03": "cmu_amc/39/39_03.amc.gz"}


def _quality(local_rot, root_translation, contact, skeleton) -> tuple[float, float]:
    _, pos = forward_kinematics(local_rot, skeleton.offsets, root_translation)
    return (metrics.absolute_jitter(local_rot, root_translation, skeleton), metrics.foot_skating(pos, contact))


@pytest.fixture(scope="module")
def figures() -> dict:
    root = mocap_dir()
    missing = [p for p in WALKS.values() if not (root / p).is_file()]
    if missing:
        pytest.fail(f"CMU test takes not found under {root}: {missing}")
    torch.set_num_threads(1)
    est = KinematicsEstimator(default_weights_path(), threads=1)
    opt = PhysicsOptimizer()
    sk = opt.humanoid.skeleton
    out = {}
    for name, rel in WALKS.items():
        seq = load_motion(root / rel)
        imu = synthesize_imu(seq)
        k = est.run_sequence(imu.orientation, imu.free_acceleration, init_local_rot=seq.local_rot[0])
        vel_root = k.joint_velocity[:, 0]
        kin_root = seq.root_translation[0] + np.vstack([np.zeros((1, 3)), np.cumsum(vel_root[1:], axis=0) / seq.fps])
        S = stack_outputs(run_reference(k.local_rot, k.joint_velocity, k.contact_probability, optimizer=opt))
        contact = metrics.foot_contact_labels(seq.positions)
        kin = _quality(k.local_rot, kin_root, contact, sk)
        phys = _quality(S["local_rotation"], S["root_translation"], contact, sk)
        out[name] = {"kin": kin, "phys": phys, "not_ok": int(np.sum(S["status"] != int(SolverStatus.OK)))}
    print("\nnetwork-driven: absolute jitter (km/s^3) and foot skating (mm/frame), kinematics vs physics")
    for name, f in out.items():
        print(f"{name}  jitter {f['kin'][0]:5.2f} -> {f['phys'][0]:5.2f}   skating {f['kin'][1]:5.1f} -> "
              f"{f['phys'][1]:4.1f}   frames not OK {f['not_ok']}")
    return out


@pytest.mark.parametrize("take", list(WALKS))
def test_physics_lowers_jitter_and_foot_skating_of_the_network_motion(figures, take):
    f = figures[take]
    assert f["not_ok"] == 0
    assert f["phys"][0] < f["kin"][0]
    assert f["phys"][1] < f["kin"][1]
