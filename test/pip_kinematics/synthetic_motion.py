"""Synthetic MotionSequences for the synthesis / ingest / cache tests (no mocap reader needed).

Imported by the test modules beside it, which put this folder on sys.path (pytest runs in importlib mode).
"""
from __future__ import annotations

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.data.motion import MotionSequence
from pip_kinematics.core.body.skeleton import JOINT_INDEX, Skeleton, tpose

J = JOINT_INDEX


def _arms_down(local: np.ndarray) -> None:
    """Rotate the shoulders so that the arms hang down-ish (about the forward axis)."""
    local[:, J["left_shoulder"]] = rot.rot_x(np.full(len(local), 1.2))
    local[:, J["right_shoulder"]] = rot.rot_x(np.full(len(local), -1.2))


def standing_motion(num_frames: int = 120, *, sway_m: float = 0.0, sway_hz: float = 0.3, yaw: float = 0.0,
                    fps: float = 60.0, height_m: float = 1.75, name: str = "stand") -> MotionSequence:
    """Quiet standing, arms down, optionally with a slow horizontal pelvis sway of amplitude ``sway_m``."""
    sk = Skeleton(height_m)
    t = np.arange(num_frames) / fps
    local = tpose((num_frames,))
    _arms_down(local)
    local[:, 0] = rot.rot_z(np.full(num_frames, yaw))
    trans = np.zeros((num_frames, 3))
    trans[:, 0] = sway_m * np.sin(2 * np.pi * sway_hz * t)
    trans[:, 1] = 0.5 * sway_m * np.sin(2 * np.pi * sway_hz * 0.7 * t + 1.0)
    trans[:, 2] = sk.pelvis_height
    return MotionSequence(name, local, trans, sk, fps, "synthetic", "stand")


def walking_motion(num_frames: int = 180, *, speed: float = 1.3, step_hz: float = 1.9, yaw_rate: float = 0.3,
                   seed: int = 0, fps: float = 60.0, height_m: float = 1.75, name: str = "walk") -> MotionSequence:
    """A walking-like take: forward root path with bob, sway and a slow turn; sinusoidal limb and spine motion.

    Not a physically exact gait (feet slide): enough to exercise the synthesis on realistic frequencies.
    """
    rng = np.random.default_rng(seed)
    sk = Skeleton(height_m)
    t = np.arange(num_frames) / fps
    w = 2 * np.pi * step_hz / 2.0              # stride (left-right cycle) frequency
    ph = rng.uniform(0, 2 * np.pi, 8)
    local = tpose((num_frames,))
    _arms_down(local)
    hip = 0.45 * np.sin(w * t + ph[0])
    local[:, J["left_hip"]] = rot.rot_y(hip)
    local[:, J["right_hip"]] = rot.rot_y(-hip)
    local[:, J["left_knee"]] = rot.rot_y(0.35 + 0.35 * np.sin(w * t + ph[0] + 1.2))
    local[:, J["right_knee"]] = rot.rot_y(0.35 - 0.35 * np.sin(w * t + ph[0] + 1.2))
    local[:, J["left_ankle"]] = rot.rot_y(-0.15 * np.sin(w * t + ph[1]))
    local[:, J["right_ankle"]] = rot.rot_y(0.15 * np.sin(w * t + ph[1]))
    local[:, J["spine1"]] = rot.rot_z(0.08 * np.sin(w * t + ph[2]))
    local[:, J["spine3"]] = rot.rot_x(0.04 * np.sin(2 * w * t + ph[3]))
    local[:, J["neck"]] = rot.rot_y(0.05 * np.sin(w * t + ph[4]))
    local[:, J["left_shoulder"]] = local[:, J["left_shoulder"]] @ rot.rot_z(0.4 * np.sin(w * t + ph[0] + np.pi))
    local[:, J["right_shoulder"]] = local[:, J["right_shoulder"]] @ rot.rot_z(0.4 * np.sin(w * t + ph[0]))
    local[:, J["left_elbow"]] = rot.rot_z(-(0.4 + 0.3 * np.sin(w * t + ph[5])))
    local[:, J["right_elbow"]] = rot.rot_z(0.4 + 0.3 * np.sin(w * t + ph[6]))
    heading = yaw_rate * t + 0.06 * np.sin(w * t + ph[7])
    local[:, 0] = rot.rot_z(heading) @ rot.rot_x(0.03 * np.sin(w * t)) @ rot.rot_y(0.04 + 0.02 * np.sin(2 * w * t))
    # root path: integrate the forward speed along the (smooth) heading, plus bob and lateral sway
    fwd = speed * (1.0 + 0.08 * np.sin(2 * w * t + ph[1]))
    smooth_heading = yaw_rate * t
    vel = np.stack([fwd * np.cos(smooth_heading), fwd * np.sin(smooth_heading)], -1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (vel[1:] + vel[:-1]) / fps, axis=0)])
    sway = 0.03 * np.sin(w * t + ph[0])
    xy += sway[:, None] * np.stack([-np.sin(smooth_heading), np.cos(smooth_heading)], -1)
    z = sk.pelvis_height - 0.04 + 0.02 * np.cos(2 * w * t + ph[0])
    trans = np.column_stack([xy, z])
    return MotionSequence(name, local, trans, sk, fps, "synthetic", "walk")


def stopping_motion(num_frames: int = 60, stop_frame: int = 30, *, speed: float = 1.0, fps: float = 60.0,
                    height_m: float = 1.75) -> MotionSequence:
    """Rigid standing body gliding forward at ``speed`` m/s until ``stop_frame``, then at rest: feet that stop."""
    sk = Skeleton(height_m)
    local = tpose((num_frames,))
    _arms_down(local)
    x = speed * np.minimum(np.arange(num_frames), stop_frame) / fps
    trans = np.column_stack([x, np.zeros(num_frames), np.full(num_frames, sk.pelvis_height)])
    return MotionSequence("stop", local, trans, sk, fps, "synthetic", "walk")


def fake_loader(path: str, asf: str | None, height_m: float) -> MotionSequence:
    """A stand-in for ``datasets.load_motion`` keyed on the file name (for cache tests): walk or stand."""
    name = path.replace("\\", "/").split("/")[-1].split(".")[0]
    if "broken" in name:
        raise ValueError(f"{path}: line 3: garbage")
    if "walk" in name or name.endswith("_10"):
        seq = walking_motion(90, seed=len(name), height_m=height_m, name=name)
    else:
        seq = standing_motion(75, sway_m=0.002, height_m=height_m, name=name)
    return seq
