"""The ingest math: REP 145 sensor readings -> calibrated bone orientation + world free acceleration, and the
calibration solvers (docs/calibration.md; frames: docs/frames.md).

Frames (R_XY = orientation of frame Y expressed in X):

* I: a sensor's own reference frame (REP 145: z up, heading arbitrary; shared by the six sensors);
* S: the sensor (device) frame; B: the bone frame; M: our world (REP 103, x forward, y left, z up).

A sensor reports R_IS (``sensor_msgs/Imu.orientation``) and the specific force f_S in S
(``linear_acceleration``; REP 145: gravity included, a sensor at rest reads +9.81 m/s^2 along its up axis).
Specific force is ``f = a - g_vec`` with ``g_vec = (0, 0, -9.81)``, so with a calibration (R_MI, R_SB):

* bone orientation   ``R_MB = R_MI R_IS R_SB``
* free acceleration  ``a_M = R_MI R_IS f_S + g_vec``  (a resting sensor: ``(0,0,9.81) + (0,0,-9.81) = 0``)

and the inverse (converters writing bags, :func:`encode_rep145`): ``R_IS = R_MI^T R_MB R_SB^T``,
``f_S = R_IS^T R_MI^T (a_M - g_vec)``. The free acceleration is of the SENSOR (its mount point), expressed in M.

Calibration (two steps, each averaging a window of samples robustly, :class:`CalibrationSolver`):

1. HEADING: one reference sensor held in a known orientation ``P = R_MS`` (default identity: x forward, z up,
   aligned with our world): ``R_MI = P mean(R_IS)^T``; optionally projected onto a pure rotation about z.
2. TPOSE: the subject stands in the T-pose, where every bone orientation in M is ``R_MB^T = I``:
   ``R_SB(i) = (R_MI mean(R_IS(i)))^T R_MB^T(i)``. A new heading invalidates the T-pose step: run TPOSE after it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.body.skeleton import IMU_SITES

__all__ = [
    "GRAVITY", "Calibration", "calibrated_orientation", "free_acceleration", "ingest", "ingest_quat",
    "encode_rep145", "mean_rotation", "RotationMean", "solve_heading", "solve_tpose", "yaw_only",
    "CalibrationSolver", "CalibrationResult", "quaternion_problem", "imu_sample_problems",
]

#: Standard gravity magnitude used throughout the project (m/s^2); gravity vector is (0, 0, -GRAVITY) in M.
GRAVITY = 9.81
NUM_SENSORS = len(IMU_SITES)
_SO3_TOL = 1e-6


def _g_vec(gravity: float) -> np.ndarray:
    return np.array([0.0, 0.0, -float(gravity)])


def _check_rotations(name: str, r: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    r = np.array(r, dtype=np.float64)
    if r.shape != shape:
        raise ValueError(f"Calibration.{name} must have shape {shape}, got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"Calibration.{name} is not finite")
    err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max()
    if err > _SO3_TOL or np.any(np.linalg.det(r) < 0.0):
        raise ValueError(f"Calibration.{name} is not a rotation (|R^T R - I| = {err:.2e}, det must be +1)")
    r.setflags(write=False)
    return r


@dataclass(frozen=True, eq=False)
class Calibration:
    """Heading offset ``heading`` = R_MI (3, 3) and per-sensor ``device_to_bone`` = R_SB (6, 3, 3), IMU_SITES order.

    The default is the identity calibration (what synthetic data needs). Persist with :meth:`to_dict` /
    :meth:`from_dict` (quaternions x, y, z, w; plain lists and floats, YAML/JSON safe, exact float round trip).
    """

    heading: np.ndarray = field(default_factory=lambda: np.eye(3))
    device_to_bone: np.ndarray = field(default_factory=lambda: np.tile(np.eye(3), (NUM_SENSORS, 1, 1)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "heading", _check_rotations("heading", self.heading, (3, 3)))
        object.__setattr__(self, "device_to_bone",
                           _check_rotations("device_to_bone", self.device_to_bone, (NUM_SENSORS, 3, 3)))

    def with_heading(self, heading: np.ndarray) -> "Calibration":
        return Calibration(heading, self.device_to_bone)

    def with_device_to_bone(self, device_to_bone: np.ndarray) -> "Calibration":
        return Calibration(self.heading, device_to_bone)

    def to_dict(self) -> dict[str, Any]:
        return {
            "heading_xyzw": [float(v) for v in rot.matrix_to_quat(self.heading)],
            "device_to_bone_xyzw": {
                name: [float(v) for v in q] for name, q in zip(IMU_SITES, rot.matrix_to_quat(self.device_to_bone))
            },
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Calibration":
        """Inverse of :meth:`to_dict`; raises ValueError naming the missing or malformed field."""
        try:
            heading = _quat_field("heading_xyzw", d["heading_xyzw"])
            sb = d["device_to_bone_xyzw"]
            missing = [n for n in IMU_SITES if n not in sb]
            if missing:
                raise ValueError(f"device_to_bone_xyzw lacks sensors {missing}")
            r_sb = np.stack([_quat_field(f"device_to_bone_xyzw.{n}", sb[n]) for n in IMU_SITES])
        except KeyError as exc:
            raise ValueError(f"calibration: missing field {exc}") from None
        except TypeError as exc:
            raise ValueError(f"calibration: malformed ({exc})") from None
        return cls(heading, r_sb)

    def angle_errors(self, other: "Calibration") -> tuple[float, np.ndarray]:
        """(heading angle, per-sensor device-to-bone angles (6,)) between two calibrations, rad."""
        return (float(rot.geodesic_angle(self.heading, other.heading)),
                rot.geodesic_angle(self.device_to_bone, other.device_to_bone))


def _quat_field(name: str, value) -> np.ndarray:
    q = np.asarray(value, dtype=np.float64)
    problem = quaternion_problem(q, tol=1e-6)
    if problem:
        raise ValueError(f"calibration: {name}: {problem}")
    return rot.quat_to_matrix(q)


# --- per-frame math --------------------------------------------------------------------------------

def calibrated_orientation(r_is: np.ndarray, cal: Calibration) -> np.ndarray:
    """Bone orientations ``R_MB = R_MI R_IS R_SB`` (..., 6, 3, 3) from sensor orientations R_IS (..., 6, 3, 3)."""
    return cal.heading @ np.asarray(r_is, dtype=np.float64) @ cal.device_to_bone


def free_acceleration(r_is: np.ndarray, f_s: np.ndarray, cal: Calibration, *, gravity: float = GRAVITY) -> np.ndarray:
    """World free acceleration ``a_M = R_MI R_IS f_S + (0, 0, -g)`` (..., 6, 3) from specific force f_S in S."""
    f_i = np.einsum("...ij,...j->...i", np.asarray(r_is, dtype=np.float64), np.asarray(f_s, dtype=np.float64))
    return f_i @ cal.heading.T + _g_vec(gravity)


def ingest(r_is: np.ndarray, f_s: np.ndarray, cal: Calibration, *, gravity: float = GRAVITY):
    """REP 145 (R_IS (..., 6, 3, 3), specific force f_S (..., 6, 3)) -> (R_MB, a_M) in our world."""
    return calibrated_orientation(r_is, cal), free_acceleration(r_is, f_s, cal, gravity=gravity)


def ingest_quat(q_is_xyzw: np.ndarray, f_s: np.ndarray, cal: Calibration, *, gravity: float = GRAVITY):
    """:func:`ingest` on ROS-order quaternions: returns (q_MB xyzw (..., 6, 4), a_M (..., 6, 3))."""
    r_mb, a_m = ingest(rot.quat_to_matrix(q_is_xyzw), f_s, cal, gravity=gravity)
    return rot.matrix_to_quat(r_mb), a_m


def encode_rep145(r_mb: np.ndarray, a_m: np.ndarray, cal: Calibration, *, gravity: float = GRAVITY):
    """Inverse of :func:`ingest`: (R_IS = R_MI^T R_MB R_SB^T, f_S = R_IS^T R_MI^T (a_M - g_vec)) for bag writers."""
    r_mb = np.asarray(r_mb, dtype=np.float64)
    r_is = cal.heading.T @ r_mb @ np.swapaxes(cal.device_to_bone, -1, -2)
    f_i = (np.asarray(a_m, dtype=np.float64) - _g_vec(gravity)) @ cal.heading   # R_MI^T (a - g), row vectors
    f_s = np.einsum("...ji,...j->...i", r_is, f_i)
    return r_is, f_s


# --- robust rotation averaging and the solvers -------------------------------------------------------

@dataclass(frozen=True, eq=False)
class RotationMean:
    """Result of :func:`mean_rotation`: ``mean`` (..., 3, 3); ``inliers`` (K, ...) bool; ``rms_deg`` and
    ``max_deg`` (...) the spread of the inliers about the mean (degrees)."""

    mean: np.ndarray
    inliers: np.ndarray
    rms_deg: np.ndarray
    max_deg: np.ndarray


def mean_rotation(samples: np.ndarray, *, outlier_deg: float | None = 10.0, iterations: int = 3) -> RotationMean:
    """Robust chordal L2 mean of rotation samples (K, ..., 3, 3) over axis 0.

    The chordal mean is the SO(3) projection (SVD) of the arithmetic mean of the matrices. With ``outlier_deg``
    samples farther than that from the current mean are dropped and the mean recomputed (``iterations`` times);
    if fewer than half the samples would remain for a batch element, all its samples are kept.
    """
    r = np.asarray(samples, dtype=np.float64)
    if r.ndim < 3 or r.shape[-2:] != (3, 3) or r.shape[0] < 1:
        raise ValueError(f"mean_rotation: expected (K, ..., 3, 3) with K >= 1, got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("mean_rotation: non-finite samples")
    k = r.shape[0]
    w = np.ones(r.shape[:-2], dtype=bool)
    mean = rot.project_to_so3(r.mean(axis=0))
    for _ in range(iterations if outlier_deg is not None else 0):
        ang = np.degrees(rot.geodesic_angle(np.broadcast_to(mean, r.shape), r))
        new_w = ang <= outlier_deg
        keep_all = new_w.sum(axis=0) < max(1, k / 2)
        new_w = np.where(keep_all, True, new_w)
        if np.array_equal(new_w, w):
            break
        w = new_w
        mean = rot.project_to_so3((r * w[..., None, None]).sum(axis=0) / w.sum(axis=0)[..., None, None])
    ang = np.degrees(rot.geodesic_angle(np.broadcast_to(mean, r.shape), r))
    ang_in = np.where(w, ang, 0.0)
    rms = np.sqrt((ang_in**2).sum(axis=0) / w.sum(axis=0))
    return RotationMean(mean, w, rms, ang_in.max(axis=0))


def yaw_only(r: np.ndarray) -> np.ndarray:
    """The rotation about z nearest to ``r`` (..., 3, 3): maximises trace(Rz^T R), yaw = atan2(R10 - R01, R00 + R11)."""
    r = np.asarray(r, dtype=np.float64)
    return rot.rot_z(np.arctan2(r[..., 1, 0] - r[..., 0, 1], r[..., 0, 0] + r[..., 1, 1]))


def solve_heading(r_is_ref: np.ndarray, reference_alignment: np.ndarray | None = None, *,
                  heading_only: bool = False, outlier_deg: float | None = 10.0) -> np.ndarray:
    """R_MI (3, 3) from samples (K, 3, 3) of the reference sensor's R_IS while it is held in the known orientation
    ``reference_alignment`` = R_MS (default identity: sensor x forward, z up): ``R_MI = R_MS mean(R_IS)^T``.

    ``heading_only`` projects the result onto a rotation about z (right for REP 145 z-up references: removes the
    tilt of an imperfectly held sensor)."""
    p = np.eye(3) if reference_alignment is None else np.asarray(reference_alignment, dtype=np.float64)
    r_mi = p @ mean_rotation(r_is_ref, outlier_deg=outlier_deg).mean.T
    return yaw_only(r_mi) if heading_only else r_mi


def solve_tpose(r_is: np.ndarray, r_mi: np.ndarray, tpose_bone: np.ndarray | None = None, *,
                outlier_deg: float | None = 10.0) -> np.ndarray:
    """R_SB (6, 3, 3) from samples (K, 6, 3, 3) of R_IS in the T-pose: ``R_SB = (R_MI mean(R_IS))^T R_MB^T``,
    with the T-pose bone orientations ``tpose_bone`` (6, 3, 3) = identity by default."""
    mean = mean_rotation(r_is, outlier_deg=outlier_deg).mean
    r_sb = np.swapaxes(np.asarray(r_mi, dtype=np.float64) @ mean, -1, -2)
    return r_sb if tpose_bone is None else r_sb @ np.asarray(tpose_bone, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Outcome of one calibration step: the new ``calibration``; the ``step``; sample counts; the spread of the
    used sensors' samples about their means (deg); ``warnings`` (e.g. the subject moved)."""

    calibration: Calibration
    step: str
    num_samples: int
    num_rejected: int
    spread_rms_deg: float
    spread_max_deg: float
    warnings: tuple[str, ...] = ()


class CalibrationSolver:
    """Collects R_IS samples (6, 3, 3) for one step ("heading" or "tpose") over ``duration_s`` and solves it.

    Usage (the ingest node): ``s = CalibrationSolver("tpose", 3.0)``; per synchronized frame
    ``done = s.add_sample(stamp_s, r_is)``; when done, ``result = s.finish(current_calibration)``.
    Non-finite samples are rejected (counted). ``reference_sensor`` (index into IMU_SITES) and
    ``reference_alignment`` (R_MS, default identity) are used by the heading step.
    """

    STEPS = ("heading", "tpose")

    def __init__(self, step: str, duration_s: float = 3.0, *, reference_sensor: int = NUM_SENSORS - 1,
                 reference_alignment: np.ndarray | None = None, heading_only: bool = False,
                 outlier_deg: float | None = 10.0, min_samples: int = 10, max_spread_deg: float = 5.0) -> None:
        step = step.lower()
        if step not in self.STEPS:
            raise ValueError(f"step must be one of {self.STEPS}, got {step!r}")
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s}")
        if not 0 <= reference_sensor < NUM_SENSORS:
            raise ValueError(f"reference_sensor must be in [0, {NUM_SENSORS}), got {reference_sensor}")
        if min_samples < 1:
            raise ValueError("min_samples must be >= 1")
        self.step = step
        self.duration_s = float(duration_s)
        self.reference_sensor = int(reference_sensor)
        self.reference_alignment = None if reference_alignment is None else np.asarray(reference_alignment, float)
        self.heading_only = heading_only
        self.outlier_deg = outlier_deg
        self.min_samples = int(min_samples)
        self.max_spread_deg = float(max_spread_deg)
        self._samples: list[np.ndarray] = []
        self._first: float | None = None
        self._last: float | None = None
        self.num_rejected = 0

    @property
    def num_samples(self) -> int:
        return len(self._samples)

    @property
    def elapsed_s(self) -> float:
        return 0.0 if self._first is None else float(self._last - self._first)

    @property
    def done(self) -> bool:
        return self.num_samples >= self.min_samples and self.elapsed_s >= self.duration_s

    def add_sample(self, stamp_s: float, r_is: np.ndarray) -> bool:
        """Add one frame of sensor orientations (6, 3, 3) stamped ``stamp_s`` (s); returns :attr:`done`."""
        r = np.asarray(r_is, dtype=np.float64)
        if r.shape != (NUM_SENSORS, 3, 3):
            raise ValueError(f"add_sample: expected ({NUM_SENSORS}, 3, 3), got {r.shape}")
        if not (np.all(np.isfinite(r)) and math.isfinite(stamp_s)):
            self.num_rejected += 1
            return self.done
        if self._first is None:
            self._first = float(stamp_s)
        self._last = float(stamp_s)
        self._samples.append(r)
        return self.done

    def finish(self, current: Calibration | None = None) -> CalibrationResult:
        """Solve the step; ``current`` supplies the parts this step does not change (default identity)."""
        current = current or Calibration()
        if self.num_samples < self.min_samples:
            raise ValueError(f"{self.step} calibration: {self.num_samples} valid samples, need {self.min_samples}")
        samples = np.stack(self._samples)
        if self.step == "heading":
            m = mean_rotation(samples[:, self.reference_sensor], outlier_deg=self.outlier_deg)
            p = np.eye(3) if self.reference_alignment is None else self.reference_alignment
            r_mi = p @ m.mean.T
            cal = current.with_heading(yaw_only(r_mi) if self.heading_only else r_mi)
        else:
            m = mean_rotation(samples, outlier_deg=self.outlier_deg)
            cal = current.with_device_to_bone(np.swapaxes(current.heading @ m.mean, -1, -2))
        outlier = (~m.inliers).reshape(len(m.inliers), -1).any(axis=1)   # samples with any sensor dropped
        rejected = self.num_rejected + int(outlier.sum())
        rms, mx = float(np.max(m.rms_deg)), float(np.max(m.max_deg))
        warnings = []
        if rms > self.max_spread_deg:
            warnings.append(f"{self.step}: sensors moved during calibration (rms spread {rms:.1f} deg > "
                            f"{self.max_spread_deg:g})")
        return CalibrationResult(cal, self.step, self.num_samples, rejected, rms, mx, tuple(warnings))


# --- validation of incoming samples ------------------------------------------------------------------

def quaternion_problem(q: np.ndarray, *, tol: float = 1e-3) -> str | None:
    """None if ``q`` (4,) is a finite quaternion with ``|norm - 1| <= tol``, else the reason (a short phrase)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,):
        return f"quaternion must have 4 components, got shape {q.shape}"
    if not np.all(np.isfinite(q)):
        return "quaternion is not finite"
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > tol:
        return f"quaternion norm {n:.6g} differs from 1 by more than {tol:g}"
    return None


def imu_sample_problems(q_xyzw: np.ndarray, f_s: np.ndarray, *, quat_tol: float = 1e-3,
                        max_specific_force: float | None = 16 * GRAVITY,
                        names: tuple[str, ...] = IMU_SITES) -> list[str]:
    """Reasons (``"<site>: <problem>"``) why a synchronized sample (q (6, 4), f_S (6, 3) m/s^2) must be dropped;
    empty when it is usable. ``max_specific_force`` (m/s^2, None = no check) catches saturated or garbage data."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    f = np.asarray(f_s, dtype=np.float64)
    if q.shape != (len(names), 4) or f.shape != (len(names), 3):
        return [f"expected orientation ({len(names)}, 4) and acceleration ({len(names)}, 3), got {q.shape}, {f.shape}"]
    out = []
    for i, name in enumerate(names):
        p = quaternion_problem(q[i], tol=quat_tol)
        if p:
            out.append(f"{name}: orientation {p}")
        if not np.all(np.isfinite(f[i])):
            out.append(f"{name}: linear_acceleration is not finite")
        elif max_specific_force is not None and np.linalg.norm(f[i]) > max_specific_force:
            out.append(f"{name}: |linear_acceleration| {np.linalg.norm(f[i]):.1f} m/s^2 exceeds {max_specific_force:g}")
    return out
