"""A still body stays still: 20,000 frames (5.6 min at 60 Hz) of a constant T-pose IMU input and zero free
acceleration through the shipped kinematics networks and the physics (pip_bringup_scripts.long_run.run_still, the
stages pip-process and the nodes run), the bounded version of the original's 1,000,000-frame test (supp. Fig. 9).

What moves and what must not (see long_run's docstring for why):
* the SETTLE (first 20 s): the networks leave the T-pose seed for their own estimate of a still T-pose and the
  physics settles onto it: measured in stop 18 (20,000 frames) 3.8 mm horizontally, 3.7 mm down (stop 15's
  physics: 23 cm and 7 cm); bounded loosely (0.3 m, 0.1 m) to catch a change of that behaviour.
* the DRIFT after the settle must be nil for a still body: bounds root slide < 1 cm, sink < 1 cm, joint orientation
  drift < 1 deg (kinematics and physics) over the remaining 18,800 frames (stop 18: 1.0 mm, 0, 1.6e-5 deg,
  0.085 deg; a stance foot sliding at 1e-5 m/frame would exceed the slide bound 19x); no NaN, no non-OK physics
  frame, RSS growth < 64 MiB (+4.1 MiB measured). About 30 s on a quiet core, ~6 min on 2 loaded cores.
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


def test_seated_input_is_a_seated_body_and_stays_still():
    """``pose="sit"`` (the original's test holds still AFTER a sit-down): the input is the bone orientations of a
    seated body (thighs level and forward, shanks vertical), the networks start from that pose, and after the
    settle nothing drifts (3,000 frames; the 1,000,000-frame figure is ``pip-bench still --pose sit``). The
    networks stand the body up during the settle (long_run's docstring: the six sensors cannot tell seated from
    standing without the sit-down's motion); that is measured, not asserted."""
    import numpy as np

    from pip_bringup_scripts.long_run import sitting_pose, still_input
    from pip_kinematics.core.body.skeleton import IMU_JOINTS, Skeleton, forward_kinematics

    ori, seed = still_input("sit")
    assert seed is not None and np.allclose(seed, sitting_pose())
    _, pos = forward_kinematics(seed, Skeleton().offsets)
    hip, knee, ankle = pos[1], pos[4], pos[7]
    assert knee[0] - hip[0] > 0.3 and abs(knee[2] - hip[2]) < 0.05        # thigh level, forward
    assert hip[2] - ankle[2] > 0.3 and abs(knee[0] - ankle[0]) < 0.05      # shank vertical
    assert ori.shape == (6, 3, 3) and list(IMU_JOINTS).index(0) == 5 and np.allclose(ori[5], np.eye(3))
    with pytest.raises(ValueError, match="pose"):
        still_input("lying")
    torch.set_num_threads(1)
    seated = run_still(3000, settle_frames=1200, pose="sit")
    assert seated["pose"] == "sit" and seated["finite"] and seated["physics_not_ok_frames"] == 0
    assert seated["kinematics_joint_drift_max_deg"] < 1.0 and seated["root_slide_max_m"] < 0.01, seated
