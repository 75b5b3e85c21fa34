"""``pip-demo`` (``make demo``): the whole suite on the shipped sample bag, then figures and a one-screen summary.

    pip-demo [--bag BAG] [--weights W] [--output-dir demo_output] [--rate R] [--offline] [--no-gif] [--mass-kg KG]

1. **Run** -- by default the LIVE pipeline: ``pip-pipeline`` (:mod:`pip_bringup_scripts.pipeline`) starts
   ``imu_ingest``, ``kinematics`` and ``physics`` as separate ROS 2 processes (one private domain, LOCALHOST
   discovery), replays the bag's six IMU streams in real time (``--rate``), records every output topic, maps the
   stamps back to bag time and evaluates against the ground truth; its progress lines show as it goes. With
   ``--offline`` the same cores run in-process instead (``pip-process``: no DDS, as fast as possible).
2. **Figures** (:mod:`pip_bringup_scripts.plots`) into ``--output-dir``: ``joint_angles.png`` (hip and knee
   flexion, estimate vs. truth), ``contacts.png`` (contact probabilities), ``grf.png`` (vertical ground reaction
   force vs. body weight), ``root_path.png`` (top view), ``translation_drift.png`` (error against distance) and
   ``animation.gif`` (truth and estimate side by side on a floor, root trail, feet in contact, ground reaction
   force arrows, a camera following the root; 10 fps; ``pip-plot`` draws the same for any run).
3. **Summary** on one screen (also ``summary.txt``): frames, dropped frames, end-to-end latency, the metrics of
   ``/pip/kinematics_pose`` (networks only) and ``/pip/body_pose`` (physics) against the truth, the files.

Defaults resolve relative to the installed package, so the demo runs from a fresh clone after ``make setup``:
the bag is ``pip_bringup_scripts/data/16_17`` (CMU 16_17, walk with a 90-degree left turn, after a 6 s
calibration prefix; see ``pip_bringup_scripts/data/README.md``) and the weights are the shipped ones
(``pip_kinematics/weights/``). Exit status 0 on success, 1 when the run failed, 2 on missing inputs.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from .processes import exits_130_on_sigint

PROG = "pip-demo"
PACKAGE_DIR = Path(__file__).resolve().parents[1]          # .../pip_bringup_scripts (the ament package)
SAMPLE_NAME = "16_17"


def sample_bag() -> Path:
    """The shipped sample bag: ``pip_bringup_scripts/data/16_17`` of the source tree (editable install, fresh
    clone), else ``share/pip_bringup_scripts/data/16_17`` of an ament install."""
    here = PACKAGE_DIR / "data" / SAMPLE_NAME
    if (here / "metadata.yaml").is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("pip_bringup_scripts")) / "data" / SAMPLE_NAME
        if (share / "metadata.yaml").is_file():
            return share
    except Exception:  # noqa: BLE001 - not in an ament prefix
        pass
    return here


SAMPLE_BAG = sample_bag()
SUMMARY_METRICS = (  # (key in evaluate's per-topic result, label, format)
    ("sip_error_deg", "SIP error (deg)", "{:.1f}"),
    ("angular_error_deg", "angular error (deg)", "{:.1f}"),
    ("positional_error_cm", "positional error (cm)", "{:.1f}"),
    ("absolute_jitter_km_s3", "absolute jitter (km/s^3)", "{:.2f}"),
    ("foot_skating_mm_per_frame", "foot skating (mm/frame)", "{:.2f}"),
    ("penetration_mean_mm", "penetration mean (mm)", "{:.1f}"),
    ("translation_error_end_m", "translation error at end (m)", "{:.2f}"),
    ("translation_drift_end_percent", "translation drift (end/path, %)", "{:.1f}"),
    ("flight_in_stance_percent", "no contact in GT stance (%)", "{:.1f}"),
    ("grf_peak_mg", "GRF peak (m g)", "{:.2f}"),
)


def say(msg: str) -> None:
    print(f"[demo] {msg}", flush=True)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=SAMPLE_BAG, help=f"input bag (default {SAMPLE_BAG})")
    ap.add_argument("--weights", default=None, help="kinematics weights (default: the shipped weights)")
    ap.add_argument("--output-dir", type=Path, default=Path("demo_output"), help="outputs (default demo_output/)")
    ap.add_argument("--rate", type=float, default=1.0, help="replay rate of the live run (1.0 = real time)")
    ap.add_argument("--offline", action="store_true", help="run the cores in-process (pip-process), no ROS")
    ap.add_argument("--no-gif", action="store_true", help="skip the animation")
    ap.add_argument("--mass-kg", type=float, default=70.0, help="body mass of the weight line (70, the default)")
    args = ap.parse_args(argv)
    if not args.rate > 0:
        ap.error("--rate must be > 0")
    return args


def _weights(value: str | None) -> Path:
    from pip_kinematics.core.nets.estimator import resolve_weights_path

    path = resolve_weights_path(value)        # FileNotFoundError names the places searched
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    return path


# --------------------------------------------------------------------------------------------------- runs


def run_live(bag: Path, out_bag: Path, weights: Path, out_dir: Path, rate: float) -> dict | None:
    """``pip-pipeline`` as a child process (its lines stream through); returns its summary JSON or None."""
    summary = out_dir / "pipeline.json"
    summary.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "pip_bringup_scripts.pipeline", "--bag", str(bag), "--out", str(out_bag),
           "--weights", str(weights), "--rate", f"{rate:g}", "--json", str(summary), "--overwrite",
           "--log-dir", str(out_dir / "logs")]
    say("live run: " + " ".join(["pip-pipeline", *cmd[3:]]))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    assert proc.stdout is not None
    try:
        for line in proc.stdout:
            print(f"  {line.rstrip()}", flush=True)
        code = proc.wait()
    except KeyboardInterrupt:   # the child shares the terminal's process group: let it stop its nodes first
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for line in proc.stdout:
            print(f"  {line.rstrip()}", flush=True)
        proc.wait(timeout=60)
        raise
    if code != 0 or not summary.is_file():
        say(f"pip-pipeline failed (exit {code}); logs in {out_dir / 'logs'}")
        return None
    return json.loads(summary.read_text())


def run_offline(bag: Path, out_dir: Path, weights: Path) -> dict | None:
    """``pip-process`` in this process; returns a pipeline-like summary (no latency: nothing is live)."""
    from . import evaluate
    from .process import ProcessOptions, process_bags

    say("offline run: pip-process (the same cores in-process, no ROS processes)")
    results = process_bags([bag], out_dir / "run", ProcessOptions(weights=str(weights), overwrite=True))
    r = results[0]
    if "error" in r:
        say(f"pip-process failed: {r['error']}")
        return None
    say(f"pip-process: {r['frames']} frames at {r['frames_per_s']:.1f} frames/s")
    ev = evaluate.evaluate_bags(bag, r["out"], want_latency=False)
    return {"output": r["out"], "frames_replayed": r["frames"], "frames_answered": r["frames"], "dropped_frames": 0,
            "latency_ms": None, "evaluation": ev, "process": r, "ingest_drops": {}}


# ------------------------------------------------------------------------------------------------ summary


def _metric(res: dict, key: str, fmt: str) -> str:
    v = res.get(key)
    if isinstance(v, dict):                      # {"mean": .., "std": ..} style entries
        v = v.get("mean")
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    try:
        return fmt.format(float(v))
    except (TypeError, ValueError):
        return str(v)


def format_summary(run: dict, bag: Path, files: dict[str, str], mode: str, weights: Path, wall_s: float) -> str:
    from . import bag_io

    info = bag_io.read_take_info(bag)
    n = info.get("num_frames") or run.get("frames_replayed")
    lines = ["=" * 78,
             f"PIP ROS 2 demo: {info.get('name', bag.name)} ({info.get('source', bag)}), {n} frames "
             f"({(n or 0) / 60.0:.1f} s at 60 Hz), {mode}",
             f"weights: {weights}"]
    if mode.startswith("live"):
        lat = run.get("latency_ms") or {}
        drops = run.get("ingest_drops") or {}
        lines.append(f"frames: replayed {run.get('frames_replayed')}, answered on /pip/joint_states "
                     f"{run.get('frames_answered')}, DROPPED {run.get('dropped_frames')}; ingest drops: "
                     + (", ".join(f"{k}={v}" for k, v in drops.items()) or "none"))
        if lat:
            lines.append(f"end-to-end latency (IMU publish -> /pip/joint_states receive): median "
                         f"{lat.get('median_ms', float('nan')):.2f} ms, p99 {lat.get('p99_ms', float('nan')):.2f} ms, "
                         f"max {lat.get('max_ms', float('nan')):.2f} ms ({lat.get('count', '?')} frames)")
    else:
        p = run.get("process", {})
        lines.append(f"frames: {p.get('frames')} processed in-process at {p.get('frames_per_s')} frames/s "
                     "(no latency figure: nothing is live)")
    ev = run.get("evaluation") or {}
    topics = ev.get("topics") or {}
    if topics:
        names = [t for t in ("/pip/kinematics_pose", "/pip/body_pose") if t in topics]
        head = {"/pip/kinematics_pose": "kinematics only", "/pip/body_pose": "physics"}
        ref = (ev.get("reference") or {}).get("metrics", {})
        lines.append(f"metrics vs. ground truth ({topics[names[0]].get('frames', '?')} frames of the motion):"
                     if names else "metrics: no pose topic")
        lines.append(f"  {'':<30}" + "".join(f"{head[t]:>17}" for t in names) + f"{'truth':>10}")
        for key, label, fmt in SUMMARY_METRICS:
            row = f"  {label:<30}" + "".join(f"{_metric(topics[t], key, fmt):>17}" for t in names)
            lines.append(row + f"{_metric(ref, key, fmt):>10}")
        phys = topics.get("/pip/body_pose", {})
        if "solver_not_ok_frames" in phys:
            lines.append(f"  physics solver status not OK on {phys['solver_not_ok_frames']} frames")
    elif ev.get("skipped"):
        lines.append(f"metrics: skipped ({ev['skipped']})")
    if files:
        folder = Path(next(iter(files.values()))).parent
        lines.append(f"figures in {folder}/: " + ", ".join(Path(p).name for p in files.values()))
    lines.append(f"output bag: {run.get('output')}   (wall time {wall_s:.0f} s)")
    lines.append("=" * 78)
    return "\n".join(lines)


@exits_130_on_sigint(PROG)
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.perf_counter()
    bag = args.bag
    if not (bag / "metadata.yaml").is_file():
        print(f"{PROG}: error: no sample bag at {bag} (it ships in pip_bringup_scripts/data/; or pass --bag)",
              file=sys.stderr)
        return 2
    try:
        weights = _weights(args.weights)
    except FileNotFoundError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    out_dir = args.output_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    mode = "offline (pip-process, in-process)" if args.offline else f"live (three ROS 2 node processes, replay " \
                                                                      f"rate {args.rate:g})"
    say(f"bag {bag}; weights {weights}; outputs in {out_dir}/; {mode}")
    out_bag = out_dir / "run" / bag.name
    run = run_offline(bag, out_dir, weights) if args.offline else run_live(bag, out_bag, weights, out_dir, args.rate)
    if run is None:
        return 1
    est = Path(run.get("output") or out_bag)
    say("figures ...")
    from .plots import make_figures

    files = make_figures(bag, est, out_dir, mass_kg=args.mass_kg, gif=not args.no_gif, log=say)
    text = format_summary(run, bag, files, mode, weights, time.perf_counter() - t0)
    (out_dir / "summary.txt").write_text(text + "\n")
    print(text, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
