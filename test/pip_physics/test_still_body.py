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
from pip_kinematics.core.paths import mocap_dir

FRAMES = 20_000
SIT_DOWN = mocap_dir() / "cmu_amc" / "14" / "14_27.amc.gz"        # ends seated on a stool (test split)
STANDING_END = mocap_dir() / "cmu_amc" / "14" / "14_28.amc.gz"    # sits, then stands up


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


@pytest.mark.shared_data(SIT_DOWN)
def test_a_body_seated_by_a_sit_down_stays_seated_and_still():
    """The original's version: a recorded sit-down first (CMU 14_27, a test take the networks never saw, ending
    seated on a stool), then its last frame held with zero acceleration for 3,000 frames (the 1,000,000-frame
    figure: ``pip-bench still --after .../14_27.amc.gz``). The six sensors read the same seated or standing, so only
    the networks' memory keeps the hips and knees bent: each must stay within 20 deg of the take's last frame (a
    stood-up body is 57-116 deg off; measured 16.3 deg max, the right knee, 15.3 deg already when the take ends)
    and nothing drifts after the settle (bounds as above)."""
    from pip_bringup_scripts.long_run import SEATED_JOINTS, load_sit_down

    torch.set_num_threads(1)
    sit = load_sit_down(SIT_DOWN)
    assert sit.orientation.shape == (len(sit.free_acceleration), 6, 3, 3) and len(sit.orientation) > 600
    seated = run_still(3000, settle_frames=1200, after=sit)
    assert seated["pose"] == "after 14_27" and seated["finite"] and seated["physics_not_ok_frames"] == 0
    assert seated["sit_down_frames"] == len(sit.orientation)
    assert min(seated["seated_truth_deg"][j] for j in ("left_hip", "right_hip")) > 45.0, seated
    assert set(seated["seated_error_end_deg"]) == set(SEATED_JOINTS)
    assert seated["seated_error_end_max_deg"] < 20.0, seated
    assert max(seated["physics_seated_error_end_deg"].values()) < 20.0, seated
    assert seated["kinematics_joint_drift_max_deg"] < 1.0 and seated["physics_pose_drift_max_deg"] < 1.0, seated
    assert seated["root_slide_max_m"] < 0.01 and seated["root_sink_max_m"] < 0.01, seated


@pytest.mark.shared_data(STANDING_END)
def test_a_take_that_does_not_end_seated_is_refused(capsys):
    from pip_bringup_scripts.long_run import load_sit_down, main

    with pytest.raises(ValueError, match="does not end seated"):
        load_sit_down(STANDING_END)
    assert main(["--after", str(STANDING_END), "--frames", "10", "--settle-frames", "5"]) == 2
    assert "does not end seated" in capsys.readouterr().err
