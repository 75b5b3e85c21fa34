"""Calibration files: the YAML that ``imu_ingest`` loads at start and writes after each calibration step.

Format ``pip_calibration/1`` (plain YAML, quaternions x, y, z, w; :meth:`ingest.Calibration.to_dict`)::

    format: pip_calibration/1
    heading_calibrated: true        # R_MI came from a HEADING step (or a known calibration)
    tpose_calibrated: true          # R_SB came from a TPOSE step done after that heading
    calibration:
      heading_xyzw: [0.0, 0.0, 0.38, 0.92]
      device_to_bone_xyzw: {left_forearm: [...], right_forearm: [...], ..., pelvis: [...]}
    saved_at: '2025-01-01T12:00:00+00:00'   # informational
    source: imu_ingest calibrate service     # informational

The sidecar of a converted bag (``pip_calibration.yaml`` inside the bag directory, format ``pip_bag/1``, see
``pip_bringup_scripts.bag_io``) is accepted too: its ``calibration`` is the bag's known calibration, both steps
count as done. Writes are atomic (temporary file + rename), so a crash never leaves half a file.
"""
from __future__ import annotations

import datetime as _dt
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import yaml

from pip_kinematics.core import safe_files
from pip_kinematics.core.imu.ingest import Calibration

__all__ = ["CALIBRATION_FORMAT", "CalibrationState", "load_calibration_file", "save_calibration_file"]

CALIBRATION_FORMAT = "pip_calibration/1"
_BAG_SIDECAR_FORMAT = "pip_bag/1"
#: Largest calibration file read (bytes): a real one is ~1 kB; a bigger file is not one (YAML parsing of
#: megabytes is slow and memory-hungry).
MAX_CALIBRATION_BYTES = 1 << 20


@dataclass(frozen=True)
class CalibrationState:
    """A calibration and which of its two parts are real (not the identity default)."""

    calibration: Calibration
    heading_calibrated: bool = False
    tpose_calibrated: bool = False

    @property
    def calibrated(self) -> bool:
        """True when both steps are done: the state in which ImuFrame.calibrated is true."""
        return self.heading_calibrated and self.tpose_calibrated


def load_calibration_file(path: str | Path) -> CalibrationState:
    """Read a ``pip_calibration/1`` file (or a bag's ``pip_bag/1`` sidecar).

    Raises FileNotFoundError if it does not exist, ValueError (naming the file) if it is malformed, not a
    regular file (a FIFO would block the node's start) or larger than :data:`MAX_CALIBRATION_BYTES`.
    """
    path = Path(path)
    text = _read_small_text(path)
    try:
        doc = yaml.safe_load(text)
    except (yaml.YAMLError, RecursionError) as exc:
        raise ValueError(f"{path}: malformed YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(doc, dict) or "calibration" not in doc:
        raise ValueError(f"{path}: not a calibration file (no 'calibration' mapping)")
    fmt = doc.get("format", CALIBRATION_FORMAT)
    if fmt not in (CALIBRATION_FORMAT, _BAG_SIDECAR_FORMAT):
        raise ValueError(f"{path}: unknown format {fmt!r} (expected {CALIBRATION_FORMAT})")
    try:
        cal = Calibration.from_dict(doc["calibration"])
    except (ValueError, TypeError, AttributeError) as exc:
        raise ValueError(f"{path}: {exc}") from None
    if fmt == _BAG_SIDECAR_FORMAT:
        return CalibrationState(cal, True, True)
    flags = []
    for key in ("heading_calibrated", "tpose_calibrated"):
        v = doc.get(key, True)
        if not isinstance(v, bool):
            raise ValueError(f"{path}: {key} must be true or false, got {v!r}")
        flags.append(v)
    return CalibrationState(cal, *flags)


def _read_small_text(path: Path) -> str:
    try:
        data = safe_files.read_regular(path, max_bytes=MAX_CALIBRATION_BYTES, what="calibration file")
    except safe_files.FileRefused as exc:
        raise ValueError(f"{exc}: not a calibration file") from None
    try:
        return data.decode("utf8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def save_calibration_file(path: str | Path, state: CalibrationState, *, source: str = "") -> Path:
    """Write ``state`` to ``path`` atomically (parent folders are created). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": CALIBRATION_FORMAT,
        "heading_calibrated": bool(state.heading_calibrated),
        "tpose_calibrated": bool(state.tpose_calibrated),
        "calibration": state.calibration.to_dict(),
        "saved_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    if source:
        doc["source"] = source
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf8") as fh:
            fh.write("# PIP IMU calibration (pip_kinematics.core.imu.calibration_store); quaternions x, y, z, w\n")
            yaml.safe_dump(doc, fh, sort_keys=False, default_flow_style=None)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
