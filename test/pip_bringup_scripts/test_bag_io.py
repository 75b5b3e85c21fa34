"""bag_io: typestore with pip_msgs, atomic BagWriter (mcap + sqlite3), readers and their errors."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from pip_bringup_scripts import bag_io
from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.imu.ingest import Calibration
from pip_kinematics.core.body.skeleton import IMU_SITES, JOINT_NAMES, Skeleton, forward_kinematics

N = 40


def _arrays(seed=0):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    r_is = Rotation.random(N * 6, random_state=rng).as_matrix().reshape(N, 6, 3, 3)
    f_s = rng.normal(scale=5.0, size=(N, 6, 3))
    local = rot.axis_angle_to_matrix(rng.normal(scale=0.3, size=(N, 24, 3)))
    root = rng.normal(size=(N, 3))
    _, pos = forward_kinematics(local, Skeleton().offsets, root)
    cal = Calibration(rot.rot_z(0.7), Rotation.random(6, random_state=rng).as_matrix())
    return r_is, f_s, local, root, pos, cal


def _write(path, storage="mcap", seed=0, **kw):
    r_is, f_s, local, root, pos, cal = _arrays(seed)
    stamps = bag_io.grid_stamps(N)
    with bag_io.BagWriter(path, storage=storage, **kw) as w:
        w.set_calibration(cal)
        w.set_metadata("take", {"name": "t", "calibration_prefix": None})
        for k in range(N):
            for i, site in enumerate(IMU_SITES):
                w.write(bag_io.imu_topic(site), bag_io.IMU_TYPE, stamps[k],
                        bag_io.imu_message(stamps[k], site, r_is[k, i], f_s[k, i]))
            w.write(bag_io.GROUND_TRUTH_TOPIC, bag_io.BODY_POSE_TYPE, stamps[k],
                    bag_io.body_pose_message(stamps[k], local[k], root[k], pos[k]))
    return r_is, f_s, local, root, pos, cal, stamps


def test_typestore_has_pip_msgs_with_rosidl_hashes():
    ts = bag_io.typestore()
    for name in ("ContactPoint", "ContactForces", "ImuFrame", "BodyPose", "BodyKinematics"):
        assert f"pip_msgs/msg/{name}" in ts.types
    share = list(Path(__file__).resolve().parents[2].glob(".venv/share/pip_msgs/msg/BodyPose.json"))
    if share:   # rosidl's own type description hash (built pip_msgs)
        assert ts.hash_rihs01(bag_io.BODY_POSE_TYPE) in share[0].read_text()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip(tmp_path, storage):
    path = tmp_path / "take"
    r_is, f_s, local, root, pos, cal, stamps = _write(path, storage)
    ext = ".mcap" if storage == "mcap" else ".db3"
    assert (path / f"take{ext}").is_file() and (path / bag_io.SIDECAR_NAME).is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["take"]            # no temporary directory left
    st, r2, f2 = bag_io.read_imu_arrays(path)
    np.testing.assert_array_equal(st, stamps)
    np.testing.assert_allclose(r2, r_is, atol=1e-15)
    np.testing.assert_array_equal(f2, f_s)
    p = bag_io.read_pose_topic(path)
    np.testing.assert_array_equal(p.stamps, stamps)
    np.testing.assert_allclose(p.local_rot, local, atol=1e-15)
    np.testing.assert_array_equal(p.root_translation, root)
    np.testing.assert_array_equal(p.positions, pos)
    assert p.joint_names == JOINT_NAMES
    got = bag_io.read_calibration(path)
    np.testing.assert_allclose(got.heading, cal.heading, atol=1e-15)
    np.testing.assert_allclose(got.device_to_bone, cal.device_to_bone, atol=1e-15)
    assert bag_io.read_take_info(path) == {"name": "t", "calibration_prefix": None}
    custom = bag_io.read_custom_data(path)
    side = yaml.safe_load((path / bag_io.SIDECAR_NAME).read_text())
    assert json.loads(custom["pip.calibration"]) == side["calibration"] == cal.to_dict()
    assert side["format"] == "pip_bag/1"
    topics = bag_io.bag_topics(path)
    assert topics[bag_io.GROUND_TRUTH_TOPIC] == (bag_io.BODY_POSE_TYPE, N)
    assert all(topics[bag_io.imu_topic(s)] == (bag_io.IMU_TYPE, N) for s in IMU_SITES)
    first = next(bag_io.read_bag(path, [bag_io.imu_topic("head")]))
    assert first[0] == "/pip/imu/head" and first[2] == stamps[0] and first[3].header.frame_id == "imu_head"


def test_sidecar_fallback(tmp_path):
    path = tmp_path / "take"
    *_, cal, _ = _write(path)
    meta = yaml.safe_load((path / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["custom_data"] = None
    (path / "metadata.yaml").write_text(yaml.safe_dump(meta))
    np.testing.assert_allclose(bag_io.read_calibration(path).device_to_bone, cal.device_to_bone, atol=1e-15)
    (path / bag_io.SIDECAR_NAME).unlink()
    with pytest.raises(bag_io.BagError, match="no known calibration"):
        bag_io.read_calibration(path)


def test_error_inside_writer_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError, match="boom"):
        with bag_io.BagWriter(tmp_path / "take") as w:
            r_is, f_s, *_ = _arrays()
            w.write("/pip/imu/head", bag_io.IMU_TYPE, 1, bag_io.imu_message(1, "head", r_is[0, 0], f_s[0, 0]))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_existing_bag_and_overwrite(tmp_path):
    path = tmp_path / "take"
    _write(path)
    with pytest.raises(bag_io.BagError, match="exists already"):
        _write(path)
    r_is, *_ = _write(path, seed=1, overwrite=True)
    np.testing.assert_allclose(bag_io.read_imu_arrays(path)[1], r_is, atol=1e-15)
    assert [p.name for p in tmp_path.iterdir()] == ["take"]


def test_malformed_bags(tmp_path):
    with pytest.raises(bag_io.BagError, match="no such bag"):
        bag_io.read_imu_arrays(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(bag_io.BagError, match="no metadata.yaml"):
        list(bag_io.read_bag(tmp_path / "empty"))
    path = tmp_path / "take"
    _write(path)
    data = path / "take.mcap"
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 3])
    with pytest.raises(bag_io.BagError, match=str(path)):
        bag_io.read_imu_arrays(path)
    data.write_bytes(b"garbage" * 100)
    with pytest.raises(bag_io.BagError, match=str(path)):
        bag_io.read_pose_topic(path)
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    with pytest.raises(bag_io.BagError, match=str(path)):
        bag_io.read_calibration(path)


def test_missing_imu_topic_and_wrong_pose_topic(tmp_path):
    path = tmp_path / "take"
    r_is, f_s, *_ = _arrays()
    with bag_io.BagWriter(path) as w:
        for k in range(3):
            w.write("/pip/imu/head", bag_io.IMU_TYPE, k, bag_io.imu_message(k, "head", r_is[k, 0], f_s[k, 0]))
    with pytest.raises(bag_io.BagError, match="no messages on /pip/imu/left_forearm"):
        bag_io.read_imu_arrays(path)
    with pytest.raises(bag_io.BagError, match="/pip/imu/head has type sensor_msgs/msg/Imu"):
        bag_io.read_pose_topic(path, "/pip/imu/head")


def test_body_rates_recover_a_constant_rate():
    w = np.array([0.3, -1.2, 2.0])
    t = np.arange(30) / 60.0
    r = rot.rot_z(0.4) @ rot.so3_exp(t[:, None] * w)      # body-frame rate w: R(t) = R0 exp(t [w]x)
    np.testing.assert_allclose(bag_io.body_rates(r), np.broadcast_to(w, (30, 3)), atol=1e-12)


def test_rclpy_reads_our_bytes(tmp_path):
    """The CDR bytes rosbags writes deserialize with rclpy and the rosidl-built pip_msgs (when installed)."""
    import pip_msgs.msg as msgs
    import rclpy.serialization as serialization
    import sensor_msgs.msg as sensor

    r_is, f_s, local, root, pos, cal = _arrays()
    ts = bag_io.typestore()
    raw = bytes(ts.serialize_cdr(bag_io.body_pose_message(123, local[0], root[0], pos[0]), bag_io.BODY_POSE_TYPE))
    m = serialization.deserialize_message(raw, msgs.BodyPose)
    assert list(m.joint_names) == list(JOINT_NAMES) and m.root_translation.x == root[0, 0]
    assert m.joint_position[5].z == pos[0, 5, 2] and m.header.stamp.nanosec == 123
    raw = bytes(ts.serialize_cdr(bag_io.imu_message(7, "head", r_is[0, 0], f_s[0, 0]), bag_io.IMU_TYPE))
    imu = serialization.deserialize_message(raw, sensor.Imu)
    assert imu.linear_acceleration.y == f_s[0, 0, 1] and imu.header.frame_id == "imu_head"


def test_imu_frame_and_body_kinematics_decoders(tmp_path):
    t = bag_io.typestore().types
    r_is, f_s, local, root, pos, cal = _arrays()
    path = tmp_path / "out"
    names = list(reversed(JOINT_NAMES))          # any order on the wire: decoded into JOINT_NAMES order
    perm = [JOINT_NAMES.index(n) for n in names]
    with bag_io.BagWriter(path) as w:
        for k in range(3):
            hdr = bag_io._header(k, "odom")
            w.write("/pip/imu_frame", "pip_msgs/msg/ImuFrame", k, t["pip_msgs/msg/ImuFrame"](
                header=hdr, sensor_names=list(IMU_SITES), orientation=[bag_io._quat(q) for q in
                                                                        rot.matrix_to_quat(r_is[k])],
                free_acceleration=[bag_io._vec3(v) for v in f_s[k]] if k else [], calibrated=bool(k),
                resampled=False))
            w.write("/pip/body_kinematics", "pip_msgs/msg/BodyKinematics", k, t["pip_msgs/msg/BodyKinematics"](
                header=hdr, joint_names=names, local_rotation=[bag_io._quat(q) for q in
                                                               rot.matrix_to_quat(local[k][perm])],
                joint_velocity=[bag_io._vec3(v) for v in pos[k][perm]],
                joint_position=[bag_io._point(v) for v in (pos[k] - pos[k, 0])[perm]],
                contact_probability=np.array([0.2, 0.9], dtype=np.float32)))
    f = bag_io.read_imu_frame_topic(path)
    np.testing.assert_allclose(f["orientation"], r_is[:3], atol=1e-15)
    assert np.all(np.isnan(f["free_acceleration"][0])) and np.array_equal(f["free_acceleration"][1:], f_s[1:3])
    assert f["calibrated"].tolist() == [False, True, True] and f["sensor_names"] == IMU_SITES
    b = bag_io.read_body_kinematics_topic(path)
    np.testing.assert_allclose(b["local_rot"], local[:3], atol=1e-15)
    np.testing.assert_array_equal(b["joint_velocity"], pos[:3])
    np.testing.assert_allclose(b["contact_probability"], [[0.2, 0.9]] * 3, atol=1e-7)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_or_garbage_storage_gives_bag_error_everywhere(tmp_path, storage):
    """Every reading entry (bag_io and bag_raw) on a cut / garbage storage file: BagError naming the bag, no
    traceback of the storage back end."""
    from pip_bringup_scripts import bag_raw

    path = tmp_path / "take"
    _write(path, storage=storage)
    data = path / ("take.mcap" if storage == "mcap" else "take.db3")
    good = data.read_bytes()
    readers = (bag_io.bag_topics, bag_io.read_imu_arrays, bag_io.read_pose_topic, bag_raw.bag_summary,
               lambda p: list(bag_raw.read_raw(p)))
    for damaged in (good[: len(good) // 2], good[:100], b"\x00" * 4096, good[:64] + b"\xff" * 500):
        data.write_bytes(damaged)
        for read in readers:
            try:
                read(path)
            except bag_io.BagError as exc:
                assert str(path) in str(exc)


def test_storage_file_that_is_a_fifo_is_refused(tmp_path):
    import os

    path = tmp_path / "take"
    _write(path)
    (path / "take.mcap").unlink()
    os.mkfifo(path / "take.mcap")
    with pytest.raises(bag_io.BagError, match="not a regular file"):
        bag_io.read_imu_arrays(path)
