"""Figures and animation of one run: ``pip-plot`` (also ``make demo``, ``pip-process --plots``,
``pip-pipeline --plots``).

    pip-plot RUN_BAG [--reference IN_BAG] --out DIR [--mass-kg KG] [--no-gif] [--gif-seconds S]

RUN_BAG is a ``pip-process`` or ``pip-pipeline`` output bag (header stamps in the input bag's clock). Its pose
topics ``/pip/kinematics_pose`` (networks only) and ``/pip/body_pose`` (physics), whichever it has (at least one),
and, when present, ``/pip/body_kinematics`` (C_F's contact probabilities) and ``/pip/contact_forces`` (the
physics' contacts and forces) are read; a bag of the kinematics stage alone has no physics curves. With
``--reference IN_BAG`` (the run's input bag, which has ``/pip/ground_truth``; a ``pip-process`` output holds a copy
of it, so it can be its own reference) the figures compare estimate and truth on the reference's frames, paired by
header stamp; without, they show the estimate alone on its own frames. Time: s since the first reference frame
(without a reference: since the take's first stamp, ``pip.take`` ``stamp0_ns``). Writes into DIR:

* ``joint_angles.png``: hip and knee flexion (deg) of both legs: truth, kinematics (networks only), physics;
  flexion = the first angle of the URDF's intrinsic y-x-z order of these joints (about the joint's y axis, which
  points left), sign chosen so that flexion is positive (hip: thigh forward; knee: shank back);
* ``contacts.png``: C_F's foot contact probabilities with the ground-truth contact labels (shaded; with a
  reference) and the physics' in-contact decision;
* ``grf.png``: vertical ground reaction force per foot and in total (from the contact forces, world z) against
  the body weight m g (physics runs only);
* ``root_path.png``: top view (x forward, y left) of the root path: truth, kinematics (integrated root velocity),
  physics;
* ``translation_drift.png`` (with a reference only): the root translation error against the distance travelled
  (the original's cumulative-error curve: ``metrics.translation_drift`` per whole metre of ground-truth path, from
  the start of the motion), kinematics and physics, with the end error over the path length in the legend (none
  for a take shorter than 1 m);
* ``animation.gif`` (:mod:`pip_bringup_scripts.animation`): the body in a scene, truth and estimate (physics, else
  kinematics) side by side with one camera, or the estimate alone: a world-fixed floor grid, the root's trail on
  the floor, the feet in contact marked, each foot's ground reaction force as an arrow from its centre of pressure
  (1 m per body weight), a camera that follows the root, the time and frame; 10 fps, from the start of the motion,
  at most ``--gif-seconds`` (8) s.

The calibration prefix of a ``--calibration-prefix`` bag (``pip.take`` ``calibration_prefix`` of the reference,
else of the run bag, else of a ``pip-pipeline`` run's input bag) is shaded in the time plots and left out of the
GIF. m g: the mass from the run's metadata (``pip.process`` ``mass_kg`` of ``pip-process``; the physics node's
``mass_kg`` in the ``/diagnostics`` a ``pip-pipeline`` run recorded), else ``--mass-kg`` (70 kg).
Exit status 0, 2 on a bad argument or a missing or unreadable bag, or one without a pose topic.
"""
from __future__ import annotations

import argparse
import json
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
DIAGNOSTICS = "/diagnostics"
POSE_TOPICS = (("kinematics", KINEMATICS_POSE), ("physics", PHYSICS_POSE))
GRAVITY = 9.81
DEFAULT_MASS_KG = 70.0
COLORS = {"truth": "0.25", "kinematics": "tab:blue", "physics": "tab:orange"}
LABELS = {"truth": "truth", "kinematics": "kinematics only", "physics": "physics"}


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass
class RunData:
    """Everything the figures need, on one frame axis (the reference's frames, else the union of the run's pose
    frames; NaN where a topic has no frame). World frame REP 103 (x forward, y left, z up, floor z = 0), m, N."""

    t: np.ndarray                      # (N,) s since the first reference frame / the take's first stamp
    motion_start_s: float              # s; 0 without a calibration prefix
    truth_rot: np.ndarray | None       # (N, 24, 3, 3) local rotations; None without a reference
    truth_pos: np.ndarray | None       # (N, 24, 3) global joint positions, m
    truth_contact: np.ndarray | None   # (N, 2) bool
    poses: dict                        # name -> (rot (N, 24, 3, 3), pos (N, 24, 3)), NaN-filled gaps
    contact_probability: np.ndarray | None   # (N, 2)
    foot_force: np.ndarray | None      # (N, 2, 3) N, world, per foot (sum over its sole points)
    foot_cop: np.ndarray | None        # (N, 2, 3) m, world: each foot's centre of pressure, z = 0; NaN unloaded
    total_force_z: np.ndarray | None   # (N,) N
    physics_contact: np.ndarray | None  # (N, 2) bool
    solver_not_ok: int
    mass_kg: float | None = None       # the run's body mass from its metadata, kg; None when it says none

    @property
    def has_truth(self) -> bool:
        return self.truth_pos is not None

    @property
    def foot_force_z(self) -> np.ndarray | None:
        """(N, 2) N, world z, per foot."""
        return None if self.foot_force is None else self.foot_force[..., 2]


def _run_meta(bag: str | Path, key: str):
    """``pip.<key>`` of a bag's custom_data, decoded (None when absent or not JSON)."""
    raw = bag_io.read_custom_data(bag).get(f"pip.{key}")
    try:
        return json.loads(raw) if raw is not None else None
    except json.JSONDecodeError:
        return None


def take_info(reference: str | Path | None, estimate: str | Path) -> dict:
    """``pip.take`` of the reference, else of the run bag, else of a ``pip-pipeline`` run's input bag
    (``pip.pipeline`` ``input``); {} when none has it."""
    for bag in (reference, estimate):
        if bag is not None:
            info = bag_io.read_take_info(bag)
            if info:
                return info
    source = (_run_meta(estimate, "pipeline") or {}).get("input")
    if isinstance(source, str) and (Path(source) / "metadata.yaml").is_file():
        try:
            return bag_io.read_take_info(source)
        except bag_io.BagError:
            return {}
    return {}


def run_mass_kg(estimate: str | Path, topics: dict) -> float | None:
    """The body mass of the run, kg: ``pip.process`` ``mass_kg`` (``pip-process``), else the physics node's
    ``mass_kg`` in the first ``/diagnostics`` status that has it (``pip-pipeline``); None when neither."""
    mass = (_run_meta(estimate, "process") or {}).get("mass_kg")
    if isinstance(mass, (int, float)) and mass > 0:
        return float(mass)
    if DIAGNOSTICS not in topics:
        return None
    for _, _, _, msg in bag_io.read_bag(estimate, [DIAGNOSTICS]):
        for status in getattr(msg, "status", []):
            for kv in status.values:
                if kv.key == "mass_kg" and status.name.endswith("physics"):
                    try:
                        return float(kv.value)
                    except ValueError:
                        return None
    return None


def _truth(reference: str | Path, info: dict):
    """(stamps (N,) ns, local rotations (N, 24, 3, 3), global positions (N, 24, 3) m) of the ground truth."""
    from pip_kinematics.core.body.skeleton import Skeleton, forward_kinematics

    ref = bag_io.read_pose_topic(reference)
    _, pos = forward_kinematics(ref.local_rot, Skeleton(bag_io.take_height_m(info)).offsets, ref.root_translation)
    return ref.stamps, ref.local_rot, pos


def _on_frames(p: bag_io.PoseArrays, index: dict[int, int], n: int) -> tuple[np.ndarray, np.ndarray]:
    """A pose topic's (rotations (n, 24, 3, 3), positions (n, 24, 3)) on the frame axis ``index`` (stamp -> row)."""
    rot = np.full((n, 24, 3, 3), np.nan)
    pos = np.full((n, 24, 3), np.nan)
    for k, s in enumerate(p.stamps):
        i = index.get(int(s))
        if i is not None:
            rot[i], pos[i] = p.local_rot[k], p.positions[k]
    return rot, pos


def _foot_forces(msg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ContactForces message's (force (2, 3) N, centre of pressure (2, 3) m, z = 0, NaN without vertical load,
    in contact (2,) bool) per foot, over its sole points (``skeleton.foot_side``)."""
    from pip_kinematics.core.body.skeleton import foot_side

    force, moment, load = np.zeros((2, 3)), np.zeros((2, 2)), np.zeros(2)
    touching = np.zeros(2, dtype=bool)
    for c in msg.contacts:
        f = foot_side(c.name)
        if f is None:
            continue
        force[f] += (c.force.x, c.force.y, c.force.z)
        w = max(float(c.force.z), 0.0)
        moment[f] += w * np.array([c.position.x, c.position.y])
        load[f] += w
        touching[f] |= bool(c.in_contact)
    cop = np.full((2, 3), np.nan)
    has = load > 0
    cop[has, :2] = moment[has] / load[has, None]
    cop[has, 2] = 0.0
    return force, cop, touching


def _streams(estimate: str | Path, topics: dict, index: dict[int, int], n: int) -> dict:
    """``/pip/body_kinematics`` and ``/pip/contact_forces`` of the run on the frame axis: the RunData fields
    contact_probability, foot_force, foot_cop, total_force_z, physics_contact, solver_not_ok."""
    out: dict = {"contact_probability": None, "foot_force": None, "foot_cop": None, "total_force_z": None,
                 "physics_contact": None, "solver_not_ok": 0}
    if BODY_KINEMATICS in topics:
        out["contact_probability"] = np.full((n, 2), np.nan)
    if CONTACT_FORCES in topics:
        out.update(foot_force=np.full((n, 2, 3), np.nan), foot_cop=np.full((n, 2, 3), np.nan),
                   total_force_z=np.full(n, np.nan), physics_contact=np.zeros((n, 2), dtype=bool))
    wanted = [t_ for t_ in (BODY_KINEMATICS, CONTACT_FORCES) if t_ in topics]
    for topic, _, _, msg in (bag_io.read_bag(estimate, wanted) if wanted else ()):
        i = index.get(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        if i is None:
            continue
        if topic == BODY_KINEMATICS:
            out["contact_probability"][i] = np.asarray(msg.contact_probability, dtype=float)[:2]
            continue
        out["foot_force"][i], out["foot_cop"][i], out["physics_contact"][i] = _foot_forces(msg)
        out["total_force_z"][i] = msg.total_force.z
        out["solver_not_ok"] += int(msg.solver_status != 0)
    return out


def load_run(reference: str | Path | None, estimate: str | Path) -> RunData:
    """Read the run bag ``estimate`` (and the ground truth of ``reference``, if given) onto one frame axis:
    the reference's frames, paired by header stamp, else the union of the run's pose frames. Raises
    :class:`bag_io.BagError` for an unreadable bag, a run bag without a pose topic, or a run whose frames match
    none of the reference's."""
    from pip_kinematics.core.learning import metrics

    topics = bag_io.bag_topics(estimate)
    present = [(name, topic) for name, topic in POSE_TOPICS if topic in topics]
    if not present:
        raise bag_io.BagError(f"{estimate}: no pose topic ({KINEMATICS_POSE} or {PHYSICS_POSE}): not the output "
                              "of a kinematics or physics run")
    if reference is not None and bag_io.GROUND_TRUTH_TOPIC not in bag_io.bag_topics(reference):
        raise bag_io.BagError(f"{reference}: no {bag_io.GROUND_TRUTH_TOPIC}: not a reference (an input bag with "
                              "ground truth)")
    info = take_info(reference, estimate)
    est = {name: bag_io.read_pose_topic(estimate, topic) for name, topic in present}
    truth = _truth(reference, info) if reference is not None else None
    stamps = truth[0] if truth else np.unique(np.concatenate([p.stamps for p in est.values()]))
    index = {int(s): k for k, s in enumerate(stamps)}
    n = len(stamps)
    poses = {name: _on_frames(p, index, n) for name, p in est.items()}
    if truth and not any(np.isfinite(pos[:, 0, 0]).any() for _, pos in poses.values()):
        raise bag_io.BagError(f"{estimate}: no pose frame has a header stamp of {reference}'s ground truth "
                              "(is it the run's input bag?)")
    stamp0 = info.get("stamp0_ns")
    t0 = int(stamps[0]) if truth or not isinstance(stamp0, int) or stamp0 > stamps[0] else stamp0
    prefix = info.get("calibration_prefix") or {}
    motion_start_s = (int(prefix["motion_start"]) - t0) * 1e-9 if prefix else 0.0
    return RunData((stamps - t0) * 1e-9, motion_start_s, truth[1] if truth else None, truth[2] if truth else None,
                   metrics.foot_contact_labels(truth[2]) if truth else None, poses,
                   **_streams(estimate, topics, index, n), mass_kg=run_mass_kg(estimate, topics))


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
    """Hip and knee flexion (deg) against time (s): truth (with a reference) and every estimate."""
    plt = _mpl()
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for ax, (joint, title) in zip(axes.ravel(), ((1, "left hip"), (2, "right hip"), (4, "left knee"),
                                                 (5, "right knee"))):
        _shade_prefix(ax, run)
        if run.has_truth:
            ax.plot(run.t, flexion_deg(run.truth_rot, joint), color=COLORS["truth"], lw=2.0,
                    label=LABELS["truth"])
        for name, (rot, _) in run.poses.items():
            ax.plot(run.t, flexion_deg(rot, joint), color=COLORS[name], lw=1.2,
                    ls="--" if name == "kinematics" else "-", label=LABELS[name])
        ax.set_title(f"{title} flexion")
        ax.set_ylabel("deg")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(("Joint angles: estimate vs. truth" if run.has_truth else "Joint angles (estimate; no reference)")
                 + (" (grey: calibration prefix)" if run.motion_start_s else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_contacts(run: RunData, path: Path) -> Path | None:
    """C_F's contact probabilities, the truth's contact labels (with a reference) and the physics' contacts."""
    if run.contact_probability is None:
        return None
    plt = _mpl()
    fig, axes = plt.subplots(2, 1, figsize=(11, 4.5), sharex=True)
    for f, (ax, side) in enumerate(zip(axes, ("left", "right"))):
        _shade_prefix(ax, run)
        if run.has_truth:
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


def plot_grf(run: RunData, path: Path, mass_kg: float = DEFAULT_MASS_KG) -> Path | None:
    """Vertical ground reaction force (N) per foot and in total against the body weight ``mass_kg`` g."""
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
    """Top view of the root path (m, world x forward, y left): truth (with a reference) and every estimate."""
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    tracks = {"truth": run.truth_pos[:, 0]} if run.has_truth else {}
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
    """Root translation error (m) against the distance travelled along the truth (m); None without a truth."""
    from pip_kinematics.core.learning import metrics

    if not run.has_truth:
        return None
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


def animation_bodies(run: RunData) -> list:
    """The GIF's panels (:class:`animation.Body`): the truth (with a reference), then the physics estimate (its
    contacts and per-foot forces from ``/pip/contact_forces``), else the kinematics one (contact = C_F's
    probability > 0.5)."""
    from .animation import Body

    bodies = [Body(LABELS["truth"], COLORS["truth"], run.truth_pos, run.truth_contact)] if run.has_truth else []
    if "physics" in run.poses:
        bodies.append(Body(LABELS["physics"], COLORS["physics"], run.poses["physics"][1], run.physics_contact,
                           run.foot_cop, run.foot_force))
    elif "kinematics" in run.poses:
        prob = run.contact_probability
        bodies.append(Body(LABELS["kinematics"], COLORS["kinematics"], run.poses["kinematics"][1],
                           None if prob is None else prob > 0.5))
    return bodies


def write_animation(run: RunData, path: Path, fps: float = 10.0, max_seconds: float = 8.0,
                    progress: Callable[[int, int], None] | None = None,
                    mass_kg: float = DEFAULT_MASS_KG) -> Path | None:
    """``animation.gif`` (:mod:`pip_bringup_scripts.animation`): ``fps`` frames/s from the motion start, at most
    ``max_seconds`` s; the force arrows are scaled by the body weight ``mass_kg`` g. None without a frame."""
    from . import animation

    frames = animation.animated_frames(run.t, run.motion_start_s, fps, max_seconds)
    bodies = animation_bodies(run)
    if not frames or not bodies:
        return None
    return animation.render_gif(bodies, run.t, frames, path, weight_n=mass_kg * GRAVITY, fps=fps,
                                progress=progress)


def resolve_mass_kg(run: RunData, mass_kg: float | None, log: Callable[[str], None]) -> float:
    """The m g mass, kg: the run's (metadata), else ``mass_kg``, else :data:`DEFAULT_MASS_KG`; says which."""
    if run.mass_kg is not None:
        if mass_kg is not None and abs(mass_kg - run.mass_kg) > 1e-6:
            log(f"body mass {run.mass_kg:g} kg from the run's metadata (the physics used it), not {mass_kg:g} kg")
        return run.mass_kg
    return DEFAULT_MASS_KG if mass_kg is None else float(mass_kg)


def make_figures(reference: str | Path | None, estimate: str | Path, out_dir: str | Path, *,
                 mass_kg: float | None = None, gif: bool = True, gif_seconds: float = 8.0,
                 log: Callable[[str], None] = print) -> dict[str, str]:
    """All figures of :mod:`plots` of the run bag ``estimate`` (against the ground truth of ``reference``, or
    alone when it is None) into ``out_dir``; returns {figure name: path} of the files written."""
    out = Path(out_dir)
    log("reading the bags for the figures")
    run = load_run(reference, estimate)
    out.mkdir(parents=True, exist_ok=True)
    if not run.has_truth and bag_io.GROUND_TRUTH_TOPIC in bag_io.bag_topics(estimate):
        log(f"no reference: the estimate alone (the run bag holds {bag_io.GROUND_TRUTH_TOPIC}: "
            f"--reference {estimate} compares with it)")
    mass = resolve_mass_kg(run, mass_kg, log)
    written: dict[str, str] = {}
    for key, fn in (("joint_angles", lambda: plot_joint_angles(run, out / "joint_angles.png")),
                    ("contacts", lambda: plot_contacts(run, out / "contacts.png")),
                    ("grf", lambda: plot_grf(run, out / "grf.png", mass)),
                    ("root_path", lambda: plot_root_path(run, out / "root_path.png")),
                    ("translation_drift", lambda: plot_translation_drift(run, out / "translation_drift.png"))):
        p = fn()
        if p is not None:
            written[key] = str(p)
            log(f"wrote {p}")
        else:
            log(f"{key}: " + ("needs a reference with ground truth" if key == "translation_drift"
                              and not run.has_truth else "no data in the run bag") + ", skipped")
    if gif:
        last = [0]

        def progress(i: int, n: int) -> None:
            if i == n or i - last[0] >= max(1, n // 5):
                last[0] = i
                log(f"animation: frame {i}/{n}")

        p = write_animation(run, out / "animation.gif", max_seconds=gif_seconds, progress=progress, mass_kg=mass)
        if p is not None:
            written["animation"] = str(p)
            log(f"wrote {p}")
    return written


def plots_for_run(input_bag: str | Path, run_bag: str | Path, out_dir: str | Path, *,
                  log: Callable[[str], None] = print, gif: bool = True) -> dict[str, str]:
    """The figures of ``pip-process --plots`` / ``pip-pipeline --plots``: :func:`make_figures` of ``run_bag``
    with ``input_bag`` as the reference when it has ``/pip/ground_truth``, else the estimate alone."""
    has_truth = bag_io.GROUND_TRUTH_TOPIC in bag_io.bag_topics(input_bag)
    return make_figures(input_bag if has_truth else None, run_bag, out_dir, gif=gif, log=log)


PROG = "pip-plot"
EPILOG = """writes into DIR: joint_angles.png, contacts.png, grf.png (physics runs), root_path.png,
translation_drift.png (with --reference) and animation.gif (truth and estimate side by side, or the estimate
alone: floor grid, root trail, feet in contact, ground reaction force arrows, a camera following the root).

examples:
  pip-process bags/16_17 --out processed && pip-plot processed/16_17 --reference bags/16_17 --out figs
  pip-plot live_run --out figs          # a live recording without ground truth: the estimate alone"""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=PROG, description="The figures and the animation of one run bag "
                                 "(pip-process / pip-pipeline output), against the ground truth of --reference "
                                 "or alone (see the pip_bringup_scripts.plots docstring).",
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    ap.add_argument("run_bag", nargs="?", type=Path, metavar="RUN_BAG",
                    help="pip-process / pip-pipeline output bag (/pip/body_pose and/or /pip/kinematics_pose)")
    ap.add_argument("--estimate", type=Path, help=argparse.SUPPRESS)    # the former spelling of RUN_BAG
    ap.add_argument("--reference", type=Path, default=None, metavar="IN_BAG",
                    help="the run's input bag, with /pip/ground_truth: truth vs. estimate (default: estimate alone)")
    ap.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder of the figures")
    ap.add_argument("--mass-kg", type=float, default=None, metavar="KG",
                    help=f"body mass for m g when the run's metadata has none (default {DEFAULT_MASS_KG:g})")
    ap.add_argument("--no-gif", action="store_true", help="skip the animation")
    ap.add_argument("--gif-seconds", type=float, default=8.0, metavar="S", help="length of the animation, s (8)")
    args = ap.parse_args(argv)
    if (args.run_bag is None) == (args.estimate is None):
        ap.error("give one RUN_BAG")
    args.run_bag = args.run_bag or args.estimate
    if args.mass_kg is not None and not (np.isfinite(args.mass_kg) and args.mass_kg > 0):
        ap.error("--mass-kg must be > 0")
    if not (np.isfinite(args.gif_seconds) and args.gif_seconds > 0):
        ap.error("--gif-seconds must be > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        make_figures(args.reference, args.run_bag, args.out, mass_kg=args.mass_kg, gif=not args.no_gif,
                     gif_seconds=args.gif_seconds, log=lambda m: print(f"[{PROG}] {m}", flush=True))
    except (bag_io.BagError, OSError) as exc:
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
