"""``pip-record``: record topics to a bag (mcap by default) with RECEIVE times as log times.

Usage::

    pip-record --out BAG [--storage mcap|sqlite3] [--overwrite] [--duration S] [--discovery-timeout S] TOPIC[:TYPE] ...

* Each topic's type is discovered from the ROS graph (or given as ``/topic:pkg/msg/Type``); topics that appear
  later are picked up as long as the recorder runs (the graph is polled every 0.2 s).
* Messages are received serialized (``raw=True``) and written as they came, without deserialisation; the log
  time of each message is the middleware's ``received_timestamp`` (system clock, ns), so for live or replayed
  (restamped) data latency = log time - header stamp.
* QoS follows the publishers (as ``ros2 bag record`` does): reliable when every publisher is reliable, else best
  effort; transient local when every publisher is (latched topics such as ``/pip/calibrated``); keep-last 1000.
* ``~/ready`` (``std_msgs/Bool``, transient local; ``/pip/record/ready`` with the default node name) turns true
  once every topic is subscribed and matched to its publishers, or after ``--discovery-timeout`` (default 5 s)
  with the topics found so far (the others are listed as missing).
* Stops on SIGINT (or after ``--duration``), finalises the bag (written atomically: a bag only appears complete)
  and prints the counts per topic on stdout. Exit status 0; 2 for bad arguments or an existing ``--out``.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from . import bag_io
from .bag_raw import RawBagWriter, message_class
from .processes import exits_130_on_sigint

PROG = "pip-record"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=PROG, description="Record topics to a bag with receive times.")
    ap.add_argument("--out", required=True, type=Path, help="output bag directory (must not exist)")
    ap.add_argument("--storage", choices=bag_io.STORAGES, default="mcap", help="bag storage (mcap)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing bag at --out")
    ap.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0 = SIGINT)")
    ap.add_argument("--discovery-timeout", type=float, default=5.0, metavar="S",
                    help="report ready after this long even if some topics have no publisher yet, s (5)")
    ap.add_argument("--node-name", default="record", help="ROS node name (record)")
    ap.add_argument("--namespace", default="/pip", help="ROS namespace of the node (/pip)")
    ap.add_argument("topics", nargs="+", metavar="TOPIC[:TYPE]", help="absolute topic names")
    args = ap.parse_args(argv)
    if args.duration < 0 or args.discovery_timeout < 0:
        ap.error("--duration and --discovery-timeout must be >= 0")
    wanted: dict[str, str | None] = {}
    for spec in args.topics:
        topic, _, msgtype = spec.partition(":")
        if not topic.startswith("/"):
            ap.error(f"topic {topic!r} must be absolute (start with /)")
        wanted[topic] = msgtype or None
    args.wanted = wanted
    return args


def _subscriber_qos(infos):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class Recorder:
    """Subscriptions (raw) of the wanted topics, written to a :class:`RawBagWriter`."""

    def __init__(self, node, writer: RawBagWriter, wanted: dict[str, str | None]) -> None:
        self.node, self.writer = node, writer
        self.wanted = dict(wanted)
        self.types: dict[str, str] = {}
        self.subs: dict[str, object] = {}
        self.counts: dict[str, int] = {t: 0 for t in wanted}
        self.errors: dict[str, str] = {}

    def poll_graph(self) -> None:
        """Subscribe every wanted topic whose type is known (given, or now visible in the graph)."""
        pending = [t for t in self.wanted if t not in self.subs and t not in self.errors]
        if not pending:
            return
        graph = dict(self.node.get_topic_names_and_types())
        for topic in pending:
            msgtype = self.wanted[topic] or (graph.get(topic) or [None])[0]
            if msgtype is None:
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos and self.wanted[topic] is None:
                continue
            if msgtype not in bag_io.typestore().fielddefs:
                self.errors[topic] = f"type {msgtype} unknown to the bag type store"
                continue
            try:
                cls = message_class(msgtype)
            except ValueError as exc:
                self.errors[topic] = str(exc)
                continue
            self.types[topic] = msgtype
            self.subs[topic] = self.node.create_subscription(
                cls, topic, lambda data, info, topic=topic: self._on_message(topic, data, info),
                _subscriber_qos(infos), raw=True)

    def _on_message(self, topic: str, data: bytes, info) -> None:
        received = info.get("received_timestamp") if isinstance(info, dict) else None
        self.writer.write_raw(topic, self.types[topic], int(received) if received else time.time_ns(), data)
        self.counts[topic] += 1

    def matched(self) -> bool:
        """Every wanted topic subscribed and matched to at least one publisher."""
        return len(self.subs) == len(self.wanted) and all(s.get_publisher_count() > 0 for s in self.subs.values())

    def missing(self) -> list[str]:
        return [t for t in self.wanted if t not in self.subs]


@exits_130_on_sigint(PROG)
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    err = lambda msg: print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)  # noqa: E731
    if args.out.exists() and not args.overwrite:
        err(f"{args.out}: exists already (choose another --out or pass --overwrite)")
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Bool

    from pip_kinematics.ros.node_common import LATCHED_QOS

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    # SIGINT sets a flag read between two spins: the context stays valid, and no KeyboardInterrupt can land in
    # the middle of a bag write
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    node = rclpy.create_node(args.node_name, namespace=args.namespace)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    ready_pub = node.create_publisher(Bool, "~/ready", LATCHED_QOS)
    ready_pub.publish(Bool(data=False))
    writer = RawBagWriter(args.out, storage=args.storage, overwrite=args.overwrite)
    recorder = None
    interrupted = False
    t0 = time.monotonic()
    try:
        with writer:
            recorder = Recorder(node, writer, args.wanted)
            ready = False
            next_poll = 0.0
            try:
                while rclpy.ok() and not stop:
                    now = time.monotonic()
                    if args.duration and now - t0 >= args.duration:
                        break
                    if now >= next_poll:
                        next_poll = now + 0.2
                        recorder.poll_graph()
                        if not ready and (recorder.matched() or now - t0 >= args.discovery_timeout):
                            ready = True
                            ready_pub.publish(Bool(data=True))
                            missing = recorder.missing()
                            print(f"[{PROG}] recording {len(recorder.subs)} topic(s) to {args.out}"
                                  + (f"; not (yet) published: {', '.join(missing)}" if missing else ""),
                                  flush=True)
                    executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:
                stop.append(True)
            interrupted = bool(stop)
    except bag_io.BagError as exc:
        err(exc)
        return 2
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    counts = recorder.counts if recorder else {}
    for topic, reason in (recorder.errors.items() if recorder else ()):
        print(f"[{PROG}] skipped {topic}: {reason}", flush=True)
    print(f"[{PROG}] {'stopped' if interrupted else 'done'}: wrote {sum(counts.values())} messages to "
          f"{args.out} in {time.monotonic() - t0:.1f} s: " + ", ".join(f"{t}={n}" for t, n in counts.items()),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
