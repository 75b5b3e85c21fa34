"""Soak: M minutes of 60 Hz IMU input through the three node processes; memory, drops and latency per minute.

Usage::

    python -m pip_bringup_scripts.soak --minutes M [--bag BAG] [--weights W] [--json FILE] [--log-dir DIR]

* The three nodes (``imu_ingest``, ``kinematics``, ``physics``) start as separate processes (:mod:`processes`,
  one ROS domain, LOCALHOST discovery) with the bag's known calibration, as ``pip-pipeline --calibration known``.
* This process feeds them: the six ``/pip/imu/<site>`` streams of ``--bag`` (default: the sample bag), LOOPED,
  published as the bag's CDR bytes at ``--rate-hz`` (60) on an absolute wall-clock schedule, each frame's six
  samples restamped with the wall time of its publish (:class:`ImuFeeder`).
* It receives ``/pip/joint_states`` (the last stage, raw bytes): a frame is DROPPED when no JointState with its
  stamp came back by the end (a tail wait of up to ``--tail-s``); LATENCY = receive wall time - header stamp (=
  publish wall time of the IMU samples), ms: median, p99 and max per minute and overall.
* RSS (``/proc/<pid>/status`` VmRSS, MiB) of each node process every 10 s: at ready, after the first minute
  (allocations of the start-up and the first frames are done by then) and at the end; growth % from the first
  minute's mark (the leak figure) and from ready.

The result is a dict (:func:`run_soak`), printed as a table and written as JSON with ``--json``. ``pip-bench soak``
wires :func:`add_arguments` and :func:`run_soak`. Exit status 0 when the run completed (whatever the figures),
1 when a node failed or nothing came out, 2 for bad arguments, 130 on Ctrl-C (the nodes are stopped).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from . import bag_io
from .bag_raw import cdr_stamp, read_raw, with_cdr_stamp
from .processes import ManagedProcess, apply_ros_env, domain_looks_free, exits_130_on_sigint, start_node, stop_all

PROG = "pip-soak"
SAMPLE_BAG = Path(__file__).resolve().parents[1] / "data" / "16_17"
NODES = (("imu_ingest", "pip_kinematics"), ("kinematics", "pip_kinematics"), ("physics", "pip_physics"))
FINAL_TOPIC = "/pip/joint_states"
RSS_PERIOD_S = 10.0


# ------------------------------------------------------------------------------------------------- input


def load_bag_frames(bag: str | Path, sites=bag_io.IMU_SITES) -> list[list[bytes]]:
    """The bag's IMU samples as frames: one list of six CDR ``sensor_msgs/Imu`` per stamp (``sites`` order),
    frames in stamp order; stamps where a sensor is missing are left out. Raises BagError / ValueError."""
    topics = [bag_io.imu_topic(s) for s in sites]
    by_stamp: dict[int, dict[str, bytes]] = {}
    for topic, _type, _log, raw in read_raw(bag, topics):
        by_stamp.setdefault(cdr_stamp(raw), {})[topic] = bytes(raw)
    frames = [[msgs[t] for t in topics] for _, msgs in sorted(by_stamp.items()) if len(msgs) == len(topics)]
    if not frames:
        raise ValueError(f"{bag}: no frame with all six IMU topics")
    return frames


class ImuFeeder:
    """Publishes ``frames`` (looped) on ``/pip/imu/<site>`` at ``rate_hz`` from a background thread.

    Frame k is due at ``t0 + k / rate_hz`` (monotonic); its six samples carry ``header.stamp`` = the node clock's
    wall time (ns) when it goes out. A stall longer than ``max_lag_s`` moves the schedule on (counted in
    :attr:`lag_resets`) instead of bursting the backlog. Sites in :attr:`silent` are not published (fault
    injection); :attr:`sent` holds every frame's stamp (ns) in order.
    """

    def __init__(self, node, frames: list[list[bytes]], rate_hz: float = 60.0, sites=bag_io.IMU_SITES,
                 max_lag_s: float = 0.5) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)   # reaches best-effort sensor-data readers too
        self.node, self.frames, self.rate_hz, self.sites = node, frames, float(rate_hz), tuple(sites)
        self.pubs = [node.create_publisher(Imu, bag_io.imu_topic(s), qos) for s in self.sites]
        self.max_lag_s = float(max_lag_s)
        self.silent: set[str] = set()
        self.sent: list[int] = []
        self.lag_resets = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="imu_feeder", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        clock, period = self.node.get_clock(), 1.0 / self.rate_hz
        t0, k = time.monotonic(), 0
        while not self._stop.is_set():
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                if self._stop.wait(delay):
                    break
            elif -delay > self.max_lag_s:
                self.lag_resets += 1
                t0, k = time.monotonic(), 0
            stamp = clock.now().nanoseconds
            frame = self.frames[len(self.sent) % len(self.frames)]
            silent = set(self.silent)
            for site, pub, raw in zip(self.sites, self.pubs, frame):
                if site not in silent:
                    pub.publish(with_cdr_stamp(raw, stamp))
            self.sent.append(stamp)
            k += 1


class OutputMonitor:
    """Raw subscription on the last stage's output: (receive monotonic s, stamp ns, latency ms) per message."""

    def __init__(self, node, topic: str = FINAL_TOPIC, msg_type=None) -> None:
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        if msg_type is None:
            from sensor_msgs.msg import JointState as msg_type
        self.clock = node.get_clock()
        self.received: list[tuple[float, int, float]] = []
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = node.create_subscription(msg_type, topic, self._on_message, qos, raw=True)

    def _on_message(self, data: bytes) -> None:
        now = self.clock.now().nanoseconds
        stamp = cdr_stamp(data)
        self.received.append((time.monotonic(), stamp, (now - stamp) / 1e6))

    def stamps(self, since: int = 0) -> set[int]:
        return {s for _, s, _ in self.received[since:]}


# ------------------------------------------------------------------------------------------------- nodes


def rss_mib(pid: int) -> float | None:
    """Resident set size (MiB) of process ``pid`` from /proc, None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def start_pipeline_nodes(bag: Path, log_dir: Path, env: dict, weights: str | None = None,
                         ingest_args: tuple = ()) -> dict[str, ManagedProcess]:
    """Start the three nodes (the bag's known calibration for imu_ingest, 60 Hz input declared); logs in
    ``log_dir``. The caller stops them (:func:`processes.stop_all`)."""
    from pip_kinematics.core.imu.calibration_store import CalibrationState, save_calibration_file

    log_dir.mkdir(parents=True, exist_ok=True)
    cal = save_calibration_file(log_dir / "calibration.yaml", CalibrationState(bag_io.read_calibration(bag), True,
                                                                                True), source=f"{PROG}: {bag}")
    args = {"imu_ingest": ["-p", f"calibration_file:={cal}", "-p", "calibration.save:=false",
                           "-p", "sync.input_rate:=60.0", *ingest_args],
            "kinematics": ["-p", f"weights:={Path(weights).resolve()}"] if weights else [], "physics": []}
    return {exe: start_node(pkg, exe, ros_args=args[exe], env=env, log_dir=log_dir) for exe, pkg in NODES}


def _latency(values) -> dict:
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "median_ms": None, "p99_ms": None, "max_ms": None}
    return {"n": int(v.size), "median_ms": round(float(np.median(v)), 3),
            "p99_ms": round(float(np.percentile(v, 99)), 3), "max_ms": round(float(v.max()), 3)}


def _growth(a: float | None, b: float | None) -> float | None:
    return None if not a or b is None else round(100.0 * (b - a) / a, 3)


# --------------------------------------------------------------------------------------------------- run


def parse_final_counts(log_text: str) -> dict[str, int]:
    """The ``[<node>] final counts: k=v ...`` line that every PIP node prints at shutdown, as a dict (the soak
    records no bag, so it cannot read the nodes' last ``/diagnostics`` as pip-pipeline does)."""
    matches = list(re.finditer(r"^\[(?P<node>[^\]]+)\] final counts: (?P<body>.*)$", log_text, re.M))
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


def run_soak(minutes: float, *, bag: str | Path = SAMPLE_BAG, weights: str | None = None, rate_hz: float = 60.0,
             log_dir: str | Path | None = None, ready_timeout_s: float = 120.0, tail_s: float = 5.0,
             say: Callable[[str], None] = print) -> dict:
    """Run the soak (see the module docstring) and return its figures as a JSON-ready dict.

    Raises RuntimeError when a node exits or is not ready in ``ready_timeout_s``; ValueError / BagError for a bad
    ``bag``. KeyboardInterrupt stops the nodes and propagates.
    """
    import tempfile

    if not (math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"minutes must be > 0, got {minutes}")
    bag = Path(bag)
    frames = load_bag_frames(bag)
    log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="pip_soak_"))
    env = apply_ros_env()
    shared = not domain_looks_free(int(env["ROS_DOMAIN_ID"]))
    if shared:   # another run's nodes would mix their frames into these figures (see unmatched_output_stamps)
        say(f"[{PROG}] warning: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} already has DDS participants on this machine")

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from .ros_wait import ReadyWatcher, spin_until

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("soak", namespace="/pip")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    procs: dict[str, ManagedProcess] = {}
    feeder = None
    result: dict = {"minutes": minutes, "rate_hz": rate_hz, "bag": str(bag), "bag_frames": len(frames),
                    "log_dir": str(log_dir), "ros_domain_id": int(env["ROS_DOMAIN_ID"]),
                    "domain_had_participants": shared, "load_average_start": os.getloadavg()}
    try:
        t_start = time.monotonic()
        procs = start_pipeline_nodes(bag, log_dir, env, weights)
        ready = ReadyWatcher(node, [exe for exe, _ in NODES])
        failed = lambda: [n for n, p in procs.items() if p.poll() is not None]  # noqa: E731
        if not spin_until(executor, lambda: ready.all_ready or bool(failed()), ready_timeout_s) \
                or not ready.all_ready:
            raise RuntimeError(f"nodes not ready in {ready_timeout_s:g} s (exited: {failed()}, not ready: "
                               f"{ready.not_ready()}); logs in {log_dir}")
        result["nodes_ready_s"] = round(time.monotonic() - t_start, 2)
        monitor = OutputMonitor(node)
        feeder = ImuFeeder(node, frames, rate_hz)
        if not spin_until(executor, lambda: feeder.matched() and monitor.sub.get_publisher_count() > 0, 30.0):
            raise RuntimeError("the nodes' endpoints were not discovered in 30 s")
        spin_until(executor, lambda: False, 0.5)   # both ends of each link matched
        rss = {n: [(0.0, rss_mib(p.pid))] for n, p in procs.items()}
        say(f"[{PROG}] nodes ready in {result['nodes_ready_s']} s; feeding {bag} ({len(frames)} frames, looped) "
            f"at {rate_hz:g} Hz for {minutes:g} min; ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}; logs in {log_dir}")
        feeder.start()
        t0 = time.monotonic()
        end, next_rss, next_minute = t0 + 60.0 * minutes, t0 + RSS_PERIOD_S, t0 + 60.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if failed():
                raise RuntimeError(f"node(s) exited during the soak: {failed()}; logs in {log_dir}")
            if now >= next_rss:
                next_rss += RSS_PERIOD_S
                for n, p in procs.items():
                    rss[n].append((round(now - t0, 1), rss_mib(p.pid)))
            if now >= next_minute:
                next_minute += 60.0
                lat = [l for r, _, l in monitor.received if now - 60.0 <= r < now]
                fig = _latency(lat)
                say(f"[{PROG}] minute {round((now - t0) / 60)}: {len(feeder.sent)} frames sent, "
                    f"{len(monitor.received)} out; latency median {fig['median_ms']} ms, p99 {fig['p99_ms']} ms; "
                    "RSS " + ", ".join(f"{n} {v[-1][1]:.1f} MiB" for n, v in rss.items() if v[-1][1]))
        feeder.stop()
        sent = list(feeder.sent)
        sent_set = set(sent)
        spin_until(executor, lambda: sent_set <= monitor.stamps(), tail_s)
        for n, p in procs.items():
            rss[n].append((round(time.monotonic() - t0, 1), rss_mib(p.pid)))
    finally:
        if feeder is not None:
            feeder.stop()
        codes = stop_all(list(procs.values()), timeout=10.0, kill_timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    received = monitor.received
    out_stamps = {s for _, s, _ in received}
    per_minute = []
    for m in range(int(math.ceil(minutes))):
        lo, hi = t0 + 60.0 * m, t0 + 60.0 * (m + 1)
        per_minute.append({"minute": m + 1, **_latency(l for r, _, l in received if lo <= r < hi)})
    rss_fig = {}
    for n, series in rss.items():
        at_ready = series[0][1]
        one_min = next((v for t, v in series if t >= 60.0), None)
        final = series[-1][1]
        rss_fig[n] = {"ready_mib": at_ready, "after_1_min_mib": one_min, "end_mib": final,
                      "max_mib": max(v for _, v in series if v is not None),
                      "growth_from_1_min_pct": _growth(one_min, final), "growth_from_ready_pct": _growth(at_ready,
                                                                                                        final),
                      "series": series}
    result.update({
        "frames_sent": len(sent), "frames_out": len(sent_set & out_stamps),
        "dropped_frames": len(sent_set - out_stamps), "unmatched_output_stamps": len(out_stamps - sent_set),
        "feeder_lag_resets": feeder.lag_resets, "latency": _latency(l for _, _, l in received),
        "latency_per_minute": per_minute, "rss": rss_fig, "exit_codes": codes,
        "node_final_counts": {n: parse_final_counts(p.read_log()) for n, p in procs.items()},
        "load_average_end": os.getloadavg(),   # 1, 5, 15 min: the machine is shared; read the figures with it
    })
    return result


def format_report(r: dict) -> str:
    lines = [f"soak {r['minutes']:g} min at {r['rate_hz']:g} Hz: {r['frames_sent']} frames sent, {r['frames_out']} "
             f"out on {FINAL_TOPIC}, DROPPED {r['dropped_frames']}, unmatched {r['unmatched_output_stamps']}, "
             f"feeder lag resets {r['feeder_lag_resets']}",
             f"latency (IMU publish -> {FINAL_TOPIC} receive), ms: median {r['latency']['median_ms']}, p99 "
             f"{r['latency']['p99_ms']}, max {r['latency']['max_ms']}"]
    for m in r["latency_per_minute"]:
        lines.append(f"  minute {m['minute']:3d}: {m['n']:5d} frames, median {m['median_ms']}, p99 {m['p99_ms']}, "
                     f"max {m['max_ms']}")
    lines.append("RSS per node, MiB (growth from the 1-minute mark / from ready):")
    for n, v in r["rss"].items():
        lines.append(f"  {n:11s} ready {v['ready_mib']:.1f}, 1 min {v['after_1_min_mib']}, end {v['end_mib']:.1f}, "
                     f"max {v['max_mib']:.1f}: {v['growth_from_1_min_pct']} % / {v['growth_from_ready_pct']} %")
    lines.append(f"exit codes: {r['exit_codes']}; load average at start {r['load_average_start']}, at the end "
                 f"{r['load_average_end']} (1/5/15 min, {os.cpu_count()} CPUs)")
    return "\n".join(lines)


def add_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The soak's options (``pip-bench soak`` adds them to its subcommand)."""
    ap.add_argument("--minutes", type=float, default=10.0, help="how long to feed the nodes, min (10)")
    ap.add_argument("--bag", type=Path, default=SAMPLE_BAG, help="IMU input, looped (default: the sample bag)")
    ap.add_argument("--weights", help="kinematics weights (default: the shipped ones)")
    ap.add_argument("--rate-hz", type=float, default=60.0, help="input frame rate, Hz (60)")
    ap.add_argument("--log-dir", type=Path, help="node logs (default: a fresh temporary folder)")
    ap.add_argument("--json", type=Path, help="write the figures here as JSON")
    return ap


@exits_130_on_sigint(PROG)
def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    ap = add_arguments(argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0]))
    args = ap.parse_args(argv)
    if not (math.isfinite(args.minutes) and args.minutes > 0 and math.isfinite(args.rate_hz)
            and 1.0 <= args.rate_hz <= 1000.0):
        ap.error("--minutes must be > 0 and --rate-hz in [1, 1000]")
    try:
        result = run_soak(args.minutes, bag=args.bag, weights=args.weights, rate_hz=args.rate_hz,
                          log_dir=args.log_dir)
    except (ValueError, bag_io.BagError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except RuntimeError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        return 1
    print(format_report(result), flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return 0 if result["frames_out"] else 1


if __name__ == "__main__":
    sys.exit(main())
