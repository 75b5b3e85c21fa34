"""Bounded waits on the ROS graph for runners, the demo and tests (rclpy; see processes.py for processes).

All waits spin the given executor (or node) and return False on timeout instead of hanging. Discovery on loopback
takes up to ~2.6 s, so give graph waits ~10-30 s.
"""

from __future__ import annotations

import time
from typing import Callable, Iterable

import rclpy
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Bool

from pip_kinematics.ros.node_common import LATCHED_QOS


def spin_until(spinner: Executor | Node, predicate: Callable[[], bool], timeout_s: float,
               step_s: float = 0.02) -> bool:
    """Spin ``spinner`` (an executor, or a node on a private executor) until ``predicate()`` or timeout.

    Returns the predicate's final value.
    """
    executor = spinner
    own = None
    if isinstance(spinner, Node):
        executor = spinner.executor
        if executor is None:
            own = executor = SingleThreadedExecutor(context=spinner.context)
            executor.add_node(spinner)
    deadline = time.monotonic() + timeout_s
    try:
        while not predicate():
            left = deadline - time.monotonic()
            if left <= 0 or not rclpy.ok(context=executor.context):
                return bool(predicate())
            executor.spin_once(timeout_sec=min(step_s, left))
        return True
    finally:
        if own is not None:
            own.remove_node(spinner)
            own.shutdown()


class ReadyWatcher:
    """Follows the latched ``<namespace>/<node>/ready`` topics of the given node names."""

    def __init__(self, node: Node, node_names: Iterable[str], namespace: str = "/pip") -> None:
        self.state: dict[str, bool] = {}
        self._subs = []
        for name in node_names:
            self.state[name] = False
            topic = f"{namespace.rstrip('/')}/{name}/ready"
            self._subs.append(node.create_subscription(
                Bool, topic, lambda msg, name=name: self.state.__setitem__(name, bool(msg.data)), LATCHED_QOS))

    @property
    def all_ready(self) -> bool:
        return all(self.state.values())

    def not_ready(self) -> list[str]:
        return [n for n, ok in self.state.items() if not ok]


def wait_for_matches(spinner: Executor | Node, endpoints: Iterable, timeout_s: float) -> bool:
    """Wait until every publisher has a subscriber and every subscription a publisher (discovery done)."""
    endpoints = list(endpoints)

    def matched() -> bool:
        for ep in endpoints:
            count = ep.get_subscription_count() if hasattr(ep, "get_subscription_count") else \
                ep.get_publisher_count()
            if count < 1:
                return False
        return True

    return spin_until(spinner, matched, timeout_s)
