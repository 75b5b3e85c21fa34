"""Contact selection from contact probabilities and heights (docs/physics.md#contact-selection; z-up, with hysteresis).

Feet (the 4 sole points of each ankle body) and 14 non-foot candidate joints (PIP's list: hips, spine1-3, knees,
shoulders, head, elbows, hand ends; NOT the pelvis, ankles, neck, collars, wrists, toe bases) can take ground
reaction forces. A foot is IN contact when

    its lowest sole point is at or below ``penetration_height`` (default 2 mm: touching the floor -- the foot
    rows put a landing sole exactly on z = 0, so 0 m made touching a matter of round-off; a touching foot with a
    low probability may push but not lock: its velocity bound stays wide), or
    its contact probability > ``foot_prob_on`` (0.5, the paper's threshold) and its lowest sole point <=
    ``foot_height_on`` (5 cm; PIP 3 cm),

and, once in contact, it stays in contact until its probability drops below ``foot_prob_off`` (0.15) or its
lowest point rises above ``foot_height_off`` (6 cm): a Schmitt trigger (the paper has one threshold 0.5, i.e.
on = off = 0.5). The wide band follows the gait: C_F's probability rises a few frames after heel strike (its
labels are the toe base standing still) and falls before toe-off, and a released foot with the other not yet down
is a frame without support; a foot in contact with a low probability is not held (its velocity bound stays wide,
optimizer.py) and the height-weighted force cost keeps its raised points force-free. Measured on the six test
walks driven by the networks (docs/physics.md#measurements): frames of ground-truth stance without physics contact
10.8 % with PIP's 0.55 / 0.45, 3 / 4 cm, 5.6 % with these, 2.6 % with all the defaults of this version (0.5 %
on bags that start with the calibration T-pose, where the networks do not start in mid-stride).
With ``hand_over`` (default), a foot that would leave by probability stays while it is the only foot on the floor
and the other foot's probability is above ``foot_prob_on`` but that foot is not down yet (the physics' swing foot
lands later than C_F says, or higher): on the six test walks 5 of the 6 frames of ground-truth stance without
physics contact left over by the start hold were such frames (docs/physics.md#measurements); it still leaves by
height. So a walk has a frame without support only where both probabilities are at most ``foot_prob_on``.
For the first ``start_hold_frames`` (12, 0.2 s) after a reset a foot in contact leaves only by height: C_F starts
from a zero state and its first probabilities are a transient (on the test walks both feet fell below 0.15 within
2-4 frames of the start while the truth had a foot on the floor), so the feet that start on the floor keep
supporting the body until the probabilities have settled.
A non-foot joint is in contact while its origin height <= ``joint_height_on`` (PIP code: 0 m; paper 0.5 cm) and
leaves at > ``joint_height_off``. In-contact feet enable all 4 point forces; the QP's height-weighted force
penalty (soft Signorini term) keeps points that are off the floor (a lifted heel) nearly force-free.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ContactConfig", "ContactSelector", "NONFOOT_CANDIDATES"]

#: Non-foot joints that may touch the floor (PIP's candidates), SMPL indices.
NONFOOT_CANDIDATES: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 9, 15, 16, 17, 18, 19, 22, 23)


@dataclass(frozen=True)
class ContactConfig:
    foot_prob_on: float = 0.5
    foot_prob_off: float = 0.15
    foot_height_on: float = 0.05     # m
    foot_height_off: float = 0.06    # m
    penetration_height: float = 0.002  # m: a foot whose lowest sole point is at/below this is in contact
    joint_height_on: float = 0.0     # m
    joint_height_off: float = 0.01   # m
    start_hold_frames: int = 12      # frames after a reset in which a foot in contact leaves only by height
    hand_over: bool = True           # the last supporting foot waits for the expected next one (see update)

    def __post_init__(self) -> None:
        if not 0.0 <= self.foot_prob_off <= self.foot_prob_on <= 1.0:
            raise ValueError("need 0 <= foot_prob_off <= foot_prob_on <= 1, got "
                             f"{self.foot_prob_off}, {self.foot_prob_on}")
        if not self.penetration_height <= self.foot_height_on <= self.foot_height_off:
            raise ValueError("need penetration_height <= foot_height_on <= foot_height_off (m)")
        if not self.joint_height_on <= self.joint_height_off:
            raise ValueError("need joint_height_on <= joint_height_off (m)")
        if int(self.start_hold_frames) != self.start_hold_frames or self.start_hold_frames < 0:
            raise ValueError(f"start_hold_frames must be an integer >= 0, got {self.start_hold_frames}")


class ContactSelector:
    """Stateful (hysteresis) contact decision; ``reset()`` between sequences."""

    def __init__(self, config: ContactConfig | None = None, num_nonfoot: int = len(NONFOOT_CANDIDATES)):
        self.config = config or ContactConfig()
        self.feet = np.zeros(2, dtype=bool)
        self.joints = np.zeros(num_nonfoot, dtype=bool)
        self.frames = 0   # updates since the last reset

    def reset(self) -> None:
        self.feet = np.zeros(2, dtype=bool)
        self.joints = np.zeros_like(self.joints)
        self.frames = 0

    def update(self, contact_probability: np.ndarray, foot_min_height: np.ndarray,
               joint_height: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One frame: probabilities (2,) left/right in [0, 1]; lowest sole point height per foot (2,) m;
        non-foot candidate heights (k,) m. Returns (feet (2,) bool, joints (k,) bool): new arrays every call, never
        modified afterwards."""
        c = self.config
        settling = self.frames < c.start_hold_frames
        self.frames += 1
        # two feet: plain floats (numpy's per-call cost dominates on 2-element arrays)
        feet, low = [], []
        prob = np.asarray(contact_probability, dtype=float).tolist()
        for was, p, h in zip(self.feet.tolist(), prob, np.asarray(foot_min_height, dtype=float).tolist()):
            low.append(was and h <= c.foot_height_off)
            feet.append((p > c.foot_prob_on and h <= c.foot_height_on)
                        or (low[-1] and (p >= c.foot_prob_off or settling))
                        or h <= c.penetration_height)
        if c.hand_over:
            # A foot still on the floor whose probability fell keeps supporting the body while the other foot,
            # which C_F already calls the supporting one, has not come down yet: the support is handed over,
            # never dropped, unless both probabilities are at or below foot_prob_on.
            for i in (0, 1):
                if low[i] and not feet[i] and not feet[1 - i] and prob[1 - i] > c.foot_prob_on:
                    feet[i] = True
        self.feet = np.array(feet)
        hj = np.asarray(joint_height, dtype=float)
        self.joints = (hj <= c.joint_height_on) | (self.joints & (hj <= c.joint_height_off))
        return self.feet, self.joints
