#!/usr/bin/env python3
"""The accuracy figures of the README's table, through the path users run: every test take of the shared CMU data
converted with ``pip-convert`` (``--prefix``: with a calibration prefix of 3 s heading phase, 2 s T-pose, 1 s
blend), processed with ``pip-process`` (the nodes' stages and int8 kernel; ``--process-arg`` passes e.g. ``--init
ground-truth``, the paper's protocol, or ``--calibration known``) and scored with ``pip-evaluate``; per take, per
class and overall, for the networks' pose (``/pip/kinematics_pose``) and the physics' (``/pip/body_pose``).

    .venv/bin/python tools/evaluate_test_split.py --work /tmp/eval [--jobs 2] [--json OUT] [--process-arg ARG ...]
        [--imu-noise none|realistic|FILE] [--weights FILE]

With ``--prefix``, besides the metrics, the median flexion of the hips and knees of the networks' estimate (geodesic angle of their
local rotations, deg) during each bag's calibration T-pose (where the truth is 0). It measures the networks' T-pose
only with ``--process-arg=--calibration --process-arg=known`` (calibrated from the first frame): with the live
procedure (the default) the T-pose window precedes the solve, its frames are uncalibrated and the kinematics stage
publishes nothing for them.

The test takes and their classes are the split of ``../shared/data/mocap/README.md`` (and 13_31 of
``mocap_extra``). Bags and outputs stay in ``--work`` (reused when present).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TAKES = {  # name: (class, path relative to the shared data folder, asf)
    "07_09": ("walk", "mocap/cmu_bvh/07_09.bvh.gz", None), "07_10": ("walk", "mocap/cmu_bvh/07_10.bvh.gz", None),
    "07_11": ("walk", "mocap/cmu_bvh/07_11.bvh.gz", None), "02_01": ("walk", "mocap/cmu_bvh/02_01.bvh.gz", None),
    "35_05": ("walk", "mocap/cmu_amc/35/35_05.amc.gz", "mocap/cmu_amc/35/35.asf"),
    "39_03": ("walk", "mocap/cmu_amc/39/39_03.amc.gz", "mocap/cmu_amc/39/39.asf"),
    "09_08": ("run", "mocap/cmu_bvh/09_08.bvh.gz", None), "09_09": ("run", "mocap/cmu_bvh/09_09.bvh.gz", None),
    "127_12": ("run", "mocap/cmu_amc/127/127_12.amc.gz", "mocap/cmu_amc/127/127.asf"),
    "13_39": ("jump", "mocap/cmu_bvh/13_39.bvh.gz", None), "13_40": ("jump", "mocap/cmu_bvh/13_40.bvh.gz", None),
    "16_17": ("turn", "mocap/cmu_amc/16/16_17.amc.gz", "mocap/cmu_amc/16/16.asf"),
    "16_19": ("turn", "mocap/cmu_amc/16/16_19.amc.gz", "mocap/cmu_amc/16/16.asf"),
    "06_11": ("turn", "mocap/cmu_bvh_31joint/06_11.bvh.gz", None),
    "14_27": ("sit/stand", "mocap/cmu_amc/14/14_27.amc.gz", "mocap/cmu_amc/14/14.asf"),
    "14_21": ("stairs", "mocap/cmu_amc/14/14_21.amc.gz", "mocap/cmu_amc/14/14.asf"),
    "01_07": ("playground", "mocap/cmu_bvh_31joint/01_07.bvh.gz", None),
    "dance_salsa_10": ("dance", "mocap/cmu_bvh/dance_salsa_10.bvh.gz", None),
    "dance_martial_09": ("dance", "mocap/cmu_bvh/dance_martial_09.bvh.gz", None),
    "dance_indian_14": ("dance", "mocap/cmu_bvh/dance_indian_14.bvh.gz", None),
    "13_31": ("exercise", "mocap_extra/cmu_amc/13/13_31.amc.gz", "mocap_extra/cmu_amc/13/13.asf"),
}
METRICS = ("sip_error_deg", "angular_error_deg", "positional_error_cm", "absolute_jitter_km_s3",
           "foot_skating_mm_per_frame", "foot_skating_gt_stance_mm_per_frame", "penetration_max_mm",
           "translation_error_end_m")
PHYSICS_METRICS = ("flight_in_stance_percent", "grf_peak_mg")
#: the classes whose translation drift is summed (end errors over path lengths)
LOCOMOTION = ("walk", "run", "turn", "stairs")
TOPICS = {"/pip/kinematics_pose": "networks", "/pip/body_pose": "physics"}


def run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr[-2000:]}")


def report_tpose(rows: list[dict], known: bool) -> None:
    """Print the T-pose flexion over takes (with the live procedure the T-pose window is not calibrated yet)."""
    rows = [r for r in rows if r["tpose.frames"]]
    if not rows:
        print("calibration T-pose: no estimate in the T-pose window (the live procedure calibrates at its end and "
              "the kinematics stage publishes nothing before; use --process-arg=--calibration --process-arg=known)")
        return
    hips = [r["tpose.hip_flexion_deg"] for r in rows]
    knees = [r["tpose.knee_flexion_deg"] for r in rows]
    print(f"calibration T-pose{'' if known else ' (uncalibrated input: the live procedure solves at its end)'}, "
          f"networks' estimate over {len(rows)} takes: hip flexion median {np.median(hips):.1f} deg (max "
          f"{np.max(hips):.1f}), knee {np.median(knees):.1f} deg (max {np.max(knees):.1f}); truth 0")


def tpose_flexion(bag: Path, estimate: Path) -> dict[str, float]:
    """Median hip / knee angle (deg) of the networks' estimate over the bag's calibration T-pose phase."""
    from pip_bringup_scripts import bag_io
    from pip_kinematics.core.body import rotations as rot

    lo, hi = bag_io.read_take_info(bag)["calibration_prefix"]["tpose"]
    est = bag_io.read_pose_topic(estimate, "/pip/kinematics_pose")
    sel = (est.stamps >= lo) & (est.stamps < hi)
    if not sel.any():
        return {"tpose.hip_flexion_deg": float("nan"), "tpose.knee_flexion_deg": float("nan"), "tpose.frames": 0}
    ang = np.degrees(rot.geodesic_angle(est.local_rot[sel], np.eye(3)))   # (frames, 24)
    return {"tpose.hip_flexion_deg": float(np.median(ang[:, [1, 2]])),
            "tpose.knee_flexion_deg": float(np.median(ang[:, [4, 5]])), "tpose.frames": int(sel.sum())}


def report_drift(rows: list[dict]) -> dict:
    """Print and return the translation drift (sum of end errors / sum of GT path lengths, %) per locomotion class
    and over all of them, networks and physics; and the physics' support figures on the walks."""
    out: dict = {}
    for name, sel in [(c, (c,)) for c in LOCOMOTION] + [("locomotion", LOCOMOTION)]:
        rs = [r for r in rows if r["class"] in sel]
        if not rs:
            continue
        length = sum(r["path_length_m"] for r in rs)
        out[name] = {k: 100.0 * sum(r[f"{k}.translation_error_end_m"] for r in rs) / length
                     for k in ("networks", "physics")} | {"path_length_m": length, "takes": len(rs)}
    print("translation drift, end error / path length (%), networks / physics: " + ", ".join(
        f"{k} {v['networks']:.1f} / {v['physics']:.1f} ({v['path_length_m']:.1f} m)" for k, v in out.items()))
    walks = [r for r in rows if r["class"] == "walk"]
    if walks:
        print(f"walks, physics: no contact during ground-truth stance "
              f"{np.mean([r['physics.flight_in_stance_percent'] for r in walks]):.2f} % of the stance frames (mean), "
              f"GRF peak {max(r['physics.grf_peak_mg'] for r in walks):.2f} m g (max); penetration max over all "
              f"takes {max(r['physics.penetration_max_mm'] for r in rows):.2f} mm")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--shared", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--process-arg", action="append", default=[], help="extra pip-process argument (repeatable)")
    ap.add_argument("--tag", default="default", help="output folder name for this pip-process variant")
    ap.add_argument("--imu-noise", default="none", help="pip-convert --imu-noise of the bags (none)")
    ap.add_argument("--prefix", action="store_true", help="bags with a calibration prefix (T-pose check)")
    ap.add_argument("--weights", default=None, help="kinematics weights for pip-process (default: shipped)")
    ap.add_argument("--classes", default=None,
                    help="comma-separated activity classes to run (default: every test take; for quick ablations, "
                         "the README's figures are over all of them)")
    args = ap.parse_args()
    takes = TAKES
    if args.classes:
        wanted = set(args.classes.split(","))
        unknown = wanted - {c for c, _, _ in TAKES.values()}
        if unknown:
            ap.error(f"--classes: unknown {', '.join(sorted(unknown))}")
        takes = {n: t for n, t in TAKES.items() if t[0] in wanted}
    bags = args.work / (("bags_prefix" if args.prefix else "bags") +
                        ("" if args.imu_noise == "none" else f"_noise_{Path(args.imu_noise).stem}"))
    out = args.work / f"out_{args.tag}"
    if args.weights:
        args.process_arg += ["--weights", args.weights]
    for name, (_, rel, asf) in takes.items():
        if not (bags / name / "metadata.yaml").is_file():
            fmt = ["amc", "--asf", str(args.shared / asf)] if asf else ["bvh"]
            prefix = ["--calibration-prefix", "2", "--heading-seconds", "3", "--blend-seconds", "1"]
            run([str(BIN / "pip-convert"), *fmt, str(args.shared / rel), "--out", str(bags), "--quiet",
                 *(prefix if args.prefix else []), "--overwrite", "--imu-noise", args.imu_noise])
    run([str(BIN / "pip-process"), *[str(bags / n) for n in takes], "--out", str(out), "--jobs", str(args.jobs),
         "--quiet", "--overwrite", "--json", str(out / "process.json"), *args.process_arg])
    rows = []
    for name, (cls, _, _) in takes.items():
        ev = out / f"{name}.json"
        run([str(BIN / "pip-evaluate"), "--reference", str(bags / name), "--estimate", str(out / name),
             "--json", str(ev), "--no-latency"])
        topics = json.loads(ev.read_text())["topics"]
        rows.append({"take": name, "class": cls, **{f"{TOPICS[t]}.{m}": topics[t][m] for t in TOPICS
                                                     for m in METRICS},
                     "path_length_m": topics["/pip/body_pose"]["translation_drift"]["path_length_m"],
                     **{f"physics.{m}": topics["/pip/body_pose"].get(m) for m in PHYSICS_METRICS},
                     **(tpose_flexion(bags / name, out / name) if args.prefix else {})})
    classes = sorted({r["class"] for r in rows})
    table = {c: {k: float(np.mean([r[k] for r in rows if r["class"] == c])) for k in rows[0] if "." in k}
             for c in classes}
    table["all"] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if "." in k}
    if args.prefix:
        report_tpose(rows, "known" in args.process_arg)
    print(f"{'class':<11} {'takes':>5} | networks: SIP deg, ang deg, pos cm, jitter km/s3 | physics: SIP, ang, pos, "
          "jitter, skating mm/fr (C_F / GT stance) | end transl. m net / phys")
    for c in classes + ["all"]:
        t = table[c]
        n = sum(1 for r in rows if c in ("all", r["class"]))
        print(f"{c:<11} {n:>5} | {t['networks.sip_error_deg']:6.2f} {t['networks.angular_error_deg']:6.2f} "
              f"{t['networks.positional_error_cm']:6.2f} {t['networks.absolute_jitter_km_s3']:6.2f} | "
              f"{t['physics.sip_error_deg']:6.2f} {t['physics.angular_error_deg']:6.2f} "
              f"{t['physics.positional_error_cm']:6.2f} {t['physics.absolute_jitter_km_s3']:6.2f} "
              f"{t['physics.foot_skating_mm_per_frame']:6.2f} / "
              f"{t['physics.foot_skating_gt_stance_mm_per_frame']:5.2f} | "
              f"{t['networks.translation_error_end_m']:5.2f} / {t['physics.translation_error_end_m']:5.2f}")
    drift = report_drift(rows)
    if args.json:
        args.json.write_text(json.dumps({"takes": rows, "classes": table, "drift_percent": drift,
                                         "process_args": args.process_arg, "imu_noise": args.imu_noise}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
