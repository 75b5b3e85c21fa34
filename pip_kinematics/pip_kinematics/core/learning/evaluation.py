"""Evaluation of the kinematics networks on a dataset-cache split (the model card's figures; the command line,
``pip-evaluate-split``, is :mod:`pip_kinematics.tools.evaluate_split`).

Protocol (docs/kinematics.md#live-and-offline-protocol, #evaluation-metrics): synthetic IMUs of each take (no
noise), offline processing seeded from the first ground-truth frame (learned initialisation;
``learned_init=False`` starts every LSTM from zero state, the paper's "w/o learning-init" ablation), metrics of
:mod:`.metrics` per take, then the mean over takes per activity class and over all takes.

Baseline ("mean training pose, root orientation from the pelvis IMU"): every frame gets the chordal mean of the
TRAIN split's local joint rotations (per joint, projected back onto SO(3)) and the pelvis IMU orientation as
root; its translation stays at the first ground-truth frame.

Root translation of the kinematics-only estimate (the paper's "without physics" row): the estimated world
pelvis velocity integrated from the first ground-truth position, :func:`integrate_root_velocity`.
"""
from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Sequence

import numpy as np

from pip_kinematics.core.body import root_translation
from pip_kinematics.core.data.cache import CachedTake, load_cache
from pip_kinematics.core.data.imu_errors import apply_imu_errors
from pip_kinematics.core.learning.metrics import aggregate, evaluate_motion, foot_contact_labels, positional_error
from pip_kinematics.core.body.rotations import project_to_so3
from pip_kinematics.core.body.skeleton import FOOT_JOINTS, NUM_JOINTS, Skeleton, forward_kinematics

__all__ = ["mean_training_pose", "baseline_motion", "integrate_root_velocity", "estimate_take",
           "evaluate_split", "initialisation_study", "format_table"]

REPORTED = ("sip_error_deg", "angular_error_deg", "positional_error_cm", "relative_jitter_km_s3",
            "absolute_jitter_km_s3", "foot_skating_mm_per_frame", "penetration_mean_mm",
            "translation_error_end_m")


def mean_training_pose(takes: Iterable[CachedTake]) -> np.ndarray:
    """Chordal mean (24, 3, 3) of the local rotations over every frame of ``takes`` (root row included)."""
    acc = np.zeros((NUM_JOINTS, 3, 3))
    for t in takes:
        acc += np.asarray(t["local_rot"], dtype=np.float64).sum(axis=0)
    return project_to_so3(acc)


def baseline_motion(take: CachedTake, mean_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The baseline's (local_rot (N, 24, 3, 3), root_translation (N, 3)) for one take."""
    n = take.num_frames
    local = np.broadcast_to(mean_pose, (n, NUM_JOINTS, 3, 3)).copy()
    local[:, 0] = take["orientation"][:, 5]
    trans = np.broadcast_to(np.asarray(take["root_translation"][0], np.float64), (n, 3)).copy()
    return local, trans


def integrate_root_velocity(root_velocity_world: np.ndarray, start: np.ndarray, dt: float,
                            feet: np.ndarray | None = None, contact_probability: np.ndarray | None = None,
                            fusion: root_translation.FootFusion | None = root_translation.FootFusion()) -> np.ndarray:
    """Pelvis positions (N, 3) from world pelvis velocities (N, 3) m/s on a regular ``dt`` (s) grid, fused with the
    root-relative foot positions ``feet`` (N, 2, 3) m and ``contact_probability`` (N, 2) when given
    (:mod:`.root_translation`'s rule, as the kinematics stage)."""
    v = np.asarray(root_velocity_world, dtype=np.float64)
    return root_translation.integrate(root_translation.grid_stamps(len(v), 1.0 / dt), v, start, max_gap_s=2.0 * dt,
                                      feet=feet, contact_probability=contact_probability, fusion=fusion)


def estimate_take(estimator, take: CachedTake, *, learned_init: bool = True, imu_errors=None, seed: int = 0):
    """Offline kinematics of one take: (local_rot (N, 24, 3, 3), root_translation (N, 3), contact prob (N, 2)).
    ``imu_errors`` (an :class:`~pip_kinematics.core.data.imu_errors.ImuErrorModel`): its readings get one draw of
    that model, seeded by ``seed`` and the take's name as ``pip-convert --imu-noise`` seeds it."""
    import torch

    from pip_kinematics.core.nets.estimator import _OUTPUT_FIELDS, KinematicsOutput
    from pip_kinematics.core.nets.network_io import network_input

    ori = np.asarray(take["orientation"], np.float64)
    acc = np.asarray(take["free_acceleration"], np.float64)
    if imu_errors is not None and not imu_errors.is_zero:
        ori, acc = apply_imu_errors(ori, acc, imu_errors, fps=take.fps,
                                    rng=np.random.default_rng([int(seed) % 2**32, *take.name.encode()]))
    if learned_init:
        out = estimator.run_sequence(ori, acc, init_local_rot=np.asarray(take["local_rot"][0], np.float64))
    else:  # zero LSTM states everywhere: the "w/o learning-init" ablation
        x = network_input(torch.as_tensor(ori, dtype=estimator.dtype), torch.as_tensor(acc, dtype=estimator.dtype))
        with torch.inference_mode():
            raw, _ = estimator.stack.forward_sequence(x.unsqueeze(0), None, None)
        out = KinematicsOutput(*[raw[n][0].cpu().numpy().astype(np.float64) for n in _OUTPUT_FIELDS])
    _, rel = forward_kinematics(out.local_rot, estimator.skeleton.offsets)
    trans = integrate_root_velocity(out.joint_velocity[:, 0], take["root_translation"][0], 1.0 / take.fps,
                                    rel[:, list(FOOT_JOINTS)], out.contact_probability)
    return out.local_rot, trans, out.contact_probability


def _contact_ref(take: CachedTake, sk: Skeleton) -> np.ndarray:
    return np.asarray(take["contact"]) > 0.5


def evaluate_split(cache_dir: str, weights: str, *, split: str | tuple[str, ...] = "test", learned_init: bool = True,
                   baseline: bool = True, threads: int = 1, only: str | Sequence[str] | None = None,
                   imu_errors=None, seed: int = 0) -> dict:
    """Per-take and per-class metrics of the networks (and of the baseline) on ``split`` of the cache (one split
    or several); ``only``: glob(s) on take ids (e.g. a source left out of training, ``pip-train --exclude``);
    ``imu_errors``: the networks read one seeded draw of that error model per take (:func:`estimate_take`).
    Augmented copies (mirrors, holds, warps, bodies) are never evaluated."""
    import fnmatch

    from pip_kinematics.core.nets.estimator import KinematicsEstimator

    globs = [only] if isinstance(only, str) else list(only or [])
    test = [t for t in load_cache(cache_dir, split=split)
            if not (t.entry.get("mirror_of") or t.entry.get("augmented_from"))
            and (not globs or any(fnmatch.fnmatchcase(t.id, g) for g in globs))]
    if not test:
        raise ValueError(f"{cache_dir}: no {split} takes in the cache" + (f" matching {only}" if only else ""))
    sk = Skeleton(test[0].height_m)
    est = KinematicsEstimator(weights, threads=threads, skeleton=sk)
    mean_pose = mean_training_pose(load_cache(cache_dir, split="train")) if baseline else None
    rows: dict[str, list[dict]] = defaultdict(list)
    per_take = []
    for take in test:
        gt = (np.asarray(take["local_rot"], np.float64), np.asarray(take["root_translation"], np.float64))
        rot, trans, prob = estimate_take(est, take, learned_init=learned_init, imu_errors=imu_errors, seed=seed)
        res = {"networks": evaluate_motion(gt, (rot, trans), _contact_ref(take, sk), prob > 0.5, sk)}
        if mean_pose is not None:
            res["baseline"] = evaluate_motion(gt, baseline_motion(take, mean_pose), _contact_ref(take, sk), None, sk)
        per_take.append({"take": take.id, "activity": take.activity, "frames": take.num_frames, **res})
        rows[take.activity].append(res)
        rows["all"].append(res)
    classes = {}
    for cls, results in rows.items():
        classes[cls] = {m: aggregate([r[m] for r in results]) for m in results[0]}
    return {"split": split, "only": only, "weights": str(weights), "learned_init": learned_init,
            "imu_errors": None if imu_errors is None or imu_errors.is_zero else {"model": imu_errors.to_dict(),
                                                                                 "seed": int(seed)},
            "takes": per_take, "classes": classes}


def initialisation_study(cache_dir: str, weights: str, *, split: str = "test", frames: int = 60,
                         threads: int = 1) -> dict:
    """Positional and SIP error over the first ``frames`` frames of each take, with and without learned init."""
    from pip_kinematics.core.nets.estimator import KinematicsEstimator
    from pip_kinematics.core.learning.metrics import sip_error

    test = load_cache(cache_dir, split=split)
    sk = Skeleton(test[0].height_m)
    est = KinematicsEstimator(weights, threads=threads, skeleton=sk)
    out = {"frames": frames, "with": [], "without": [], "first_frame_difference_deg": []}
    for take in test:
        gt = np.asarray(take["local_rot"][:frames], np.float64)
        for key, flag in (("with", True), ("without", False)):
            rot = estimate_take(est, take, learned_init=flag)[0][:frames]
            out[key].append({"take": take.id, "positional_error_cm": positional_error(rot, gt, sk)[0],
                             "sip_error_deg": sip_error(rot, gt)[0]})
    for key in ("with", "without"):
        out[key + "_mean"] = {m: float(np.mean([r[m] for r in out[key]]))
                              for m in ("positional_error_cm", "sip_error_deg")}
    return out


def format_table(result: dict, metrics: Sequence[str] = REPORTED) -> str:
    """Markdown table: one row per activity class, networks vs baseline for SIP and positional error, then all."""
    head = "| class | takes | " + " | ".join(metrics) + " | baseline SIP | baseline pos cm | SIP gain | pos gain |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    counts = defaultdict(int)
    for t in result["takes"]:
        counts[t["activity"]] += 1
        counts["all"] += 1
    for cls in sorted(result["classes"], key=lambda c: (c == "all", c)):
        r = result["classes"][cls]
        net = r["networks"]
        vals = " | ".join(f"{net.get(m, float('nan')):.3g}" for m in metrics)
        extra = ""
        if "baseline" in r:
            b = r["baseline"]
            gs = 1 - net["sip_error_deg"] / b["sip_error_deg"]
            gp = 1 - net["positional_error_cm"] / b["positional_error_cm"]
            extra = f" {b['sip_error_deg']:.3g} | {b['positional_error_cm']:.3g} | {gs:.0%} | {gp:.0%} |"
        lines.append(f"| {cls} | {counts[cls]} | {vals} |{extra}")
    return "\n".join(lines)
