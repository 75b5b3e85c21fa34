"""Shared test setup: ONE private ROS domain per pytest run, LOCALHOST discovery, process fixtures.

At import time (before any test imports rclpy) this sets, in ``os.environ``:

- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (Fast DDS must not multicast on the network here);
- ``ROS_DOMAIN_ID``: kept when already set, else ``1 + pid % 100`` (one per pytest run, shared by every process
  the run starts, so concurrent runs do not see each other);
- ``AMENT_PREFIX_PATH`` starting with the running interpreter's prefix (the venv holding pip_msgs);
- ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` default 1 (2 shared cores; tests also call torch.set_num_threads(1)).

Strict outcomes (issue 14): a skip hides a broken install (rclpy, pip_msgs, torch, pinocchio missing, shared data
absent), so by default every skip is reported as a FAILURE carrying the skip's reason, whether it comes from a
test, a fixture, a ``skipif`` marker or a module-level ``importorskip`` (collection). The one non-passing outcome
allowed is ``@pytest.mark.xfail(strict=True, reason=...)``; an imperative or non-strict xfail fails too. A
developer may allow skips locally with ``PIP_TEST_STRICT=0``; ``CI=true`` ignores that, and ``make test`` sets
``PIP_TEST_STRICT=1``. ``@pytest.mark.shared_data(path, ...)`` marks a test that reads the shared data: a missing
path fails it with one line naming ``PIP_SHARED_DIR``. test/test_suite_integrity.py checks the collected suite.

Fixtures for ROS tests (rclpy is imported lazily, so core-only runs without pip_msgs still work):

- ``ros_domain_id``: the domain of this run.
- ``start_ros_node``: ``start_ros_node(package, executable, *args, ros_args=(...))`` starts ``lib/<pkg>/<exe>``
  via :func:`pip_bringup_scripts.processes.start_node` (own process group, log file in tmp_path); every process
  still running at teardown is stopped (SIGINT, then SIGKILL). ``proc.read_log()`` shows its output.
- ``ros_node``: an rclpy node on a private context (no signal handlers) and its executor:
  ``node, executor = ros_node``; torn down after the test.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# Importable without installing: the source trees (an editable install maps the same files).
for _pkg in ("pip_kinematics", "pip_physics", "pip_bringup_scripts"):
    _p = str(REPO / _pkg)
    if _p not in sys.path:
        sys.path.append(_p)

from pip_bringup_scripts.processes import ros_env  # noqa: E402  (rclpy-free)

os.environ.update(ros_env())  # LOCALHOST + one ROS_DOMAIN_ID for the whole run (kept if already set)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

ROS_DOMAIN_ID = int(os.environ["ROS_DOMAIN_ID"])


def strict_outcomes() -> bool:
    """True unless a developer opted out with ``PIP_TEST_STRICT=0`` (never under ``CI=true``)."""
    if os.environ.get("CI", "").strip().lower() in ("true", "1"):
        return True
    return os.environ.get("PIP_TEST_STRICT", "1").strip() != "0"


STRICT = strict_outcomes()
STRICT_HINT = ("strict outcomes: only a strict, documented xfail may not pass (PIP_TEST_STRICT=0 allows skips "
               "locally, not under CI=true)")


def _skip_reason(longrepr) -> str:
    """The reason of a skip report (its longrepr is ``(path, lineno, "Skipped: reason")``)."""
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        path, lineno, text = longrepr
        return f"{text.removeprefix('Skipped: ')} ({path}:{lineno})"
    return str(longrepr)


def marker_problems(item) -> list[str]:
    """Why ``item``'s markers break the strict-outcome rule: skip/skipif markers, xfail not strict or without a
    reason. Empty when the item is fine."""
    problems = []
    for mark in item.iter_markers():
        if mark.name in ("skip", "skipif"):
            problems.append(f"@pytest.mark.{mark.name} marker: guard with a failure instead")
        elif mark.name == "xfail":
            if not mark.kwargs.get("strict", item.config.getini("xfail_strict")):
                problems.append("xfail marker that is not strict=True")
            if not str(mark.kwargs.get("reason", "")).strip():
                problems.append("xfail marker without a documented reason")
    return problems


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(collector):
    """A module skipped at collection (``importorskip`` / ``skip(allow_module_level=True)``) fails in strict mode."""
    report = yield
    if STRICT and report.skipped:
        report.outcome = "failed"
        report.longrepr = f"skipped at collection: {_skip_reason(report.longrepr)}: {STRICT_HINT}"
    return report


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A skip (or an xfail that is not a strict xfail marker) in setup, call or teardown fails in strict mode."""
    report = yield
    if not (STRICT and report.skipped):
        return report
    if hasattr(report, "wasxfail"):
        mark = item.get_closest_marker("xfail")
        if mark is not None and not marker_problems(item):
            return report                                    # the one allowed outcome: a strict, documented xfail
        report.longrepr = f"xfailed without a strict, documented xfail marker ({report.wasxfail}): {STRICT_HINT}"
        del report.wasxfail
    else:
        report.longrepr = f"skipped: {_skip_reason(report.longrepr)}: {STRICT_HINT}"
    report.outcome = "failed"
    return report


def pytest_runtest_setup(item):
    """``@pytest.mark.shared_data(path, ...)``: each path must exist (the shared data is never optional)."""
    for mark in item.iter_markers("shared_data"):
        missing = [str(p) for p in mark.args if not Path(p).exists()]
        if missing:
            pytest.fail(f"shared data not found: {', '.join(missing)} (set PIP_SHARED_DIR to the folder holding "
                        "data/, or PIP_MOCAP_DIR to the mocap folder)", pytrace=False)


def pytest_collection_finish(session):
    """With ``PIP_TEST_MARKS_OUT=<file>`` (test_suite_integrity's collect-only run) write ``{nodeid: problems}``."""
    out = os.environ.get("PIP_TEST_MARKS_OUT")
    if out:
        Path(out).write_text(json.dumps({item.nodeid: marker_problems(item) for item in session.items}))


@pytest.fixture(scope="session")
def suite_marker_problems():
    """``marker_problems`` for test_suite_integrity (test modules cannot import this conftest)."""
    return marker_problems


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={ROS_DOMAIN_ID} ROS_AUTOMATIC_DISCOVERY_RANGE="
            f"{os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']} prefix={sys.prefix}")


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    return ROS_DOMAIN_ID


@pytest.fixture
def start_ros_node(tmp_path):
    """Factory fixture: start node executables as separate processes; stops leftovers at teardown."""
    from pip_bringup_scripts.processes import start_node, stop_process

    started = []

    def _start(package: str, executable: str, *args: str, ros_args=(), name: str | None = None):
        proc = start_node(package, executable, args=args, ros_args=ros_args, name=name,
                          env=dict(os.environ), log_dir=tmp_path / "logs")
        started.append(proc)
        return proc

    yield _start
    for proc in started:
        stop_process(proc, timeout=10.0, kill_timeout=5.0)


@pytest.fixture
def ros_node(request):
    """(node, executor) on a private rclpy context; node name from the test name."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    safe = "".join(c if c.isalnum() else "_" for c in request.node.name)[:48]
    node = rclpy.create_node(f"test_{safe}", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def write_untrained_weights(path) -> Path:
    """An UNTRAINED tiny random kinematics stack at ``path`` (tests of plumbing only, never accuracy)."""
    import torch

    from pip_kinematics.core.nets.networks import KinematicsStack, StackConfig, save_weights

    torch.manual_seed(0)
    save_weights(KinematicsStack(StackConfig(hidden=16, contact_hidden=8, init_widths=(8, 16))), path,
                 {"note": "UNTRAINED random test fixture, not for use"})
    return Path(path)


@pytest.fixture(scope="session")
def untrained_weights(tmp_path_factory):
    """Path of an UNTRAINED tiny random kinematics stack in a tmp dir (plumbing, not accuracy)."""
    return write_untrained_weights(tmp_path_factory.mktemp("weights") / "untrained_tiny_fixture.pt")


@pytest.fixture(scope="session")
def wait_exit():
    """``wait_exit(proc, timeout) -> exit code or None``: poll a process until it exits or the timeout passes."""
    import time

    def _wait(proc, timeout: float):
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        return proc.poll()

    return _wait
