"""``pip-build-cache``: build the training dataset cache from a mocap folder (the format, the split and the
activity classes: :mod:`pip_kinematics.core.data.cache`)."""
from __future__ import annotations

import argparse
import sys

from pip_kinematics.core.data.cache import CacheError, build_cache, format_summary, summarize
from pip_kinematics.core.paths import mocap_dirs


def main(argv: list[str] | None = None) -> int:
    """``pip-build-cache --data DIR --out DIR [--jobs N]``: exit 0 when every take converted, 1 when some failed,
    2 on a usage error (bad data root, nothing to convert)."""
    ap = argparse.ArgumentParser(prog="pip-build-cache", description="Build the training dataset cache (virtual "
                                 "IMUs + labels, one .npz per take) from a mocap folder with the README's split.")
    ap.add_argument("--data", nargs="+", default=None, metavar="DIR",
                    help="mocap folder(s) (default: the shared mocap and mocap_extra folders, "
                    "pip_kinematics.core.paths.mocap_dirs)")
    ap.add_argument("--out", default="cache", help="cache directory (default: cache)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--height", type=float, default=1.75, help="skeleton height in m (default 1.75)")
    ap.add_argument("--split", default="train,test", help="comma-separated splits to build (default train,test)")
    ap.add_argument("--only", default=None, help="glob on the relative source path, e.g. 'cmu_bvh/07_*'")
    ap.add_argument("--force", action="store_true", help="rebuild archives that look up to date")
    ap.add_argument("--mirror", action="store_true",
                    help="also store a left/right mirrored copy of every train take (augmentation)")
    ap.add_argument("--holds", action="store_true",
                    help="also store, for a share of the train takes, a copy with a still T-pose or stand held "
                    "into or out of it (augmentation)")
    ap.add_argument("--time-warp", action="store_true",
                    help="also store, for half of the train takes, a copy played 0.8-1.25x as fast (augmentation)")
    ap.add_argument("--bodies", action="store_true",
                    help="also store, for half of the train takes, a copy whose IMUs are synthesised on another "
                    "body (stature 1.5-1.95 m, de Leva proportions; labels on ours; augmentation)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    data = args.data or [str(p) for p in mocap_dirs()]
    try:
        report = build_cache(data, args.out, split=tuple(s for s in args.split.split(",") if s),
                             jobs=args.jobs, height_m=args.height, force=args.force, only=args.only,
                             progress=not args.quiet, mirror_train=args.mirror,
                             holds_train=args.holds, warp_train=args.time_warp, bodies_train=args.bodies)
    except (CacheError, ValueError) as exc:
        print(f"pip-build-cache: error: {exc}", file=sys.stderr)
        return 2
    idx = report.index
    if not idx["takes"] and not report.failed:
        print(f"pip-build-cache: error: no takes found under {', '.join(data)}", file=sys.stderr)
        return 2
    print(f"pip-build-cache: {args.out}: {len(report.built)} built, {len(report.reused)} reused, "
          f"{len(report.failed)} failed; skeleton {idx['skeleton_height_m']} m, {idx['fps']:g} Hz")
    print(format_summary(summarize(idx["takes"])))
    for f, e in report.failed:
        print(f"FAILED {f}: {e}")
    return 1 if report.failed else 0


if __name__ == "__main__":
    sys.exit(main())
