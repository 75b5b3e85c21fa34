"""``pip-pipeline``: run a bag through the three PIP nodes as separate processes, record, evaluate, report.

Usage::

    pip-pipeline --bag IN --out OUT [--rate R | --as-fast-as-possible] [--weights W]
                 [--stages imu_ingest,kinematics,physics] [--composed] [--calibration known|none|FILE]
                 [--params-file YAML ...] [--log-dir DIR] [--json FILE] [--keep-live] [--overwrite]
                 [--plots] [--plots-dir DIR]

Steps (every wait is bounded; progress lines every ``--progress-period`` s); :func:`main` calls one function per
step, in this order:

1. One ROS domain for the whole run (``ROS_DOMAIN_ID`` from the environment, else a free one) with
   ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, shared by every process below (:mod:`processes`).
2. Calibration for ``imu_ingest`` (:func:`plan_run`): ``known`` (default) writes the bag's known calibration
   (``pip.calibration`` metadata of ``pip-convert`` bags) to ``DIR/calibration.yaml`` and passes it as
   ``calibration_file`` (not overwritten by the node); ``none`` starts uncalibrated (frames carry raw
   orientations, and the kinematics node is told to process them: ``process_uncalibrated:=true``); any other
   value is a calibration YAML to load; ``service`` (bags made with ``pip-convert --calibration-prefix``) starts
   uncalibrated (the kinematics node drops the frames until calibrated, its default) and calls the node's
   ``calibrate`` service, HEADING then TPOSE, while the replay is in each phase of the prefix
   (:class:`CalibrationDriver`), as a user would live; the report
   compares the calibration the node wrote with the bag's known one. ``sync.input_rate`` is set from the bag's
   rate so the ingest does not hold the first frames while estimating it.
3. The ``--stages`` nodes start, each in its own process group (logs in ``DIR``), or with ``--composed`` all in
   ONE ``pip_suite`` process (:mod:`suite`: the same nodes, one executor; log ``DIR/pip_suite.log``; each node's
   ``-p`` arguments targeted at it, :func:`suite.suite_ros_args`); the runner waits until each
   one's latched ``/pip/<node>/ready`` is true and the links between them are visible in the graph
   (:meth:`LiveRun.start_nodes`).
4. ``pip-record`` starts on every output topic that the stages publish (``/pip/imu_frame``,
   ``/pip/body_kinematics``, ``/pip/kinematics_pose``, ``/pip/joint_states``, ``/pip/odom``, ``/pip/grf/left``,
   ``/pip/grf/right``, ``/pip/contact_forces``, ``/pip/body_pose``, ``/pip/calibrated``, ``/diagnostics``) and
   the runner waits for its ``/pip/record/ready`` (:meth:`LiveRun.start_recorder`).
5. ``pip-replay`` publishes the bag's six IMU topics at ``--rate`` (default 1.0 = real time), RESTAMPED to the
   wall clock (one constant offset, see :mod:`replay`), once its subscribers are matched; it writes the stamp map
   (bag stamp -> sent stamp -> publish time) to ``DIR/stamp_map.json`` (:meth:`LiveRun.replay`).
6. The tail (:meth:`LiveRun.tail`): the runner waits until the last stage has answered every replayed frame, or
   nothing new came for ``--tail-quiet`` s (bounded by ``--tail-timeout``); then until every node has published
   a ``/diagnostics`` message BUILT AFTER the tail ended (one diagnostics period, 1 s by default; also bounded by
   ``--tail-timeout``), so that the recording holds each node's counts with every frame counted. Then it stops the
   nodes (SIGINT, then SIGKILL), and only then the recorder, which so records whatever the nodes publish while
   they shut down (:meth:`LiveRun.close`).
7. OUT is written from the live recording with every header stamp found in the stamp map MAPPED BACK to the input
   bag's clock (an exact byte patch of the CDR header), log times kept (= receive wall times): so
   ``pip-evaluate --reference IN --estimate OUT`` pairs frames exactly, and OUT can be re-evaluated later
   (:func:`write_mapped_bag`). ``OUT/pip_pipeline.json`` holds the summary and ``DIR/live/`` the raw recording
   with ``--keep-live``.
8. Report (:func:`collect_figures`, :func:`print_report`): frames replayed and answered per stage, DROPPED frames
   (replayed - answered by the last stage), output stamps that match no input stamp, each node's counters from its
   LAST ``/diagnostics`` status in the recording (:func:`node_diagnostics`; the ingest's drop counters by cause
   among them), with how that status stands to the node's last output, the end-to-end LATENCY per output topic =
   receive time (recorder) - publish time of the IMU sample (replay), median / p99 / max, and the evaluation
   against the bag's ground truth (:func:`evaluate.evaluate_bags`; skipped with a note when no stage publishes a
   pose topic yet, as with the node shells).

``--as-fast-as-possible`` is a stress mode: the ingest buffers the bursts (``imu_qos_depth`` 1000), but the
reliable keep-last-60 links between the later stages drop frames that a stage cannot keep up with (reported as
dropped). For exact processing of a whole bag faster than real time use ``pip-process`` (offline, no ROS).

With ``--plots`` (or ``--plots-dir DIR``) the figures and the animation of OUT (:mod:`plots`, as ``pip-plot``) go
into ``OUT/plots/`` (or DIR), against IN's ground truth when IN has one, else of the estimate alone.

Exit status: 0 when the run completed (whatever the figures), 1 when a process failed, nothing came out or the
``--plots`` failed, 2 for bad arguments or an unreadable input bag, 130 when interrupted.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from pip_kinematics.runtime.graph import GRAPH

from . import bag_io, bag_raw
from .evaluate import json_ready
from .bag_raw import RawBagWriter, bag_summary, cdr_stamp, has_header, read_raw, with_cdr_stamp
from .processes import ManagedProcess, apply_ros_env, start_node, start_process, stop_all

PROG = "pip-pipeline"

STAGE_ORDER = GRAPH.names
SUITE = "pip_suite"
"""The process name (and log name) of the one-process run (``--composed``)."""
#: Stage name -> (package, executable, output topics, the stage's main output), from the graph table.
STAGES = {n.name: (n.package, n.executable, tuple(t.absolute(GRAPH.namespace) for t in n.publishes),
                   n.topic(n.main_output).absolute(GRAPH.namespace)) for n in GRAPH.nodes}
#: Stage name -> the counter of its main output in its diagnostics (NodeHealth names counters ``out:<topic>``).
MAIN_OUTPUT_COUNTER = {n.name: f"out:{n.main_output}" for n in GRAPH.nodes}
#: Topics linking consecutive stages (both ends must be in the graph before replaying).
LINKS = {(a, b): GRAPH.link(a, b) for a, b in zip(STAGE_ORDER, STAGE_ORDER[1:])}
FINAL_TYPES = GRAPH.outputs()
#: States published once (transient local: calibrated, robot_description, /tf_static): no per-frame stamps.
LATCHED_TOPICS = frozenset(t.absolute(GRAPH.namespace) for n in GRAPH.nodes for t in n.publishes
                           if t.qos == "latched")
DIAGNOSTICS_TOPIC = "/diagnostics"
SUMMARY_NAME = "pip_pipeline.json"
_INT_RE = re.compile(r"-?\d+")


class RunError(Exception):
    """Ends the run with a message on stderr; ``code`` is the exit status (1: a process failed, 2: bad input)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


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
    ap.add_argument("--composed", action="store_true",
                    help="run the stages in one pip_suite process (one executor) instead of one process each")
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
    ap.add_argument("--plots", action="store_true", help="also write the figures and animation (pip-plot) into "
                    "OUT/plots/, against IN's ground truth when it has one")
    ap.add_argument("--plots-dir", type=Path, help="--plots into this folder instead of OUT/plots")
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
    args.plots = args.plots or args.plots_dir is not None
    if args.plots and "kinematics" not in stages:
        ap.error("--plots needs a pose: --stages with kinematics")
    if not (math.isfinite(args.rate) and args.rate > 0.0):
        ap.error("--rate must be > 0")
    if args.timeout <= 0 or args.tail_timeout <= 0 or args.tail_quiet <= 0:
        ap.error("--timeout, --tail-timeout and --tail-quiet must be > 0")
    return args


def say(msg: str) -> None:
    print(f"[{PROG}] {msg}", flush=True)


def err(msg) -> None:
    print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)


# --- post-processing (no rclpy) --------------------------------------------------------------------------

def load_stamp_map(path: Path) -> dict:
    """The replay's stamp map as arrays: ``bag``, ``sent``, ``publish`` (int64 ns), plus the raw JSON fields."""
    doc = json.loads(path.read_text())
    rows = np.array(doc["stamps"], dtype=np.int64).reshape(-1, 3)
    return {"bag": rows[:, 0], "sent": rows[:, 1], "publish": rows[:, 2], "doc": doc}


def analyse_live(live: Path, stamp_map: dict, topics: list[str]) -> dict:
    """Per output topic: message count, stamps matching an input stamp, and latency (receive - publish)."""
    from pip_kinematics.core.learning.metrics import latency

    publish = dict(zip(stamp_map["sent"].tolist(), stamp_map["publish"].tolist()))
    per: dict[str, dict] = {}
    stamps: dict[str, list[int]] = {t: [] for t in topics}
    receive: dict[str, list[int]] = {t: [] for t in topics}
    counts = {t: 0 for t in topics}
    unmatched = {t: 0 for t in topics}
    if live.exists():
        for topic, msgtype, log_ns, raw in read_raw(live, topics):
            if not has_header(msgtype) or topic in LATCHED_TOPICS:
                continue
            counts[topic] += 1
            s = cdr_stamp(raw, msgtype)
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
                if has_header(msgtype) and topic not in LATCHED_TOPICS:
                    s = cdr_stamp(raw, msgtype)
                    if s in back and back[s] != s:
                        raw = with_cdr_stamp(raw, back[s], msgtype)
                writer.write_raw(topic, msgtype, log_ns, raw)
                n += 1
    return n


def stage_of_status(name: str) -> str:
    """The node a ``DiagnosticStatus`` is about: NodeHealth names its status after the node's fully qualified name
    (``/pip/imu_ingest``), so its last path component."""
    return name.rstrip("/").rsplit("/", 1)[-1]


def split_status_values(values) -> tuple[dict[str, int], dict[str, str]]:
    """A status's ``KeyValue`` list as (counts, other values). NodeHealth writes its counters first, each as
    ``str(int)``, then the values its node sets (rates such as ``60.0``, states, paths), then ``ready``; the
    message does not mark where the counters end, so the counts are the INTEGER values: the counters plus any
    integer a node sets as a value (physics' ``not_ok_frames``)."""
    counts: dict[str, int] = {}
    other: dict[str, str] = {}
    for kv in values:
        if _INT_RE.fullmatch(kv.value.strip()):
            counts[kv.key] = int(kv.value)
        else:
            other[kv.key] = kv.value
    return counts, other


def node_diagnostics(live: Path, stages: Sequence[str]) -> dict[str, dict]:
    """Each stage node's LAST ``/diagnostics`` status in the recording ``live``, and how it stands to the node's
    last output there. Stages without a status in the recording are absent.

    Per stage: ``status_name``, ``level`` (0 OK, 1 WARN, 2 ERROR, 3 STALE), ``message``, ``counts`` (its
    counters, :func:`split_status_values`), ``values`` (the other key/values), ``stamp_ns`` (the array's header
    stamp: the node's clock when it built the status), ``log_time_ns`` (receive time in the recording),
    ``statuses`` (how many of its statuses the recording holds), ``output_messages`` and ``last_output_log_ns``
    (messages on its main output topic in the recording, and the receive time of the last one; None when none),
    ``after_last_output_s`` = (``stamp_ns`` - ``last_output_log_ns``) / 1e9 (None without an output): >= 0 when the
    status was built after the recorder had received the node's last output, so its counters include every frame
    it published (a stage counts a frame before it publishes it); < 0: the counters may miss the last frames.
    ``output_counted``: whether the node's ``out:<main output>`` counter equals ``output_messages``.

    "Last" is by header stamp (one node's statuses are received in order: this only guards against reordering
    between readers). Counters changed after that status (e.g. during shutdown) are not in it.
    """
    wanted = {s: STAGES[s][3] for s in stages}
    by_output = {topic: s for s, topic in wanted.items()}
    last: dict[str, tuple[int, int, object]] = {}
    statuses = dict.fromkeys(wanted, 0)
    outputs = dict.fromkeys(wanted, 0)
    last_output: dict[str, int | None] = dict.fromkeys(wanted)
    if not live.exists():
        return {}
    store = bag_io.typestore()
    for topic, msgtype, log_ns, raw in read_raw(live, [DIAGNOSTICS_TOPIC, *by_output]):
        if topic in by_output:
            stage = by_output[topic]
            outputs[stage] += 1
            last_output[stage] = log_ns if last_output[stage] is None else max(last_output[stage], log_ns)
            continue
        msg = store.deserialize_cdr(raw, msgtype)
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        for status in msg.status:
            stage = stage_of_status(status.name)
            if stage not in wanted:
                continue
            statuses[stage] += 1
            if stage not in last or (stamp, log_ns) >= last[stage][:2]:
                last[stage] = (stamp, log_ns, status)
    out: dict[str, dict] = {}
    for stage, (stamp, log_ns, status) in last.items():
        counts, values = split_status_values(status.values)
        level = status.level
        level = int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) else int(level)
        end = last_output[stage]
        counted = counts.get(MAIN_OUTPUT_COUNTER[stage])
        out[stage] = {"status_name": status.name, "level": level, "message": status.message, "counts": counts,
                      "values": values, "stamp_ns": stamp, "log_time_ns": log_ns, "statuses": statuses[stage],
                      "output_messages": outputs[stage], "last_output_log_ns": end,
                      "after_last_output_s": None if end is None else (stamp - end) / 1e9,
                      "output_counted": counted == outputs[stage]}
    return {s: out[s] for s in stages if s in out}


def diagnostics_lines(diagnostics: dict[str, dict], stages: Sequence[str]) -> list[str]:
    """One report line per stage: where its counts come from and whether they cover its last output."""
    lines = []
    for stage in stages:
        d = diagnostics.get(stage)
        if d is None:
            lines.append(f"  {stage:10s} no /diagnostics status in the recording: no counts")
            continue
        age = d["after_last_output_s"]
        if age is None:
            when = "no output recorded"
        elif age >= 0.0:
            when = f"built {age:.2f} s after its last output"
        else:
            when = f"built {-age:.2f} s BEFORE its last output: its counts may miss the last frames"
        counter = MAIN_OUTPUT_COUNTER[stage]
        n = d["counts"].get(counter)
        check = f"{counter}={n}" + (" = " if d["output_counted"] else " != ") + f"{d['output_messages']} recorded"
        lines.append(f"  {stage:10s} last of {d['statuses']} statuses, {when}; {check}")
    return lines


def _fmt_ms(lat: dict) -> str:
    if not lat or not lat.get("count"):
        return "n/a"
    return (f"median {lat['median_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms "
            f"({lat['count']} frames)")


def calibration_report(cal_file: Path, bag: Path) -> dict:
    """State of the calibration the node wrote, and its angle to the bag's known calibration (deg)."""
    from pip_kinematics.core.imu.calibration_store import load_calibration_file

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


# --- the run, step 2: what it needs, settled before any process starts ------------------------------------

@dataclass
class Plan:
    """The inputs of a run (:func:`plan_run`): the checked input bag, the log folder and each node's arguments."""

    summary: dict                      #: :func:`bag_raw.bag_summary` of the input bag
    imu_topics: list[str]              #: the six IMU topics replayed
    log_dir: Path
    stages: list[str]                  #: the ``--stages`` nodes, in stream order
    node_args: dict[str, list[str]]    #: ROS arguments of each stage (the ``--params-file`` ones first)
    calibration_note: str              #: how the ingest is calibrated, for the report
    prefix: dict | None                #: the bag's calibration prefix with ``--calibration service``, else None

    @property
    def frames_in_bag(self) -> int:
        return self.summary["topics"][self.imu_topics[-1]][1]

    @property
    def live(self) -> Path:
        return self.log_dir / "live"

    @property
    def stamp_map_path(self) -> Path:
        return self.log_dir / "stamp_map.json"

    @property
    def final_topic(self) -> str:
        return STAGES[self.stages[-1]][3]

    @property
    def out_topics(self) -> list[str]:
        return [t for s in self.stages for t in STAGES[s][2]]


def check_input_bag(args: argparse.Namespace) -> tuple[dict, list[str]]:
    """(summary, IMU topics) of ``--bag``; RunError (exit 2) for an unreadable bag, a missing IMU topic, or an
    existing ``--out`` without ``--overwrite``."""
    try:
        summary = bag_summary(args.bag)
    except bag_io.BagError as exc:
        raise RunError(str(exc), 2) from None
    imu_topics = [bag_io.imu_topic(s) for s in bag_io.IMU_SITES]
    missing = [t for t in imu_topics if t not in summary["topics"]]
    if missing:
        raise RunError(f"{args.bag}: no IMU topic(s) {', '.join(missing)}", 2)
    if args.out.exists() and not args.overwrite:
        raise RunError(f"{args.out}: exists already (choose another --out or pass --overwrite)", 2)
    return summary, imu_topics


def prepare_log_dir(args: argparse.Namespace) -> Path:
    """``--log-dir`` (default OUT.logs next to OUT), created, without the leftovers of an earlier run into it."""
    log_dir = args.log_dir or args.out.with_name(args.out.name + ".logs")
    log_dir.mkdir(parents=True, exist_ok=True)
    if (log_dir / "live").exists():
        shutil.rmtree(log_dir / "live")
    (log_dir / "stamp_map.json").unlink(missing_ok=True)
    return log_dir


def calibration_arguments(args: argparse.Namespace, log_dir: Path) -> tuple[list[str], str, dict | None]:
    """The ingest's calibration arguments for ``--calibration`` (module docstring, step 2): (ROS arguments, a note
    for the report, the bag's calibration prefix or None). RunError (exit 2) when the bag cannot provide it."""
    from pip_kinematics.core.imu.calibration_store import CalibrationState, save_calibration_file

    ingest_args = ["-p", "calibration.save:=false"]
    if args.calibration == "service":
        prefix = bag_io.read_take_info(args.bag).get("calibration_prefix")
        if not isinstance(prefix, dict):
            raise RunError(f"--calibration service needs a bag with a calibration prefix (pip-convert "
                           f"--calibration-prefix); {args.bag} has none", 2)
        cal_file = log_dir / "calibration.yaml"
        cal_file.unlink(missing_ok=True)
        return (["-p", f"calibration_file:={cal_file}",
                 "-p", f"calibration.reference_sensor:={prefix.get('reference_sensor', 'pelvis')}"],
                f"through the imu_ingest calibrate service on the bag's prefix (written to {cal_file})", prefix)
    if args.calibration == "known":
        try:
            cal = bag_io.read_calibration(args.bag)
        except bag_io.BagError as exc:
            raise RunError(f"{exc} (use --calibration none or PATH)", 2) from None
        cal_file = save_calibration_file(log_dir / "calibration.yaml", CalibrationState(cal, True, True),
                                         source=f"{PROG}: known calibration of {args.bag}")
        return [*ingest_args, "-p", f"calibration_file:={cal_file}"], f"the bag's known calibration ({cal_file})", None
    if args.calibration == "none":
        return ingest_args, "none (uncalibrated)", None
    path = Path(args.calibration)
    if not path.is_file():
        raise RunError(f"--calibration {path}: no such file", 2)
    return [*ingest_args, "-p", f"calibration_file:={path.resolve()}"], str(path), None


def node_arguments(args: argparse.Namespace, ingest_args: list[str]) -> dict[str, list[str]]:
    """ROS arguments of every stage: the ``--params-file`` files, then the ingest's calibration and input rate, the
    subject's height (as pip-process uses it) and the kinematics ``--weights``."""
    ingest_args = list(ingest_args)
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
    if args.calibration == "none":   # never calibrated: the raw-orientation poses are what this run is for
        node_args["kinematics"] += ["-p", "process_uncalibrated:=true"]
    return {stage: [*common, *a] for stage, a in node_args.items()}


def plan_run(args: argparse.Namespace) -> Plan:
    """Check the input, prepare the log folder and the calibration, and build each node's arguments (RunError)."""
    summary, imu_topics = check_input_bag(args)
    log_dir = prepare_log_dir(args)
    ingest_args, calibration_note, prefix = calibration_arguments(args, log_dir)
    return Plan(summary=summary, imu_topics=imu_topics, log_dir=log_dir, stages=list(args.stage_list),
                node_args=node_arguments(args, ingest_args), calibration_note=calibration_note, prefix=prefix)


# --- the run, steps 3 to 6: the live part (rclpy) ----------------------------------------------------------

class DiagnosticsWatch:
    """The runner's own ``/diagnostics`` subscription: the newest header stamp (node clock, ns) of each stage's
    status, to know when every node has published its counts after the tail (:meth:`LiveRun.final_diagnostics`)."""

    def __init__(self, node, stages: Sequence[str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.stages = list(stages)
        self.newest: dict[str, int] = {}
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_message, qos)

    def _on_message(self, msg) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for status in msg.status:
            stage = stage_of_status(status.name)
            if stage in self.stages:
                self.newest[stage] = max(self.newest.get(stage, stamp), stamp)

    def not_since(self, stamp_ns: int) -> list[str]:
        """The stages with no status built after ``stamp_ns`` (wall clock, ns)."""
        return [s for s in self.stages if self.newest.get(s, -1) <= stamp_ns]


class LiveRun:
    """The ROS side of one run: the runner's node, the processes it starts, and the bounded waits of steps 3 to 6.
    Each step raises :class:`RunError` when it fails; :meth:`close` stops everything (always call it)."""

    def __init__(self, args: argparse.Namespace, plan: Plan, env: dict[str, str]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.args, self.plan, self.env = args, plan, env
        self.procs: dict[str, ManagedProcess] = {}
        self.driver: CalibrationDriver | None = None
        self.diagnostics: DiagnosticsWatch | None = None
        self.out_count = 0
        self.last_out = time.monotonic()
        rclpy.init()
        self.node = rclpy.create_node("pipeline_runner", namespace="/pip")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    # helpers ----------------------------------------------------------------------------------------------
    def _on_output(self, _msg) -> None:
        self.out_count += 1
        self.last_out = time.monotonic()

    def failed(self) -> list[str]:
        """The processes (all but the replay, which ends by itself) that have exited."""
        return [name for name, p in self.procs.items() if p.poll() is not None and name != "replay"]

    def logs_tail(self, names) -> str:
        """The end of each named process's log (a stage of a --composed run: the pip_suite process's)."""
        names = dict.fromkeys(n if n in self.procs else SUITE for n in names)
        return "\n".join(f"--- {n} (exit {self.procs[n].poll()}) ---\n{self.procs[n].read_log()[-2500:]}"
                         for n in names if n in self.procs)

    def _spin_until(self, predicate, timeout_s: float) -> bool:
        from .ros_wait import spin_until

        return spin_until(self.executor, predicate, timeout_s)

    def _progress(self) -> str:
        return f"{self.plan.final_topic}: {self.out_count}/{self.plan.frames_in_bag} frames"

    # step 3 -----------------------------------------------------------------------------------------------
    def start_nodes(self) -> None:
        """Start the stage nodes; wait until each is ready, the links between them and the runner's own
        subscription to the last stage's output are matched (before any frame flows: an endpoint discovered while
        frames flow misses the first ones)."""
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from .bag_raw import message_class
        from .ros_wait import ReadyWatcher

        args, plan, node = self.args, self.plan, self.node
        if args.composed:
            from .suite import suite_ros_args

            ros_args = suite_ros_args({s: plan.node_args[s] for s in plan.stages})
            self.procs[SUITE] = start_node("pip_bringup_scripts", SUITE, args=["--nodes", ",".join(plan.stages)],
                                           ros_args=ros_args, env=self.env, log_dir=plan.log_dir)
            say(f"started pip_bringup_scripts/{SUITE} with {', '.join(plan.stages)} (pid {self.procs[SUITE].pid})")
        else:
            for stage in plan.stages:
                pkg, exe, _, _ = STAGES[stage]
                self.procs[stage] = start_node(pkg, exe, ros_args=plan.node_args[stage], env=self.env,
                                               log_dir=plan.log_dir)
                say(f"started {pkg}/{exe} (pid {self.procs[stage].pid})")
        ready = ReadyWatcher(node, plan.stages)
        t0 = time.monotonic()
        ok = self._spin_until(lambda: ready.all_ready or bool(self.failed()), args.timeout)
        if not (ok and ready.all_ready):
            dead = self.failed()
            raise RunError((f"node(s) exited at startup: {', '.join(dead)}" if dead else
                            f"not ready within {args.timeout:g} s: {', '.join(ready.not_ready())}") + "\n"
                           + self.logs_tail(dead or ready.not_ready()))
        links = [t for (a, b), t in LINKS.items() if a in plan.stages and b in plan.stages]
        self._spin_until(lambda: all(node.count_publishers(t) and node.count_subscribers(t) for t in links),
                         args.timeout)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
        out_sub = node.create_subscription(message_class(FINAL_TYPES[plan.final_topic]), plan.final_topic,
                                           self._on_output, qos)
        self._spin_until(lambda: out_sub.get_publisher_count() > 0, args.timeout)
        self.diagnostics = DiagnosticsWatch(node, plan.stages)
        say(f"nodes ready in {time.monotonic() - t0:.1f} s")

    # step 4 -----------------------------------------------------------------------------------------------
    def start_recorder(self) -> None:
        """Start pip-record on every output topic of the stages and /diagnostics; wait for its ready."""
        from .ros_wait import ReadyWatcher

        rec_topics = [*self.plan.out_topics, DIAGNOSTICS_TOPIC]
        self.procs["record"] = start_process(
            [sys.executable, "-m", "pip_bringup_scripts.record", "--out", str(self.plan.live),
             "--discovery-timeout", "3", *rec_topics], name="record", env=self.env, log_dir=self.plan.log_dir)
        rec_ready = ReadyWatcher(self.node, ["record"])
        if not self._spin_until(lambda: rec_ready.all_ready or bool(self.failed()), self.args.timeout) \
                or not rec_ready.all_ready:
            raise RunError(f"recorder not ready within {self.args.timeout:g} s\n" + self.logs_tail(["record"]))

    # step 5 -----------------------------------------------------------------------------------------------
    def replay(self) -> None:
        """Start pip-replay (with --calibration service, the calibration driver first) and spin until it ends,
        with a progress line every --progress-period s."""
        args, plan = self.args, self.plan
        replay_cmd = [sys.executable, "-m", "pip_bringup_scripts.replay", str(args.bag), "--topics",
                      *plan.imu_topics, "--stamp-map", str(plan.stamp_map_path), "--wait-timeout", str(args.timeout),
                      "--progress-period", "1e9", "--settle", f"{args.settle:g}"]
        replay_cmd += ["--as-fast-as-possible"] if args.as_fast_as_possible else ["--rate", f"{args.rate:g}"]
        if plan.prefix:   # its endpoints must be discovered BEFORE frames flow (discovery stalls the first frames)
            driver = self.driver = CalibrationDriver(self.node, plan.prefix)
            if not self._spin_until(lambda: driver.client.service_is_ready()
                                    and driver.sub.get_publisher_count() > 0, args.timeout):
                raise RunError("the imu_ingest calibrate service did not appear\n" + self.logs_tail(["imu_ingest"]))
        replay = self.procs["replay"] = start_process(replay_cmd, name="replay", env=self.env, log_dir=plan.log_dir)
        if self.driver is not None:
            self.driver.replay = replay
        say(f"replaying {args.bag} at " + ("full speed" if args.as_fast_as_possible else f"rate {args.rate:g}")
            + f" -> {plan.final_topic}")
        self.t_replay = time.monotonic()
        expected_s = plan.summary["duration_s"] / (args.rate if not args.as_fast_as_possible else 1e9)
        next_line = self.t_replay + args.progress_period
        while replay.poll() is None:
            self.executor.spin_once(timeout_sec=0.05)
            if self.driver is not None:
                self.driver.poll()
            if self.failed():
                raise RunError("a node stopped during the replay\n" + self.logs_tail(self.failed()))
            if time.monotonic() - self.t_replay > expected_s + args.timeout + args.tail_timeout:
                raise RunError("the replay did not finish in time\n" + self.logs_tail(["replay"]))
            if time.monotonic() >= next_line:
                next_line += args.progress_period
                say(f"{time.monotonic() - self.t_replay:6.1f} s | {self._progress()} "
                    f"({100.0 * self.out_count / max(plan.frames_in_bag, 1):.0f}%)")
        if replay.poll() != 0:
            raise RunError(f"pip-replay failed (exit {replay.poll()})\n" + self.logs_tail(["replay"]))

    # step 6 -----------------------------------------------------------------------------------------------
    def tail(self) -> None:
        """Wait until every frame is answered, or --tail-quiet s without one (at most --tail-timeout s)."""
        args = self.args
        t_tail = time.monotonic()
        self._spin_until(lambda: self.out_count >= self.plan.frames_in_bag or bool(self.failed())
                         or time.monotonic() - self.last_out > args.tail_quiet, args.tail_timeout)
        if self.driver is not None:
            self.driver.poll()
        say(f"replay done in {time.monotonic() - self.t_replay:.1f} s; {self._progress()} "
            f"(tail {time.monotonic() - t_tail:.1f} s)")

    def final_diagnostics(self) -> list[str]:
        """Wait (at most --tail-timeout s) until every node has published a /diagnostics status built after now,
        i.e. after the tail: the recording then holds counts that include the node's last frame. Returns the
        nodes that did not (their counts in the report are older: it says by how much)."""
        since = time.time_ns()   # the nodes stamp their statuses with their ROS clock: the system clock here
        watch = self.diagnostics
        self._spin_until(lambda: not watch.not_since(since) or bool(self.failed()), self.args.tail_timeout)
        late = watch.not_since(since)
        if late:
            say(f"no /diagnostics after the tail from {', '.join(late)} within {self.args.tail_timeout:g} s")
        return late

    def close(self) -> dict[str, int]:
        """Stop the nodes (SIGINT, then SIGKILL), then the recorder and the replay, then the runner's node;
        the exit code of every process started, in start order."""
        import rclpy

        nodes = [p for name, p in self.procs.items() if name in STAGES or name == SUITE]
        others = [p for p in self.procs.values() if p not in nodes]
        codes = stop_all(nodes, timeout=10.0, kill_timeout=5.0)   # the recorder still records while they stop
        codes.update(stop_all(others, timeout=10.0, kill_timeout=5.0))
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()
        return {name: codes[name] for name in self.procs}


def run_live(args: argparse.Namespace, plan: Plan, env: dict[str, str], result: dict) -> int:
    """Steps 3 to 6; adds ``exit_codes`` (and ``calibration_steps``) to ``result``. Returns 0, or the exit
    status of a failed run (1; 130 when interrupted)."""
    from rclpy.executors import ExternalShutdownException

    run = LiveRun(args, plan, env)
    status = 0
    try:
        run.start_nodes()
        run.start_recorder()
        run.replay()
        run.tail()
        if run.driver is not None:
            result["calibration_steps"] = run.driver.results
        run.final_diagnostics()
    except RunError as exc:
        err(exc)
        status = exc.code
    except (KeyboardInterrupt, ExternalShutdownException):
        err("interrupted")
        status = 130
    finally:
        codes = result["exit_codes"] = run.close()
        bad = {n: c for n, c in codes.items() if c != 0}
        if bad:
            say(f"processes that did not exit cleanly: {bad}")
    return status


# --- the run, steps 7 and 8: OUT, figures, report (no rclpy) ---------------------------------------------

def collect_figures(args: argparse.Namespace, plan: Plan, stamp_map: dict, diagnostics: dict[str, dict]) -> dict:
    """The summary fields: frames and latency per topic from the live recording (:func:`analyse_live`), the
    nodes' counts from their last /diagnostics there (``diagnostics``, :func:`node_diagnostics`: counters in
    ``node_final_counts``, the rest of the status in ``node_diagnostics``), and the calibration report."""
    per_topic = analyse_live(plan.live, stamp_map, plan.out_topics)
    frames_replayed = int(len(stamp_map["bag"]))
    answered = per_topic.get(plan.final_topic, {}).get("matched_frames", 0)
    final_counts = {s: diagnostics[s]["counts"] if s in diagnostics else {} for s in plan.stages}
    ingest_counts = final_counts.get("imu_ingest", {})
    fields = {
        "frames_replayed": frames_replayed,
        "frames_answered": answered,
        "dropped_frames": frames_replayed - answered,
        "final_topic": plan.final_topic,
        "unmatched_output_stamps": sum(v["unmatched_stamps"] for v in per_topic.values()),
        "topics": per_topic,
        "ingest_drops": {k.split(":", 1)[1]: v for k, v in ingest_counts.items() if k.startswith("drop:") and v},
        "node_final_counts": final_counts,
        "node_diagnostics": {s: {k: v for k, v in d.items() if k != "counts"} for s, d in diagnostics.items()},
        "latency_ms": per_topic.get(plan.final_topic, {}).get("latency"),
        "stamp_offset_ns": stamp_map["doc"].get("offset_ns"),
    }
    if plan.prefix:
        fields["calibration"] = calibration_report(plan.log_dir / "calibration.yaml", args.bag)
    return fields


def write_out(args: argparse.Namespace, plan: Plan, stamp_map: dict, result: dict) -> int:
    """Step 7: OUT from the live recording, stamps mapped back (:func:`write_mapped_bag`); drops the live
    recording unless --keep-live. Returns the number of messages written."""
    meta = {"pipeline": {k: result[k] for k in ("input", "stages", "composed", "rate", "frames_replayed",
                                                  "dropped_frames", "final_topic", "stamp_offset_ns")}}
    n_written = write_mapped_bag(plan.live, args.out, stamp_map, overwrite=args.overwrite, metadata=json_ready(meta))
    if not args.keep_live:
        shutil.rmtree(plan.live, ignore_errors=True)
    return n_written


def evaluate_out(args: argparse.Namespace, result: dict) -> str | None:
    """``result["evaluation"]`` (None with --no-evaluate, ``{"skipped": why}`` when it cannot be done); returns
    its table, or None with --no-evaluate."""
    if args.no_evaluate:
        result["evaluation"] = None
        return None
    from .evaluate import EvaluationError, evaluate_bags, format_table

    try:
        result["evaluation"] = evaluate_bags(args.bag, args.out, want_latency=False)
        return format_table(result["evaluation"])
    except (EvaluationError, bag_io.BagError, ValueError) as exc:
        result["evaluation"] = {"skipped": str(exc)}
        return f"skipped: {exc}"


def print_report(plan: Plan, result: dict, evaluation_text: str | None, diagnostics: dict[str, dict]) -> None:
    """Step 8: the report lines (module docstring)."""
    final_topic, per_topic = plan.final_topic, result["topics"]
    say("-" * 78)
    say(f"frames replayed {result['frames_replayed']}; answered on {final_topic}: {result['frames_answered']}; "
        f"DROPPED {result['dropped_frames']}")
    for t, v in per_topic.items():
        say(f"  {t:24s} {v['messages']:6d} msgs, {v['matched_frames']:6d} frames, "
            f"{v['unmatched_stamps']} unmatched stamps; latency {_fmt_ms(v['latency'])}")
    missing_topics = [t for t in plan.out_topics if t not in per_topic and t not in LATCHED_TOPICS]
    if missing_topics:
        say(f"  not published (yet): {', '.join(missing_topics)}")
    say(f"output stamps matching no input stamp: {result['unmatched_output_stamps']}")
    say("node counts (each node's last /diagnostics status in the recording):")
    for line in diagnostics_lines(diagnostics, plan.stages):
        say(line)
    say("ingest drops by cause: " + (", ".join(f"{k}={v}" for k, v in result["ingest_drops"].items()) or "none"))
    if plan.prefix:
        for step in result.get("calibration_steps", []):
            say(f"calibration {step['step']}: {'accepted' if step['accepted'] else 'REFUSED'}: {step['message']}")
        say(f"calibration result: {result['calibration']['text']}")
    say(f"END-TO-END LATENCY (IMU publish -> {final_topic} receive): {_fmt_ms(result['latency_ms'])}")
    if evaluation_text is not None:
        say("evaluation against the ground truth:")
        for line in evaluation_text.splitlines():
            say(f"  {line}")


def write_summary(args: argparse.Namespace, result: dict) -> None:
    """The summary JSON: OUT/pip_pipeline.json, and --json."""
    text = json.dumps(json_ready(result), indent=1)
    (args.out / SUMMARY_NAME).write_text(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)


def write_plots(args: argparse.Namespace) -> bool:
    """``--plots``: the figures of OUT (:func:`plots.plots_for_run`, IN as the reference when it has ground truth)
    into ``--plots-dir`` or OUT/plots; False (said) when they failed."""
    from .plots import plots_for_run

    try:
        plots_for_run(args.bag, args.out, args.plots_dir or args.out / "plots", log=lambda m: say(f"plots: {m}"))
    except (bag_io.BagError, OSError) as exc:
        err(f"plots: {exc}")
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        plan = plan_run(args)                                                       # step 2
    except RunError as exc:
        err(exc)
        return exc.code
    env = apply_ros_env()                                                           # step 1
    say(f"{args.bag}: {plan.frames_in_bag} IMU frames, {plan.summary['duration_s']:.1f} s; stages "
        f"{', '.join(plan.stages)}{' in one process' if args.composed else ''}; "
        f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} (LOCALHOST); logs in {plan.log_dir}/")
    say(f"calibration: {plan.calibration_note}")
    result: dict = {"input": str(args.bag), "output": str(args.out), "stages": plan.stages, "rate":
                    None if args.as_fast_as_possible else args.rate, "log_dir": str(plan.log_dir),
                    "composed": args.composed}
    status = run_live(args, plan, env, result)                                      # steps 3 to 6
    if status or not plan.stamp_map_path.is_file():
        return status or 1
    stamp_map = load_stamp_map(plan.stamp_map_path)
    diagnostics = node_diagnostics(plan.live, plan.stages)
    result.update(collect_figures(args, plan, stamp_map, diagnostics))               # figures for step 8
    n_written = write_out(args, plan, stamp_map, result)                            # step 7
    evaluation_text = evaluate_out(args, result)
    print_report(plan, result, evaluation_text, diagnostics)                        # step 8
    write_summary(args, result)
    say(f"wrote {args.out} ({n_written} messages, header stamps in bag time) and {args.out / SUMMARY_NAME}")
    if args.plots and result["frames_answered"] and not write_plots(args):
        return 1
    if result["frames_answered"] == 0:
        err(f"no frame came out on {plan.final_topic}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
