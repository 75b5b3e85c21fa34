"""``pip-evaluate-split``: evaluate the kinematics networks on a dataset-cache split, per activity class, against
the baseline (the protocol: :mod:`pip_kinematics.core.learning.evaluation`)."""
from __future__ import annotations

import argparse
import json
import sys

from pip_kinematics.core.data.imu_errors import error_model
from pip_kinematics.core.learning.evaluation import evaluate_split, format_table, initialisation_study


def main(argv: list[str] | None = None) -> int:
    """``pip-evaluate-split --cache DIR --weights W [--split test] [--only GLOB] [--imu-noise M] [--json OUT]
    [--init-study]``."""
    ap = argparse.ArgumentParser(prog="pip-evaluate-split", description="Evaluate the kinematics networks on a "
                                 "dataset-cache split (synthetic IMUs), per activity class, against the baseline.")
    ap.add_argument("--cache", required=True)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--split", default="test", help="split(s), comma-separated (default test)")
    ap.add_argument("--only", action="append", default=None, metavar="GLOB",
                    help="only the takes whose id matches GLOB (repeatable: any), e.g. what pip-train --exclude "
                    "left out")
    ap.add_argument("--json", default=None, help="write all figures here")
    ap.add_argument("--no-learned-init", action="store_true")
    ap.add_argument("--init-study", action="store_true", help="also compare the first 60 frames with/without init")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--imu-noise", default="none", metavar="none|realistic|FILE",
                    help="the networks read one seeded draw of this IMU error model per take (docs/imu_errors.md)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the --imu-noise draws (as pip-convert's)")
    args = ap.parse_args(argv)
    try:
        split = tuple(x for x in args.split.split(",") if x)
        res = evaluate_split(args.cache, args.weights, split=split if len(split) > 1 else split[0],
                             learned_init=not args.no_learned_init, threads=args.threads, only=args.only,
                             imu_errors=error_model(args.imu_noise), seed=args.seed)
        if args.init_study:
            res["initialisation_study"] = initialisation_study(args.cache, args.weights, split=args.split,
                                                               threads=args.threads)
    except (ValueError, OSError) as exc:
        print(f"pip-evaluate-split: error: {exc}", file=sys.stderr)
        return 2
    print(format_table(res))
    if "initialisation_study" in res:
        s = res["initialisation_study"]
        print(f"first {s['frames']} frames: with learned init {s['with_mean']}, zero state {s['without_mean']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
