"""pip-plot: the figures and the animation of any run bag, with or without a reference; pip-process --plots,
pip-pipeline --plots; the animation's camera, floor and force arrows.

The run bags come from pip-process on a short synthetic walk converted by pip-convert's own code, with UNTRAINED
kinematics weights (a tiny random stack written into the test's tmp dir): these tests check the plumbing and the
drawing, not accuracy.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "pip_kinematics"))
from synthetic_motion import walking_motion  # noqa: E402

from pip_bringup_scripts import animation, bag_io, bag_raw, plots  # noqa: E402
from pip_bringup_scripts.convert import ConvertOptions, convert_take, random_calibration  # noqa: E402
from pip_bringup_scripts.process import ProcessOptions, process_bag  # noqa: E402
from pip_bringup_scripts.process import main as process_main  # noqa: E402

torch.set_num_threads(1)

FRAMES = 48                  # 0.8 s at 60 Hz: 8 GIF frames at 10 fps
GIF_FRAMES = 8
PANEL_PX = (int(animation.PANEL_SIZE_IN[0] * animation.DPI), int(animation.PANEL_SIZE_IN[1] * animation.DPI))
FIGURES = {"joint_angles", "contacts", "grf", "root_path", "translation_drift", "animation"}
ORANGE = np.array([255, 127, 14])       # tab:orange, the physics panel's colour



@pytest.fixture(scope="module")
def runs(tmp_path_factory, untrained_weights) -> dict[str, Path]:
    """The input bag, its pip-process runs (all stages; kinematics only; ingest only) and the full run with its
    /pip/ground_truth copy removed (as a live recording has none)."""
    out = tmp_path_factory.mktemp("plots_bags")
    bag = convert_take(walking_motion(FRAMES, name="walk_plot"), ConvertOptions(out=out / "in", progress=False),
                       source_format="synthetic", calibration=random_calibration(5))
    w = str(untrained_weights)
    full = Path(process_bag(bag, out / "full", ProcessOptions(weights=w))["out"])
    kin = Path(process_bag(bag, out / "kin", ProcessOptions(weights=w, stages=("ingest", "kinematics")))["out"])
    ingest = Path(process_bag(bag, out / "ingest", ProcessOptions(stages=("ingest",)))["out"])
    bare = out / "bare" / full.name
    with bag_raw.RawBagWriter(bare) as writer:
        writer.set_metadata("process", plots._run_meta(full, "process"))      # no pip.take, as a recording
        for topic, msgtype, log_ns, raw in bag_raw.read_raw(full):
            if topic != bag_io.GROUND_TRUTH_TOPIC:
                writer.write_raw(topic, msgtype, log_ns, raw)
    return {"input": bag, "full": full, "kin": kin, "ingest": ingest, "bare": bare}


def _shifted_truth(bag: Path, out: Path, shift_ns: int) -> Path:
    """A bag with ``bag``'s ground truth stamped ``shift_ns`` ns later (a reference of another clock)."""
    gt = bag_io.read_pose_topic(bag)
    with bag_io.BagWriter(out) as writer:
        for s, r, root, pos in zip(*gt):
            writer.write(bag_io.GROUND_TRUTH_TOPIC, bag_io.BODY_POSE_TYPE, int(s) + shift_ns,
                         bag_io.body_pose_message(int(s) + shift_ns, r, root, pos))
    return out


def _gif(path: Path) -> tuple[int, tuple[int, int], list[np.ndarray]]:
    """(frame count, size (w, h) px, the frames as RGB arrays) of a GIF."""
    frames = []
    with Image.open(path) as im:
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")))
        return im.n_frames, im.size, frames


def _orange_pixels(rgb: np.ndarray) -> int:
    """Pixels within the physics panel's orange family (tab:orange mixed with black or white by up to 35 %),
    below the clock and the panel titles (rows 70 to -40: the scene)."""
    r, g, b = (rgb[70:-40, ..., i].astype(int) for i in range(3))
    return int(np.sum((r > 150) & (r - b > 90) & (g > 0.35 * r) & (g < 0.85 * r)))


def test_no_reference_writes_every_estimate_figure_and_one_panel_gif(runs, tmp_path, capsys):
    """A run without any ground truth (not even the copy pip-process keeps): every figure that needs no truth,
    and a one-panel GIF of the physics body with the expected frames."""
    assert bag_io.GROUND_TRUTH_TOPIC not in bag_io.bag_topics(runs["bare"])
    assert plots.main([str(runs["bare"]), "--out", str(tmp_path), "--mass-kg", "90"]) == 0
    out = capsys.readouterr().out
    names = {p.stem for p in tmp_path.iterdir()}
    assert names == FIGURES - {"translation_drift"}
    assert "translation_drift: needs a reference" in out
    assert "body mass 70 kg from the run's metadata" in out        # pip.process mass_kg wins over --mass-kg
    n, size, frames = _gif(tmp_path / "animation.gif")
    assert n == GIF_FRAMES and size == PANEL_PX
    assert all(_orange_pixels(f) > 200 for f in frames)          # the physics body is drawn on every frame
    assert not np.array_equal(frames[0], frames[-1])             # and it moves
    with Image.open(tmp_path / "animation.gif") as im:
        assert im.info["duration"] == 100 and im.info.get("loop") == 0
    assert (tmp_path / "animation.gif").stat().st_size < 1_000_000


def test_with_reference_draws_truth_and_estimate_side_by_side(runs, tmp_path):
    assert plots.main([str(runs["bare"]), "--reference", str(runs["input"]), "--out", str(tmp_path)]) == 0
    assert {p.stem for p in tmp_path.iterdir()} == FIGURES
    n, size, frames = _gif(tmp_path / "animation.gif")
    assert n == GIF_FRAMES and size == (2 * PANEL_PX[0], PANEL_PX[1])
    half = size[0] // 2
    for f in frames:            # truth (grey) on the left, the physics body (orange) on the right
        assert _orange_pixels(f[:, :half]) == 0 and _orange_pixels(f[:, half:]) > 200
        assert np.sum(np.all(f[70:-40, :half] < 90, axis=-1)) > 100   # the truth's dark left limbs
        for panel in (f[:, :half], f[:, half:]):                     # the shaded floor disc in both panels
            assert np.mean(np.all(np.abs(panel.astype(int) - 230) <= 3, axis=-1)) > 0.2
    run = plots.load_run(runs["input"], runs["bare"])
    assert run.has_truth and set(run.poses) == {"kinematics", "physics"} and run.mass_kg == pytest.approx(70.0)


def test_kinematics_only_run_has_no_physics_figures(runs, tmp_path):
    files = plots.make_figures(None, runs["kin"], tmp_path, log=lambda m: None)
    assert set(files) == {"joint_angles", "contacts", "root_path", "animation"}
    n, size, _ = _gif(Path(files["animation"]))
    assert n == GIF_FRAMES and size == PANEL_PX
    bodies = plots.animation_bodies(plots.load_run(None, runs["kin"]))
    assert [b.title for b in bodies] == [plots.LABELS["kinematics"]] and bodies[0].force is None


@pytest.mark.parametrize("case", ["missing", "file", "no_pose", "reference_without_truth", "unmatched_reference"])
def test_errors_are_one_line_and_exit_2(runs, tmp_path, capsys, case):
    other = _shifted_truth(runs["input"], tmp_path / "other", 10**12) if case == "unmatched_reference" else None
    (tmp_path / "a_file").write_text("x")
    argv, expected = {
        "missing": ([str(tmp_path / "nope")], "no such bag"),
        "file": ([str(tmp_path / "a_file")], "not a rosbag2 directory"),
        "no_pose": ([str(runs["ingest"])], "no pose topic"),
        "reference_without_truth": ([str(runs["full"]), "--reference", str(runs["kin"].parent / "nope")],
                                    "no such bag"),
        "unmatched_reference": ([str(runs["full"]), "--reference", str(other)], "no pose frame has a header stamp"),
    }[case]
    assert plots.main(argv + ["--out", str(tmp_path / "fig"), "--no-gif"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pip-plot: error: ") and expected in err and len(err.splitlines()) == 1
    assert not (tmp_path / "fig").exists()


def test_reference_must_have_ground_truth(runs, tmp_path, capsys):
    assert plots.main([str(runs["full"]), "--reference", str(runs["bare"]), "--out", str(tmp_path)]) == 2
    assert "no /pip/ground_truth" in capsys.readouterr().err


def test_pip_process_plots_against_the_input_truth(runs, untrained_weights, tmp_path, capsys):
    args = [str(runs["input"]), "--out", str(tmp_path / "run"), "--weights", str(untrained_weights), "--quiet"]
    assert process_main(args + ["--plots"]) == 0
    folder = tmp_path / "run" / "plots" / runs["input"].name
    assert {p.stem for p in folder.iterdir()} == FIGURES                 # with truth: the drift figure too
    assert _gif(folder / "animation.gif")[1] == (2 * PANEL_PX[0], PANEL_PX[1])
    assert process_main(args + ["--overwrite", "--plots-dir", str(tmp_path / "elsewhere")]) == 0
    assert (tmp_path / "elsewhere" / runs["input"].name / "animation.gif").is_file()
    with pytest.raises(SystemExit) as exc:
        process_main(args + ["--plots", "--stages", "ingest"])
    assert exc.value.code == 2 and "--plots needs a pose" in capsys.readouterr().err


def test_pip_pipeline_plots_option(runs, tmp_path, capsys):
    """pip-pipeline --plots: parsing, and its plot step on a run bag (the live run itself is tested in
    test/integration)."""
    from pip_bringup_scripts import pipeline

    args = pipeline.parse_args(["--bag", str(runs["input"]), "--out", str(tmp_path / "o"), "--plots"])
    assert args.plots and args.plots_dir is None
    assert pipeline.parse_args(["--bag", "b", "--out", "o", "--plots-dir", "d"]).plots
    with pytest.raises(SystemExit) as exc:
        pipeline.parse_args(["--bag", "b", "--out", "o", "--plots", "--stages", "imu_ingest"])
    assert exc.value.code == 2 and "--plots needs a pose" in capsys.readouterr().err
    ns = argparse.Namespace(bag=runs["input"], out=runs["bare"], plots_dir=tmp_path / "p")
    assert pipeline.write_plots(ns)
    assert {p.stem for p in (tmp_path / "p").iterdir()} == FIGURES
    ns = argparse.Namespace(bag=runs["input"], out=runs["ingest"], plots_dir=tmp_path / "q")
    assert not pipeline.write_plots(ns) and "no pose topic" in capsys.readouterr().err


# ------------------------------------------------------------------------------------- the animation's parts


def test_camera_looks_at_its_target_and_follows_a_long_walk():
    cam = animation.Camera(azimuth=np.radians(-60.0))
    target = np.array([12.0, -3.0, animation.TARGET_HEIGHT_M])
    centre, axes = cam.pose(target)
    assert np.linalg.norm(centre - target) == pytest.approx(animation.DISTANCE_M)
    assert np.allclose(axes @ axes.T, np.eye(3), atol=1e-12) and axes[0, 2] == pytest.approx(0.0)   # level
    uv, depth = cam.project(target, centre, axes)
    assert np.allclose(uv, 0.0, atol=1e-12) and depth == pytest.approx(animation.DISTANCE_M)
    behind = cam.project(centre + 2.0 * (centre - target), centre, axes)[0]
    assert np.all(np.isnan(behind))
    # a 20 m walk at 1.5 m/s: the followed camera keeps the pelvis near the image centre on every frame
    t = np.arange(800) / 60.0
    root = np.stack([1.5 * t, 0.1 * np.sin(t), np.full_like(t, 0.9)], axis=1)
    frames = animation.animated_frames(t, 0.0, 10.0, 100.0)
    assert len(frames) == 134 and frames[1] - frames[0] == 6
    targets = animation.follow_targets(root, frames, 30)
    half_h = animation.HALF_HEIGHT_M / cam.distance
    for k, tg in zip(frames, targets):
        c, a = cam.pose(tg)
        assert np.all(np.abs(cam.project(root[k], c, a)[0]) < 0.5 * half_h)
    assert np.degrees(animation.travel_azimuth(root, frames)) == pytest.approx(
        animation.AZIMUTH_FROM_TRAVEL_DEG, abs=1.0)


def test_floor_grid_is_fixed_in_the_world_and_fades():
    seg_a, alpha_a = animation.floor_segments(np.array([0.0, 0.0, 0.8]))
    seg_b, _ = animation.floor_segments(np.array([0.26, 0.0, 0.8]))
    assert np.all(seg_a[..., 2] == 0.0) and np.allclose(np.linalg.norm(seg_a[:, 1] - seg_a[:, 0], axis=1), 0.5)
    on_grid = lambda s: np.allclose(np.minimum(s[..., :2] % 0.5, 0.5 - s[..., :2] % 0.5).min(-1), 0.0)  # noqa
    assert on_grid(seg_a) and on_grid(seg_b)
    assert 0.0 < alpha_a.min() < alpha_a.max() <= 0.55
    mid = np.linalg.norm(seg_a.mean(axis=1)[:, :2], axis=1)
    assert mid.max() < animation.FLOOR_RADIUS_M and alpha_a[np.argmin(mid)] > alpha_a[np.argmax(mid)]


def _point(name, x, y, fz, fx=0.0, in_contact=True):
    v = lambda a, b, c: SimpleNamespace(x=a, y=b, z=c)  # noqa: E731
    return SimpleNamespace(name=name, position=v(x, y, 0.01), force=v(fx, 0.0, fz), in_contact=in_contact)


def test_foot_forces_and_centre_of_pressure():
    msg = SimpleNamespace(contacts=[_point("left_heel_left_edge", 0.0, 0.1, 300.0, fx=20.0),
                                    _point("left_toe_left_edge", 0.2, 0.1, 100.0),
                                    _point("right_heel_left_edge", 1.0, -0.1, 0.0, in_contact=False),
                                    _point("left_knee", 5.0, 5.0, 50.0)])     # not a sole point: ignored
    force, cop, touching = plots._foot_forces(msg)
    assert np.allclose(force, [[20.0, 0.0, 400.0], [0.0, 0.0, 0.0]])
    assert np.allclose(cop[0], [0.05, 0.1, 0.0]) and np.all(np.isnan(cop[1]))
    assert touching.tolist() == [True, False]
