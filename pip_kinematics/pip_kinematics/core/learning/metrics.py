"""Kinematics-only evaluation metrics (pure numpy), on motions of OUR skeleton (docs/kinematics.md#evaluation-metrics).

A motion is ``local_rot`` (N, 24, 3, 3) joint rotations relative to the parent (root: relative to world) and
``root_translation`` (N, 3) world pelvis position (m), at 60 Hz, world REP 103 with the floor at z = 0.
Functions take arrays; :func:`evaluate_motion` takes two motions (a ``MotionSequence`` or anything with
``local_rot`` / ``root_translation`` attributes, or a ``(local_rot, root_translation)`` pair).

The paper's metrics follow docs/kinematics.md#evaluation-metrics and #translation-error:

* **Reduced setting** (SIP, angular, positional error, relative jitter): on BOTH motions the local rotations of
  ``IGNORED_JOINTS`` (root included) are set to identity and the translation dropped, so "global" means
  root-relative and the root is aligned (at the origin, identity orientation).
* Per sequence a pose error is the mean over frames and joints; it comes with the mean over joints of the std over
  frames (population std, ``ddof=0``; the paper does not state the estimator -- at 600 frames the two differ by
  0.08 %). Averaging over sequences is :func:`aggregate`'s job.

Ours (docs/kinematics.md#our-metrics): translation drift per travelled-distance window, foot skating, penetration,
latency, and the distance of a ZMP / CoP to the support (the ZMP itself is computed in ``pip_physics.core``; this
package never imports it).

Units are in every name: deg, cm, mm, m, km/s^3, ms.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from pip_kinematics.core.body.rotations import geodesic_angle
from pip_kinematics.core.body.skeleton import FOOT_JOINTS, IGNORED_JOINTS, NUM_JOINTS, SIP_JOINTS, Skeleton, forward_kinematics

__all__ = [
    "FPS", "CONTACT_LABEL_THRESHOLD_M", "FOOT_RADIUS_M", "ANKLE_JOINTS",
    "reduced_local_rotations", "sip_error", "angular_error", "positional_error",
    "jitter", "relative_jitter", "absolute_jitter",
    "translation_drift", "translation_error",
    "foot_contact_labels", "foot_skating", "contact_point_positions", "penetration",
    "latency", "point_to_support_distance", "zmp_floor_contact", "support_distance",
    "evaluate_motion", "motion_quality", "aggregate",
]

FPS = 60.0
#: Ground-truth contact label threshold: a foot joint moving less than this per 60 Hz frame is in contact (m).
CONTACT_LABEL_THRESHOLD_M = 0.008
#: Foot radius subtracted from the ZMP-to-support distance (m), docs/kinematics.md#zmp-distance.
FOOT_RADIUS_M = 0.1
#: The ankle bodies carrying ``Skeleton.foot_contact_points`` (left, right).
ANKLE_JOINTS: tuple[int, int] = (7, 8)


# --- helpers ------------------------------------------------------------------------------------------

def _check_rot(local_rot, name: str = "local_rot") -> np.ndarray:
    r = np.asarray(local_rot, dtype=np.float64)
    if r.ndim != 4 or r.shape[1:] != (NUM_JOINTS, 3, 3):
        raise ValueError(f"{name} must be (N, 24, 3, 3), got {r.shape}")
    return r


def _check_pair(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    p, g = _check_rot(pred, "predicted local_rot"), _check_rot(gt, "ground-truth local_rot")
    if p.shape != g.shape:
        raise ValueError(f"predicted and ground-truth motions differ in length: {p.shape[0]} vs {g.shape[0]}")
    return p, g


def _check_trans(trans, n: int, name: str = "root_translation") -> np.ndarray:
    t = np.asarray(trans, dtype=np.float64)
    if t.shape != (n, 3):
        raise ValueError(f"{name} must be ({n}, 3), got {t.shape}")
    return t


def _mean_std(err: np.ndarray) -> tuple[float, float]:
    """``err`` (N, J): (mean over all, mean over joints of the std over frames); NaN for no frames."""
    if err.shape[0] == 0:
        return math.nan, math.nan
    return float(err.mean()), float(err.std(axis=0).mean())


def reduced_local_rotations(local_rot) -> np.ndarray:
    """Copy of ``local_rot`` (N, 24, 3, 3) with the ignored joints' local rotations (root included) = identity."""
    r = _check_rot(local_rot).copy()
    r[:, list(IGNORED_JOINTS)] = np.eye(3)
    return r


def _reduced_fk(local_rot, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    return forward_kinematics(reduced_local_rotations(local_rot), skeleton.offsets)


# --- pose errors (reduced setting) ----------------------------------------------------------------------

def _global_angle_errors(pred_local, gt_local, joints) -> np.ndarray:
    p, g = _check_pair(pred_local, gt_local)
    gp = forward_kinematics(reduced_local_rotations(p), np.zeros((NUM_JOINTS, 3)))[0]
    gg = forward_kinematics(reduced_local_rotations(g), np.zeros((NUM_JOINTS, 3)))[0]
    j = list(joints)
    return np.degrees(geodesic_angle(gp[:, j], gg[:, j]))


def sip_error(pred_local, gt_local) -> tuple[float, float]:
    """SIP error (deg): mean geodesic angle between predicted and GT global rotations of SIP_JOINTS (1, 2, 16, 17).

    Reduced setting (ignored joints, root included, set to identity on both). Returns ``(mean, std)`` where std is
    the mean over the 4 joints of the std over frames.
    """
    return _mean_std(_global_angle_errors(pred_local, gt_local, SIP_JOINTS))


def angular_error(pred_local, gt_local) -> tuple[float, float]:
    """Angular error (deg): as :func:`sip_error` over all 24 joints (the root contributes 0 after alignment)."""
    return _mean_std(_global_angle_errors(pred_local, gt_local, range(NUM_JOINTS)))


def positional_error(pred_local, gt_local, skeleton: Skeleton) -> tuple[float, float]:
    """Positional error (cm): mean distance of the 24 joints, root aligned (reduced setting, no translation).

    Returns ``(mean, std)`` (std: mean over joints of the std over frames).
    """
    p, g = _check_pair(pred_local, gt_local)
    pp, pg = _reduced_fk(p, skeleton)[1], _reduced_fk(g, skeleton)[1]
    return _mean_std(100.0 * np.linalg.norm(pp - pg, axis=-1))


# --- jitter -------------------------------------------------------------------------------------------

def jitter(positions, fps: float = FPS) -> float:
    """Mean jerk magnitude (km/s^3) of joint trajectories ``positions`` (N, J, 3) in m.

    Mean over frames t = 0..N-4 and the J joints of |p(t+3) - 3 p(t+2) + 3 p(t+1) - p(t)| * fps^3 / 1000.
    NaN for fewer than 4 frames.
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"positions must be (N, J, 3), got {p.shape}")
    if p.shape[0] < 4:
        return math.nan
    jerk = p[3:] - 3.0 * p[2:-1] + 3.0 * p[1:-2] - p[:-3]
    return float(np.linalg.norm(jerk, axis=-1).mean() * fps ** 3 / 1000.0)


def relative_jitter(pred_local, skeleton: Skeleton, fps: float = FPS) -> float:
    """Relative jitter (km/s^3): :func:`jitter` of the predicted 24 joints in the reduced, root-aligned setting."""
    return jitter(_reduced_fk(pred_local, skeleton)[1], fps)


def absolute_jitter(pred_local, pred_translation, skeleton: Skeleton, fps: float = FPS) -> float:
    """Absolute jitter (km/s^3): :func:`jitter` of the full predicted pose (nothing zeroed, real root orientation)
    with the predicted root translation, i.e. global joint positions."""
    r = _check_rot(pred_local)
    t = _check_trans(pred_translation, r.shape[0])
    return jitter(forward_kinematics(r, skeleton.offsets, t)[1], fps)


# --- translation ----------------------------------------------------------------------------------------

def translation_drift(gt_translation, pred_translation, windows_m: Sequence[float] | None = None) -> dict:
    """Translation error against travelled distance (docs/kinematics.md#translation-error; PIP Fig. 3).

    ``gt_translation``, ``pred_translation`` (N, 3) root positions (m). The GT travelled path is the cumulative 3D
    length L(t) of the GT root trajectory. For a window W (m of GT path), each start frame s is paired with the
    first end frame e where L(e) - L(s) >= W (a two-pointer scan); pairs are kept with unique end frames, each end
    keeping its LATEST start (the pair whose path is closest to W; starts that share an end only differ by frames
    where the subject stood still). Per pair the error is
    |Δtran_GT - Δtran_pred| / (L(e) - L(s)) * W  (m, i.e. normalised to exactly W metres of path).

    ``windows_m`` default: 1, 2, ... up to the longest whole metre the take allows (floor of the GT path length).
    Returns ``{"path_length_m", "per_window": {"<W>": {"window_m", "error_m", "error_percent", "pairs"}},
    "longest_window_m", "longest_window_percent"}`` (per-window error = mean over pairs; % = error_m / W * 100;
    the longest window is the largest W with at least one pair, None when the path is shorter than 1 m or than
    every window given).
    """
    g = np.asarray(gt_translation, dtype=np.float64)
    p = _check_trans(pred_translation, g.shape[0], "pred_translation")
    _check_trans(g, g.shape[0], "gt_translation")
    n = g.shape[0]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(g, axis=0), axis=1))]) if n else np.zeros(0)
    total = float(cum[-1]) if n else 0.0
    if windows_m is None:
        windows_m = [float(w) for w in range(1, int(math.floor(total + 1e-9)) + 1)]
    out: dict = {"path_length_m": total, "per_window": {}, "longest_window_m": None, "longest_window_percent": None}
    for w in windows_m:
        w = float(w)
        if not w > 0:
            raise ValueError(f"windows must be positive, got {w}")
        # first end e for each start s with cum[e] - cum[s] >= W (monotone: same as the two-pointer scan)
        ends = np.searchsorted(cum, cum + w - 1e-9, side="left")
        starts = np.arange(n)
        ok = ends < n
        starts, ends = starts[ok], ends[ok]
        if starts.size == 0:
            continue
        last = np.r_[ends[1:] != ends[:-1], True]  # latest start of each unique end
        s, e = starts[last], ends[last]
        path = cum[e] - cum[s]
        err = np.linalg.norm((g[e] - g[s]) - (p[e] - p[s]), axis=1) / path * w
        key = f"{w:g}"
        out["per_window"][key] = {"window_m": w, "error_m": float(err.mean()),
                                  "error_percent": float(err.mean() / w * 100.0), "pairs": int(s.size)}
        if out["longest_window_m"] is None or w > out["longest_window_m"]:
            out["longest_window_m"] = w
            out["longest_window_percent"] = out["per_window"][key]["error_percent"]
    return out


def translation_error(gt_translation, pred_translation) -> dict:
    """Root translation error (m) with both trajectories started at the same point (first frame aligned).

    ``{"mean_m": mean over frames, "end_m": at the last frame, "max_m"}`` of |(g(t)-g(0)) - (p(t)-p(0))|.
    """
    g = np.asarray(gt_translation, dtype=np.float64)
    p = _check_trans(pred_translation, g.shape[0], "pred_translation")
    if g.shape[0] == 0:
        return {"mean_m": math.nan, "end_m": math.nan, "max_m": math.nan}
    d = np.linalg.norm((g - g[0]) - (p - p[0]), axis=1)
    return {"mean_m": float(d.mean()), "end_m": float(d[-1]), "max_m": float(d.max())}


# --- feet -----------------------------------------------------------------------------------------------

def foot_contact_labels(positions, threshold_m: float = CONTACT_LABEL_THRESHOLD_M) -> np.ndarray:
    """Ground-truth contact labels (N, 2) bool (left, right) from global joint positions (N, 24, 3), m.

    A foot (FOOT_JOINTS 10/11) is in contact at frame t >= 1 if its 3D displacement since t-1 is below
    ``threshold_m`` (0.008 m per 60 Hz frame, docs/kinematics.md#training-data-synthesis); frame 0 copies frame 1
    (no previous frame); a single frame is in contact. The same rule as the training labels
    (``synthesis.make_labels``, tested equal).
    """
    pos = np.asarray(positions, dtype=np.float64)
    feet = pos[:, list(FOOT_JOINTS)]
    n = feet.shape[0]
    lab = np.ones((n, 2), dtype=bool)
    if n >= 2:
        lab[1:] = np.linalg.norm(np.diff(feet, axis=0), axis=-1) < threshold_m
        lab[0] = lab[1]
    return lab


def foot_skating(positions, contact) -> float:
    """Foot skating (mm/frame): mean horizontal (xy) speed of the foot joints 10/11 on frames flagged in contact.

    ``positions`` (N, 24, 3) global joint positions (m); ``contact`` (N, 2) bool (left, right). The speed at frame
    t >= 1 is |xy(t) - xy(t-1)|; the mean is over all (frame, foot) pairs with ``contact[t, foot]``. NaN if none.
    """
    pos = np.asarray(positions, dtype=np.float64)
    c = np.asarray(contact, dtype=bool)
    if c.shape != (pos.shape[0], 2):
        raise ValueError(f"contact must be ({pos.shape[0]}, 2) bool, got {c.shape}")
    if pos.shape[0] < 2:
        return math.nan
    feet = pos[:, list(FOOT_JOINTS), :2]
    speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * 1000.0  # (N-1, 2), mm/frame
    sel = c[1:]
    return float(speed[sel].mean()) if sel.any() else math.nan


def contact_point_positions(global_rot, positions, skeleton: Skeleton) -> np.ndarray:
    """World positions (N, 8, 3) of the sole contact points: the 4 of the left ankle body, then the 4 of the right.

    ``global_rot`` (N, 24, 3, 3), ``positions`` (N, 24, 3) from forward kinematics; the points are
    ``Skeleton.foot_contact_points`` (ankle frame) transformed by the global ankle rotation and position.
    """
    gr = np.asarray(global_rot, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    pts = []
    for a in ANKLE_JOINTS:
        local = skeleton.foot_contact_points[a]  # (4, 3)
        pts.append(np.einsum("nij,kj->nki", gr[:, a], local) + pos[:, a, None, :])
    return np.concatenate(pts, axis=1)


def penetration(global_rot, positions, skeleton: Skeleton) -> dict:
    """Floor penetration (mm) of the sole contact points (:func:`contact_point_positions`) below z = 0.

    Per frame the depth is that of the deepest point (0 when no point is below the floor); returns
    ``{"mean_mm": mean over frames, "max_mm": max over frames, "frames_fraction": share of frames with depth > 0}``.
    """
    z = contact_point_positions(global_rot, positions, skeleton)[..., 2]
    if z.shape[0] == 0:
        return {"mean_mm": math.nan, "max_mm": math.nan, "frames_fraction": math.nan}
    depth = np.maximum(0.0, -z.min(axis=1)) * 1000.0
    return {"mean_mm": float(depth.mean()), "max_mm": float(depth.max()), "frames_fraction": float((depth > 0).mean())}


# --- latency --------------------------------------------------------------------------------------------

def latency(header_stamps_ns, receive_ns) -> dict:
    """Latency (ms) = receive time - header stamp, both in ns on the same clock.

    Returns ``{"median_ms", "p99_ms", "max_ms", "mean_ms", "count"}`` (NaN figures and count 0 for no samples).
    """
    h = np.asarray(header_stamps_ns, dtype=np.int64)
    r = np.asarray(receive_ns, dtype=np.int64)
    if h.shape != r.shape or h.ndim != 1:
        raise ValueError(f"stamps and receive times must be equal-length 1-D arrays, got {h.shape}, {r.shape}")
    if h.size == 0:
        return {"median_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan, "mean_ms": math.nan, "count": 0}
    lat = (r - h).astype(np.float64) / 1e6
    return {"median_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max()), "mean_ms": float(lat.mean()), "count": int(lat.size)}


# --- ZMP / CoP distance to the support ------------------------------------------------------------------

def point_to_support_distance(point_xy, left_xy, right_xy, contact, foot_radius_m: float = FOOT_RADIUS_M):
    """Per-frame distance (m) of a floor point (ZMP or CoP) to the support, docs/kinematics.md#zmp-distance steps 2-3.

    ``point_xy``, ``left_xy``, ``right_xy`` (N, 2) on the floor plane (x, y of REP 103; the paper's x-z);
    ``contact`` (N, 2) bool (left, right). Both feet down: distance to the segment between the two foot points;
    one foot down: distance to that foot point; then minus ``foot_radius_m``, clamped at >= 0. Frames with no foot
    down, or a non-finite point, give NaN (not counted).
    """
    q = np.asarray(point_xy, dtype=np.float64)
    a = np.asarray(left_xy, dtype=np.float64)
    b = np.asarray(right_xy, dtype=np.float64)
    c = np.asarray(contact, dtype=bool)
    n = q.shape[0]
    if q.shape != (n, 2) or a.shape != (n, 2) or b.shape != (n, 2) or c.shape != (n, 2):
        raise ValueError("point, feet and contact must be (N, 2) arrays of one length")
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.where(den > 1e-12, np.einsum("ij,ij->i", q - a, ab) / np.where(den > 1e-12, den, 1.0), 0.0)
    seg = np.linalg.norm(q - (a + np.clip(t, 0.0, 1.0)[:, None] * ab), axis=1)
    d = np.full(n, np.nan)
    both, left, right = c[:, 0] & c[:, 1], c[:, 0] & ~c[:, 1], ~c[:, 0] & c[:, 1]
    d[both] = seg[both]
    d[left] = np.linalg.norm(q - a, axis=1)[left]
    d[right] = np.linalg.norm(q - b, axis=1)[right]
    d = np.maximum(d - foot_radius_m, 0.0)
    d[~np.all(np.isfinite(q), axis=1)] = np.nan
    return d


def zmp_floor_contact(positions, first: int = 2, last: int = 30, margin_m: float = 0.01) -> np.ndarray:
    """Feet "down" (N, 2) bool for the ZMP distance, as docs/kinematics.md#zmp-distance step 1.

    Floor height = mean height of the foot joints 10/11 (both) over frames ``first``..``last-1`` (the paper's frames
    2-29), plus ``margin_m``; a foot is down when its joint is at or below it. ``positions`` (N, 24, 3), m. Takes
    shorter than ``last`` frames use what they have.
    """
    pos = np.asarray(positions, dtype=np.float64)
    z = pos[:, list(FOOT_JOINTS), 2]
    ref = z[first:last] if z.shape[0] > first else z
    floor = float(ref.mean()) + margin_m if ref.size else 0.0
    return z <= floor


def support_distance(point_xy, positions, contact, foot_radius_m: float = FOOT_RADIUS_M) -> dict:
    """Mean distance (m) of ``point_xy`` (N, 2) to the support given by the foot joints 10/11 of ``positions``
    (N, 24, 3) and ``contact`` (N, 2): :func:`point_to_support_distance` averaged over the counted frames.

    Returns ``{"mean_m", "frames": counted frames}`` (mean NaN when no frame counts).
    """
    pos = np.asarray(positions, dtype=np.float64)
    d = point_to_support_distance(point_xy, pos[:, FOOT_JOINTS[0], :2], pos[:, FOOT_JOINTS[1], :2], contact,
                                  foot_radius_m)
    ok = np.isfinite(d)
    return {"mean_m": float(d[ok].mean()) if ok.any() else math.nan, "frames": int(ok.sum())}


# --- assembly ---------------------------------------------------------------------------------------------

def _motion_arrays(m) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(m, "local_rot") and hasattr(m, "root_translation"):
        r, t = m.local_rot, m.root_translation
    else:
        r, t = m
    r = _check_rot(r)
    return r, _check_trans(t, r.shape[0])


def motion_quality(local_rot, root_translation, contact, skeleton: Skeleton, fps: float = FPS) -> dict:
    """Plausibility figures of ONE motion (no reference needed): absolute jitter, foot skating, penetration.

    ``contact`` (N, 2) bool or None (skating then None). Keys: ``absolute_jitter_km_s3``,
    ``foot_skating_mm_per_frame``, ``penetration_mean_mm``, ``penetration_max_mm``.
    """
    r = _check_rot(local_rot)
    t = _check_trans(root_translation, r.shape[0])
    return _quality(*forward_kinematics(r, skeleton.offsets, t), contact, skeleton, fps)


def _quality(gr, pos, contact, skeleton: Skeleton, fps: float) -> dict:
    """:func:`motion_quality` from the motion's global rotations and joint positions (forward kinematics)."""
    pen = penetration(gr, pos, skeleton)
    return {
        "absolute_jitter_km_s3": jitter(pos, fps),
        "foot_skating_mm_per_frame": None if contact is None else foot_skating(pos, contact),
        "penetration_mean_mm": pen["mean_mm"],
        "penetration_max_mm": pen["max_mm"],
    }


def evaluate_motion(reference, estimate, contact_ref, contact_est, skeleton: Skeleton, fps: float = FPS) -> dict:
    """All per-sequence kinematic metrics of ``estimate`` against ``reference`` (frame-aligned, same length).

    ``reference``/``estimate``: a ``MotionSequence`` (or any object with ``local_rot``/``root_translation``) or a
    ``(local_rot, root_translation)`` pair; ``contact_ref``/``contact_est``: (N, 2) bool foot contact signals
    (GT labels, resp. C_F probability > 0.5), or None to give ``contact_ref`` = :func:`foot_contact_labels` of the
    reference and no skating figure for the estimate.

    Returns a flat dict (JSON-ready floats; NaN where undefined): ``frames``, ``sip_error_deg``,
    ``sip_error_std_deg``, ``angular_error_deg``, ``angular_error_std_deg``, ``positional_error_cm``,
    ``positional_error_std_cm``, ``relative_jitter_km_s3``, ``absolute_jitter_km_s3``,
    ``foot_skating_mm_per_frame``, ``foot_skating_gt_stance_mm_per_frame`` (the estimate's skating on the
    frames ``contact_ref`` puts in contact: C_F's signal counts a foot held in the air while C_F calls it down as
    not skating, the truth's stance does not), ``penetration_mean_mm``, ``penetration_max_mm``,
    ``translation_error_mean_m``, ``translation_error_end_m``, ``translation_drift`` (:func:`translation_drift`'s dict),
    ``translation_drift_end_percent`` (the end error over the ground truth's path length, %; a split's figure sums
    the end errors and the path lengths over its takes), and ``reference``: the
    reference's own :func:`motion_quality` (absolute jitter, skating with ``contact_ref``, penetration).
    """
    rr, rt = _motion_arrays(reference)
    er, et = _motion_arrays(estimate)
    if rr.shape[0] != er.shape[0]:
        raise ValueError(f"reference and estimate differ in length: {rr.shape[0]} vs {er.shape[0]} frames")
    ref_gr, ref_pos = forward_kinematics(rr, skeleton.offsets, rt)
    if contact_ref is None:
        contact_ref = foot_contact_labels(ref_pos)
    sip, sip_sd = sip_error(er, rr)
    ang, ang_sd = angular_error(er, rr)
    pos, pos_sd = positional_error(er, rr, skeleton)
    est_gr, est_pos = forward_kinematics(er, skeleton.offsets, et)
    quality = _quality(est_gr, est_pos, contact_est, skeleton, fps)
    terr = translation_error(rt, et)
    drift = translation_drift(rt, et)
    out = {
        "frames": int(rr.shape[0]),
        "sip_error_deg": sip, "sip_error_std_deg": sip_sd,
        "angular_error_deg": ang, "angular_error_std_deg": ang_sd,
        "positional_error_cm": pos, "positional_error_std_cm": pos_sd,
        "relative_jitter_km_s3": relative_jitter(er, skeleton, fps),
        **quality,
        "foot_skating_gt_stance_mm_per_frame": foot_skating(est_pos, contact_ref),
        "translation_error_mean_m": terr["mean_m"],
        "translation_error_end_m": terr["end_m"],
        "translation_drift": drift,
        "translation_drift_end_percent": (100.0 * terr["end_m"] / drift["path_length_m"]
                                          if drift["path_length_m"] > 0 else math.nan),
        "reference": _quality(ref_gr, ref_pos, contact_ref, skeleton, fps),
    }
    return out


def _mean_of(values: list):
    """Mean of a list of leaves: numbers (NaN/None skipped) or nested dicts (recursively, key by key)."""
    present = [v for v in values if v is not None]
    if not present:
        return None
    if all(isinstance(v, Mapping) for v in present):
        keys: list = []
        for v in present:
            keys.extend(k for k in v if k not in keys)
        return {k: _mean_of([v.get(k) for v in present]) for k in keys}
    numeric = [v for v in present if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)]
    if len(numeric) < len(present):  # labels such as a ZMP source: kept when every sequence agrees
        return present[0] if all(v == present[0] for v in present) else None
    nums = [float(v) for v in numeric if math.isfinite(float(v))]
    return float(np.mean(nums)) if nums else math.nan


def aggregate(results: Iterable[Mapping]) -> dict:
    """Mean over sequences of per-sequence metric dicts (the paper's protocol: per sequence, then over sequences).

    Numeric leaves are averaged over the sequences that define them (None/NaN skipped; nested dicts such as the
    per-window drift are averaged key by key, so a window only some takes reach is averaged over those). Counts
    (``frames``, ``pairs``) become means too; other leaves (strings) are kept when all sequences agree, else None;
    ``num_sequences`` is added.
    """
    results = list(results)
    out = _mean_of(results) or {}
    out["num_sequences"] = len(results)
    return out
