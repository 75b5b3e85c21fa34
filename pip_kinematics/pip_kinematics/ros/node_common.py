"""What every PIP node shares: readiness, diagnostics, message counts, parameters, and the main-loop idiom.

One module for all three nodes (``pip_physics`` imports it from here):

- :class:`NodeHealth` publishes ``~/ready`` (``std_msgs/Bool``, transient local: late joiners see the state),
  publishes ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``; ``diagnostic_updater`` is not available as a wheel)
  with the node's message counts, logs the counts periodically (throttled, info level) and once at shutdown (stdout line
  ``[<node>] final counts: ...``), and
  warns (throttled) while no input has arrived.
- :class:`ParamSpec` / :func:`declare_parameters` declare ROS parameters with a ``ParameterDescriptor``
  (description, range, read-only) and install ONE on-set validation callback per node.
- :func:`spin_node` is the Jazzy ``main()`` idiom: init, construct, spin, catch KeyboardInterrupt and
  ExternalShutdownException, destroy the node, ``try_shutdown``; returns 0 on SIGINT or SIGTERM (its own handler).
  :func:`spin_nodes` is the same for several nodes in one process and one executor (``pip_suite``,
  :mod:`pip_bringup_scripts.suite`); peers hosted in the process are not waited for (:func:`wait_for_peers`).
  Given a :class:`NodeUsage`
  it first parses the node's own arguments (those before ``--ros-args``): ``-h``/``--help`` prints the usage, the
  ROS arguments and the parameters and exits 0 before ``rclpy.init``; anything else there is an error (exit 2).
  ``PIP_EXECUTOR`` picks its executor: ``single`` (default, rclpy's SingleThreadedExecutor) or ``events``
  (rclpy.experimental.EventsExecutor, C++: no wait set rebuilt per callback). Measured on a busy 2-core Xeon
  host with `pip-bench backlog`: a 240 Hz stream (1,440 Imu messages/s) reached the ingest's output with 432 of
  439 frames instead of 146, and the real-time take's median latency fell from 22 to 15 ms.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import textwrap
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Bool

from pip_kinematics import process_start
from pip_kinematics.runtime.cdr import CdrError
from pip_kinematics.runtime.graph import GRAPH, NodeSpec, TopicSpec
from pip_kinematics.runtime.params import ConfigError, ParamSpec

DEFAULT_NAMESPACE = GRAPH.namespace
"""Default namespace of every PIP node: relative names resolve to /pip/... (remappable with ``-r __ns:=/x``)."""

LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Reliable, transient-local, depth 1: state topics (``~/ready``, ``calibrated``) that late joiners must see.
Subscribers must use the same profile (a volatile subscriber gets only later samples)."""

STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=60,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Reliable keep-last-60 (1 s at 60 Hz): pipeline stage to stage. The networks' state needs every frame, so a
stage that stalls briefly (start-up, a loaded machine) must find its backlog queued, not overwritten."""




def qos_of(topic: TopicSpec, depth: int | None = None) -> QoSProfile:
    """The QoS profile a graph topic names (:mod:`pip_kinematics.runtime.graph`); ``depth`` overrides the
    history depth (the sensor profile's ``imu_qos_depth``)."""
    base = {"stream": STREAM_QOS, "latched": LATCHED_QOS, "sensor": qos_profile_sensor_data}[topic.qos]
    return QoSProfile(history=base.history, depth=base.depth if depth is None else int(depth),
                      reliability=base.reliability, durability=base.durability)


def message_class(type_name: str):
    """The rclpy message class of a type string (``pip_msgs/msg/ImuFrame``)."""
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


QOS_OVERRIDES = QoSOverridingOptions.with_default_policies()
"""Every stream endpoint accepts the standard QoS override parameters (read-only, at start-up), e.g.
``-p qos_overrides./pip/imu_frame.subscription.depth:=120`` or ``...reliability:=best_effort``."""


def raw_subscription(node: Node, topic: TopicSpec, callback: Callable[[bytes], None], depth: int | None = None):
    """A subscription to a graph topic that hands ``callback`` the message's CDR bytes (decoded by the stage);
    ``depth`` overrides a sensor-QoS topic's history depth."""
    return node.create_subscription(message_class(topic.type), topic.name, callback,
                                    qos_of(topic, depth if topic.qos == "sensor" else None), raw=True,
                                    qos_overriding_options=QOS_OVERRIDES)


def create_endpoints(node: Node, spec: NodeSpec, callbacks: dict[str, Callable[[bytes], None]] | None = None
                     ) -> tuple[dict[str, Any], dict[str, Any]]:
    """({relative topic: publisher}, {relative topic: subscription}) of a graph node: every topic it publishes,
    and a :func:`raw_subscription` for each topic it takes that ``callbacks`` names."""
    pubs = {t.name: node.create_publisher(message_class(t.type), t.name, qos_of(t),
                                          qos_overriding_options=QOS_OVERRIDES)
            for t in spec.publishes}
    subs = {t.name: raw_subscription(node, t, callbacks[t.name]) for t in spec.subscribes
            if callbacks and t.name in callbacks}
    return pubs, subs


#: How long a node waits, once loaded, for its links to the other graph nodes to be matched before it says ready.
PEER_WAIT_S = 1.5

#: The graph nodes this process runs itself (:func:`spin_nodes` sets them before it constructs any): an endpoint of
#: a node in the same process is matched as it is created, and a peer constructed later does not exist yet, so
#: :func:`wait_for_peers` waits only for the peers in other processes.
HOSTED_NODES: set[str] = set()


def wait_for_peers(node: Node, spec: NodeSpec, pubs: dict[str, Any], subs: dict[str, Any],
                   timeout_s: float = PEER_WAIT_S) -> list[str]:
    """Wait (at most ``timeout_s``) until every link of ``spec`` to another node of the graph table is matched by
    DDS discovery: a subscription to a topic another node publishes has a publisher, a publisher of a topic another
    node takes has a subscriber. Returns the links still unmatched (a peer that is not running).

    A node that loads faster than discovery completes (2 s on a fast CPU; discovery of a restarted node's
    endpoints takes about as long) would otherwise say ready while its output still reaches nobody."""
    others = [n for n in GRAPH.nodes if n.name != spec.name and n.name not in HOSTED_NODES]
    produced = {t.name for n in others for t in n.publishes}
    consumed = {t.name for n in others for t in n.subscribes}
    checks = [(f"from {name}", s.get_publisher_count) for name, s in subs.items() if name in produced]
    checks += [(f"to {name}", p.get_subscription_count) for name, p in pubs.items() if name in consumed]
    deadline = time.monotonic() + timeout_s
    while True:
        pending = [what for what, count in checks if count() == 0]
        if not pending or time.monotonic() >= deadline:
            return pending
        time.sleep(0.01)


# --------------------------------------------------------------------------------------------------- health


class NodeHealth:
    """Readiness, diagnostics and message counts of one node.

    Counters are keyed by topic as the node names it (e.g. ``"in:imu/pelvis"``, ``"out:imu_frame"``); call
    :meth:`count` from callbacks. Diagnostics go out every ``period_s`` on ``/diagnostics`` with one
    ``DiagnosticStatus`` named ``"<fully qualified node name>"`` whose values are the counters plus
    :meth:`set_value` entries.

    Args:
        node: the node that owns the publishers and the timer.
        inputs: counter names of the node's inputs; the "waiting for data" warning names them.
        period_s: diagnostics period, s.
        log_period_s: period of the throttled info log of the counts, s.
        startup_grace_s: how long after start a missing input is not yet warned about, s.
    """

    def __init__(self, node: Node, inputs: Sequence[str] = (), period_s: float = 1.0,
                 log_period_s: float = 10.0, startup_grace_s: float = 10.0) -> None:
        self._node = node
        self._inputs = tuple(inputs)
        self._counts: OrderedDict[str, int] = OrderedDict((name, 0) for name in self._inputs)
        self._values: OrderedDict[str, str] = OrderedDict()
        self._value_sources: list[Callable[[], dict[str, Any]]] = []
        self._level = DiagnosticStatus.OK
        self._message = "starting"
        self._log_period_s = float(log_period_s)
        self._startup_grace_s = float(startup_grace_s)
        self._started = time.monotonic()
        self._ready = False
        self._ready_pub = node.create_publisher(Bool, "~/ready", LATCHED_QOS)
        self._diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._timer = node.create_timer(float(period_s), self._on_timer)
        self._ready_pub.publish(Bool(data=False))

    # counters -----------------------------------------------------------------------------------------
    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to the counter ``name`` (created on first use)."""
        self._counts[name] = self._counts.get(name, 0) + n

    @property
    def counts(self) -> dict[str, int]:
        """A copy of all counters."""
        return dict(self._counts)

    def decode(self, decoder: Callable[[bytes], Any], data: bytes, what: str) -> Any:
        """``decoder(data)`` for a raw subscription's bytes, or None after counting ``drop:malformed`` and
        warning (throttled) when they are not a ``what`` message (:class:`~pip_kinematics.runtime.cdr.CdrError`)."""
        try:
            return decoder(data)
        except CdrError as exc:
            self.count("drop:malformed")
            self._node.get_logger().warning(f"dropping a malformed {what}: {exc}", throttle_duration_sec=5.0)
            return None

    def summary(self) -> str:
        """One line: ``name=count`` for every counter."""
        return " ".join(f"{k}={v}" for k, v in self._counts.items()) or "no messages"

    # state --------------------------------------------------------------------------------------------
    def set_ready(self, ready: bool = True) -> None:
        """Publish the readiness state on ``~/ready`` (latched)."""
        self._ready = bool(ready)
        self._ready_pub.publish(Bool(data=self._ready))

    @property
    def ready(self) -> bool:
        return self._ready

    def set_status(self, level: bytes, message: str) -> None:
        """Set the diagnostic level and message. ``level`` is one of ``DiagnosticStatus.OK/WARN/ERROR/STALE``
        (the message field is ``byte``: these constants are ``bytes`` such as ``b'\\x01'``, not ints)."""
        self._level = level
        self._message = message

    def set_value(self, key: str, value: Any) -> None:
        """Add or update one extra diagnostic key/value (shown after the counters)."""
        self._values[key] = str(value)

    def add_values(self, source: Callable[[], dict[str, Any]]) -> None:
        """Call ``source()`` each time a status is built and show its keys/values after the :meth:`set_value`
        entries (for counts kept outside the node, e.g. the physics optimizer's, that must be current when the
        last status goes out)."""
        self._value_sources.append(source)

    # publishing ---------------------------------------------------------------------------------------
    def build_diagnostics(self) -> DiagnosticArray:
        """The DiagnosticArray that the timer publishes (exposed for tests and for on-demand publishing)."""
        status = DiagnosticStatus()
        status.name = self._node.get_fully_qualified_name()
        status.hardware_id = ""
        waiting = [name for name in self._inputs if self._counts.get(name, 0) == 0]
        level, message = self._level, self._message
        if waiting and level == DiagnosticStatus.OK:
            level, message = DiagnosticStatus.WARN, f"waiting for data on {', '.join(waiting)}"
        status.level = level
        status.message = message
        status.values = [KeyValue(key=k, value=str(v)) for k, v in self._counts.items()]
        status.values += [KeyValue(key=k, value=v) for k, v in self._values.items()]
        status.values += [KeyValue(key=k, value=str(v)) for source in self._value_sources
                          for k, v in source().items()]
        status.values.append(KeyValue(key="ready", value=str(self._ready).lower()))
        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        arr.status = [status]
        return arr

    def publish_diagnostics(self) -> None:
        self._diag_pub.publish(self.build_diagnostics())

    def _on_timer(self) -> None:
        self.publish_diagnostics()
        logger = self._node.get_logger()
        waiting = [name for name in self._inputs if self._counts.get(name, 0) == 0]
        if waiting and time.monotonic() - self._started > self._startup_grace_s:
            logger.warning(f"still waiting for data on {', '.join(waiting)}", throttle_duration_sec=10.0)
        logger.info(f"counts: {self.summary()}", throttle_duration_sec=self._log_period_s)

    def log_final(self) -> None:
        """Log the counts once at shutdown, through the ROS logger while the context is valid, else on stdout.

        After SIGINT rclpy has already shut the context down, and a ROS log call then fails to reach /rosout
        ("publisher's context is invalid"): stdout is the reliable place.
        """
        line = f"final counts: {self.summary()}"
        if rclpy.ok(context=self._node.context):
            self._node.get_logger().info(line)
        print(f"[{self._node.get_name()}] {line}", flush=True)


class NodeReporter:
    """The :class:`~pip_kinematics.runtime.report.Reporter` of a node: counts go to its :class:`NodeHealth`,
    lines to its logger; warnings of one ``key`` at most once per ``throttle_s`` (rclpy throttles per call site,
    and every stage warning comes through this one)."""

    def __init__(self, node: Node, health: NodeHealth, throttle_s: float = 5.0) -> None:
        self._log = node.get_logger()
        self._health = health
        self._throttle_ns = int(throttle_s * 1e9)
        self._last: dict[str, int] = {}

    def count(self, name: str, n: int = 1) -> None:
        self._health.count(name, n)

    def info(self, text: str) -> None:
        self._log.info(text)

    def warning(self, text: str, key: str | None = None) -> None:
        key = key or text
        now = time.monotonic_ns()
        last = self._last.get(key)
        if last is None or now - last >= self._throttle_ns:
            self._last[key] = now
            self._log.warning(text)


class StageCallback:
    """The input callback of a node around its runtime stage (the node's ``stage``, ``pubs``, ``health`` and
    ``report`` attributes, looked up per call): count the input, hand the bytes to ``stage.handle``, publish what
    it returns (relative topic -> publisher), and every ``window`` handled messages put the step time (median,
    max, ms) and ``extra()`` on the node's diagnostics. A stage whose ``withheld`` attribute names why it
    publishes nothing yet (e.g. waiting for calibration) gets that as the node's WARN status, and "running" back
    once it is None."""

    def __init__(self, node: Node, input_key: str, extra: Callable[[], dict[str, Any]] | None = None,
                 window: int = 120) -> None:
        self._node, self._key, self._window = node, input_key, window
        if extra is not None:
            node.health.add_values(extra)
        self._step_ms: list[float] = []
        self._withheld: str | None = None

    def __call__(self, data: bytes) -> None:
        node = self._node
        node.health.count(self._key)
        t0 = time.perf_counter()
        messages, result = node.stage.handle(data, node.report)
        withheld = getattr(node.stage, "withheld", None)
        if withheld != self._withheld:
            self._withheld = withheld
            node.health.set_status(DiagnosticStatus.WARN, withheld) if withheld else \
                node.health.set_status(DiagnosticStatus.OK, "running")
        if result is None:
            return
        self._step_ms.append((time.perf_counter() - t0) * 1e3)
        for topic, m in messages.items():
            node.pubs[topic].publish(m)
        if len(self._step_ms) >= self._window:
            ms = np.array(self._step_ms)
            node.health.set_value("step_ms_median", f"{np.median(ms):.3f}")
            node.health.set_value("step_ms_max", f"{ms.max():.3f}")
            self._step_ms.clear()


# ----------------------------------------------------------------------------------------------- parameters


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ROS ``ParameterDescriptor`` of a :class:`~pip_kinematics.runtime.params.ParamSpec`."""
    desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        desc.additional_constraints = "one of: " + ", ".join(map(str, spec.choices))
    if spec.min is not None or spec.max is not None:
        if isinstance(spec.default, bool):
            raise ValueError(f"parameter {spec.name}: a bool cannot have a range")
        if isinstance(spec.default, int):
            desc.integer_range = [IntegerRange(
                from_value=int(spec.min if spec.min is not None else -(2 ** 63)),
                to_value=int(spec.max if spec.max is not None else 2 ** 63 - 1),
                step=int(spec.step))]
        else:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(spec.min if spec.min is not None else -float("inf")),
                to_value=float(spec.max if spec.max is not None else float("inf")),
                step=float(spec.step))]
    return desc


def declare_parameters(node: Node, specs: Iterable[ParamSpec],
                       cross_check: Callable[[dict[str, Any]], str | None] | None = None) -> dict[str, Any]:
    """Declare every spec on ``node``, validate the startup values, and install the on-set validation callback.

    ``cross_check`` receives the full would-be parameter dict (current values with the proposed changes applied)
    and returns an error text or None: the hook for rules that involve several parameters, e.g. rebuilding a
    frozen config dataclass (catch its ValueError and return the text).

    Returns the current values by name. Raises ValueError if a value given at startup is invalid.
    """
    specs = list(specs)
    by_name = {s.name: s for s in specs}
    for s in specs:
        node.declare_parameter(s.name, s.default, descriptor(s))
    values = {s.name: node.get_parameter(s.name).value for s in specs}
    errors = [e for s in specs if (e := s.validate(values[s.name]))]
    if not errors and cross_check is not None and (e := cross_check(dict(values))):
        errors.append(e)
    if errors:
        raise ConfigError(f"{node.get_name()}: invalid parameters: {'; '.join(errors)}")

    def on_set(params) -> SetParametersResult:
        proposed = {s.name: node.get_parameter(s.name).value for s in specs}
        for p in params:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            if (err := spec.validate(p.value)):
                return SetParametersResult(successful=False, reason=err)
            proposed[p.name] = p.value
        if cross_check is not None and (err := cross_check(proposed)):
            return SetParametersResult(successful=False, reason=err)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


# ------------------------------------------------------------------------------------------------ main loop


@dataclass(frozen=True)
class NodeUsage:
    """What ``<executable> --help`` says: the executable, the package (its ``share/<package>/config/<config>``
    holds the commented defaults), a one-paragraph summary, and the parameter specs (or a callable returning them,
    for specs that are built)."""

    executable: str
    package: str
    summary: str
    parameters: Sequence[ParamSpec] | Callable[[], Sequence[ParamSpec]] = ()
    config: str = ""

    def parser(self) -> argparse.ArgumentParser:
        specs = self.parameters() if callable(self.parameters) else self.parameters
        config = f"share/{self.package}/config/{self.config}" if self.config else "a YAML parameter file"
        ros = textwrap.dedent(f"""\
            ROS arguments (after --ros-args; standard rcl syntax):
              -p NAME:=VALUE        set one parameter (below)
              --params-file FILE    YAML parameters ({config} has the defaults, commented)
              -r __ns:=/NS          namespace (default /{DEFAULT_NAMESPACE}); -r OLD:=NEW remaps a topic
              --log-level LEVEL     debug, info, warn, error, fatal""")
        lines = ["parameters (NAME = default; [ro]: read-only, given at start-up only):"]
        for spec in specs:
            head = f"  {spec.name} = {spec.default!r}" + (" [ro]" if spec.read_only else "")
            lines.append(head)
            lines += textwrap.wrap(spec.description, 108, initial_indent="      ", subsequent_indent="      ")
        ap = argparse.ArgumentParser(
            prog=self.executable, formatter_class=argparse.RawDescriptionHelpFormatter,
            usage=f"{self.executable} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]]",
            description=self.summary, epilog=ros + "\n\n" + "\n".join(lines))
        return ap

    def parse(self, argv: Sequence[str]) -> None:
        """Parse the node's own arguments: those before ``--ros-args`` (``argv[0]``, the program, excluded).
        ``--help`` prints the usage and raises SystemExit(0); any other argument SystemExit(2) with one line."""
        argv = list(argv)
        own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
        parser = self.parser()
        _, unknown = parser.parse_known_args(own)
        if unknown:
            parser.error(f"unrecognized arguments: {' '.join(unknown)} (ROS arguments go after --ros-args)")


EXECUTORS = ("single", "events")


def executor_choice(default: str = "single") -> str:
    """``$PIP_EXECUTOR`` (else ``default``), checked: an unknown value is a ValueError naming the choices."""
    name = os.environ.get("PIP_EXECUTOR", "").strip() or default
    if name not in EXECUTORS:
        raise ValueError(f"PIP_EXECUTOR={name!r} is not one of {', '.join(EXECUTORS)}")
    return name


def make_executor(default: str = "single"):
    """The executor :func:`executor_choice` names (module docstring)."""
    if executor_choice(default) == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return SingleThreadedExecutor()


def spin_node(node_factory: Callable[[], Node], args: list[str] | None = None,
              usage: NodeUsage | None = None) -> int:
    """The Jazzy ``main()`` idiom for one node: :func:`spin_nodes` with one factory."""
    return spin_nodes([node_factory], args, usage)


#: The signals that stop :func:`spin_nodes` cleanly: Ctrl-C, and what supervisors (systemd, docker stop) send.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def spin_nodes(node_factories: Sequence[Callable[[], Node]], args: list[str] | None = None,
               usage: NodeUsage | None = None, hosted: Iterable[str] = (), executor: str = "single") -> int:
    """The Jazzy ``main()`` idiom. Returns the process exit code (0 on SIGINT, SIGTERM or external shutdown).

    ``node_factories`` are called in order (each builds one node) and every node is spun by ONE executor
    (:func:`make_executor`; ``executor`` where ``PIP_EXECUTOR`` is unset). ``hosted``: the graph node names they
    build (:data:`HOSTED_NODES`). ``args``: the full command line, program first (default ``sys.argv``), the
    global ROS arguments of every node. With ``usage``, the own arguments are parsed first
    (:meth:`NodeUsage.parse`): ``--help`` returns 0 and a bad argument 2, both before ``rclpy.init``.

    SIGINT (Ctrl-C) and SIGTERM are this function's, not rclpy's: ``rclpy.init`` runs without its signal handlers
    and a Python handler records the signal (``process_start.record_stop_signal``, the record that the entry
    point keeps from the process's first instant) and raises KeyboardInterrupt. The record is checked before any
    node is built and by the spin loop every 0.1 s, so a KeyboardInterrupt that start-up code swallows (one
    landing in an import's lock callback is only printed as ignored) still stops the process, instead of
    leaving the nodes running until SIGKILL. Exit 0 either way; every node built logs its final counts and is
    destroyed (in reverse order); the record is cleared on return.
    """
    if usage is not None:
        try:
            usage.parse(sys.argv if args is None else args)
        except SystemExit as exc:
            return int(exc.code or 0)
    try:
        executor_choice(executor)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2

    def on_signal(signum, _frame) -> None:
        if process_start.record_stop_signal(signum):
            raise KeyboardInterrupt

    for sig in STOP_SIGNALS:
        signal.signal(sig, on_signal)
    if process_start.stop_requested():     # a Ctrl-C during the imports before this call, swallowed
        process_start.clear_stop_signals()
        return 0
    HOSTED_NODES.update(hosted)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Node] = []
    try:
        try:
            for factory in node_factories:
                if process_start.stop_requested():
                    break
                nodes.append(factory())
        except ConfigError as exc:  # the user's configuration: one line, exit 2 (a bug keeps its traceback)
            print(f"error: {exc}", file=sys.stderr, flush=True)
            return 2
        spinner = make_executor(executor)
        for node in nodes:
            spinner.add_node(node)
        while not process_start.stop_requested() and rclpy.ok():
            spinner.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig in STOP_SIGNALS:     # the shutdown below is short: a second signal waits for it
            signal.signal(sig, signal.SIG_IGN)
        for node in reversed(nodes):
            health = getattr(node, "health", None)
            if isinstance(health, NodeHealth):
                health.log_final()
            node.destroy_node()
        rclpy.try_shutdown()
        process_start.clear_stop_signals()
    return 0
