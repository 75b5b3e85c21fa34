"""``pip-pipeline``: run a bag through the three PIP nodes as separate processes, record, evaluate, report.

Usage::

    pip-pipeline --bag IN --out OUT [--rate R | --as-fast-as-possible] [--weights W]
                 [--stages imu_ingest,kinematics,physics] [--calibration known|none|FILE]
                 [--params-file YAML ...] [--log-dir DIR] [--json FILE] [--keep-live] [--overwrite]

Steps (every wait is bounded; progress lines every ``--progress-period`` s):

1. One ROS domain for the whole run (``ROS_DOMAIN_ID`` from the environment, else a free one) with
   ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, shared by every process below (:mod:`processes`).
2. Calibration for ``imu_ingest``: ``known`` (default) writes the bag's known calibration (``pip.calibration``
   metadata of ``pip-convert`` bags) to ``DIR/calibration.yaml`` and passes it as ``calibration_file`` (not
   overwritten by the node); ``none`` starts uncalibrated (frames carry raw orientations); any other value is a
   calibration YAML to load; ``service`` (bags made with ``pip-convert --calibration-prefix``) starts uncalibrated
   and calls the node's ``calibrate`` service, HEADING then TPOSE, while the replay is in each phase of the prefix
   (:class:`CalibrationDriver`), as a user would live; the report compares the calibration the node wrote with
   the bag's known one. ``sync.input_rate`` is set from the bag's rate so the ingest does not hold the first
   frames while estimating it.
3. The ``--stages`` nodes start, each in its own process group (logs in ``DIR``); the runner waits until each
   one's latched ``/pip/<node>/ready`` is true and the links between them are visible in the graph.
4. ``pip-record`` starts on every output topic that the stages publish (``/pip/imu_frame``,
   ``/pip/body_kinematics``, ``/pip/kinematics_pose``, ``/pip/joint_states``, ``/pip/odom``, ``/pip/grf/left``,
   ``/pip/grf/right``, ``/pip/contact_forces``, ``/pip/body_pose``, ``/pip/calibrated``, ``/diagnostics``) and
   the runner waits for its ``/pip/record/ready``.
5. ``pip-replay`` publishes the bag's six IMU topics at ``--rate`` (default 1.0 = real time), RESTAMPED to the
   wall clock (one constant offset, see :mod:`replay`), once its subscribers are matched; it writes the stamp map
   (bag stamp -> sent stamp -> publish time) to ``DIR/stamp_map.json``.
6. The tail: the runner waits until the last stage has answered every replayed frame, or nothing new came for
   ``--tail-quiet`` s (bounded by ``--tail-timeout``), then stops recorder and nodes (SIGINT, then SIGKILL).
7. OUT is written from the live recording with every header stamp found in the stamp map MAPPED BACK to the input
   bag's clock (an exact byte patch of the CDR header), log times kept (= receive wall times): so
   ``pip-evaluate --reference IN --estimate OUT`` pairs frames exactly, and OUT can be re-evaluated later.
   ``OUT/pip_pipeline.json`` holds the summary and ``DIR/live/`` the raw recording with ``--keep-live``.
8. Report: frames replayed and answered per stage, DROPPED frames (replayed - answered by the last stage), output
   stamps that match no input stamp, the ingest's drop counters by cause (its final counts), the end-to-end
   LATENCY per output topic = receive time (recorder) - publish time of the IMU sample (replay), median / p99 /
   max, and the evaluation against the bag's ground truth (:func:`evaluate.evaluate_bags`; skipped with a note
   when no stage publishes a pose topic yet, as with the node shells).

``--as-fast-as-possible`` is a stress mode: the ingest buffers the bursts (``imu_qos_depth`` 1000), but the
reliable keep-last-60 links between the later stages drop frames that a stage cannot keep up with (reported as
dropped). For exact processing of a whole bag faster than real time use ``pip-process`` (offline, no ROS).

Exit status: 0 when the run completed (whatever the figures), 1 when a process failed or nothing came out,
2 for bad arguments or an unreadable input bag.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from pip_kinematics.runtime.graph import GRAPH

from . import bag_io, bag_raw
from .evaluate import json_ready
from .bag_raw import RawBagWriter, bag_summary, cdr_stamp, has_header, read_raw, with_cdr_stamp
from .processes import ManagedProcess, apply_ros_env, start_node, start_process, stop_all

PROG = "pip-pipeline"

STAGE_ORDER = GRAPH.names
#: Stage name -> (package, executable, output topics, the stage's main output), from the graph table.
STAGES = {n.name: (n.package, n.executable, tuple(t.absolute(GRAPH.namespace) for t in n.publishes),
                   n.topic(n.main_output).absolute(GRAPH.namespace)) for n in GRAPH.nodes}
#: Topics linking consecutive stages (both ends must be in the graph before replaying).
LINKS = {(a, b): GRAPH.link(a, b) for a, b in zip(STAGE_ORDER, STAGE_ORDER[1:])}
FINAL_TYPES = GRAPH.outputs()
DIAGNOSTICS_TOPIC = "/diagnostics"
SUMMARY_NAME = "pip_pipeline.json"
_FINAL_RE = re.compile(r"^\[(?P<node>[^\]]+)\] final counts: (?P<body>.*)$", re.M)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=PROG, description="Run a bag through the PIP nodes; record and evaluate.")
    ap.add_argument("--bag", required=True, type=Path, help="input bag (pip-convert layout)")
    ap.add_argument("--out", required=True, type=Path, help="output bag (stamps mapped back to the input's clock)")
    speed = ap.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="replay speed (1.0 = real time)")
    speed.add_argument("--as-fast-as-possible", action="store_true", help="replay without waiting")
    ap.add_argument("--settle", type=float, default=1.5,
                    help="seconds between all endpoints matched and the first frame (DDS completes matching "
                         "after the graph shows it; 1.5 s covers a loaded 2-core machine)")
    ap.add_argument("--weights", help="kinematics network weights (passed as the kinematics node's 'weights')")
    ap.add_argument("--stages", default=",".join(STAGE_ORDER),
                    help="comma-separated nodes to run, a prefix of imu_ingest,kinematics,physics")
    ap.add_argument("--calibration", default="known",
                    help="known (the bag's calibration, default) | service (HEADING + TPOSE through the node on the "
                         "bag's calibration prefix) | none | PATH of a calibration YAML")
    ap.add_argument("--params-file", action="append", default=[], type=Path,
                    help="ROS parameter YAML passed to every node (repeatable)")
    ap.add_argument("--log-dir", type=Path, help="logs and intermediates (default OUT.logs next to OUT)")
    ap.add_argument("--json", type=Path, help="also write the summary JSON here")
    ap.add_argument("--keep-live", action="store_true", help="keep the raw live recording in LOG_DIR/live")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    ap.add_argument("--no-evaluate", action="store_true", help="skip the evaluation")
    ap.add_argument("--timeout", type=float, default=60.0, help="bound of each startup wait, s (60)")
    ap.add_argument("--tail-timeout", type=float, default=15.0, help="bound of the wait for the tail, s (15)")
    ap.add_argument("--tail-quiet", type=float, default=2.0,
                    help="the tail is over after this long without a new output, s (2)")
    ap.add_argument("--progress-period", type=float, default=2.0, help="progress line period, s (2)")
    args = ap.parse_args(argv)
    stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    if not stages or tuple(stages) != STAGE_ORDER[:len(stages)]:
        ap.error(f"--stages must be a prefix of {','.join(STAGE_ORDER)}, got {args.stages!r}")
    args.stage_list = stages
    if not (math.isfinite(args.rate) and args.rate > 0.0):
        ap.error("--rate must be > 0")
    if args.timeout <= 0 or args.tail_timeout <= 0 or args.tail_quiet <= 0:
        ap.error("--timeout, --tail-timeout and --tail-quiet must be > 0")
    return args


def say(msg: str) -> None:
    print(f"[{PROG}] {msg}", flush=True)


# --- post-processing (no rclpy) --------------------------------------------------------------------------

def load_stamp_map(path: Path) -> dict:
    """The replay's stamp map as arrays: ``bag``, ``sent``, ``publish`` (int64 ns), plus the raw JSON fields."""
    doc = json.loads(path.read_text())
    rows = np.array(doc["stamps"], dtype=np.int64).reshape(-1, 3)
    return {"bag": rows[:, 0], "sent": rows[:, 1], "publish": rows[:, 2], "doc": doc}


def analyse_live(live: Path, stamp_map: dict, topics: list[str]) -> dict:
    """Per output topic: message count, stamps matching an input stamp, and latency (receive - publish)."""
    from pip_kinematics.core.metrics import latency

    publish = dict(zip(stamp_map["sent"].tolist(), stamp_map["publish"].tolist()))
    per: dict[str, dict] = {}
    stamps: dict[str, list[int]] = {t: [] for t in topics}
    receive: dict[str, list[int]] = {t: [] for t in topics}
    counts = {t: 0 for t in topics}
    unmatched = {t: 0 for t in topics}
    if live.exists():
        for topic, msgtype, log_ns, raw in read_raw(live, topics):
            if not has_header(msgtype) or topic == "/pip/calibrated":
                continue
            counts[topic] += 1
            s = cdr_stamp(raw)
            if s in publish:
                stamps[topic].append(publish[s])
                receive[topic].append(log_ns)
            else:
                unmatched[topic] += 1
    for t in topics:
        if not counts[t]:
            continue
        distinct = len(set(stamps[t]))
        per[t] = {"messages": counts[t], "matched_frames": distinct, "unmatched_stamps": unmatched[t],
                  "duplicate_stamps": len(stamps[t]) - distinct,
                  "latency": latency(np.array(stamps[t], dtype=np.int64), np.array(receive[t], dtype=np.int64))}
    return per


def write_mapped_bag(live: Path, out: Path, stamp_map: dict, *, overwrite: bool, metadata: dict) -> int:
    """Copy ``live`` to ``out`` with header stamps found in the map replaced by the bag stamps (log times kept)."""
    back = dict(zip(stamp_map["sent"].tolist(), stamp_map["bag"].tolist()))
    n = 0
    with RawBagWriter(out, overwrite=overwrite) as writer:
        for key, value in metadata.items():
            writer.set_metadata(key, value)
        if live.exists():
            for topic, msgtype, log_ns, raw in read_raw(live):
                if has_header(msgtype):
                    s = cdr_stamp(raw)
                    if s in back and back[s] != s:
                        raw = with_cdr_stamp(raw, back[s])
                writer.write_raw(topic, msgtype, log_ns, raw)
                n += 1
    return n


def parse_final_counts(log_text: str) -> dict[str, int]:
    """The ``[<node>] final counts: k=v ...`` line that every PIP node prints at shutdown, as a dict."""
    matches = list(_FINAL_RE.finditer(log_text))
    if not matches:
        return {}
    out = {}
    for item in matches[-1].group("body").split():
        k, _, v = item.partition("=")
        try:
            out[k] = int(v)
        except ValueError:
            continue
    return out


def _fmt_ms(lat: dict) -> str:
    if not lat or not lat.get("count"):
        return "n/a"
    return (f"median {lat['median_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms "
            f"({lat['count']} frames)")


def calibration_report(cal_file: Path, bag: Path) -> dict:
    """State of the calibration the node wrote, and its angle to the bag's known calibration (deg)."""
    from pip_kinematics.core.calibration_store import load_calibration_file

    try:
        state = load_calibration_file(cal_file)
    except (OSError, ValueError) as exc:
        return {"calibrated": False, "text": f"no calibration written ({exc})"}
    out = {"calibrated": state.calibrated, "file": str(cal_file)}
    try:
        heading, sb = state.calibration.angle_errors(bag_io.read_calibration(bag))
        out.update(heading_error_deg=math.degrees(heading), device_to_bone_error_deg=np.degrees(sb).tolist())
        text = (f"calibrated={state.calibrated}; vs the bag's known calibration: heading "
                f"{math.degrees(heading):.3f} deg, device-to-bone max {np.degrees(sb).max():.3f} deg")
    except bag_io.BagError:
        text = f"calibrated={state.calibrated} (the bag has no known calibration to compare with)"
    out["text"] = text
    return out


class CalibrationDriver:
    """Calls HEADING and TPOSE on ``/pip/imu_ingest/calibrate`` while the replay is in the matching phase of a
    ``--calibration-prefix`` bag (the live procedure, driven by the phase boundaries in the bag metadata).

    Frame stamps are on the replay's clock (bag stamp + one offset, printed by pip-replay); a step is requested
    once a frame at its start (:func:`~pip_kinematics.runtime.ingest_stage.prefix_steps`: a margin into its phase)
    has come out of the ingest, averaging the phase minus two margins (the rule pip-process follows too).
    """

    _OFFSET_RE = re.compile(r"offset_ns=(-?\d+)")

    def __init__(self, node, prefix: dict, replay: ManagedProcess | None = None) -> None:
        from pip_msgs.msg import ImuFrame
        from pip_msgs.srv import Calibrate

        from pip_kinematics.ros.node_common import STREAM_QOS

        self._request = Calibrate.Request
        from pip_kinematics.runtime.ingest_stage import prefix_steps

        codes = {"heading": Calibrate.Request.HEADING, "tpose": Calibrate.Request.TPOSE}
        self.steps = [(codes[name], name, start, duration, int(prefix[name][1]))
                      for name, start, duration in prefix_steps(prefix)]
        self.client = node.create_client(Calibrate, "/pip/imu_ingest/calibrate")
        self.sub = node.create_subscription(ImuFrame, "/pip/imu_frame", self._on_frame, STREAM_QOS)
        self.replay = replay
        self.offset: int | None = None
        self.latest: int | None = None
        self.pending = None
        self.results: list[dict] = []

    def _on_frame(self, msg) -> None:
        self.latest = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def poll(self) -> None:
        if self.offset is None:
            m = self._OFFSET_RE.search(self.replay.read_log()) if self.replay is not None else None
            if m is None:
                return
            self.offset = int(m.group(1))
        if self.pending is not None:
            name, future, at = self.pending
            if not future.done():
                return
            response = future.result()
            self.results.append({"step": name, "accepted": bool(response.accepted), "message": response.message,
                                 "requested_at_bag_ns": at})
            say(f"calibrate {name}: {'accepted' if response.accepted else 'REFUSED'}: {response.message}")
            self.pending = None
        if not self.steps or self.latest is None or not self.client.service_is_ready():
            return
        code, name, start, duration, t1 = self.steps[0]
        bag_now = self.latest - self.offset
        if bag_now < start:
            return
        self.steps.pop(0)
        if bag_now + duration * 1e9 > t1:
            say(f"calibrate {name}: too late in its phase ({(bag_now - start) / 1e9:.2f} s after its start); "
                "skipped")
            self.results.append({"step": name, "accepted": False, "message": "too late in its phase",
                                 "requested_at_bag_ns": bag_now})
            return
        self.pending = (name, self.client.call_async(self._request(step=code, duration=duration)), bag_now)


# --- the run ----------------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:  # noqa: C901 - one linear procedure, commented by step
    args = parse_args(argv)
    err = lambda msg: print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)  # noqa: E731

    # inputs ------------------------------------------------------------------------------------------
    try:
        summary = bag_summary(args.bag)
    except bag_io.BagError as exc:
        err(exc)
        return 2
    imu_topics = [bag_io.imu_topic(s) for s in bag_io.IMU_SITES]
    missing = [t for t in imu_topics if t not in summary["topics"]]
    if missing:
        err(f"{args.bag}: no IMU topic(s) {', '.join(missing)}")
        return 2
    if args.out.exists() and not args.overwrite:
        err(f"{args.out}: exists already (choose another --out or pass --overwrite)")
        return 2
    frames_in_bag = summary["topics"][imu_topics[-1]][1]
    log_dir = args.log_dir or args.out.with_name(args.out.name + ".logs")
    log_dir.mkdir(parents=True, exist_ok=True)
    live = log_dir / "live"
    stamp_map_path = log_dir / "stamp_map.json"
    if live.exists():                                   # leftovers of an earlier run into the same folder
        shutil.rmtree(live)
    stamp_map_path.unlink(missing_ok=True)
    stages = args.stage_list
    final_topic = STAGES[stages[-1]][3]

    # calibration and node arguments ------------------------------------------------------------------
    from pip_kinematics.core.calibration_store import CalibrationState, save_calibration_file

    ingest_args = ["-p", "calibration.save:=false"]
    calibration_note = "none (uncalibrated)"
    prefix = None
    if args.calibration == "service":
        prefix = bag_io.read_take_info(args.bag).get("calibration_prefix")
        if not isinstance(prefix, dict):
            err(f"--calibration service needs a bag with a calibration prefix (pip-convert --calibration-prefix); "
                f"{args.bag} has none")
            return 2
        cal_file = log_dir / "calibration.yaml"
        cal_file.unlink(missing_ok=True)
        ingest_args = ["-p", f"calibration_file:={cal_file}",
                       "-p", f"calibration.reference_sensor:={prefix.get('reference_sensor', 'pelvis')}"]
        calibration_note = f"through the imu_ingest calibrate service on the bag's prefix (written to {cal_file})"
    elif args.calibration == "known":
        try:
            cal = bag_io.read_calibration(args.bag)
        except bag_io.BagError as exc:
            err(f"{exc} (use --calibration none or PATH)")
            return 2
        cal_file = save_calibration_file(log_dir / "calibration.yaml", CalibrationState(cal, True, True),
                                         source=f"{PROG}: known calibration of {args.bag}")
        ingest_args += ["-p", f"calibration_file:={cal_file}"]
        calibration_note = f"the bag's known calibration ({cal_file})"
    elif args.calibration != "none":
        path = Path(args.calibration)
        if not path.is_file():
            err(f"--calibration {path}: no such file")
            return 2
        ingest_args += ["-p", f"calibration_file:={path.resolve()}"]
        calibration_note = str(path)
    if args.as_fast_as_possible:   # bursts: the best-effort IMU subscriptions must buffer them
        ingest_args += ["-p", "imu_qos_depth:=1000"]
    rate_hz = bag_raw.bag_rate_hz(args.bag)
    if rate_hz:
        ingest_args += ["-p", f"sync.input_rate:={float(rate_hz)!r}"]   # a float literal: a DOUBLE parameter
    common = [a for f in args.params_file for a in ("--params-file", str(f.resolve()))]
    height = f"{bag_io.take_height_m(bag_io.read_take_info(args.bag))!r}"   # the subject's, as pip-process uses
    node_args = {"imu_ingest": ingest_args, "kinematics": ["-p", f"height_m:={height}"],
                 "physics": ["-p", f"humanoid.height_m:={height}"]}
    if args.weights:
        node_args["kinematics"] += ["-p", f"weights:={Path(args.weights).resolve()}"]

    env = apply_ros_env()
    say(f"{args.bag}: {frames_in_bag} IMU frames, {summary['duration_s']:.1f} s; stages {', '.join(stages)}; "
        f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} (LOCALHOST); logs in {log_dir}/")
    say(f"calibration: {calibration_note}")

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from .bag_raw import message_class
    from .ros_wait import ReadyWatcher, spin_until

    procs: dict[str, ManagedProcess] = {}
    result: dict = {"input": str(args.bag), "output": str(args.out), "stages": stages, "rate":
                    None if args.as_fast_as_possible else args.rate, "log_dir": str(log_dir)}
    status = 0
    rclpy.init()
    node = rclpy.create_node("pipeline_runner", namespace="/pip")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    out_count = [0]
    last_out = [time.monotonic()]

    def on_output(_msg):
        out_count[0] += 1
        last_out[0] = time.monotonic()

    def failed() -> list[str]:
        return [name for name, p in procs.items() if p.poll() is not None and name != "replay"]

    def logs_tail(names) -> str:
        return "\n".join(f"--- {n} (exit {procs[n].poll()}) ---\n{procs[n].read_log()[-2500:]}" for n in names)

    try:
        # 3. nodes ----------------------------------------------------------------------------------------
        for stage in stages:
            pkg, exe, _, _ = STAGES[stage]
            procs[stage] = start_node(pkg, exe, ros_args=[*common, *node_args[stage]], env=env, log_dir=log_dir)
            say(f"started {pkg}/{exe} (pid {procs[stage].pid})")
        ready = ReadyWatcher(node, stages)
        t0 = time.monotonic()
        ok = spin_until(executor, lambda: ready.all_ready or bool(failed()), args.timeout)
        if not (ok and ready.all_ready):
            dead = failed()
            err((f"node(s) exited at startup: {', '.join(dead)}" if dead else
                 f"not ready within {args.timeout:g} s: {', '.join(ready.not_ready())}") + "\n"
                + logs_tail(dead or ready.not_ready()))
            return 1
        links = [t for (a, b), t in LINKS.items() if a in stages and b in stages]
        spin_until(executor, lambda: all(node.count_publishers(t) and node.count_subscribers(t) for t in links),
                   args.timeout)
        # the runner's own endpoint on the last stage's output, matched BEFORE any frame flows (an endpoint that
        # is discovered while frames flow misses the first ones)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
        out_sub = node.create_subscription(message_class(FINAL_TYPES[final_topic]), final_topic, on_output, qos)
        spin_until(executor, lambda: out_sub.get_publisher_count() > 0, args.timeout)
        say(f"nodes ready in {time.monotonic() - t0:.1f} s")

        # 4. recorder -------------------------------------------------------------------------------------
        rec_topics = [t for s in stages for t in STAGES[s][2]] + [DIAGNOSTICS_TOPIC]
        procs["record"] = start_process(
            [sys.executable, "-m", "pip_bringup_scripts.record", "--out", str(live), "--discovery-timeout", "3",
             *rec_topics], name="record", env=env, log_dir=log_dir)
        rec_ready = ReadyWatcher(node, ["record"])
        if not spin_until(executor, lambda: rec_ready.all_ready or bool(failed()), args.timeout) \
                or not rec_ready.all_ready:
            err(f"recorder not ready within {args.timeout:g} s\n" + logs_tail(["record"]))
            return 1

        # 5. replay ---------------------------------------------------------------------------------------
        replay_cmd = [sys.executable, "-m", "pip_bringup_scripts.replay", str(args.bag), "--topics", *imu_topics,
                      "--stamp-map", str(stamp_map_path), "--wait-timeout", str(args.timeout),
                      "--progress-period", "1e9", "--settle", f"{args.settle:g}"]
        replay_cmd += ["--as-fast-as-possible"] if args.as_fast_as_possible else ["--rate", f"{args.rate:g}"]
        driver = None
        if prefix:   # its endpoints must be discovered BEFORE frames flow (discovery stalls the first frames)
            driver = CalibrationDriver(node, prefix)
            if not spin_until(executor, lambda: driver.client.service_is_ready()
                              and driver.sub.get_publisher_count() > 0, args.timeout):
                err("the imu_ingest calibrate service did not appear\n" + logs_tail(["imu_ingest"]))
                return 1
        procs["replay"] = start_process(replay_cmd, name="replay", env=env, log_dir=log_dir)
        if driver is not None:
            driver.replay = procs["replay"]
        say(f"replaying {args.bag} at "
            + ("full speed" if args.as_fast_as_possible else f"rate {args.rate:g}") + f" -> {final_topic}")
        t_replay = time.monotonic()
        expected_s = summary["duration_s"] / (args.rate if not args.as_fast_as_possible else 1e9)
        next_line = t_replay + args.progress_period
        while procs["replay"].poll() is None:
            executor.spin_once(timeout_sec=0.05)
            if driver is not None:
                driver.poll()
            if failed():
                err("a node stopped during the replay\n" + logs_tail(failed()))
                return 1
            if time.monotonic() - t_replay > expected_s + args.timeout + args.tail_timeout:
                err("the replay did not finish in time\n" + logs_tail(["replay"]))
                return 1
            if time.monotonic() >= next_line:
                next_line += args.progress_period
                say(f"{time.monotonic() - t_replay:6.1f} s | {final_topic}: {out_count[0]}/{frames_in_bag} frames "
                    f"({100.0 * out_count[0] / max(frames_in_bag, 1):.0f}%)")
        if procs["replay"].poll() != 0:
            err(f"pip-replay failed (exit {procs['replay'].poll()})\n" + logs_tail(["replay"]))
            return 1

        # 6. tail -----------------------------------------------------------------------------------------
        t_tail = time.monotonic()
        spin_until(executor, lambda: out_count[0] >= frames_in_bag or bool(failed())
                   or time.monotonic() - last_out[0] > args.tail_quiet, args.tail_timeout)
        if driver is not None:
            driver.poll()
            result["calibration_steps"] = driver.results
        say(f"replay done in {time.monotonic() - t_replay:.1f} s; {final_topic}: {out_count[0]}/{frames_in_bag} "
            f"frames (tail {time.monotonic() - t_tail:.1f} s)")
    except (KeyboardInterrupt, ExternalShutdownException):
        err("interrupted")
        status = 130
    finally:
        codes = stop_all(list(procs.values()), timeout=10.0, kill_timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        result["exit_codes"] = codes
        bad = {n: c for n, c in codes.items() if c != 0}
        if bad:
            say(f"processes that did not exit cleanly: {bad}")
    if status or not stamp_map_path.is_file():
        return status or 1

    # 7. output bag and figures ---------------------------------------------------------------------------
    stamp_map = load_stamp_map(stamp_map_path)
    out_topics = [t for s in stages for t in STAGES[s][2]]
    per_topic = analyse_live(live, stamp_map, out_topics)
    frames_replayed = int(len(stamp_map["bag"]))
    answered = per_topic.get(final_topic, {}).get("matched_frames", 0)
    final_counts = {s: parse_final_counts(procs[s].read_log()) for s in stages}
    ingest_counts = final_counts.get("imu_ingest", {})
    drops = {k.split(":", 1)[1]: v for k, v in ingest_counts.items() if k.startswith("drop:") and v}
    result.update({
        "frames_replayed": frames_replayed,
        "frames_answered": answered,
        "dropped_frames": frames_replayed - answered,
        "final_topic": final_topic,
        "unmatched_output_stamps": sum(v["unmatched_stamps"] for v in per_topic.values()),
        "topics": per_topic,
        "ingest_drops": drops,
        "node_final_counts": final_counts,
        "latency_ms": per_topic.get(final_topic, {}).get("latency"),
        "stamp_offset_ns": stamp_map["doc"].get("offset_ns"),
    })
    meta = {"pipeline": {k: result[k] for k in ("input", "stages", "rate", "frames_replayed", "dropped_frames",
                                                  "final_topic", "stamp_offset_ns")}}
    n_written = write_mapped_bag(live, args.out, stamp_map, overwrite=args.overwrite, metadata=json_ready(meta))
    if not args.keep_live:
        shutil.rmtree(live, ignore_errors=True)

    if args.no_evaluate:
        result["evaluation"] = None
    else:
        from .evaluate import EvaluationError, evaluate_bags, format_table

        try:
            result["evaluation"] = evaluate_bags(args.bag, args.out, want_latency=False)
            evaluation_text = format_table(result["evaluation"])
        except (EvaluationError, bag_io.BagError, ValueError) as exc:
            result["evaluation"] = {"skipped": str(exc)}
            evaluation_text = f"skipped: {exc}"

    # 8. report ------------------------------------------------------------------------------------------
    say("-" * 78)
    say(f"frames replayed {frames_replayed}; answered on {final_topic}: {answered}; "
        f"DROPPED {frames_replayed - answered}")
    for t, v in per_topic.items():
        say(f"  {t:24s} {v['messages']:6d} msgs, {v['matched_frames']:6d} frames, "
            f"{v['unmatched_stamps']} unmatched stamps; latency {_fmt_ms(v['latency'])}")
    missing_topics = [t for t in out_topics if t not in per_topic and t != "/pip/calibrated"]
    if missing_topics:
        say(f"  not published (yet): {', '.join(missing_topics)}")
    say(f"output stamps matching no input stamp: {result['unmatched_output_stamps']}")
    say("ingest drops by cause: " + (", ".join(f"{k}={v}" for k, v in drops.items()) or "none"))
    if prefix:
        result["calibration"] = calibration_report(log_dir / "calibration.yaml", args.bag)
        for step in result.get("calibration_steps", []):
            say(f"calibration {step['step']}: {'accepted' if step['accepted'] else 'REFUSED'}: {step['message']}")
        say(f"calibration result: {result['calibration']['text']}")
    say(f"END-TO-END LATENCY (IMU publish -> {final_topic} receive): {_fmt_ms(result['latency_ms'])}")
    if not args.no_evaluate:
        say("evaluation against the ground truth:")
        for line in evaluation_text.splitlines():
            say(f"  {line}")
    text = json.dumps(json_ready(result), indent=1)
    (args.out / SUMMARY_NAME).write_text(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
    say(f"wrote {args.out} ({n_written} messages, header stamps in bag time) and {args.out / SUMMARY_NAME}")
    if answered == 0:
        err(f"no frame came out on {final_topic}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
