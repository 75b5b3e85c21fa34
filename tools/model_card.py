#!/usr/bin/env python3
"""Finish a trained weights file for shipping: evaluate it, store the baseline pose, write the model card.

    .venv/bin/python tools/model_card.py --weights W.pt --cache cache --out pip_kinematics/pip_kinematics/weights

Writes ``<out>/pip_kinematics.pt`` (the same networks; metadata gains ``baseline_mean_pose`` -- the chordal mean
of the train split's local rotations, used by the tests' baseline -- and the test-split figures),
``<out>/evaluation.json`` (every figure, per take and per class) and ``<out>/MODEL_CARD.md``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pip_kinematics.core.data.cache import augmentation_kind, load_cache, read_index
from pip_kinematics.core.learning.evaluation import (REPORTED, evaluate_split, format_table, initialisation_study,
                                            mean_training_pose)
from pip_kinematics.core.nets.networks import count_parameters, load_stack, save_weights


UNIFIED = (("networks.sip_error_deg", "SIP deg"), ("networks.positional_error_cm", "pos cm"),
           ("physics.sip_error_deg", "physics SIP"), ("physics.positional_error_cm", "physics pos"))


_COPY_WORDS = {
    "mirror": "left/right mirrors (`--mirror`)",
    "hold": "still-hold copies (`--holds`: a T-pose or straight stand held 1-3 s and blended into or out of 4 s of "
            "a take)",
    "warp": "time-warped copies (`--time-warp`: played 0.8-1.25x as fast)",
    "body": "copies on other bodies (`--bodies`: IMUs synthesised on a stature of 1.5-1.95 m with de Leva "
            "proportions, labels on ours)",
}


def _copies_line(idx: dict, hyper: dict) -> str:
    """The augmented copies of the cache that the run trained on (``augment``: None = every kind), counted."""
    kinds = hyper.get("augment")
    counts = {k: sum(1 for t in idx["takes"] if augmentation_kind(t) == k) for k in _COPY_WORDS}
    used = [f"{counts[k]} {w}" for k, w in _COPY_WORDS.items() if counts[k] and (kinds is None or k in kinds)]
    return ("; ".join(used) if used else "none") + "."


def unified_table(specs: list[str]) -> list[str]:
    """Markdown rows: per class, each LABEL=JSON's networks / physics figures side by side."""
    runs = []
    for spec in specs:
        label, _, path = spec.partition("=")
        runs.append((label, json.loads(Path(path).read_text())))
    if not runs:
        return []
    head = "| class | takes | " + " | ".join(f"{label}: {name}" for label, _ in runs for _, name in UNIFIED) + " |"
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    classes = sorted(runs[0][1]["classes"], key=lambda c: (c == "all", c))
    for c in classes:
        n = sum(1 for r in runs[0][1]["takes"] if c in ("all", r["class"]))
        vals = " | ".join(f"{res['classes'][c][k]:.2f}" for _, res in runs for k, _ in UNIFIED)
        out.append(f"| {c} | {n} | {vals} |")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--cache", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--unified", nargs="+", default=[], metavar="LABEL=JSON",
                    help="tools/evaluate_test_split.py results to tabulate, e.g. clean=a.json realistic=b.json")
    ap.add_argument("--tpose", default=None, help="evaluate_test_split --prefix JSON (known calibration)")
    ap.add_argument("--run-note", action="append", default=[], help="a line on the training run (repeatable)")
    ap.add_argument("--loso", action="append", default=[], help="a line of the leave-one-source-out check")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    stack, meta = load_stack(args.weights)
    mean_pose = mean_training_pose(load_cache(args.cache, split="train"))
    result = evaluate_split(args.cache, args.weights)
    result["initialisation_study"] = initialisation_study(args.cache, args.weights)
    result["initialisation_study_10"] = initialisation_study(args.cache, args.weights, frames=10)
    zero = evaluate_split(args.cache, args.weights, learned_init=False, baseline=False)
    result["zero_state_classes"] = zero["classes"]

    meta = dict(meta)
    meta["baseline_mean_pose"] = mean_pose.round(8).tolist()
    meta["evaluation"] = {
        "split": "test (synthetic IMUs, no noise; offline, learned init from the first ground-truth frame)",
        "classes": {c: {m: r["networks"][m] for m in ("sip_error_deg", "angular_error_deg", "positional_error_cm")}
                    for c, r in result["classes"].items()},
    }
    weights_out = out / "pip_kinematics.pt"
    save_weights(stack, weights_out, meta)
    with open(out / "evaluation.json", "w") as f:
        json.dump(result, f, indent=1, default=float)

    tr = meta.get("training", {})
    nets = tr.get("nets", {})
    hyper = meta.get("hyperparameters", {}).get("train", {})
    idx = read_index(args.cache)
    originals = [t for t in idx["takes"] if not (t.get("mirror_of") or t.get("augmented_from"))]
    counts = {s: sum(1 for t in originals if t["split"] == s) for s in ("train", "test")}
    minutes = {}
    for t in originals:
        if t["split"] == "train":
            minutes[t["activity"]] = minutes.get(t["activity"], 0.0) + t["frames"] / 3600.0
    s60, s10 = result["initialisation_study"], result["initialisation_study_10"]
    roots = idx.get("data_root")
    roots = ", ".join(f"`{Path(r).name}/`" for r in (roots if isinstance(roots, list) else [roots]))
    lines = [
        "# Model card: PIP kinematics networks (`pip_kinematics.pt`)",
        "",
        "The five recurrent networks of PIP's kinematics module (P_L, P_A, R_A, V_A, C_F; 2-layer LSTMs, learned",
        f"initialisation I_PL / I_VA), {count_parameters(stack):,} parameters, fp32, loadable with "
        "`torch.load(..., weights_only=True)` (`pip_kinematics.core.nets.networks.load_stack`).",
        "",
        "## Training data",
        f"- The shared CMU motion capture ({roots} of `../shared/data`, their READMEs' split): {counts['train']} "
        f"train takes, {sum(minutes.values()):.1f} min; by class (min): "
        + ", ".join(f"{c} {m:.1f}" for c, m in sorted(minutes.items(), key=lambda kv: -kv[1])) + ".",
        "- Augmented copies trained on (docs/kinematics.md, Augmentation): " + _copies_line(idx, hyper) + " No "
        "synthesised motion. 10 % of the train takes (with their copies) held out for validation and early "
        f"stopping; hold copies are validated on, the other copies are not. The test split ({counts['test']} takes) "
        "was never used for training or model selection.",
        "- Inputs are synthetic IMUs of our 1.75 m skeleton (bone orientations, n = 4 second-difference "
        "accelerations of documented mount points); inputs to P_A / R_A / V_A / C_F are the ground-truth upstream "
        "quantities plus Gaussian noise (0.04 m / 0.025 m), as TransPose.",
    ]
    if hyper.get("imu_errors"):
        lines.append(f"- IMU errors (docs/imu_errors.md) drawn afresh on {hyper.get('imu_error_share', 0):.0%} of the "
                     "training clips each epoch: " + ", ".join(f"{k} {v:g}" for k, v in hyper["imu_errors"].items()
                                                               if v) + "."
                     + (" Validation with the same share of errors (one fixed draw, `--validate-with-errors`)."
                        if hyper.get("val_with_errors") else " Validation on clean readings."))
    if hyper.get("random_heading"):
        lines.append("- Every training clip turned by a random heading (`--random-heading`).")
    lines += [
        f"- **About {sum(minutes.values()):.0f} minutes of motion against ~20 hours of AMASS in the paper: accuracy "
        "is limited by the data, especially for motions the train split barely covers (dance, playground "
        "climbing, floor work).**",
        "",
        "## Training run",
    ]
    lines += [f"- {line}" for line in args.run_note]
    for key in ("pl", "pa", "ra", "va", "cf"):
        n = nets.get(key)
        if n:
            start = f"{n['initial_val_loss']:.4g} -> " if "initial_val_loss" in n else ""
            stop = ", stopped early" if n.get("stopped_early") else ""
            lines.append(f"  - {n['net']}: {n['epochs']} epochs (best {n['best_epoch']}{stop}), validation loss "
                         f"{start}{n['best_val_loss']:.4g}, {n['wall_s'] / 60:.0f} min")
    lines += [
        "",
        "## Test-split figures through the path users run",
        "Every test take converted with `pip-convert`, run through `pip-process` (the nodes' stages, int8 kernel, "
        "the known calibration, learned initialisation seeded from the first ground-truth frame) and scored by "
        "`pip-evaluate` (`tools/evaluate_test_split.py`); mean over takes per activity class; physics = the physics "
        "node's pose. `realistic` = the bags' IMUs carry the IMU error model (`pip-convert --imu-noise realistic`).",
        "",
    ]
    lines += unified_table(args.unified)
    lines.append("")
    if args.tpose:
        tp = json.loads(Path(args.tpose).read_text())["takes"]
        hips = np.median([r["tpose.hip_flexion_deg"] for r in tp])
        knees = np.median([r["tpose.knee_flexion_deg"] for r in tp])
        lines += [f"Calibration T-pose (`--calibration-prefix` bags, known calibration, the T-pose window): median "
                  f"hip flexion of the estimate {hips:.1f} deg, knee {knees:.1f} deg (truth 0).", ""]
    lines += [
        "## Offline figures (`pip-evaluate-split`, the dataset cache)",
        "Synthetic IMUs, no noise, learned init from the first ground-truth frame. Baseline: the mean training pose "
        "with the root orientation from the pelvis IMU. `gain` = 1 - networks / baseline. Translation = integrated "
        "V_A root velocity corrected by the supporting feet (the kinematics stage's rule, docs/kinematics.md#root-"
        "translation; no physics).",
        "",
        format_table(result, REPORTED),
        "",
        "Without learned initialisation (every LSTM from zero state), all takes: "
        + ", ".join(f"{m} {zero['classes']['all']['networks'][m]:.3g}" for m in
                    ("sip_error_deg", "positional_error_cm")) + ".",
        "",
        f"Learned initialisation, first 60 frames of each test take: positional error "
        f"{s60['with_mean']['positional_error_cm']:.2f} cm with it vs {s60['without_mean']['positional_error_cm']:.2f}"
        f" cm from zero state (SIP {s60['with_mean']['sip_error_deg']:.2f} vs {s60['without_mean']['sip_error_deg']:.2f}"
        f" deg); first 10 frames: {s10['with_mean']['positional_error_cm']:.2f} vs "
        f"{s10['without_mean']['positional_error_cm']:.2f} cm.",
        "",
        "Reproduce: `.venv/bin/pip-evaluate-split --cache cache --weights "
        "pip_kinematics/pip_kinematics/weights/pip_kinematics.pt --init-study` (all figures: `evaluation.json`).",
        "",
    ]
    if args.loso:
        lines += ["## Leave-one-source-out", ""] + [f"- {line}" for line in args.loso] + [""]
    lines += [
        "## Retraining (e.g. on AMASS)",
        "1. Convert the data into a dataset cache: for CMU-like folders `pip-build-cache --data DIR... --out cache "
        "--mirror --holds`; AMASS takes load with `pip_kinematics.core.data.amass.load_amass(npz, smpl_model)` "
        "(your own licensed SMPL model) and `cache.build_cache(..., loader=...)`.",
        "2. `pip-train --cache cache --out weights.pt --checkpoint-dir /tmp/pip-train --jobs 2 --batch-size 64 "
        "--epochs 150 --patience 10 --imu-noise realistic [--time-budget MIN] [--device cuda]`; for AMASS-scale "
        "data run it data-parallel under `torchrun` (DDP, gloo on CPU or nccl on GPU).",
        "3. Fine-tune P_L (with I_PL), P_A and R_A on real IMU data (the DIP-IMU train split): "
        "`pip-train --finetune --init-weights weights.pt --cache dip_cache --out finetuned.pt`.",
        "4. `python tools/model_card.py --weights weights.pt --cache cache --out pip_kinematics/pip_kinematics/weights "
        "--unified clean.json realistic.json ...` (the JSONs of `tools/evaluate_test_split.py`).",
        "",
        "## Licence of the data",
        "The data used in this project was obtained from mocap.cs.cmu.edu. The database was created with funding "
        "from NSF EIA-0196217.",
    ]
    (out / "MODEL_CARD.md").write_text("\n".join(lines) + "\n")
    print((out / "MODEL_CARD.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
