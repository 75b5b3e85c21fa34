"""pip_bringup_scripts.processes: the ROS environment of a run, domain choice, process start/stop (no ROS)."""

from __future__ import annotations

import signal
import socket
import sys
import time

import pytest

from pip_bringup_scripts import processes as P


def test_ros_env_sets_localhost_and_one_domain():
    env = P.ros_env(domain_id=17, base={"ROS_LOCALHOST_ONLY": "1", "AMENT_PREFIX_PATH": "/opt/ros/jazzy"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == "17"
    assert "ROS_LOCALHOST_ONLY" not in env
    assert env["AMENT_PREFIX_PATH"].split(":") == [sys.prefix, "/opt/ros/jazzy"]
    assert P.ros_env(base={"ROS_DOMAIN_ID": "9"})["ROS_DOMAIN_ID"] == "9"


def test_choose_domain_id_from_env_or_pid():
    assert P.choose_domain_id({"ROS_DOMAIN_ID": "42"}) == 42
    with pytest.raises(ValueError):
        P.choose_domain_id({"ROS_DOMAIN_ID": "abc"})
    with pytest.raises(ValueError):
        P.choose_domain_id({"ROS_DOMAIN_ID": "400"})
    for pid in (0, 99, 12345):
        assert P.DOMAIN_ID_MIN <= P.choose_domain_id({}, pid=pid) <= P.DOMAIN_ID_MAX


def test_a_busy_domain_is_skipped():
    start = P.choose_domain_id({}, pid=40)  # a free one
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", 7400 + 250 * start + 10))  # what a DDS participant of that domain holds
        assert not P.domain_looks_free(start)
        assert P.choose_domain_id({}, pid=40) != start
    finally:
        sock.close()


def test_stop_process_sigint_then_exit_code(tmp_path):
    code = "import time, sys\ntry:\n    time.sleep(60)\nexcept KeyboardInterrupt:\n    sys.exit(0)\n"
    proc = P.start_process([sys.executable, "-c", code], name="sleeper", env=P.ros_env(), log_dir=tmp_path)
    time.sleep(0.5)
    assert P.stop_process(proc, timeout=10.0) == 0
    assert proc.log_path == tmp_path / "sleeper.log"


def test_stop_process_escalates_to_sigkill_for_the_whole_group(tmp_path):
    code = ("import signal, subprocess, sys, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "child = subprocess.Popen([sys.executable, '-c', 'import signal, time; "
            "signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(60)'])\n"
            "print(child.pid, flush=True)\ntime.sleep(60)\n")
    proc = P.start_process([sys.executable, "-c", code], name="stubborn", env=P.ros_env(), log_dir=tmp_path)
    deadline = time.monotonic() + 30
    while not proc.read_log().strip() and time.monotonic() < deadline:
        time.sleep(0.05)
    child_pid = int(proc.read_log().split()[0])
    t0 = time.monotonic()
    assert P.stop_process(proc, timeout=0.5, kill_timeout=5.0) == -signal.SIGKILL
    assert time.monotonic() - t0 < 5.0
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:  # the child was in the group: it is gone too
        try:
            with open(f"/proc/{child_pid}/stat") as fh:
                if fh.read().split()[2] == "Z":
                    break
        except FileNotFoundError:
            break
        time.sleep(0.05)
    else:
        pytest.fail("child of the stopped process survived")


def test_find_executable_names_where_it_looked():
    with pytest.raises(FileNotFoundError, match="lib/no_such_pkg/nothing"):
        P.find_executable("no_such_pkg", "nothing")
