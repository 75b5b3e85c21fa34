"""A still body stays still: 20,000 frames (5.6 min at 60 Hz) of a constant T-pose IMU input and zero free
acceleration through the shipped kinematics networks and the physics (pip_bringup_scripts.long_run.run_still, the
stages pip-process and the nodes run), the bounded version of the original's 1,000,000-frame test (supp. Fig. 9).

What moves and what must not (measured on 3,000 frames: see long_run's docstring for why):
* the SETTLE (first 20 s): the networks' estimate of a still T-pose is not a T-pose (bent right leg, heels up,
  pelvis 15 cm behind the soles); the physics settles onto it and leans on the root residual: root 23.2 cm
  horizontally, 7.1 cm down, then stops. Bounded loosely (0.3 m, 0.1 m) to catch a change of that behaviour.
* the DRIFT after the settle must be nil for a still body: bounds root slide < 1 cm, sink < 1 cm, joint orientation
  drift < 1 deg (kinematics and physics) over the remaining 18,800 frames (measured: 3.7 mm, 0.45 mm, 0.04 deg,
  0.18 deg -- a slow creep of ~0.2 um/frame remains, which the 1 cm bound would catch at 2.7x; a stance foot
  sliding at 1e-5 m/frame would exceed it 19x); no NaN, no non-OK physics frame, RSS growth < 64 MiB
  (+14.6 MiB measured, the allocator's warm-up). Runs ~6 min on 2 loaded cores (~25 ms a frame there).
"""
from __future__ import annotations

import pytest
import torch

from pip_bringup_scripts.long_run import run_still

FRAMES = 20_000


@pytest.fixture(scope="module")
def still():
    torch.set_num_threads(1)
    return run_still(FRAMES, settle_frames=1200)


def test_no_drift_after_the_settle(still):
    assert still["finite"] and still["physics_not_ok_frames"] == 0
    assert still["root_slide_max_m"] < 0.01, still
    assert still["root_sink_max_m"] < 0.01, still
    assert still["kinematics_joint_drift_max_deg"] < 1.0, still
    assert still["physics_pose_drift_max_deg"] < 1.0, still


def test_the_settle_is_bounded_and_memory_flat(still):
    assert still["settle_slide_m"] < 0.3 and still["settle_sink_m"] < 0.1, still
    assert still["rss_end_mib"] - still["rss_start_mib"] < 64.0, still
