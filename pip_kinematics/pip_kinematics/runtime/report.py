"""How a stage reports what happened to a message: counters and log lines, without ROS.

Every stage of :mod:`pip_kinematics.runtime` takes a :class:`Reporter`. The nodes pass one that feeds their
``/diagnostics`` counters and the ROS logger (``pip_kinematics.ros.node_common.NodeReporter``, warnings throttled
per ``key``); ``pip-process`` passes a :class:`CountingReporter`, whose counts and first warnings go into its
summary. The counter names are the nodes' diagnostics keys (``drop:duplicate``, ``reseed:gap``, ...).
"""
from __future__ import annotations

from typing import Protocol


class Reporter(Protocol):
    def count(self, name: str, n: int = 1) -> None: ...

    def info(self, text: str) -> None: ...

    def warning(self, text: str, key: str | None = None) -> None:
        """``key``: warnings with the same key are one kind (a node throttles them together)."""


class CountingReporter:
    """Counts by name; keeps the first ``keep`` warnings of each key and every info line (bounded)."""

    def __init__(self, keep: int = 3, max_lines: int = 1000) -> None:
        self.counts: dict[str, int] = {}
        self.warnings: dict[str, list[str]] = {}
        self.warning_counts: dict[str, int] = {}
        self.infos: list[str] = []
        self._keep = keep
        self._max_lines = max_lines

    def count(self, name: str, n: int = 1) -> None:
        self.counts[name] = self.counts.get(name, 0) + n

    def info(self, text: str) -> None:
        if len(self.infos) < self._max_lines:
            self.infos.append(text)

    def warning(self, text: str, key: str | None = None) -> None:
        key = key or text
        self.warning_counts[key] = self.warning_counts.get(key, 0) + 1
        kept = self.warnings.setdefault(key, [])
        if len(kept) < self._keep:
            kept.append(text)
