"""pip-process: the cores in-process over converted bags; topics, stamps, metadata, calibration, CLI errors.

The bags are converted by pip-convert's own code (``convert.convert_take``) from a short synthetic walk, so the
test needs no shared data. The kinematics weights are an UNTRAINED fixture (a tiny random stack written with
``networks.save_weights`` into the test's tmp dir, never into the repository): these tests check plumbing, not
accuracy.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "pip_kinematics"))
from synthetic_motion import walking_motion  # noqa: E402

from pip_bringup_scripts import bag_io  # noqa: E402
from pip_bringup_scripts.convert import ConvertOptions, convert_take, random_calibration  # noqa: E402
from pip_bringup_scripts.process import ProcessOptions, main, process_bag, process_bags  # noqa: E402
from pip_kinematics.core.nets.networks import KinematicsStack, StackConfig, save_weights  # noqa: E402

torch.set_num_threads(1)

NODE_TOPICS = {
    "/pip/imu_frame": "pip_msgs/msg/ImuFrame",
    "/pip/body_kinematics": "pip_msgs/msg/BodyKinematics",
    "/pip/kinematics_pose": "pip_msgs/msg/BodyPose",
    "/pip/joint_states": "sensor_msgs/msg/JointState",
    "/pip/odom": "nav_msgs/msg/Odometry",
    "/pip/grf/left": "geometry_msgs/msg/WrenchStamped",
    "/pip/grf/right": "geometry_msgs/msg/WrenchStamped",
    "/pip/contact_forces": "pip_msgs/msg/ContactForces",
    "/pip/body_pose": "pip_msgs/msg/BodyPose",
}
FRAMES = 48


@pytest.fixture(scope="module")
def untrained_weights(tmp_path_factory) -> Path:
    """UNTRAINED test fixture: a tiny random kinematics stack (tmp dir only)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "untrained_tiny_fixture.pt"
    stack = KinematicsStack(StackConfig(hidden=16, contact_hidden=8, init_widths=(8, 16)))
    save_weights(stack, path, {"note": "UNTRAINED random test fixture, not for use"})
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    """A plain bag and a bag with a calibration prefix (0.5 s heading, 0.5 s T-pose, 0.25 s blend)."""
    out = tmp_path_factory.mktemp("bags")
    cal = random_calibration(3)
    plain = convert_take(walking_motion(FRAMES, name="walk_a"), ConvertOptions(out=out, progress=False),
                         source_format="synthetic", calibration=cal)
    prefix = convert_take(walking_motion(FRAMES, name="walk_p", seed=1),
                          ConvertOptions(out=out, progress=False, calibration_prefix_s=0.5, heading_s=0.5,
                                         blend_s=0.25), source_format="synthetic", calibration=cal)
    return {"plain": plain, "prefix": prefix, "calibration": cal}


def _stamps(bag: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """(header stamps, bag log times) of every message on ``topic``, ns."""
    head, log = [], []
    for _, _, log_ns, msg in bag_io.read_bag(bag, [topic]):
        head.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        log.append(log_ns)
    return np.array(head, dtype=np.int64), np.array(log, dtype=np.int64)


def test_all_topics_with_input_stamps(bags, untrained_weights, tmp_path):
    summary = process_bag(bags["plain"], tmp_path, ProcessOptions(weights=str(untrained_weights)))
    out = Path(summary["out"])
    assert out == tmp_path / "walk_a" and summary["frames"] == FRAMES and summary["calibration"] == "known"
    topics = bag_io.bag_topics(out)
    for topic, msgtype in NODE_TOPICS.items():
        assert topics[topic] == (msgtype, FRAMES), topic
    in_stamps, _, _ = bag_io.read_imu_arrays(bags["plain"])
    for topic in NODE_TOPICS:
        head, log = _stamps(out, topic)
        np.testing.assert_array_equal(head, in_stamps, err_msg=topic)
        np.testing.assert_array_equal(log, in_stamps, err_msg=topic)
    # ground truth copied unchanged, metadata copied
    gt_in, gt_out = bag_io.read_pose_topic(bags["plain"]), bag_io.read_pose_topic(out)
    np.testing.assert_array_equal(gt_in.stamps, gt_out.stamps)
    np.testing.assert_array_equal(gt_in.root_translation, gt_out.root_translation)
    assert bag_io.read_take_info(out)["name"] == "walk_a"
    heading, sb = bag_io.read_calibration(out).angle_errors(bags["calibration"])
    assert heading < 1e-9 and sb.max() < 1e-9


def test_message_contents(bags, untrained_weights, tmp_path):
    out = Path(process_bag(bags["plain"], tmp_path, ProcessOptions(weights=str(untrained_weights)))["out"])
    first = {}
    for topic, _, _, msg in bag_io.read_bag(out, list(NODE_TOPICS)):
        first.setdefault(topic, msg)
    kin = first["/pip/body_kinematics"]
    assert len(kin.local_rotation) == 24 and len(kin.joint_velocity) == 24 and len(kin.contact_probability) == 2
    assert kin.joint_position[0].x == kin.joint_position[0].y == kin.joint_position[0].z == 0.0
    js = first["/pip/joint_states"]
    assert len(js.name) == len(js.position) == len(js.velocity) == len(js.effort) == 69
    assert first["/pip/odom"].header.frame_id == "odom" and first["/pip/odom"].child_frame_id == "pelvis"
    assert first["/pip/grf/left"].header.frame_id == "l_sole" and first["/pip/grf/right"].header.frame_id == "r_sole"
    cf = first["/pip/contact_forces"]
    feet = [c.name for c in cf.contacts if any(w in c.name for w in ("heel", "toe", "sole"))]
    assert len(feet) == 8 and all(n.startswith(("left_", "right_")) for n in feet)
    # kinematics_pose starts where the node starts it: (0, 0, T-pose pelvis height) (the live protocol)
    from pip_kinematics.core.body.skeleton import Skeleton

    rt = first["/pip/kinematics_pose"].root_translation
    np.testing.assert_allclose([rt.x, rt.y, rt.z], [0.0, 0.0, Skeleton(1.75).pelvis_height], atol=1e-12)


def test_ground_truth_init_seeds_from_the_first_ground_truth_frame(bags, untrained_weights, tmp_path):
    """``--init ground-truth`` (the paper's offline protocol): the learned initialisation and the translation
    start from the first ground-truth frame; the default (the live T-pose seed) gives another first frame."""
    a = process_bag(bags["plain"], tmp_path / "a", ProcessOptions(weights=str(untrained_weights),
                                                                  stages=("ingest", "kinematics")))
    b = process_bag(bags["plain"], tmp_path / "b", ProcessOptions(weights=str(untrained_weights),
                                                                  stages=("ingest", "kinematics"),
                                                                  init="ground-truth"))

    def first(path, topic):
        return next(m for _, _, _, m in bag_io.read_bag(path, [topic]))

    def first_vel(path):
        return np.array([[v.x, v.y, v.z] for v in first(path, "/pip/body_kinematics").joint_velocity])

    assert not np.allclose(first_vel(a["out"]), first_vel(b["out"]))
    gt = bag_io.read_pose_topic(bags["plain"])
    rt = first(b["out"], "/pip/kinematics_pose").root_translation
    np.testing.assert_allclose([rt.x, rt.y, rt.z], gt.root_translation[0], atol=1e-12)
    topics = bag_io.bag_topics(a["out"])
    assert "/pip/body_kinematics" in topics and "/pip/joint_states" not in topics


def test_joint_model_option_runs_the_physics_on_the_euler_coordinates(bags, untrained_weights, tmp_path):
    from pip_bringup_scripts.process import physics_config

    assert physics_config(ProcessOptions(joint_model="pip_euler"), 1.75).humanoid.joint_model == "pip_euler"
    assert physics_config(ProcessOptions(), 1.75).humanoid.joint_model == "spherical"
    with pytest.raises(ValueError):
        ProcessOptions(joint_model="euler")
    s = process_bag(bags["plain"], tmp_path, ProcessOptions(weights=str(untrained_weights), joint_model="pip_euler"))
    assert s["joint_model"] == "pip_euler"
    js = [m for _, _, _, m in bag_io.read_bag(s["out"], ["/pip/joint_states"])]
    assert len(js) > 0 and all(len(m.position) == 69 and np.isfinite(m.position).all() for m in js)


def test_node_parameters_from_the_command_line(bags, untrained_weights, tmp_path, capsys):
    from pip_bringup_scripts.process import kinematics_values, parse_param, physics_config

    assert parse_param("physics:contact.start_hold_frames:=0") == ("physics", "contact.start_hold_frames", 0)
    assert parse_param("physics:weights.rotation:=2.5")[2] == 2.5
    assert parse_param("kinematics:foot_fusion:=false")[2] is False
    opts = ProcessOptions(params=(("physics", "contact.start_hold_frames", 0), ("physics", "weights.rotation", 2.5),
                                  ("kinematics", "foot_fusion", False)))
    cfg = physics_config(opts, 1.75)
    assert cfg.contact.start_hold_frames == 0 and cfg.weights.rotation == 2.5
    assert physics_config(ProcessOptions(), 1.75).contact.start_hold_frames == 12
    assert kinematics_values(opts, 1.75)["foot_fusion"] is False
    with pytest.raises(ValueError, match="no parameter"):
        physics_config(ProcessOptions(params=(("physics", "contact.nope", 1),)), 1.75)
    with pytest.raises(ValueError, match="NODE must be"):
        ProcessOptions(params=(("imu", "x", 1),))
    for bad in ("physics", "physics:x", ":x:=1", "physics:x:={a: 1}"):
        with pytest.raises(ValueError, match="--param"):
            parse_param(bad)
    base = [str(bags["plain"]), "--weights", str(untrained_weights), "--quiet"]
    assert main(base + ["--out", str(tmp_path / "a"), "-p", "physics:contact.start_hold_frames:=0"]) == 0
    s = bag_io.read_custom_data(tmp_path / "a" / "walk_a")["pip.process"]
    assert '"params": {"physics": {"contact.start_hold_frames": 0}}' in s
    assert main(base + ["--out", str(tmp_path / "b"), "-p", "physics:contact.start_hold_frames:=-1"]) == 2
    assert "start_hold_frames" in capsys.readouterr().err


def test_calibration_from_the_prefix(bags, untrained_weights, tmp_path):
    s = process_bag(bags["prefix"], tmp_path, ProcessOptions(weights=str(untrained_weights), stages=("ingest",)))
    assert s["calibration"] == "prefix"
    heading, sb = bag_io.read_calibration(s["out"]).angle_errors(bags["calibration"])
    assert heading < 1e-6 and sb.max() < 1e-6
    assert set(bag_io.bag_topics(s["out"])) == {"/pip/imu_frame", "/pip/ground_truth"}


def test_two_bags_over_two_jobs(bags, untrained_weights, tmp_path):
    results = process_bags([bags["plain"], bags["prefix"]], tmp_path, ProcessOptions(weights=str(untrained_weights)),
                           jobs=2, show_progress=False)
    assert [Path(r["out"]).name for r in results] == ["walk_a", "walk_p"], results
    for r in results:
        frames = bag_io.read_imu_frame_topic(r["out"])
        # no pose before calibration (the kinematics stage's default): one per calibrated frame, from the first one
        poses = bag_io.read_pose_topic(r["out"], "/pip/body_pose")
        assert len(poses.stamps) == frames["calibrated"].sum() == r["frames"] - (~frames["calibrated"]).sum()
        assert poses.stamps[0] == frames["stamps"][frames["calibrated"]][0]
    assert not bag_io.read_imu_frame_topic(results[1]["out"])["calibrated"].all()   # the prefix bag starts raw


def test_cli_errors(bags, untrained_weights, tmp_path, capsys):
    assert main([str(bags["plain"]), "--out", str(tmp_path), "--weights", str(tmp_path / "nope.pt")]) == 2
    assert "weights file not found" in capsys.readouterr().err
    assert main([str(bags["plain"]), "--out", str(tmp_path), "--stages", "kinematics,physics"]) == 2
    assert "prefix of ingest,kinematics,physics" in capsys.readouterr().err
    assert main([str(tmp_path / "missing"), "--out", str(tmp_path), "--weights", str(untrained_weights)]) == 2
    assert "no such bag" in capsys.readouterr().err
    args = [str(bags["plain"]), "--out", str(tmp_path), "--weights", str(untrained_weights), "--quiet",
            "--stages", "ingest"]
    assert main(args) == 0
    assert main(args) == 2 and "exists already" in capsys.readouterr().err   # no silent overwrite
    assert main(args + ["--overwrite"]) == 0


def test_figures_and_demo_summary_from_a_processed_bag(bags, untrained_weights, tmp_path):
    """The demo's back half (plots + one-screen summary) on a pip-process output."""
    from pip_bringup_scripts.demo import format_summary
    from pip_bringup_scripts.evaluate import evaluate_bags
    from pip_bringup_scripts.plots import make_figures

    r = process_bag(bags["prefix"], tmp_path / "run", ProcessOptions(weights=str(untrained_weights)))
    files = make_figures(bags["prefix"], r["out"], tmp_path / "fig", log=lambda m: None)
    assert set(files) == {"joint_angles", "contacts", "grf", "root_path", "translation_drift", "animation"}
    assert all(Path(p).stat().st_size > 1000 for p in files.values())
    from PIL import Image

    with Image.open(files["animation"]) as gif:
        assert gif.n_frames >= 5        # 48 motion frames at 10 fps
    run = {"output": r["out"], "process": r, "evaluation": evaluate_bags(bags["prefix"], r["out"],
                                                                         want_latency=False)}
    text = format_summary(run, bags["prefix"], files, "offline", untrained_weights, 1.0)
    assert "SIP error" in text and "kinematics only" in text and "physics" in text and "animation.gif" in text
    assert "translation drift (end/path, %)" in text and "GRF peak (m g)" in text
    assert len(text.splitlines()) <= 40
