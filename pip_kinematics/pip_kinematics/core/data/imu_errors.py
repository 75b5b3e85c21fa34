"""A seeded error model of real body-worn IMUs, applied to ideal (synthetic) calibrated IMU readings.

The model, its parameters and their sources: docs/imu_errors.md. In short, with ``R`` (N, 6, 3, 3) the true bone
orientations R_MB and ``a`` (N, 6, 3) the true free accelerations in M (REP 103, gravity (0, 0, -g)), one draw
gives per sensor::

    R'(t) = E(t) R(t) M S(t)                           measured bone orientation
    a'(t) = E(t) (a(t) + g e_z) - g e_z + R'(t) (b + n(t))   measured free acceleration

* ``E(t)`` world-frame error of the sensor's orientation filter: tilt about the world x and y axes (a first-order
  Gauss-Markov process, ``tilt_std_deg``, ``tilt_tau_s``), heading about z (Gauss-Markov ``heading_std_deg``,
  ``heading_tau_s``, plus a linear drift of ``heading_drift_std_deg_per_min`` per sensor) and white jitter
  (``jitter_std_deg`` per axis per sample). The filter's orientation is what turns the measured specific force
  into a world free acceleration, so the same ``E`` rotates it: a tilt error leaks gravity (1 deg -> 0.17 m/s^2).
* ``M`` residual sensor-to-bone mounting error after calibration, constant per sensor and take
  (``mounting_std_deg`` per axis, bone frame).
* ``S(t)`` soft-tissue slip: a bone-frame rotation (Gauss-Markov, ``slip_tau_s``) whose standard deviation is
  ``slip_deg_per_g`` per g of the sensor's free acceleration (no slip at rest, most at impacts), capped at 3 g.
* ``b`` accelerometer bias (constant per sensor and take, ``acc_bias_std`` per axis, sensor frame) and ``n(t)``
  white noise (``acc_noise_std`` per axis per sample), m/s^2.

All angles in the parameters are degrees (rotation vectors drawn per axis), times in seconds. A draw depends only
on the model, the array shapes, ``fps`` and the seed (:func:`apply_imu_errors`).
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pip_kinematics.core.body import rotations as rot

__all__ = ["ImuErrorModel", "NO_ERRORS", "REALISTIC", "error_model", "apply_imu_errors"]

_G = 9.81
_SLIP_CAP_G = 3.0
_MAX_FILE_BYTES = 64 * 1024


@dataclass(frozen=True)
class ImuErrorModel:
    """Parameters of the IMU error model (module docstring); every value finite and >= 0, time constants > 0."""

    tilt_std_deg: float = 0.0
    tilt_tau_s: float = 2.0
    heading_std_deg: float = 0.0
    heading_tau_s: float = 20.0
    heading_drift_std_deg_per_min: float = 0.0
    jitter_std_deg: float = 0.0
    mounting_std_deg: float = 0.0
    slip_deg_per_g: float = 0.0
    slip_tau_s: float = 0.15
    acc_noise_std: float = 0.0
    acc_bias_std: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"ImuErrorModel.{f.name} must be a finite number >= 0, got {v!r}")
            if f.name.endswith("_tau_s") and v <= 0:
                raise ValueError(f"ImuErrorModel.{f.name} must be > 0, got {v!r}")

    @property
    def is_zero(self) -> bool:
        return all(getattr(self, f.name) == 0 for f in dataclasses.fields(self) if not f.name.endswith("_tau_s"))

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "ImuErrorModel":
        if not isinstance(d, dict):
            raise ValueError(f"an IMU error model must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown IMU error model field(s) {unknown}; known: {sorted(names)}")
        return cls(**d)


NO_ERRORS = ImuErrorModel()

#: Errors of a good 9-axis body IMU after calibration (docs/imu_errors.md says where each value comes from).
REALISTIC = ImuErrorModel(
    tilt_std_deg=1.0, tilt_tau_s=2.0, heading_std_deg=2.0, heading_tau_s=20.0, heading_drift_std_deg_per_min=0.5,
    jitter_std_deg=0.2, mounting_std_deg=2.0, slip_deg_per_g=1.5, slip_tau_s=0.15,
    acc_noise_std=0.02, acc_bias_std=0.05,
)


def error_model(spec: str | None) -> ImuErrorModel:
    """``none`` / ``realistic`` or the path of a JSON file with some of the fields (the others 0; taus default)."""
    if spec is None or spec == "none":
        return NO_ERRORS
    if spec == "realistic":
        return REALISTIC
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"IMU error model {spec!r}: not 'none', 'realistic' or a JSON file")
    if path.stat().st_size > _MAX_FILE_BYTES:
        raise ValueError(f"{path}: larger than {_MAX_FILE_BYTES} bytes, not an IMU error model")
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    try:
        return ImuErrorModel.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None


def _gauss_markov(rng: np.random.Generator, shape: tuple[int, ...], std: float, tau: float, dt: float) -> np.ndarray:
    """Stationary first-order Gauss-Markov process along axis 0: std ``std``, correlation time ``tau``."""
    if std == 0.0:
        return np.zeros(shape)
    from scipy.signal import lfilter  # (scipy loads only when errors are drawn)

    phi = math.exp(-dt / tau)
    w = rng.standard_normal(shape)
    w[0] *= 1.0 / math.sqrt(max(1.0 - phi * phi, 1e-300))  # x0 ~ N(0, std): stationary from the first sample
    return lfilter([math.sqrt(1.0 - phi * phi) * std], [1.0, -phi], w, axis=0)


def apply_imu_errors(orientation: np.ndarray, free_acceleration: np.ndarray, model: ImuErrorModel, *,
                     fps: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """One draw of ``model`` on (N, S, 3, 3) bone orientations and (N, S, 3) free accelerations (module docstring).

    ``rng``: a ``numpy.random.Generator`` or a seed. Returns new float64 arrays; the zero model returns copies."""
    ori = np.asarray(orientation, dtype=np.float64)
    acc = np.asarray(free_acceleration, dtype=np.float64)
    if ori.ndim != 4 or ori.shape[-2:] != (3, 3) or acc.shape != ori.shape[:-1]:
        raise ValueError(f"apply_imu_errors: expected (N, S, 3, 3) and (N, S, 3), got {ori.shape} and {acc.shape}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if model.is_zero:
        return ori.copy(), acc.copy()
    rng = np.random.default_rng(rng)
    n, s = acc.shape[:2]
    dt = 1.0 / fps
    d2r = math.pi / 180.0
    # Every draw below is made whether or not its term is on, so that one term's parameters never change
    # another's random numbers (a model and the same model with one term added share the rest of the draw).
    tilt = _gauss_markov(rng, (n, s, 2), model.tilt_std_deg * d2r, model.tilt_tau_s, dt)
    heading = _gauss_markov(rng, (n, s), model.heading_std_deg * d2r, model.heading_tau_s, dt)
    drift = rng.normal(0.0, 1.0, s) * model.heading_drift_std_deg_per_min * d2r / 60.0
    jitter = rng.normal(0.0, 1.0, (n, s, 3)) * model.jitter_std_deg * d2r
    mount = rng.normal(0.0, 1.0, (s, 3)) * model.mounting_std_deg * d2r
    slip_unit = _gauss_markov(rng, (n, s, 3), 1.0, model.slip_tau_s, dt)
    bias = rng.normal(0.0, 1.0, (s, 3)) * model.acc_bias_std
    noise = rng.normal(0.0, 1.0, (n, s, 3)) * model.acc_noise_std

    heading = heading + drift[None, :] * (np.arange(n) * dt)[:, None]
    world_err = np.concatenate([tilt, np.zeros((n, s, 1))], axis=-1)
    e = rot.rot_z(heading) @ rot.so3_exp(world_err) @ rot.so3_exp(jitter)            # (N, S, 3, 3)
    g_units = np.minimum(np.linalg.norm(acc, axis=-1, keepdims=True) / _G, _SLIP_CAP_G)
    b = rot.so3_exp(mount)[None] @ rot.so3_exp(slip_unit * g_units * model.slip_deg_per_g * d2r)
    ori_out = e @ ori @ b
    up = np.array([0.0, 0.0, _G])
    acc_out = np.einsum("nsij,nsj->nsi", e, acc + up) - up + np.einsum("nsij,nsj->nsi", ori_out, bias + noise)
    return ori_out, acc_out
