"""The root translation integrated from the networks' root velocity: the one rule the kinematics stage, the
offline tools and the evaluation share.

``p[0] = start``, ``p[k] = p[k-1] + v[k] * dt_k`` with ``v`` the estimated WORLD pelvis velocity (m/s) and
``dt_k`` (s) the stamp difference when it lies in (0, ``max_gap_s``], else one nominal frame (the first frame
after a gap or a restart: nothing is integrated across the gap).
"""
from __future__ import annotations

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


class RootIntegrator:
    """Incremental form: :meth:`step` one velocity (3,) m/s at a stamp (ns), get the position (3,) m."""

    def __init__(self, start: np.ndarray, max_gap_s: float) -> None:
        self.max_gap_s = float(max_gap_s)
        self.start = np.asarray(start, dtype=np.float64).reshape(3).copy()
        self.position = self.start.copy()
        self.last_ns: int | None = None

    def reset(self, start: np.ndarray | None = None) -> None:
        """Restart at ``start`` (default: the constructor's); the next step integrates nothing."""
        if start is not None:
            self.start = np.asarray(start, dtype=np.float64).reshape(3).copy()
        self.position = self.start.copy()
        self.last_ns = None

    def step(self, velocity: np.ndarray, stamp_ns: int) -> np.ndarray:
        self.position = self.position + np.asarray(velocity, dtype=np.float64) * frame_dt(
            self.last_ns, stamp_ns, self.max_gap_s)
        self.last_ns = int(stamp_ns)
        return self.position


def integrate(stamps_ns: np.ndarray, velocity: np.ndarray, start: np.ndarray, max_gap_s: float) -> np.ndarray:
    """The track (N, 3) m of velocities (N, 3) m/s at stamps (N,) ns: :class:`RootIntegrator` over a take."""
    ri = RootIntegrator(start, max_gap_s)
    return np.array([ri.step(v, t).copy() for v, t in zip(np.asarray(velocity), np.asarray(stamps_ns))]
                    ).reshape(-1, 3)


def grid_stamps(n: int, fps: float) -> np.ndarray:
    """``n`` stamps (ns) on a regular ``fps`` grid from 0."""
    return np.round(np.arange(n) * (1e9 / fps)).astype(np.int64)
