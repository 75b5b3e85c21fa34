"""The SHIPPED kinematics weights on the shared test split (synthetic IMUs, no noise).

Acceptance of the kinematics issue, measured the way the model card is (``pip_kinematics.core.learning.evaluation``), but
from the raw shared takes (CI has no dataset cache): per activity class, the networks beat the baseline "mean
training pose, root orientation from the pelvis IMU" by at least 30 % on SIP and on positional error; the
learned initialisation is used (first-frame outputs differ from a zero-state start) and lowers the error over the
first 60 frames of the test takes; a still calibration T-pose and a straight stand are estimated as such.
"""
from collections import defaultdict

import numpy as np
import pytest
import torch

from pip_kinematics.core.data.cache import CachedTake, discover_takes, take_arrays, trim_boundary_glitches
from pip_kinematics.core.data import load_motion
from pip_kinematics.core.data.motion import FPS
from pip_kinematics.core.nets.estimator import KinematicsEstimator, default_weights_path
from pip_kinematics.core.learning.evaluation import baseline_motion, estimate_take
from pip_kinematics.core.learning.metrics import positional_error, sip_error
from pip_kinematics.core.nets.networks import load_weights
from pip_kinematics.core.paths import mocap_dirs
from pip_kinematics.core.body.skeleton import Skeleton


@pytest.fixture(scope="module")
def shipped():
    torch.set_num_threads(1)
    path = default_weights_path()  # FileNotFoundError = the shipped weights are missing: a failure
    _, _, meta = load_weights(path)
    return KinematicsEstimator(path, threads=1, dtype=torch.float64), meta


@pytest.fixture(scope="module")
def test_takes():
    roots = mocap_dirs()
    if len(roots) != 2 or not all(r.is_dir() for r in roots):
        pytest.fail(f"shared mocap data (mocap/ and mocap_extra/) not found at {roots} (set PIP_SHARED_DIR)")
    takes = []
    for src in discover_takes(roots):
        if src.split != "test":
            continue
        seq = trim_boundary_glitches(load_motion(src.path, asf=src.asf))
        entry = {"id": src.id, "name": src.stem, "split": "test", "activity": src.activity,
                 "frames": seq.num_frames}
        takes.append(CachedTake(entry, take_arrays(seq), seq.skeleton.height_m, FPS))
    assert len(takes) == 21, [t.id for t in takes]
    return takes


def test_networks_beat_the_mean_pose_baseline_by_30_percent_per_class(shipped, test_takes):
    est, meta = shipped
    mean_pose = np.asarray(meta["baseline_mean_pose"])
    sk = Skeleton()
    per_class = defaultdict(lambda: defaultdict(list))
    for take in test_takes:
        gt = np.asarray(take["local_rot"], np.float64)
        rot, _, _ = estimate_take(est, take)
        base, _ = baseline_motion(take, mean_pose)
        for name, pose in (("net", rot), ("base", base)):
            per_class[take.activity][name + "_sip"].append(sip_error(pose, gt)[0])
            per_class[take.activity][name + "_pos"].append(positional_error(pose, gt, sk)[0])
    report = {}
    for cls, r in per_class.items():
        m = {k: float(np.mean(v)) for k, v in r.items()}
        report[cls] = m
        assert m["net_sip"] <= 0.7 * m["base_sip"], (cls, m)
        assert m["net_pos"] <= 0.7 * m["base_pos"], (cls, m)
    assert set(report) >= {"walk", "run", "jump", "turn", "sit_stand", "stairs", "playground", "dance", "exercise"}


def test_learned_initialisation_is_used_and_helps_the_first_60_frames(shipped, test_takes):
    est, _ = shipped
    sk = Skeleton()
    first_frame_diff, with_init, without = [], [], []
    for take in test_takes:
        gt = np.asarray(take["local_rot"][:60], np.float64)
        a = estimate_take(est, take, learned_init=True)[0][:60]
        b = estimate_take(est, take, learned_init=False)[0][:60]
        first_frame_diff.append(np.abs(a[0] - b[0]).max())
        with_init.append(positional_error(a, gt, sk)[0])
        without.append(positional_error(b, gt, sk)[0])
    assert min(first_frame_diff) > 1e-3, "the learned init must change the first frame's pose"
    assert np.mean(with_init) < np.mean(without), (np.mean(with_init), np.mean(without))


@pytest.mark.parametrize("pose", ["tpose", "stand"])
def test_a_still_tpose_or_stand_is_estimated_as_one(shipped, pose):
    """Two seconds of a still T-pose (the calibration pose) or a straight stand, seeded with that pose: the
    estimate's hips and knees stay within 5 deg of straight (issue 16's acceptance; 20-35 deg before the holds
    were in the training data)."""
    from pip_kinematics.core.body import rotations as rot
    from pip_kinematics.core.data.motion import MotionSequence
    from pip_kinematics.core.data.synthesis import STAND_LOCAL, TPOSE_LOCAL

    est, _ = shipped
    sk = Skeleton()
    held = TPOSE_LOCAL if pose == "tpose" else STAND_LOCAL
    seq = MotionSequence(pose, np.broadcast_to(held, (120, 24, 3, 3)).copy(),
                         np.tile([0.0, 0.0, sk.pelvis_height], (120, 1)), sk, FPS, "", "")
    take = CachedTake({"id": pose, "name": pose, "split": "test", "activity": "other", "frames": 120},
                      take_arrays(seq), sk.height_m, FPS)
    rot_est, _, _ = estimate_take(est, take)
    ang = np.degrees(rot.geodesic_angle(rot_est, held[None]))
    assert np.median(ang[:, [1, 2]]) < 5.0 and np.median(ang[:, [4, 5]]) < 5.0, (
        np.median(ang[:, [1, 2]]), np.median(ang[:, [4, 5]]))
