"""pip_kinematics.core.imu.calibration_store: the calibration YAML that imu_ingest loads and writes."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.imu.calibration_store import CalibrationState, load_calibration_file, save_calibration_file
from pip_kinematics.core.imu.ingest import Calibration


def _calibration(seed: int = 0) -> Calibration:
    rng = np.random.default_rng(seed)
    return Calibration(rot.rot_z(rng.uniform(-np.pi, np.pi)), Rotation.random(6, random_state=rng).as_matrix())


def test_round_trip_keeps_flags_and_rotations(tmp_path):
    state = CalibrationState(_calibration(), heading_calibrated=True, tpose_calibrated=False)
    path = save_calibration_file(tmp_path / "sub" / "cal.yaml", state, source="test")
    back = load_calibration_file(path)
    assert back.heading_calibrated and not back.tpose_calibrated and not back.calibrated
    h, sb = back.calibration.angle_errors(state.calibration)
    assert h < 1e-12 and sb.max() < 1e-12
    doc = yaml.safe_load(path.read_text())
    assert doc["format"] == "pip_calibration/1" and doc["source"] == "test"
    assert not list(tmp_path.glob("sub/.*.tmp")), "no temporary file left behind"


def test_bag_sidecar_is_accepted_as_fully_calibrated(tmp_path):
    cal = _calibration(1)
    path = tmp_path / "pip_calibration.yaml"
    path.write_text(yaml.safe_dump({"format": "pip_bag/1", "calibration": cal.to_dict(), "take": {"name": "x"}}))
    state = load_calibration_file(path)
    assert state.calibrated
    assert state.calibration.angle_errors(cal)[1].max() < 1e-12


@pytest.mark.parametrize("text, match", [
    ("just a string", "not a calibration file"),
    ("format: other/2\ncalibration: {}\n", "unknown format"),
    ("calibration: {heading_xyzw: [0, 0, 0, 1]}\n", "device_to_bone"),
    ("calibration: {heading_xyzw: [0, 0, 0, 2], device_to_bone_xyzw: {}}\n", "heading_xyzw"),
    ("a: [unclosed\n", "malformed YAML"),
])
def test_malformed_files_raise_value_error_naming_the_file(tmp_path, text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        load_calibration_file(path)
    assert str(path) in str(info.value)


def test_bad_flag_and_missing_file(tmp_path):
    path = tmp_path / "flag.yaml"
    doc = {"calibration": _calibration().to_dict(), "tpose_calibrated": "yes"}
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError, match="tpose_calibrated"):
        load_calibration_file(path)
    with pytest.raises(FileNotFoundError):
        load_calibration_file(tmp_path / "none.yaml")


def test_hostile_files_are_refused_with_value_error(tmp_path):
    """A FIFO (would block the node's start), /dev/zero, a huge file, non-UTF-8 bytes, deep nesting."""
    import os

    cases = {}
    os.mkfifo(tmp_path / "fifo.yaml")
    cases["fifo.yaml"] = "not a regular file"
    (tmp_path / "zero.yaml").symlink_to("/dev/zero")
    cases["zero.yaml"] = "not a regular file"
    (tmp_path / "big.yaml").write_text("# " + "x" * (2 << 20) + "\n")
    cases["big.yaml"] = "larger than"
    (tmp_path / "latin.yaml").write_bytes(b"format: \xe9\n")
    cases["latin.yaml"] = "not UTF-8"
    (tmp_path / "deep.yaml").write_text("[" * 5_000)
    cases["deep.yaml"] = "malformed YAML"
    for name, words in cases.items():
        with pytest.raises(ValueError, match=words) as info:
            load_calibration_file(tmp_path / name)
        assert str(info.value).startswith(str(tmp_path / name)) and "\n" not in str(info.value)
