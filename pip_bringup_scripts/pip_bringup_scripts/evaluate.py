"""``pip-evaluate``: evaluate every pose topic of an estimate bag against a reference bag's ground truth.

    pip-evaluate --reference REF_BAG --estimate EST_BAG [--json OUT] [--height-m H]
                 [--stamp-offset none|auto|NS] [--tolerance-ms MS] [--no-latency]
                 [--mass-kg KG] [--mass-model de_leva|pip] [--include-calibration]

What it compares (metric definitions: :mod:`pip_kinematics.core.learning.metrics`, docs/kinematics.md#evaluation-metrics)
-----------------------------------------------------------------------------------------------------------------
* Reference: ``/pip/ground_truth`` (``pip_msgs/BodyPose``) of REF_BAG (``--reference-topic`` to change it),
  without the frames of a calibration prefix (stamps before ``pip.take`` ``calibration_prefix.motion_start``;
  ``--include-calibration`` keeps them). Skeleton height: ``--height-m``, else ``pip.take`` ``height_m``, else
  fitted to the reference's bone lengths, else 1.75 m.
* Estimates: EVERY ``pip_msgs/BodyPose`` topic of EST_BAG except the ground truth (``/pip/kinematics_pose``,
  ``/pip/body_pose``, ...), each evaluated on its own.
* Frames are paired by HEADER STAMP, exactly (the pipeline runner and ``pip-process`` write outputs carrying the
  input bag's stamps). For restamped outputs, ``--stamp-offset NS`` adds NS nanoseconds to every estimate header
  stamp before matching, ``--stamp-offset auto`` uses (first reference stamp - first estimate pose stamp), and
  ``--tolerance-ms MS`` pairs each estimate frame with the nearest reference stamp within MS ms instead of exactly.
  Metrics run over the matched frames in stamp order; a take with missing frames is reported with its ``gaps``
  (jitter and skating then difference across a gap).
* Contact signal: for every estimated pose topic, C_F's ``contact_probability > 0.5`` from
  ``/pip/body_kinematics`` with the same header stamp (frames without one count as "not in contact"; no
  ``/pip/body_kinematics`` topic: no skating figure); for the reference, the ground-truth labels
  (foot displacement < 0.008 m per frame, :func:`metrics.foot_contact_labels`). Every estimate also gets its
  skating on the ground-truth stance frames (``foot_skating_gt_stance_mm_per_frame``, :func:`metrics.evaluate_motion`).
* Latency (when the bag has receive times): rosbags' log time of each message is its receive time for bags recorded
  live by ``pip-record``; latency = log time - header stamp of ``/pip/joint_states`` if present, else of each pose
  topic. Bags written offline (log time == header stamp) or whose stamps were mapped back to another clock (latency
  negative or over 60 s) give no latency figure, with a note.
* Physics: ZMP distance (docs/kinematics.md#zmp-distance: floor from the foot-joint heights of
  frames 2-29 + 1 cm, ZMP to the support segment / foot minus 0.1 m), the ZMP taken from ``/pip/contact_forces``
  ``zero_moment_point`` for ``/pip/body_pose`` when present (no pip_physics needed), else recomputed from the
  motion by ``pip_physics.core.zmp`` when importable (also for the other topics and the reference, so they
  compare); from ``/pip/contact_forces`` also the CoP distance (``center_of_pressure``), the ZMP-CoP gap, skating
  with the physics' own ``in_contact`` flags, the count of frames whose solver status was not OK, the frames where
  the ground truth has a foot in contact and the physics none (``flight_in_stance_percent``) and the peak vertical
  ground reaction force over m g (``grf_peak_mg``, m = ``--mass-kg``).
* Translation: the end error over the ground-truth path length (``translation_drift_end_percent``) and the error
  per travelled-distance window (``translation_drift``, the original's cumulative error against distance).

Output: a table on stdout, the full result as JSON with ``--json OUT`` (NaN written as null). Exit status 0 on
success, 2 with one ``pip-evaluate: error: ...`` line on a missing or malformed bag, a missing topic or no
matching stamps.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from pip_kinematics.core.learning import metrics
from pip_kinematics.core.body.rotations import matrix_to_quat
from pip_kinematics.core.body.skeleton import NUM_JOINTS, PARENTS, Skeleton, foot_side, forward_kinematics

from . import bag_io

REFERENCE_TOPIC = bag_io.GROUND_TRUTH_TOPIC
BODY_KINEMATICS_TOPIC = "/pip/body_kinematics"
CONTACT_FORCES_TOPIC = "/pip/contact_forces"
JOINT_STATES_TOPIC = "/pip/joint_states"
PHYSICS_POSE_TOPIC = "/pip/body_pose"
BODY_POSE_TYPE = "pip_msgs/msg/BodyPose"
#: Pose topics listed first, in this order, when present; others follow alphabetically.
PREFERRED_ORDER = ("/pip/kinematics_pose", "/pip/body_pose")
CONTACT_PROBABILITY_THRESHOLD = 0.5
#: Latency outside [0, this) s means the receive times are not on the header stamps' clock.
MAX_PLAUSIBLE_LATENCY_S = 60.0
DEFAULT_HEIGHT_M = 1.75
DEFAULT_MASS_KG = 70.0


class EvaluationError(RuntimeError):
    """An input problem reported as one line and exit status 2."""


# --- reading -------------------------------------------------------------------------------------------

def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _xyz(p) -> tuple[float, float, float]:
    return (float(p.x), float(p.y), float(p.z))


def pose_topics(topics: dict[str, tuple[str, int]], reference_topic: str = REFERENCE_TOPIC) -> list[str]:
    """The BodyPose topics with messages, ground truth excluded, in :data:`PREFERRED_ORDER` then alphabetically."""
    found = [t for t, (ty, n) in topics.items() if ty == BODY_POSE_TYPE and n > 0 and t != reference_topic]
    return [t for t in PREFERRED_ORDER if t in found] + sorted(t for t in found if t not in PREFERRED_ORDER)


def read_side_topics(bag: str | Path, topics: dict[str, tuple[str, int]], pose: list[str], want_latency: bool):
    """One pass over the estimate bag's auxiliary topics.

    Returns ``{"contact": {stamp: (2,) prob}, "forces": {stamp: dict}, "receive": {topic: (stamps, log_times)}}``
    (receive times of ``/pip/joint_states`` if present, else of the pose topics; only if ``want_latency``).
    """
    wanted = [t for t in (BODY_KINEMATICS_TOPIC, CONTACT_FORCES_TOPIC) if t in topics]
    lat_topics: list[str] = []
    if want_latency:
        lat_topics = [JOINT_STATES_TOPIC] if JOINT_STATES_TOPIC in topics else list(pose)
    contact: dict[int, np.ndarray] = {}
    forces: dict[int, dict] = {}
    receive: dict[str, list] = {t: [] for t in lat_topics}
    for topic, _msgtype, log_ns, msg in bag_io.read_bag(bag, wanted + lat_topics):
        if topic in receive:
            receive[topic].append((_stamp(msg), log_ns))
        if topic == BODY_KINEMATICS_TOPIC:
            p = np.asarray(msg.contact_probability, dtype=np.float64)
            if p.shape != (2,):
                raise EvaluationError(f"{bag}: {topic}: contact_probability must have 2 entries, got {p.size}")
            contact[_stamp(msg)] = p
        elif topic == CONTACT_FORCES_TOPIC:
            feet = np.zeros(2, dtype=bool)
            for c in msg.contacts:
                f = foot_side(c.name)
                if f is not None and c.in_contact:
                    feet[f] = True
            forces[_stamp(msg)] = {"zmp": _xyz(msg.zero_moment_point), "cop": _xyz(msg.center_of_pressure),
                                   "in_contact": feet, "status": int(msg.solver_status),
                                   "grf_z": float(msg.total_force.z)}
    rec = {t: (np.array([s for s, _ in v], dtype=np.int64), np.array([r for _, r in v], dtype=np.int64))
           for t, v in receive.items() if v}
    return {"contact": contact, "forces": forces, "receive": rec}


def infer_height_m(positions: np.ndarray) -> float | None:
    """Standing height (m) of OUR skeleton whose bone lengths best fit the reference joint positions (N, 24, 3).

    Scale = sum of measured bone lengths / sum of the 1.75 m skeleton's (least squares on lengths); None if the
    positions are degenerate or the fit is poor (bones off by > 2 % after scaling).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (NUM_JOINTS, 3) or pos.shape[0] == 0 or not np.all(np.isfinite(pos)):
        return None
    base = Skeleton(DEFAULT_HEIGHT_M)
    ref_len = np.linalg.norm(base.offsets[1:], axis=1)
    meas = np.linalg.norm(pos[:, 1:] - pos[:, list(PARENTS[1:])], axis=2).mean(axis=0)
    if ref_len @ ref_len <= 0:
        return None
    s = float(meas @ ref_len / (ref_len @ ref_len))
    if not s > 0 or np.max(np.abs(meas - s * ref_len)) > 0.02 * max(float(meas.max()), 1e-9):
        return None
    h = DEFAULT_HEIGHT_M * s
    return h if 1.0 <= h <= 2.5 else None


# --- matching ------------------------------------------------------------------------------------------

def match_stamps(ref_stamps: np.ndarray, est_stamps: np.ndarray, tolerance_ns: int = 0):
    """Pair estimate frames with reference frames by stamp: ``(ref_index, est_index)`` int arrays, in estimate
    stamp order, each reference frame used at most once (first estimate wins). ``tolerance_ns = 0``: exact
    equality; otherwise the nearest reference stamp within the tolerance."""
    ref = np.asarray(ref_stamps, dtype=np.int64)
    est = np.asarray(est_stamps, dtype=np.int64)
    if tolerance_ns == 0:  # fast exact path: first occurrence of each stamp on both sides
        est_u, est_first = np.unique(est, return_index=True)
        ref_u, ref_first = np.unique(ref, return_index=True)
        _, ia, ib = np.intersect1d(ref_u, est_u, assume_unique=True, return_indices=True)
        return ref_first[ia].astype(np.int64), est_first[ib].astype(np.int64)
    order = np.argsort(ref, kind="stable")
    rs = ref[order]
    ri, ei, used = [], [], set()
    for k in np.argsort(est, kind="stable"):
        s = est[k]
        j = int(np.searchsorted(rs, s))
        best = None
        for c in (j - 1, j):
            if 0 <= c < rs.size and abs(int(rs[c]) - int(s)) <= tolerance_ns:
                if best is None or abs(int(rs[c]) - int(s)) < abs(int(rs[best]) - int(s)):
                    best = c
        if best is None or int(order[best]) in used:
            continue
        used.add(int(order[best]))
        ri.append(int(order[best]))
        ei.append(int(k))
    return np.array(ri, dtype=np.int64), np.array(ei, dtype=np.int64)


# --- physics (optional) --------------------------------------------------------------------------------

def _zmp_module():
    try:
        from pip_physics.core import zmp  # noqa: PLC0415 - optional dependency (pinocchio)
    except ImportError:
        return None
    return zmp


@lru_cache(maxsize=4)
def _humanoid(height_m: float, mass_kg: float, mass_model: str):
    from pip_physics.core.humanoid import Humanoid, HumanoidConfig  # noqa: PLC0415

    return Humanoid(HumanoidConfig(height_m=height_m, mass_kg=mass_kg, mass_model=mass_model))


def recompute_zmp(local_rot: np.ndarray, root_translation: np.ndarray, skeleton: Skeleton, fps: float,
                  mass_kg: float = DEFAULT_MASS_KG, mass_model: str = "de_leva"):
    """ZMP (N, 3) on z = 0 of a motion, from the centroidal momentum rate of the ``pip_physics`` humanoid
    (``zmp.zmp_from_trajectory``: backward finite differences at ``fps``, first sample copied; NaN in flight).

    ``mass_model="pip"`` uses the original's mass distribution (the only one whose ZMP figures compare to the
    paper's). None if pip_physics is not importable or the motion has fewer than 3 frames.
    """
    zmp = _zmp_module()
    if zmp is None or len(local_rot) < 3:
        return None
    h = _humanoid(float(skeleton.height_m), float(mass_kg), mass_model)
    n = len(local_rot)
    q = np.empty((n, h.nq))  # Humanoid.pose_to_q, vectorised over frames
    q[:, 0:3] = root_translation
    q[:, h.quat_q_index.ravel()] = matrix_to_quat(np.asarray(local_rot)).reshape(n, -1)
    return np.asarray(zmp.zmp_from_trajectory(h.model, h.data, q, 1.0 / fps), dtype=np.float64)


def contact_figures(physics_contact: np.ndarray, reference_contact: np.ndarray, grf_z: np.ndarray,
                    mass_kg: float) -> dict:
    """Support and impact figures of the physics' contacts: ``flight_in_stance_percent`` = frames where the
    reference has a foot in contact (``reference_contact`` (N, 2) bool, the ground-truth labels) but the physics
    none (``physics_contact`` (N, 2) bool), % of the reference's contact frames (walking always has a supporting
    foot); ``grf_peak_mg`` = the largest total vertical ground reaction force ``grf_z`` (N,) N over m g;
    ``grf_mean_mg`` its mean."""
    stance = np.asarray(reference_contact, bool).any(axis=1)
    flight = stance & ~np.asarray(physics_contact, bool).any(axis=1)
    mg = float(mass_kg) * 9.81
    return {"flight_in_stance_percent": 100.0 * flight.sum() / stance.sum() if stance.any() else math.nan,
            "flight_in_stance_frames": int(flight.sum()),
            "grf_peak_mg": float(np.max(grf_z) / mg) if len(grf_z) else math.nan,
            "grf_mean_mg": float(np.mean(grf_z) / mg) if len(grf_z) else math.nan}


def physics_figures(positions: np.ndarray, zmp: np.ndarray | None, cop: np.ndarray | None,
                    physics_contact: np.ndarray | None) -> dict:
    """ZMP / CoP distances to the support (m), the ZMP-CoP gap (m) and skating under the physics' contact flags."""
    out: dict[str, Any] = {}
    down = metrics.zmp_floor_contact(positions)
    if zmp is not None:
        s = metrics.support_distance(zmp[:, :2], positions, down)
        out["zmp_distance_m"], out["zmp_frames"] = s["mean_m"], s["frames"]
    if cop is not None:
        s = metrics.support_distance(cop[:, :2], positions, down)
        out["cop_distance_m"], out["cop_frames"] = s["mean_m"], s["frames"]
        if zmp is not None:
            ok = np.all(np.isfinite(zmp[:, :2]), axis=1) & np.all(np.isfinite(cop[:, :2]), axis=1)
            out["zmp_cop_distance_m"] = float(np.linalg.norm(zmp[ok, :2] - cop[ok, :2], axis=1).mean()) \
                if ok.any() else math.nan
    if physics_contact is not None:
        out["foot_skating_physics_contact_mm_per_frame"] = metrics.foot_skating(positions, physics_contact)
    return out


# --- evaluation ----------------------------------------------------------------------------------------

def _latency_figure(stamps: np.ndarray, receive: np.ndarray, topic: str, notes: list[str]):
    lat = metrics.latency(stamps, receive)
    if lat["count"] == 0:
        return None
    if np.all(receive == stamps):
        notes.append(f"{topic}: log time equals header stamp (bag written offline): no latency")
        return None
    if not (0.0 <= lat["median_ms"] < MAX_PLAUSIBLE_LATENCY_S * 1000.0):
        notes.append(f"{topic}: receive times are not on the header stamps' clock "
                     f"(median {lat['median_ms']:.0f} ms): no latency")
        return None
    return lat


def _reference_frames(ref, info: dict, include_calibration: bool, notes: list[str]):
    """Reference frames in stamp order, without the calibration prefix (stamps before the take's
    ``calibration_prefix.motion_start``, bag metadata) unless ``include_calibration``."""
    keep = np.argsort(ref.stamps, kind="stable")
    prefix = info.get("calibration_prefix") if isinstance(info, dict) else None
    start = prefix.get("motion_start") if isinstance(prefix, dict) else None
    if start is not None and not include_calibration:
        keep = keep[ref.stamps[keep] >= int(start)]
        dropped = ref.stamps.size - keep.size
        if dropped:
            notes.append(f"reference: {dropped} calibration-prefix frames left out (--include-calibration keeps them)")
        if keep.size == 0:
            raise EvaluationError("reference: no ground-truth frame after the calibration prefix")
    if np.array_equal(keep, np.arange(ref.stamps.size)):
        return ref
    return bag_io.PoseArrays(ref.stamps[keep], ref.local_rot[keep], ref.root_translation[keep],
                             ref.positions[keep], ref.joint_names)


def evaluate_bags(reference: str | Path, estimate: str | Path, *, reference_topic: str = REFERENCE_TOPIC,
                  height_m: float | None = None, stamp_offset: str | int = "none", tolerance_ms: float = 0.0,
                  want_latency: bool = True, mass_kg: float = DEFAULT_MASS_KG,
                  mass_model: str = "de_leva", include_calibration: bool = False) -> dict:
    """Evaluate every pose topic of ``estimate`` against ``reference`` (see the module docstring); JSON-ready dict.

    Raises :class:`EvaluationError` / ``bag_io.BagError`` on input problems.
    """
    notes: list[str] = []
    ref_topics = bag_io.bag_topics(reference)
    if reference_topic not in ref_topics:
        raise EvaluationError(f"{reference}: no ground truth to evaluate against: no {reference_topic} topic (bags "
                              f"of real IMU recordings, pip-convert imu, have none; topics: "
                              f"{', '.join(sorted(ref_topics))})")
    ref = bag_io.read_pose_topic(reference, reference_topic)
    info = bag_io.read_take_info(reference)
    ref = _reference_frames(ref, info, include_calibration, notes)
    if height_m is None:
        height_m = info.get("height_m")
        source = "bag metadata"
        if height_m is None:
            height_m, source = infer_height_m(ref.positions), "fitted to the reference bones"
        if height_m is None:
            height_m, source = DEFAULT_HEIGHT_M, "default"
            notes.append(f"skeleton height unknown: using {DEFAULT_HEIGHT_M} m")
    else:
        source = "--height-m"
    try:
        skeleton = Skeleton(float(height_m))
    except ValueError as exc:
        raise EvaluationError(str(exc)) from None
    fps = metrics.FPS
    if ref.stamps.size > 1:
        dt = float(np.median(np.diff(np.sort(ref.stamps)))) / 1e9
        if dt > 0 and abs(1.0 / dt - fps) > 0.02 * fps:
            notes.append(f"reference runs at {1.0 / dt:.1f} Hz, metrics assume {fps:.0f} Hz")

    est_topics = bag_io.bag_topics(estimate)
    pose = pose_topics(est_topics, reference_topic)
    if not pose:
        raise EvaluationError(f"{estimate}: no {BODY_POSE_TYPE} topic besides {reference_topic} "
                              f"(topics: {', '.join(sorted(est_topics)) or 'none'})")
    est_pose = {t: bag_io.read_pose_topic(estimate, t) for t in pose}
    side = read_side_topics(estimate, est_topics, pose, want_latency)
    if BODY_KINEMATICS_TOPIC not in est_topics:
        notes.append(f"no {BODY_KINEMATICS_TOPIC} in the estimate: no foot skating figure for the estimates")

    if stamp_offset == "none":
        offset_ns = 0
    elif stamp_offset == "auto":
        offset_ns = int(ref.stamps.min()) - min(int(p.stamps.min()) for p in est_pose.values())
    else:
        offset_ns = int(stamp_offset)
    tol_ns = int(round(tolerance_ms * 1e6))

    ref_pos = forward_kinematics(ref.local_rot, skeleton.offsets, ref.root_translation)[1]
    contact_ref_full = metrics.foot_contact_labels(ref_pos)
    physics_ok = _zmp_module() is not None
    zmp_args = {"mass_kg": mass_kg, "mass_model": mass_model}
    try:
        ref_zmp_full = recompute_zmp(ref.local_rot, ref.root_translation, skeleton, fps, **zmp_args) \
            if physics_ok else None
    except ValueError as exc:  # the humanoid's config validation (mass)
        raise EvaluationError(str(exc)) from None

    results: dict[str, dict] = {}
    for topic in pose:
        est = est_pose[topic]
        ri, ei = match_stamps(ref.stamps, est.stamps + offset_ns, tol_ns)
        if ri.size == 0:
            raise EvaluationError(
                f"{estimate}: {topic}: no header stamp matches {reference_topic} of {reference} "
                f"(estimate {est.stamps.min()}..{est.stamps.max()} ns, reference {ref.stamps.min()}.."
                f"{ref.stamps.max()} ns; see --stamp-offset / --tolerance-ms)")
        est_stamps = est.stamps[ei]
        if side["contact"]:
            prob = np.array([side["contact"].get(int(s), np.zeros(2)) for s in est_stamps])
            missing = sum(int(s) not in side["contact"] for s in est_stamps)
            if missing:
                notes.append(f"{topic}: {missing} frames without {BODY_KINEMATICS_TOPIC}: counted as no contact")
            contact_est = prob > CONTACT_PROBABILITY_THRESHOLD
        else:
            contact_est = None
        er, et = est.local_rot[ei], est.root_translation[ei]
        rr, rt = ref.local_rot[ri], ref.root_translation[ri]
        res = metrics.evaluate_motion((rr, rt), (er, et), contact_ref_full[ri], contact_est, skeleton, fps)
        res["frames_estimate"] = int(est.stamps.size)
        res["frames_reference"] = int(ref.stamps.size)
        res["gaps"] = int(np.count_nonzero(np.diff(np.sort(ri)) > 1)) + int(ri.min() > 0) \
            + int(ri.max() < ref.stamps.size - 1)
        zmp = cop = phys_contact = None
        forces = side["forces"]
        if topic == PHYSICS_POSE_TOPIC and forces and all(int(s) in forces for s in est_stamps):
            zmp = np.array([forces[int(s)]["zmp"] for s in est_stamps])
            cop = np.array([forces[int(s)]["cop"] for s in est_stamps])
            phys_contact = np.array([forces[int(s)]["in_contact"] for s in est_stamps])
            res["zmp_source"] = CONTACT_FORCES_TOPIC
            res["solver_not_ok_frames"] = sum(forces[int(s)]["status"] != 0 for s in est_stamps)
            res.update(contact_figures(phys_contact, contact_ref_full[ri],
                                       np.array([forces[int(s)]["grf_z"] for s in est_stamps]), mass_kg))
            if not np.any(np.isfinite(zmp)):
                zmp = None
        if zmp is None and physics_ok:
            zmp = recompute_zmp(er, et, skeleton, fps, **zmp_args)
            res["zmp_source"] = "recomputed" if zmp is not None else None
        if zmp is not None or cop is not None or phys_contact is not None:
            pos = forward_kinematics(er, skeleton.offsets, et)[1]
            res.update(physics_figures(pos, zmp, cop, phys_contact))
        if ref_zmp_full is not None:
            res["reference"].update(physics_figures(ref_pos[ri], ref_zmp_full[ri], None, None))
        results[topic] = res

    latency: dict[str, dict] = {}
    for topic, (stamps, receive) in side["receive"].items():
        lat = _latency_figure(stamps, receive, topic, notes)
        if lat is not None:
            latency[topic] = lat

    ref_quality = metrics.motion_quality(ref.local_rot, ref.root_translation, contact_ref_full, skeleton, fps)
    if ref_zmp_full is not None:
        ref_quality.update(physics_figures(ref_pos, ref_zmp_full, None, None))
    if not physics_ok:
        notes.append("pip_physics.core.zmp not importable: no recomputed ZMP figures")
    return {
        "reference": {"bag": str(reference), "topic": reference_topic, "frames": int(ref.stamps.size),
                      "height_m": float(height_m), "height_source": source, "metrics": ref_quality},
        "estimate": {"bag": str(estimate), "pose_topics": pose},
        "matching": {"stamp_offset_ns": offset_ns, "tolerance_ms": float(tolerance_ms)},
        "zmp_body": {"mass_kg": float(mass_kg), "mass_model": mass_model} if physics_ok else None,
        "topics": results,
        "latency": latency,
        "notes": notes,
    }


# --- output --------------------------------------------------------------------------------------------

def json_ready(x):
    """``x`` with numpy scalars/arrays as plain Python values and non-finite floats as None (JSON null)."""
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.ndarray):
        return json_ready(x.tolist())
    return x


def _fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


_ROWS = (
    ("SIP error (deg)", "sip_error_deg", "sip_error_std_deg", 2),
    ("Angular error (deg)", "angular_error_deg", "angular_error_std_deg", 2),
    ("Positional error (cm)", "positional_error_cm", "positional_error_std_cm", 2),
    ("Relative jitter (km/s^3)", "relative_jitter_km_s3", None, 3),
    ("Absolute jitter (km/s^3)", "absolute_jitter_km_s3", None, 3),
    ("Foot skating (mm/frame)", "foot_skating_mm_per_frame", None, 2),
    ("  physics contacts (mm/frame)", "foot_skating_physics_contact_mm_per_frame", None, 2),
    ("  ground-truth stance (mm/frame)", "foot_skating_gt_stance_mm_per_frame", None, 2),
    ("Penetration mean (mm)", "penetration_mean_mm", None, 2),
    ("Penetration max (mm)", "penetration_max_mm", None, 2),
    ("Translation error end (m)", "translation_error_end_m", None, 3),
    ("Translation error mean (m)", "translation_error_mean_m", None, 3),
    ("ZMP distance (m)", "zmp_distance_m", None, 3),
    ("CoP distance (m)", "cop_distance_m", None, 3),
    ("ZMP-CoP distance (m)", "zmp_cop_distance_m", None, 3),
    ("End error / path (%)", "translation_drift_end_percent", None, 1),
    ("No contact in GT stance (%)", "flight_in_stance_percent", None, 2),
    ("GRF peak (m g)", "grf_peak_mg", None, 2),
)


def format_table(result: dict) -> str:
    """Readable table: one column per evaluated topic plus the reference's own figures."""
    topics = list(result["topics"])
    cols = topics + ["reference"]
    ref_row = result["reference"]["metrics"]

    def cell(topic: str, key: str, std_key: str | None, digits: int) -> str:
        d = ref_row if topic == "reference" else result["topics"][topic]
        v = d.get(key)
        s = _fmt(v, digits)
        if std_key is not None and s != "-":
            s += f" ± {_fmt(d.get(std_key), digits)}"
        return s

    rows = [["", *cols]]
    rows.append(["frames matched", *[str(result["topics"][t]["frames"]) for t in topics],
                 str(result["reference"]["frames"])])
    for label, key, std_key, digits in _ROWS:
        vals = [cell(t, key, std_key, digits) for t in cols]
        if any(v != "-" for v in vals):
            rows.append([label, *vals])
    drift = []
    for t in topics:
        d = result["topics"][t]["translation_drift"]
        w, p = d.get("longest_window_m"), d.get("longest_window_percent")
        drift.append("-" if w is None else f"{_fmt(p, 1)} % @ {w:g} m")
    rows.append(["Translation drift", *drift, "-"])
    widths = [max(len(r[i]) for r in rows if i < len(r)) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
             for r in rows]
    head = (f"reference {result['reference']['bag']} ({result['reference']['topic']}, "
            f"height {result['reference']['height_m']:.3f} m: {result['reference']['height_source']})\n"
            f"estimate  {result['estimate']['bag']}")
    tail = "".join(f"\nlatency {topic}: median {_fmt(lat['median_ms'], 1)} ms, p99 {_fmt(lat['p99_ms'], 1)} ms, "
                   f"max {_fmt(lat['max_ms'], 1)} ms over {lat['count']} messages"
                   for topic, lat in result["latency"].items())
    tail += "".join(f"\nnote: {n}" for n in result["notes"])
    return head + "\n" + "\n".join(lines) + tail


# --- command line ----------------------------------------------------------------------------------------

def _offset_arg(text: str):
    if text in ("none", "auto"):
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError("must be 'none', 'auto' or an integer number of nanoseconds") from None


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    doc = __doc__.split("\n", 1)
    ap = argparse.ArgumentParser(prog="pip-evaluate", description=doc[0].split(": ", 1)[1],
                                 epilog=doc[1].split("\n\n", 1)[1].replace("``", ""),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reference", required=True, help="bag with the ground truth (pip-convert output)")
    ap.add_argument("--estimate", required=True, help="bag with the estimated pose topics (pip-process / record)")
    ap.add_argument("--json", metavar="OUT", help="write the full result as JSON here")
    ap.add_argument("--reference-topic", default=REFERENCE_TOPIC, help=f"default {REFERENCE_TOPIC}")
    ap.add_argument("--height-m", type=float, default=None,
                    help="skeleton height (m); default: the reference bag's metadata, else fitted to its bones")
    ap.add_argument("--stamp-offset", type=_offset_arg, default="none",
                    help="ns added to estimate header stamps before matching, or 'auto' (align the first "
                         "stamps); default none (stamps already equal the reference's)")
    ap.add_argument("--tolerance-ms", type=float, default=0.0,
                    help="pair with the nearest reference stamp within this many ms (default 0: exact)")
    ap.add_argument("--no-latency", action="store_true", help="skip the latency figures")
    ap.add_argument("--include-calibration", action="store_true",
                    help="also evaluate the reference frames of the bag's calibration prefix (T-pose etc.)")
    ap.add_argument("--mass-kg", type=float, default=DEFAULT_MASS_KG,
                    help=f"body mass for the recomputed ZMP, kg (default {DEFAULT_MASS_KG:g})")
    ap.add_argument("--mass-model", choices=("de_leva", "pip"), default="de_leva",
                    help="mass distribution for the recomputed ZMP; 'pip' (the original's) compares to the paper")
    args = ap.parse_args(argv)
    if args.tolerance_ms < 0:
        ap.error("--tolerance-ms must be >= 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        result = evaluate_bags(args.reference, args.estimate, reference_topic=args.reference_topic,
                               height_m=args.height_m, stamp_offset=args.stamp_offset,
                               tolerance_ms=args.tolerance_ms, want_latency=not args.no_latency,
                               mass_kg=args.mass_kg, mass_model=args.mass_model,
                               include_calibration=args.include_calibration)
    except (EvaluationError, bag_io.BagError) as exc:
        print(f"pip-evaluate: error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line
        return 2
    print(format_table(result))
    if args.json:
        try:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(json_ready(result), indent=2, allow_nan=False) + "\n")
        except OSError as exc:
            print(f"pip-evaluate: error: cannot write {args.json}: {exc}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
