"""The root translation integrated from the networks' root velocity, corrected by the supporting feet: the one rule
the kinematics stage, the offline tools and the evaluation share (docs/kinematics.md#root-translation).

``p[0] = start``, ``p[k] = p[k-1] + (v[k] + u[k]) dt_k`` with ``v`` the estimated WORLD pelvis velocity (m/s) and
``dt_k`` (s) the stamp difference when it lies in (0, ``max_gap_s``], else one nominal frame (the first frame
after a gap or a restart: nothing is integrated across the gap, and the correction restarts at 0).

The correction ``u`` (m/s) pulls the velocity towards the one that keeps the supporting foot still (TransPose's
contact-based translation):

    u_raw[k] = w[k] (v_foot[k] - v[k]),   w = clip((s - low) / (high - low), 0, 1),  s = max_i c_i[k]
    u[k] = u[k-1] + a (u_raw[k] - u[k-1]),   a = dt / (time_constant + dt)

with ``c`` the two foot-contact probabilities (left, right) and ``v_foot`` minus the velocity of the feet (toe
bases, SMPL 10/11) relative to the pelvis, in world axes, averaged over the feet with weights (c_i - low)^2
(TransPose takes the more probable foot alone; the weights pass the support smoothly from foot to foot in double
stance). ``u`` is low-passed because ``v_foot`` differentiates the estimated pose and carries its frame-to-frame
noise, while what it corrects (the networks' velocity running short of the stride) changes slowly. Measured on the
13 locomotion test takes (walk, run, turn, stairs; the networks' recorded outputs): end error / path 18.8 % with
the networks' velocity alone, 9.0 % with the raw correction (time constant 0) but root jitter 3.09 km/s^3
(networks 0.14, ground truth 0.78), 8.9 % and 0.37 km/s^3 with the default 0.1 s. ``low``/``high`` 0.5/0.9
(TransPose). Without a :class:`FootFusion` the step is ``v dt`` alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT = 1.0 / 60.0
"""Nominal frame period of the networks, s (60 Hz)."""


def frame_dt(prev_ns: int | None, cur_ns: int, max_gap_s: float) -> float:
    """Time step (s) used to integrate the root velocity into frame ``cur_ns`` (ns) after frame ``prev_ns``
    (None: the first frame, 0)."""
    if prev_ns is None:
        return 0.0
    dt = (int(cur_ns) - int(prev_ns)) * 1e-9
    return dt if 0.0 < dt <= max_gap_s else DT


@dataclass(frozen=True)
class FootFusion:
    """The correction's parameters (module docstring): weight 0 at probability ``low``, 1 at ``high``;
    ``time_constant`` (s) of its low-pass (0: none)."""

    low: float = 0.5
    high: float = 0.9
    time_constant: float = 0.1

    def __post_init__(self) -> None:
        if not (np.isfinite(self.low) and np.isfinite(self.high) and 0.0 <= self.low < self.high <= 1.0):
            raise ValueError(f"need 0 <= low < high <= 1, got low={self.low}, high={self.high}")
        if not (np.isfinite(self.time_constant) and 0.0 <= self.time_constant <= 10.0):
            raise ValueError(f"time_constant must be in [0, 10] s, got {self.time_constant}")

    def raw_correction(self, velocity: np.ndarray, feet_prev: np.ndarray, feet: np.ndarray,
                       contact_probability: np.ndarray, dt: float) -> np.ndarray:
        """u_raw (3,) m/s from the networks' root ``velocity`` (3,) m/s, the root-relative foot positions (2, 3) m
        of the previous and this frame (world axes), the contact probabilities (2,) and the step ``dt`` (s)."""
        c = np.asarray(contact_probability, dtype=np.float64)
        w = min(max((float(c.max()) - self.low) / (self.high - self.low), 0.0), 1.0)
        if w == 0.0:
            return np.zeros(3)
        k = np.maximum(c - self.low, 0.0) ** 2
        v_foot = -(k @ (np.asarray(feet) - np.asarray(feet_prev))) / (k.sum() * dt)
        return w * (v_foot - np.asarray(velocity, dtype=np.float64))


class RootIntegrator:
    """Incremental form: :meth:`step` one velocity (3,) m/s at a stamp (ns) -- with ``fusion``, also the
    root-relative foot positions (2, 3) m and the contact probabilities (2,) -- and get the position (3,) m;
    :attr:`correction` (3,) m/s is the correction ``u`` of the last step (zero without ``fusion``)."""

    def __init__(self, start: np.ndarray, max_gap_s: float, fusion: FootFusion | None = None) -> None:
        self.max_gap_s = float(max_gap_s)
        self.fusion = fusion
        self.start = np.asarray(start, dtype=np.float64).reshape(3).copy()
        self.reset()

    def reset(self, start: np.ndarray | None = None) -> None:
        """Restart at ``start`` (default: the constructor's); the next step integrates nothing."""
        if start is not None:
            self.start = np.asarray(start, dtype=np.float64).reshape(3).copy()
        self.position = self.start.copy()
        self.last_ns: int | None = None
        self.correction = np.zeros(3)
        self._feet: np.ndarray | None = None

    def step(self, velocity: np.ndarray, stamp_ns: int, feet: np.ndarray | None = None,
             contact_probability: np.ndarray | None = None) -> np.ndarray:
        stamp_ns = int(stamp_ns)
        dt = frame_dt(self.last_ns, stamp_ns, self.max_gap_s)
        velocity = np.asarray(velocity, dtype=np.float64)
        f = self.fusion
        if f is not None and feet is not None:
            if self.last_ns is None or self._feet is None or not 0 < stamp_ns - self.last_ns <= self.max_gap_s * 1e9:
                self.correction = np.zeros(3)      # first frame, gap, stamp backwards: no foot displacement yet
            else:
                raw = f.raw_correction(velocity, self._feet, feet, contact_probability, dt)
                self.correction = self.correction + dt / (f.time_constant + dt) * (raw - self.correction)
            self._feet = np.array(feet, dtype=np.float64)
        self.position = self.position + (velocity + self.correction) * dt
        self.last_ns = stamp_ns
        return self.position


def integrate(stamps_ns: np.ndarray, velocity: np.ndarray, start: np.ndarray, max_gap_s: float,
              feet: np.ndarray | None = None, contact_probability: np.ndarray | None = None,
              fusion: FootFusion | None = None) -> np.ndarray:
    """The track (N, 3) m of velocities (N, 3) m/s at stamps (N,) ns: :class:`RootIntegrator` over a take (with
    ``fusion``: root-relative foot positions (N, 2, 3) m and contact probabilities (N, 2) too)."""
    ri = RootIntegrator(start, max_gap_s, fusion if feet is not None else None)
    n = len(stamps_ns)
    feet = [None] * n if feet is None else np.asarray(feet)
    prob = [None] * n if contact_probability is None else np.asarray(contact_probability)
    return np.array([ri.step(v, t, f, c).copy() for v, t, f, c in zip(np.asarray(velocity), np.asarray(stamps_ns),
                                                                       feet, prob)]).reshape(-1, 3)


def grid_stamps(n: int, fps: float) -> np.ndarray:
    """``n`` stamps (ns) on a regular ``fps`` grid from 0."""
    return np.round(np.arange(n) * (1e9 / fps)).astype(np.int64)
