"""Figures of one run (``make demo``): estimate vs. truth from a reference bag and an estimate bag.

    python -m pip_bringup_scripts.plots --reference IN_BAG --estimate OUT_BAG --out DIR [--mass-kg 70] [--no-gif]

Reads the ground truth (``/pip/ground_truth``) of the reference bag and, from the estimate bag (``pip-pipeline``
or ``pip-process`` output, header stamps in the reference's clock), ``/pip/kinematics_pose``, ``/pip/body_pose``,
``/pip/body_kinematics`` and ``/pip/contact_forces``, paired by header stamp. Writes into DIR:

* ``joint_angles.png``: hip and knee flexion (deg) of both legs: truth, kinematics (networks only), physics;
  flexion = the first angle of the URDF's intrinsic y-x-z order of these joints (about the joint's y axis, which
  points left), sign chosen so that flexion is positive (hip: thigh forward; knee: shank back);
* ``contacts.png``: C_F's foot contact probabilities with the ground-truth contact labels (shaded) and the
  physics' in-contact decision;
* ``grf.png``: vertical ground reaction force per foot and in total (from the contact forces, world z) against
  the body weight m g;
* ``root_path.png``: top view (x forward, y left) of the root path: truth, kinematics (integrated root velocity),
  physics;
* ``translation_drift.png``: the root translation error against the distance travelled (the original's
  cumulative-error curve: ``metrics.translation_drift`` per whole metre of ground-truth path, from the start of the
  motion), kinematics and physics, with the end error over the path length in the legend (none for a take
  shorter than 1 m);
* ``animation.gif``: stick figures of the physics pose (blue; its root moved horizontally onto the truth's so
  that the poses compare: the translation is in ``root_path.png``) and the truth (grey) from the start of the
  motion, ~10 fps, at most 8 s (matplotlib.animation with the Pillow writer).

The calibration prefix of a ``--calibration-prefix`` bag is shaded in the time plots and left out of the GIF.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import bag_io

KINEMATICS_POSE = "/pip/kinematics_pose"
PHYSICS_POSE = "/pip/body_pose"
BODY_KINEMATICS = "/pip/body_kinematics"
CONTACT_FORCES = "/pip/contact_forces"
GRAVITY = 9.81
COLORS = {"truth": "0.25", "kinematics": "tab:blue", "physics": "tab:orange"}
LABELS = {"truth": "truth", "kinematics": "kinematics only", "physics": "physics"}


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass
class RunData:
    """Everything the figures need, on the reference's frames (NaN where an estimate has no frame)."""

    t: np.ndarray                      # (N,) s since the first reference frame
    motion_start_s: float              # s; 0 without a calibration prefix
    truth_rot: np.ndarray              # (N, 24, 3, 3)
    truth_pos: np.ndarray              # (N, 24, 3) global joint positions
    truth_contact: np.ndarray          # (N, 2) bool
    poses: dict                        # name -> (rot (N, 24, 3, 3), pos (N, 24, 3)), NaN-filled gaps
    contact_probability: np.ndarray | None   # (N, 2)
    foot_force_z: np.ndarray | None    # (N, 2) N, world z, per foot
    total_force_z: np.ndarray | None   # (N,)
    physics_contact: np.ndarray | None  # (N, 2) bool
    solver_not_ok: int


def load_run(reference: str | Path, estimate: str | Path) -> RunData:
    """Read both bags and align the estimate topics to the reference frames by header stamp."""
    from pip_kinematics.core.learning import metrics
    from pip_kinematics.core.body.skeleton import Skeleton, foot_side, forward_kinematics

    ref = bag_io.read_pose_topic(reference)
    info = bag_io.read_take_info(reference)
    skeleton = Skeleton(float(info.get("height_m") or 1.75))
    _, truth_pos = forward_kinematics(ref.local_rot, skeleton.offsets, ref.root_translation)
    index = {int(s): k for k, s in enumerate(ref.stamps)}
    n = len(ref.stamps)
    t = (ref.stamps - ref.stamps[0]) * 1e-9
    prefix = info.get("calibration_prefix") or {}
    motion_start_s = (int(prefix["motion_start"]) - int(ref.stamps[0])) * 1e-9 if prefix else 0.0
    topics = bag_io.bag_topics(estimate)

    poses = {}
    for name, topic in (("kinematics", KINEMATICS_POSE), ("physics", PHYSICS_POSE)):
        if topic not in topics:
            continue
        p = bag_io.read_pose_topic(estimate, topic)
        rot = np.full((n, 24, 3, 3), np.nan)
        pos = np.full((n, 24, 3), np.nan)
        for k, s in enumerate(p.stamps):
            i = index.get(int(s))
            if i is not None:
                rot[i], pos[i] = p.local_rot[k], p.positions[k]
        poses[name] = (rot, pos)

    prob = foot_z = total_z = phys_contact = None
    not_ok = 0
    wanted = [t_ for t_ in (BODY_KINEMATICS, CONTACT_FORCES) if t_ in topics]
    if wanted:
        if BODY_KINEMATICS in topics:
            prob = np.full((n, 2), np.nan)
        if CONTACT_FORCES in topics:
            foot_z = np.full((n, 2), np.nan)
            total_z = np.full(n, np.nan)
            phys_contact = np.zeros((n, 2), dtype=bool)
        for topic, _, _, msg in bag_io.read_bag(estimate, wanted):
            i = index.get(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            if i is None:
                continue
            if topic == BODY_KINEMATICS:
                prob[i] = np.asarray(msg.contact_probability, dtype=float)[:2]
            else:
                fz = np.zeros(2)
                for c in msg.contacts:
                    f = foot_side(c.name)
                    if f is not None:
                        fz[f] += c.force.z
                        phys_contact[i, f] |= bool(c.in_contact)
                foot_z[i] = fz
                total_z[i] = msg.total_force.z
                not_ok += int(msg.solver_status != 0)
    return RunData(t, motion_start_s, ref.local_rot, truth_pos, metrics.foot_contact_labels(truth_pos), poses,
                   prob, foot_z, total_z, phys_contact, not_ok)


# ----------------------------------------------------------------------------------------------- figures


def flexion_deg(local_rot: np.ndarray, joint: int) -> np.ndarray:
    """Flexion angle (deg) of a hip (1, 2) or knee (4, 5): the y angle of the intrinsic y-x-z decomposition,
    signed so that flexion is positive (hip: thigh forward = negative rotation about y; knee: positive)."""
    from pip_kinematics.core.body import rotations as rot

    r = local_rot[:, joint]
    ok = np.all(np.isfinite(r.reshape(len(r), -1)), axis=1)
    out = np.full(len(r), np.nan)
    if np.any(ok):
        out[ok] = np.degrees(rot.matrix_to_euler(r[ok], "YXZ")[:, 0])
    return -out if joint in (1, 2) else out


def _shade_prefix(ax, run: RunData) -> None:
    if run.motion_start_s > 0:
        ax.axvspan(run.t[0], run.motion_start_s, color="0.92", zorder=0, lw=0)


def plot_joint_angles(run: RunData, path: Path) -> Path:
    plt = _mpl()
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for ax, (joint, title) in zip(axes.ravel(), ((1, "left hip"), (2, "right hip"), (4, "left knee"),
                                                 (5, "right knee"))):
        _shade_prefix(ax, run)
        ax.plot(run.t, flexion_deg(run.truth_rot, joint), color=COLORS["truth"], lw=2.0, label=LABELS["truth"])
        for name, (rot, _) in run.poses.items():
            ax.plot(run.t, flexion_deg(rot, joint), color=COLORS[name], lw=1.2,
                    ls="--" if name == "kinematics" else "-", label=LABELS[name])
        ax.set_title(f"{title} flexion")
        ax.set_ylabel("deg")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("Joint angles: estimate vs. truth" + (" (grey: calibration prefix)" if run.motion_start_s else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_contacts(run: RunData, path: Path) -> Path | None:
    if run.contact_probability is None:
        return None
    plt = _mpl()
    fig, axes = plt.subplots(2, 1, figsize=(11, 4.5), sharex=True)
    for f, (ax, side) in enumerate(zip(axes, ("left", "right"))):
        _shade_prefix(ax, run)
        ax.fill_between(run.t, 0, 1, where=run.truth_contact[:, f], color="tab:green", alpha=0.18, lw=0,
                        step="mid", label="truth: in contact")
        if run.physics_contact is not None:
            ax.fill_between(run.t, -0.12, -0.04, where=run.physics_contact[:, f], color=COLORS["physics"],
                            lw=0, step="mid", label="physics: in contact")
        ax.plot(run.t, run.contact_probability[:, f], color=COLORS["kinematics"], lw=1.3,
                label="C_F contact probability")
        ax.axhline(0.5, color="0.5", lw=0.8, ls=":")
        ax.set_ylim(-0.15, 1.05)
        ax.set_ylabel(f"{side} foot")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[1].set_xlabel("time (s)")
    fig.suptitle("Foot contact")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_grf(run: RunData, path: Path, mass_kg: float = 70.0) -> Path | None:
    if run.total_force_z is None:
        return None
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(11, 4))
    _shade_prefix(ax, run)
    weight = mass_kg * GRAVITY
    ax.plot(run.t, run.foot_force_z[:, 0], color="tab:blue", lw=1.0, label="left foot")
    ax.plot(run.t, run.foot_force_z[:, 1], color="tab:red", lw=1.0, label="right foot")
    ax.plot(run.t, run.total_force_z, color="k", lw=1.6, label="total")
    ax.axhline(weight, color="tab:green", ls="--", lw=1.2, label=f"body weight m g = {weight:.0f} N")
    finite = run.total_force_z[np.isfinite(run.total_force_z)]
    top = max(2.0 * weight, 1.1 * float(np.percentile(finite, 99.5))) if finite.size else 2.0 * weight
    top = min(top, 4.0 * weight)
    clipped = finite.size and (finite.max() > top or finite.min() < -0.25 * weight)
    ax.set_ylim(-0.25 * weight, top)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("vertical GRF (N)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.set_title("Vertical ground reaction force (physics) vs. body weight"
                 + (f" (axis clipped; peak {finite.max():.0f} N)" if clipped else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_root_path(run: RunData, path: Path) -> Path:
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    tracks = {"truth": run.truth_pos[:, 0]}
    tracks.update({name: pos[:, 0] for name, (_, pos) in run.poses.items()})
    for name, p in tracks.items():
        ax.plot(p[:, 0], p[:, 1], color=COLORS[name], lw=2.0 if name == "truth" else 1.3, label=LABELS[name])
        good = np.flatnonzero(np.isfinite(p[:, 0]))
        if good.size:
            ax.plot(*p[good[0], :2], "o", color=COLORS[name], ms=5)
            ax.plot(*p[good[-1], :2], "s", color=COLORS[name], ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    return _finish_xy(plt, fig, ax, path, "x forward (m)", "y left (m)", "Root path, top view (o start, \u25a1 end)",
                      "best")


def _finish_xy(plt, fig, ax, path: Path, xlabel: str, ylabel: str, title: str, legend_loc: str) -> Path:
    """Label, grid, legend and title one x-y figure, write it to ``path`` and close it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc=legend_loc, fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_translation_drift(run: RunData, path: Path) -> Path | None:
    from pip_kinematics.core.learning import metrics

    start = int(np.searchsorted(run.t, run.motion_start_s - 1e-9))
    truth = run.truth_pos[start:, 0]
    curves = {}
    for name, (_, pos) in run.poses.items():
        root = pos[start:, 0]
        ok = np.all(np.isfinite(root), axis=1)
        if ok.sum() < 2:
            continue
        d = metrics.translation_drift(truth[ok], root[ok])
        windows = sorted(d["per_window"].values(), key=lambda w: w["window_m"])
        if windows:
            end = np.linalg.norm((truth[ok][-1] - truth[ok][0]) - (root[ok][-1] - root[ok][0]))
            curves[name] = ([w["window_m"] for w in windows], [w["error_m"] for w in windows],
                            100.0 * end / d["path_length_m"])
    if not curves:
        return None
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    for name, (w, e, end_pct) in curves.items():
        ax.plot(w, e, "o-", color=COLORS[name], label=f"{LABELS[name]} (end error {end_pct:.1f} % of the path)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    return _finish_xy(plt, fig, ax, path, "distance travelled (m of ground-truth path)", "root translation error (m)",
                      "Translation error against distance", "upper left")


def write_animation(run: RunData, path: Path, fps: float = 10.0, max_seconds: float = 8.0,
                    progress: Callable[[int, int], None] | None = None) -> Path | None:
    """Stick figures (physics pose, else kinematics pose, vs. truth) from the motion start, ``fps`` frames/s."""
    from pip_kinematics.core.body.skeleton import PARENTS

    plt = _mpl()
    from matplotlib import animation

    name = "physics" if "physics" in run.poses else "kinematics" if "kinematics" in run.poses else None
    est = run.poses[name][1] if name else None
    step = max(1, int(round(60.0 / fps)))
    start = int(np.searchsorted(run.t, run.motion_start_s))
    frames = list(range(start, len(run.t), step))[: int(max_seconds * fps)]
    if not frames:
        return None
    fig = plt.figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    bones = [(j, PARENTS[j]) for j in range(1, 24)]
    lines_t = [ax.plot([], [], [], color="0.55", lw=2.5)[0] for _ in bones]
    lines_e = [ax.plot([], [], [], color="tab:blue", lw=2.0)[0] for _ in bones] if est is not None else []
    ax.set_box_aspect((1, 1, 1))
    title = ax.set_title("")
    half = 1.0

    def draw(i: int):
        k = frames[i]
        centre = run.truth_pos[k, 0]
        shown = None
        if est is not None and np.all(np.isfinite(est[k])):
            shown = est[k] + np.array([centre[0] - est[k, 0, 0], centre[1] - est[k, 0, 1], 0.0])
        for lines, pos in ((lines_t, run.truth_pos[k]), (lines_e, shown)):
            if pos is None:
                for ln in lines:
                    ln.set_data_3d([], [], [])
                continue
            for ln, (a, b) in zip(lines, bones):
                ln.set_data_3d([pos[a, 0], pos[b, 0]], [pos[a, 1], pos[b, 1]], [pos[a, 2], pos[b, 2]])
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(0.0, 2.0 * half)
        title.set_text(f"t = {run.t[k]:.2f} s   grey: truth, blue: {name or '-'} (root-aligned)")
        return lines_t + lines_e + [title]

    ax.set_xticklabels([])
    ax.set_yticklabels([])
    ax.set_zticklabels([])
    ax.set_xlabel("x (fwd)")
    ax.set_ylabel("y (left)")
    ax.set_zlabel("z (up)")
    ax.view_init(elev=15, azim=-60)
    anim = animation.FuncAnimation(fig, draw, frames=len(frames), blit=False)
    anim.save(str(path), writer=animation.PillowWriter(fps=fps), dpi=72,
              progress_callback=(lambda i, n: progress(i + 1, n)) if progress else None)
    plt.close(fig)
    return path


def make_figures(reference: str | Path, estimate: str | Path, out_dir: str | Path, *, mass_kg: float = 70.0,
                 gif: bool = True, log: Callable[[str], None] = print) -> dict[str, str]:
    """All figures of :mod:`plots` into ``out_dir``; returns {figure name: path} of the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log("reading the bags for the figures")
    run = load_run(reference, estimate)
    written: dict[str, str] = {}
    for key, fn in (("joint_angles", lambda: plot_joint_angles(run, out / "joint_angles.png")),
                    ("contacts", lambda: plot_contacts(run, out / "contacts.png")),
                    ("grf", lambda: plot_grf(run, out / "grf.png", mass_kg)),
                    ("root_path", lambda: plot_root_path(run, out / "root_path.png")),
                    ("translation_drift", lambda: plot_translation_drift(run, out / "translation_drift.png"))):
        p = fn()
        if p is not None:
            written[key] = str(p)
            log(f"wrote {p}")
        else:
            log(f"{key}: no data in the estimate bag, skipped")
    if gif:
        last = [0]

        def progress(i: int, n: int) -> None:
            if i == n or i - last[0] >= max(1, n // 5):
                last[0] = i
                log(f"animation: frame {i}/{n}")

        p = write_animation(run, out / "animation.gif", progress=progress)
        if p is not None:
            written["animation"] = str(p)
            log(f"wrote {p}")
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="pip-plots", description=__doc__.splitlines()[0])
    ap.add_argument("--reference", required=True, type=Path, help="input bag with /pip/ground_truth")
    ap.add_argument("--estimate", required=True, type=Path, help="pip-pipeline / pip-process output bag")
    ap.add_argument("--out", required=True, type=Path, help="output folder")
    ap.add_argument("--mass-kg", type=float, default=70.0, help="body mass for the weight line (70)")
    ap.add_argument("--no-gif", action="store_true", help="skip the animation")
    args = ap.parse_args(argv)
    try:
        make_figures(args.reference, args.estimate, args.out, mass_kg=args.mass_kg, gif=not args.no_gif,
                     log=lambda m: print(f"[plots] {m}", flush=True))
    except bag_io.BagError as exc:
        print(f"pip-plots: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
