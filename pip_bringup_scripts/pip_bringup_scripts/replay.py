"""``pip-replay``: publish a bag's messages on their topics, in time, restamped to wall time by default.

Usage::

    pip-replay BAG [--rate R | --as-fast-as-possible] [--keep-stamps] [--topics T ...] [--namespace NS]
               [--wait-for-subscribers N] [--wait-on imu|all] [--wait-timeout S] [--settle S]
               [--stamp-map FILE] [--quiet]

* Messages are published as they are stored (serialized CDR bytes -> ``Publisher.publish(bytes)``: no
  deserialisation), at their log times scaled by ``--rate`` (default 1.0 = real time); ``--as-fast-as-possible``
  does not wait (note that sensor-data subscribers are best effort and may drop a burst).
* Restamping (default): ``header.stamp`` of every message that has a header is moved to the wall clock (ROS
  time, system clock): ``new = bag stamp + (wall time at start - bag time at start)``, one offset for the whole
  replay. At ``--rate 1`` that is the wall time at which the message is due, i.e. "now" at its publish up to
  scheduling jitter, so latency = receive time - header stamp holds as for live sensors
  (docs/frames.md#stamps-and-rates); the six samples of one frame keep one shared stamp, and the sample spacing
  stays the sensors' own at every rate (a late publish does not jitter the stream; ``--rate 2`` does not look like
  a 120 Hz sensor).
  ``--keep-stamps`` publishes the bag's stamps unchanged.
* ``--stamp-map FILE`` writes the mapping as JSON ``{"bag", "rate", "keep_stamps", "columns": ["bag_stamp_ns",
  "sent_stamp_ns", "publish_time_ns"], "stamps": [[...], ...], "offset_ns"}``: one row per distinct original
  stamp (the header stamp it was sent with, and the wall time of its first publish). ``pip-pipeline`` uses it to
  map outputs back to bag time and to measure latency (receive - actual publish time) at any rate and stamp mode.
* Publishing starts once every publisher waited on has ``--wait-for-subscribers`` subscribers (default 1; 0 = do
  not wait; exit status 3 when ``--wait-timeout`` passes first), plus ``--settle`` seconds (default 0.5): DDS
  matches the two ends of a connection independently, and a reliable or best-effort reader that has not yet
  matched the writer drops what it is sent. ``--wait-on imu`` (default) waits on the ``sensor_msgs/Imu`` topics
  (what the suite's nodes subscribe to; every topic of a bag without any), ``all`` on every topic replayed. The
  topics that have no subscriber when publishing starts are named in one line (e.g. ``/pip/ground_truth``, which
  no node reads: it is published anyway, for a recorder or a viewer).
* ``--namespace NS`` publishes the bag's ``/pip/...`` topics as ``/NS/...`` (e.g. ``/alice/imu/pelvis``): the
  input of a suite started in namespace ``/NS`` (one suite per person, README "Several people"); ``--topics``
  names the bag's topics.
* Publishers: reliable, volatile, keep-last 100 (compatible with best-effort sensor-data subscribers).

Prints progress every few seconds and the counts per topic at the end (stdout). SIGINT stops early without a
traceback (exit 0 and the counts once it is connected, 130 before); exit status 2 for a bad bag or arguments.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import signal
import sys
import time
from pathlib import Path

from . import bag_io
from .bag_raw import bag_summary, cdr_stamp, has_header, message_class, read_raw, with_cdr_stamp
from .processes import exits_130_on_sigint

PROG = "pip-replay"


def wait_topics(topics: dict[str, tuple[str, int]], wait_on: str) -> list[str]:
    """The topics whose publishers wait for subscribers (``topics``: name -> (type, count)): with ``wait_on``
    "imu" the ``sensor_msgs/Imu`` ones, or all of them when there is none; with "all" every one."""
    imu = [t for t, (ty, _) in topics.items() if ty == bag_io.IMU_TYPE]
    return imu if wait_on == "imu" and imu else list(topics)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=PROG, description="Publish a bag's messages (restamped to wall time).")
    ap.add_argument("bag", type=Path, help="rosbag2 directory (mcap or sqlite3)")
    speed = ap.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="playback speed factor (1.0 = real time)")
    speed.add_argument("--as-fast-as-possible", action="store_true", help="publish without waiting")
    ap.add_argument("--keep-stamps", action="store_true", help="keep the bag's header stamps")
    ap.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (default: all)")
    ap.add_argument("--namespace", metavar="NS", help="publish the bag's /pip/... topics as /NS/...")
    ap.add_argument("--wait-for-subscribers", type=int, default=1, metavar="N",
                    help="wait until every publisher has N subscribers (default 1; 0 = no wait)")
    ap.add_argument("--wait-on", choices=("imu", "all"), default="imu",
                    help="the publishers that wait: imu (default: the sensor_msgs/Imu topics, every topic of a bag "
                         "without any) or all")
    ap.add_argument("--wait-timeout", type=float, default=30.0, metavar="S", help="bound of that wait, s (30)")
    ap.add_argument("--settle", type=float, default=0.5, metavar="S",
                    help="extra wait after the subscribers matched, s (0.5)")
    ap.add_argument("--linger", type=float, default=0.5, metavar="S",
                    help="keep the publishers alive this long after the last message, s (0.5)")
    ap.add_argument("--stamp-map", type=Path, metavar="FILE", help="write the stamp mapping (JSON) here")
    ap.add_argument("--progress-period", type=float, default=5.0, metavar="S", help="progress line period, s")
    ap.add_argument("--node-name", default="pip_replay", help="ROS node name (pip_replay)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.rate) and args.rate > 0.0):
        ap.error("--rate must be > 0")
    if args.wait_for_subscribers < 0 or args.wait_timeout <= 0 or args.settle < 0 or args.linger < 0:
        ap.error("--wait-for-subscribers must be >= 0, --wait-timeout > 0, --settle and --linger >= 0")
    if args.namespace is not None:
        ns = args.namespace.strip("/")
        if not ns or not all(part.isidentifier() for part in ns.split("/")):
            ap.error(f"--namespace {args.namespace!r} is not a ROS namespace (names of letters, digits, _)")
        args.namespace = ns
    return args


def published_name(topic: str, namespace: str | None) -> str:
    """The name ``topic`` of the bag is published on: ``/pip/x`` -> ``/NS/x`` with ``namespace``."""
    if namespace and topic.startswith("/pip/"):
        return f"/{namespace}/{topic[len('/pip/'):]}"
    return topic


class StampMap:
    """Original header stamp -> (sent stamp, wall time of its first publish).

    Restamping shifts every header stamp by ONE offset, fixed when publishing starts:
    ``sent = original + (wall clock at start - bag log time at start)``. At ``--rate 1`` a message's new stamp is
    therefore the wall time at which it is due (= "now" at its publish, up to scheduling jitter), and for every
    rate the spacing of the stamps stays the sensors' own (a late publish does not jitter the stream, and a
    faster replay does not look like a faster sensor to the ingest's rate detection).
    """

    def __init__(self, keep: bool) -> None:
        self.keep = keep
        self.offset_ns = 0
        self.rows: dict[int, tuple[int, int]] = {}

    def start(self, wall_ns: int, log0_ns: int) -> None:
        self.offset_ns = 0 if self.keep else int(wall_ns) - int(log0_ns)

    def sent_for(self, original: int, now_ns: int) -> int:
        row = self.rows.get(original)
        if row is None:
            row = self.rows[original] = (original + self.offset_ns, now_ns)
        return row[0]

    def to_json(self, bag: Path, rate: float | None) -> dict:
        return {"bag": str(bag), "rate": rate, "keep_stamps": self.keep, "offset_ns": self.offset_ns,
                "columns": ["bag_stamp_ns", "sent_stamp_ns", "publish_time_ns"],
                "stamps": [[o, s, p] for o, (s, p) in sorted(self.rows.items())]}


@exits_130_on_sigint(PROG)
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    err = lambda msg: print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)  # noqa: E731
    try:
        summary = bag_summary(args.bag)
    except bag_io.BagError as exc:
        err(exc)
        return 2
    topics = summary["topics"]
    if args.topics:
        missing = [t for t in args.topics if t not in topics]
        if missing:
            err(f"{args.bag}: no topic(s) {', '.join(missing)} (bag has {', '.join(sorted(topics))})")
            return 2
        topics = {t: topics[t] for t in args.topics}
    total = sum(n for _, n in topics.values())
    rate = None if args.as_fast_as_possible else args.rate

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)   # SIGINT: KeyboardInterrupt (exits_130_on_sigint)
    node = rclpy.create_node(args.node_name)
    stamps = StampMap(args.keep_stamps)
    counts = {t: 0 for t in topics}
    interrupted = False
    code = 0
    wall0 = t_end = None
    try:
        try:
            pubs = {t: node.create_publisher(message_class(ty), published_name(t, args.namespace), qos)
                    for t, (ty, _) in topics.items()}
        except ValueError as exc:
            err(exc)
            return 2
        if args.wait_for_subscribers:
            deadline = time.monotonic() + args.wait_timeout
            need = args.wait_for_subscribers
            waited = wait_topics(topics, args.wait_on)
            short = lambda: [t for t in waited if pubs[t].get_subscription_count() < need]  # noqa: E731
            while short() and time.monotonic() < deadline and rclpy.ok():
                time.sleep(0.02)
            if short():
                err(f"no {args.wait_for_subscribers} subscriber(s) on "
                    f"{', '.join(published_name(t, args.namespace) for t in short())} within {args.wait_timeout:g} s")
                return 3
            time.sleep(args.settle)
        unread = [published_name(t, args.namespace) for t, p in pubs.items() if p.get_subscription_count() == 0]
        if unread:
            print(f"[{PROG}] publishing without a subscriber: {', '.join(unread)}", flush=True)
        clock = node.get_clock()
        log0 = summary["start_ns"]
        messages = read_raw(args.bag, list(topics))
        first = next(messages, None)               # open the bag and read its first chunk before the clock starts
        wall0 = time.monotonic()
        stamps.start(clock.now().nanoseconds, log0)
        print(f"[{PROG}] {args.bag}: {total} messages on {len(topics)} topics, {summary['duration_s']:.2f} s, "
              f"{'as fast as possible' if rate is None else f'rate {rate:g}'}, "
              f"{'bag stamps kept' if args.keep_stamps else 'restamped to wall time'}; "
              f"stamp offset_ns={stamps.offset_ns}", flush=True)
        next_progress = wall0 + args.progress_period
        sent = 0
        for topic, msgtype, log_ns, raw in itertools.chain([first] if first else [], messages):
            if not rclpy.ok():
                interrupted = True
                break
            if rate is not None:
                delay = wall0 + (log_ns - log0) / 1e9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if has_header(msgtype):
                original = cdr_stamp(raw, msgtype)
                new = stamps.sent_for(original, clock.now().nanoseconds)
                if new != original:
                    raw = with_cdr_stamp(raw, new, msgtype)
            pubs[topic].publish(raw)
            counts[topic] += 1
            sent += 1
            if not args.quiet and time.monotonic() >= next_progress:
                next_progress += args.progress_period
                print(f"[{PROG}] {(log_ns - log0) / 1e9:.1f}/{summary['duration_s']:.1f} s, "
                      f"{sent}/{total} messages", flush=True)
        t_end = time.monotonic()
        if rclpy.ok() and not interrupted:
            time.sleep(args.linger)                # keep the publishers up while the last samples are delivered
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    except bag_io.BagError as exc:
        err(exc)
        code = 2
    finally:
        if interrupted:
            signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C must not cut the summary short
        elapsed = 0.0 if wall0 is None else (t_end or time.monotonic()) - wall0
        if args.stamp_map is not None:
            args.stamp_map.parent.mkdir(parents=True, exist_ok=True)
            args.stamp_map.write_text(json.dumps(stamps.to_json(args.bag, rate)))
        line = ", ".join(f"{published_name(t, args.namespace)}={n}" for t, n in counts.items())
        print(f"[{PROG}] {'interrupted: ' if interrupted else ''}published {sum(counts.values())} messages "
              f"({len(stamps.rows)} distinct stamps) in {elapsed:.2f} s: {line}", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
