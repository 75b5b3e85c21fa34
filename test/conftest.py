"""Shared test setup: ONE private ROS domain per pytest run, LOCALHOST discovery, process fixtures.

At import time (before any test imports rclpy) this sets, in ``os.environ``:

- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (Fast DDS must not multicast on the network here);
- ``ROS_DOMAIN_ID``: kept when already set, else ``1 + pid % 100`` (one per pytest run, shared by every process
  the run starts, so concurrent runs do not see each other);
- ``AMENT_PREFIX_PATH`` starting with the running interpreter's prefix (the venv holding pip_msgs);
- ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` default 1 (2 shared cores; tests also call torch.set_num_threads(1)).

Fixtures for ROS tests (rclpy is imported lazily, so core-only runs without pip_msgs still work):

- ``ros_domain_id``: the domain of this run.
- ``start_ros_node``: ``start_ros_node(package, executable, *args, ros_args=(...))`` starts ``lib/<pkg>/<exe>``
  via :func:`pip_bringup_scripts.processes.start_node` (own process group, log file in tmp_path); every process
  still running at teardown is stopped (SIGINT, then SIGKILL). ``proc.read_log()`` shows its output.
- ``ros_node``: an rclpy node on a private context (no signal handlers) and its executor:
  ``node, executor = ros_node``; torn down after the test.
"""

from __future__ import annotations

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
    rclpy = pytest.importorskip("rclpy")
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

    from pip_kinematics.core.networks import KinematicsStack, StackConfig, save_weights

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
