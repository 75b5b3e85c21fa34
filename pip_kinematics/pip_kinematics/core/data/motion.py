"""The common motion representation every reader returns (docs/frames.md#world-frame)."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pip_kinematics.core.body.skeleton import NUM_JOINTS, Skeleton, forward_kinematics

FPS = 60.0
DT = 1.0 / FPS


@dataclass(frozen=True, eq=False)
class MotionSequence:
    """A take on OUR skeleton, at ``fps`` (60 Hz after the readers' resampling).

    ``local_rot`` (N, 24, 3, 3): joint rotations relative to the parent frame (root: pelvis relative to world);
    ``root_translation`` (N, 3): world pelvis position (m). World is REP 103, floor at z = 0, the subject faces +x
    at frame 0. ``positions`` (N, 24, 3) are the global joint positions from FK on ``skeleton``.
    """

    name: str
    local_rot: np.ndarray
    root_translation: np.ndarray
    skeleton: Skeleton = field(default_factory=Skeleton)
    fps: float = FPS
    source: str = ""
    activity: str = ""

    def __post_init__(self) -> None:
        lr = np.asarray(self.local_rot, dtype=np.float64)
        tr = np.asarray(self.root_translation, dtype=np.float64)
        if lr.ndim != 4 or lr.shape[1:] != (NUM_JOINTS, 3, 3):
            raise ValueError(f"{self.name}: local_rot must be (N, 24, 3, 3), got {lr.shape}")
        if tr.shape != (lr.shape[0], 3):
            raise ValueError(f"{self.name}: root_translation must be ({lr.shape[0]}, 3), got {tr.shape}")
        if not (np.all(np.isfinite(lr)) and np.all(np.isfinite(tr))):
            raise ValueError(f"{self.name}: non-finite values in the motion")
        if not self.fps > 0:
            raise ValueError(f"{self.name}: fps must be positive")
        object.__setattr__(self, "local_rot", lr)
        object.__setattr__(self, "root_translation", tr)

    @property
    def num_frames(self) -> int:
        return int(self.local_rot.shape[0])

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps

    @cached_property
    def _fk(self) -> tuple[np.ndarray, np.ndarray]:
        return forward_kinematics(self.local_rot, self.skeleton.offsets, self.root_translation)

    @property
    def global_rot(self) -> np.ndarray:
        """(N, 24, 3, 3) joint orientations in world."""
        return self._fk[0]

    @property
    def positions(self) -> np.ndarray:
        """(N, 24, 3) global joint positions in world (m)."""
        return self._fk[1]

    def slice(self, start: int, stop: int | None = None) -> "MotionSequence":
        """Frames [start, stop) as a new sequence."""
        return MotionSequence(self.name, self.local_rot[start:stop], self.root_translation[start:stop],
                              self.skeleton, self.fps, self.source, self.activity)
