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

from pip_kinematics.core.data.cache import load_cache, read_index
from pip_kinematics.core.learning.evaluation import (REPORTED, evaluate_split, format_table, initialisation_study,
                                            mean_training_pose)
from pip_kinematics.core.nets.networks import count_parameters, load_stack, save_weights


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--cache", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--train-log", default=None, help="pip-train log to quote (optional)")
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
    idx = read_index(args.cache)
    counts = {s: sum(1 for t in idx["takes"] if t["split"] == s and "mirror_of" not in t) for s in ("train", "test")}
    wall = max((n.get("wall_s", 0.0) for n in nets.values()), default=0.0)
    s60, s10 = result["initialisation_study"], result["initialisation_study_10"]
    lines = [
        "# Model card: PIP kinematics networks (`pip_kinematics.pt`)",
        "",
        "The five recurrent networks of PIP's kinematics module (P_L, P_A, R_A, V_A, C_F; 2-layer LSTMs, learned",
        f"initialisation I_PL / I_VA), {count_parameters(stack):,} parameters, fp32, loadable with "
        "`torch.load(..., weights_only=True)` (`pip_kinematics.core.nets.networks.load_stack`).",
        "",
        "## Training data",
        f"- The shared CMU motion capture (`../shared/data/mocap`, the README's split): {counts['train']} train takes, "
        f"{tr.get('train_minutes', float('nan')):.1f} min, plus a left/right mirrored copy of each "
        "(`pip-build-cache --mirror`); 10 % of the train takes (and their mirrors) held out for validation and early "
        "stopping. The test split ({} takes) was never used for training or model selection.".format(counts["test"]),
        "- Inputs are synthetic IMUs of our 1.75 m skeleton (orientations of the bones, n = 4 second-difference "
        "accelerations of documented mount points), no sensor noise; inputs to P_A / R_A / V_A / C_F are the "
        "ground-truth upstream quantities plus Gaussian noise (0.04 m / 0.025 m), as TransPose.",
        "- **This is about 45 minutes of motion (87 minutes with mirroring) against ~20 hours of AMASS in the paper: "
        "accuracy is limited by the data, especially for motions the train split barely covers (dance, jumps, "
        "playground climbing).**",
        "",
        "## Training run",
        "- `pip-train --jobs 5 --threads 1 --batch-size 64 --epochs 30 --patience 6 --seed 0` (36 min wall), then "
        "`--resume --nets pl,pa,ra,va --epochs 40 --time-budget 10` (8 min wall) on this project's 2-core CPU "
        f"machine, shared with other work; {wall / 60:.0f} min of one core for the slowest network. Adam, lr 1e-3, "
        "200-frame clips.",
        "- Batch 64 instead of the paper's 256: with 45 minutes of data, 256 gives only ~7 optimiser steps per epoch; "
        "at equal compute, batch 64 halved the P_L validation error (measured).",
    ]
    for key in ("pl", "pa", "ra", "va", "cf"):
        n = nets.get(key)
        if n:
            start = f"{n['initial_val_loss']:.4g} -> " if "initial_val_loss" in n else ""
            stop = ", stopped early" if n.get("stopped_early") else ""
            lines.append(f"  - {n['net']}: {n['epochs']} epochs (best {n['best_epoch']}{stop}), validation loss "
                         f"{start}{n['best_val_loss']:.4g}, {n['wall_s'] / 60:.0f} min")
    lines += [
        "",
        "## Test-split figures (synthetic IMUs, no noise, offline, learned init from the first ground-truth frame)",
        "Mean over takes per activity class. Baseline: the mean training pose with the root orientation from the "
        "pelvis IMU. `gain` = 1 - networks / baseline. Translation = integrated V_A root velocity (no physics).",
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
        "## Retraining (e.g. on AMASS)",
        "1. Convert the data into a dataset cache: for CMU-like folders `pip-build-cache --data DIR --out cache "
        "--mirror`; AMASS takes load with `pip_kinematics.core.data.amass.load_amass(npz, smpl_model)` "
        "(your own licensed SMPL model) and `cache.build_cache(..., loader=...)`.",
        "2. `pip-train --cache cache --out weights.pt --checkpoint-dir /tmp/pip-train --jobs 2 --batch-size 64 "
        "--epochs 150 --patience 10 [--time-budget MIN] [--device cuda]`; for AMASS-scale data run it data-parallel "
        "under `torchrun` (DDP, gloo on CPU or nccl on GPU).",
        "3. Fine-tune P_L (with I_PL), P_A and R_A on real IMU data (the DIP-IMU train split): "
        "`pip-train --finetune --init-weights weights.pt --cache dip_cache --out finetuned.pt`.",
        "4. `python tools/model_card.py --weights weights.pt --cache cache --out pip_kinematics/pip_kinematics/weights`.",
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
