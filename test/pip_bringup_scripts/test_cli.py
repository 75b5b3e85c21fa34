"""Every executable answers ``--help`` without starting anything, and Ctrl-C (SIGINT) stops the long-running tools
without a traceback.

``--help``: each console script of the three ament_python packages (read from their setup.py) runs as the
installed script file, in a probe process where ``rclpy.init`` and ``rclpy.create_node`` refuse to run: exit 0,
"usage" in the output, no ROS context, and (for the two pip_kinematics nodes) no torch import: the nodes parse
their arguments before anything slow.

SIGINT: pip-replay mid-publish (several delays; the race that printed ``RCLError: publisher's context is
invalid``), pip-record while recording, the kinematics node while it loads its weights. Each is started in its
own process group and signalled like a terminal's Ctrl-C; every wait is bounded.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pip_bringup_scripts.processes import find_executable, start_process, stop_process

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.prefix) / "bin"
SAMPLE_BAG = REPO / "pip_bringup_scripts" / "data" / "16_17"
#: The executables issue #14 names; setup.py may add more, all of them are checked.
EXPECTED = {"imu_ingest", "kinematics", "physics", "pip-train", "pip-build-cache", "pip-evaluate-split",
            "pip-convert", "pip-replay", "pip-record", "pip-pipeline", "pip-process", "pip-evaluate", "pip-bench",
            "pip-demo", "pip_suite"}
NODES_WITHOUT_TORCH = {"imu_ingest", "kinematics"}
HELP_TIMEOUT = 90.0   # one import of the tool's modules on 2 busy cores (torch alone takes 3-7 s there)

PROBE = r"""
import runpy, sys
import rclpy
calls = []
def refuse(*args, **kwargs):
    calls.append(1)
    raise RuntimeError("rclpy.init / create_node called while answering --help")
rclpy.init = rclpy.create_node = refuse
script = sys.argv[1]
sys.argv = [script, "--help"]
try:
    runpy.run_path(script, run_name="__main__")
    code = 0
except SystemExit as exc:
    code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
print(f"PROBE exit={code} init_calls={len(calls)} context_ok={rclpy.ok()} torch={'torch' in sys.modules}")
"""


def console_scripts() -> dict[str, str]:
    """Executable name -> ``module:function`` of every console script in pip_*/setup.py."""
    found = {}
    for setup in sorted(REPO.glob("pip_*/setup.py")):
        for name, target in re.findall(r'"([\w-]+)\s*=\s*([\w.]+:\w+)"', setup.read_text()):
            found[name] = target
    return found


def test_setup_lists_every_executable_of_the_issue():
    assert EXPECTED <= set(console_scripts()), sorted(EXPECTED - set(console_scripts()))


def test_kinematics_backend_choices_are_the_estimators():
    from pip_kinematics.core.nets.estimator import BACKENDS
    from pip_kinematics.runtime.kinematics_stage import BACKEND_CHOICES

    assert BACKEND_CHOICES == BACKENDS


@pytest.mark.parametrize("name", sorted(console_scripts()))
def test_help_answers_without_starting_anything(name):
    script = BIN / name
    assert script.is_file(), f"{script} is not installed (run `make setup`)"
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-c", PROBE, str(script)], capture_output=True, text=True,
                         timeout=HELP_TIMEOUT, stdin=subprocess.DEVNULL, env=dict(os.environ))
    elapsed = time.monotonic() - t0
    out = res.stdout + res.stderr
    probe = re.search(r"PROBE exit=(\S+) init_calls=(\d+) context_ok=(\w+) torch=(\w+)", res.stdout)
    assert res.returncode == 0 and probe, out[-3000:]
    assert probe.group(1) == "0", out[-3000:]
    assert probe.group(2) == "0" and probe.group(3) == "False", f"{name} --help started ROS\n{out[-3000:]}"
    assert "usage" in out.lower() and "Traceback" not in out, out[-3000:]
    if name in NODES_WITHOUT_TORCH:
        assert probe.group(4) == "False", f"{name} --help imported torch ({elapsed:.1f} s)"
    if name in {"imu_ingest", "kinematics", "physics"}:
        assert "--ros-args" in out and "-p NAME:=VALUE" in out
        assert re.search(r"^  \w[\w.]* = ", out, re.M), "the node's parameters are listed"


def test_node_rejects_an_unknown_argument_before_starting():
    res = subprocess.run([sys.executable, "-c", PROBE.replace('"--help"', '"--bogus"'), str(BIN / "imu_ingest")],
                         capture_output=True, text=True, timeout=HELP_TIMEOUT, stdin=subprocess.DEVNULL)
    assert "PROBE exit=2 init_calls=0" in res.stdout, res.stdout + res.stderr
    assert "unrecognized arguments: --bogus" in res.stderr and "Traceback" not in res.stderr


# ------------------------------------------------------------------------------------------------ SIGINT


def _wait_for(proc, text: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in proc.read_log():
            return True
        if proc.poll() is not None:
            return text in proc.read_log()
        time.sleep(0.02)
    return False


def _sigint(proc, timeout: float = 20.0) -> int:
    """SIGINT the process group (a terminal's Ctrl-C) and wait for the exit code (SIGKILL after ``timeout``)."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.popen.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop_process(proc, timeout=0.0, kill_timeout=5.0)
        raise AssertionError(f"{proc.name} did not stop within {timeout} s of SIGINT\n{proc.read_log()[-3000:]}")


def _module(name: str, *args) -> list[str]:
    return [sys.executable, "-m", f"pip_bringup_scripts.{name}", *map(str, args)]


@pytest.mark.integration
@pytest.mark.parametrize("delay_s", [0.0, 0.13, 0.41])
def test_replay_stops_on_sigint_mid_publish_without_a_traceback(tmp_path, delay_s):
    # no subscriber needed; rate 4: 3073 messages in ~1.8 s, so the signal lands while publishing
    proc = start_process(_module("replay", SAMPLE_BAG, "--wait-for-subscribers", "0", "--settle", "0",
                                 "--rate", "4", "--progress-period", "0.05"), name="replay", env=dict(os.environ),
                         log_dir=tmp_path)
    try:
        assert _wait_for(proc, "/3073 messages", 60.0), "publishing did not start\n" + proc.read_log()
        time.sleep(delay_s)
        code = _sigint(proc)
    finally:
        stop_process(proc)
    log = proc.read_log()
    assert code in (0, 130), log
    assert "Traceback" not in log and "RCLError" not in log, log
    assert "interrupted: published" in log, "stopped mid-publish, counts printed\n" + log


@pytest.mark.integration
def test_record_stops_on_sigint_and_finalises_the_bag(tmp_path):
    out = tmp_path / "rec"
    rec = start_process(_module("record", "--out", out, "--discovery-timeout", "0.5",
                                "/pip/imu/pelvis:sensor_msgs/msg/Imu"), name="record", env=dict(os.environ),
                        log_dir=tmp_path)
    replay = None
    try:
        assert _wait_for(rec, "recording 1 topic(s)", 60.0), rec.read_log()
        replay = start_process(_module("replay", SAMPLE_BAG, "--topics", "/pip/imu/pelvis", "--rate", "2",
                                       "--progress-period", "0.05"), name="replay", env=dict(os.environ),
                               log_dir=tmp_path)
        assert _wait_for(replay, "/439 messages", 60.0), replay.read_log()   # publishing: the recorder receives
        code = _sigint(rec)
    finally:
        stop_process(rec)
        if replay is not None:
            stop_process(replay)
    log = rec.read_log()
    assert code in (0, 130) and "Traceback" not in log, log
    written = re.search(r"stopped: wrote (\d+) messages", log)
    assert written and int(written.group(1)) > 0, log
    from pip_bringup_scripts import bag_io

    assert bag_io.bag_topics(out)["/pip/imu/pelvis"][1] == int(written.group(1)), "the bag is complete"


@pytest.mark.integration
def test_kinematics_node_stops_on_sigint_while_loading(ros_node, tmp_path):
    """SIGINT right after ``~/ready`` went out false: the node is importing torch / loading its weights.

    The torch import is held back by 20 s (an import hook in a ``sitecustomize`` on the node's PYTHONPATH), so the
    signal lands during the start-up on any machine, however fast it loads and however slow discovery is."""
    from std_msgs.msg import Bool

    from pip_bringup_scripts.ros_wait import spin_until
    from pip_kinematics.ros.node_common import LATCHED_QOS

    hook = tmp_path / "slow_torch"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import sys, time\n"
        "class _SlowTorch:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch':\n"
        "            time.sleep(20.0)\n"
        "        return None\n"
        "sys.meta_path.insert(0, _SlowTorch())\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(hook), os.environ.get("PYTHONPATH")) if p))
    node, executor = ros_node
    states: list[bool] = []
    node.create_subscription(Bool, "/pip/kinematics/ready", lambda m: states.append(bool(m.data)), LATCHED_QOS)
    proc = start_process([find_executable("pip_kinematics", "kinematics")], name="kinematics",
                         env=env, log_dir=tmp_path)
    try:
        assert spin_until(executor, lambda: bool(states) or proc.poll() is not None, 60.0), proc.read_log()
        assert states and states[0] is False, f"ready states {states}\n{proc.read_log()}"
        loading = "loaded" not in proc.read_log()
        code = _sigint(proc)
    finally:
        stop_process(proc)
    log = proc.read_log()
    assert loading, "the signal was meant to land during the start-up\n" + log
    assert code in (0, 130) and "Traceback" not in log, log


def test_a_ctrl_c_while_the_node_module_imports_exits_130_quietly(tmp_path, monkeypatch, capsys):
    """The entry point's own rule, deterministically: an import interrupted by SIGINT returns 130, no traceback;
    and it sets one BLAS thread (unless the user chose) before the module imports."""
    from pip_kinematics.process_start import THREAD_VARIABLES, run_main

    (tmp_path / "slow_node_module.py").write_text("raise KeyboardInterrupt\n")
    (tmp_path / "threads_probe.py").write_text("import os\nmain = lambda: [os.environ[v] for v in "
                                               f"{THREAD_VARIABLES!r}]\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert run_main("slow_node_module") == 130
    assert "interrupted while starting" in capsys.readouterr().err
    for var in THREAD_VARIABLES:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert run_main("threads_probe") == ["1", "3", "1"]


def test_a_ctrl_c_that_an_import_swallows_still_stops_the_start(tmp_path, monkeypatch, capsys):
    """A KeyboardInterrupt can be swallowed while modules import (one raised in an import's lock callback is only
    printed as ignored); the entry point's record of the signal still ends the start with 130 instead of running
    ``main``. Without the record, a node process that lost the signal this way started and ran until SIGKILL
    (seen once in a CI run of the test below)."""
    from pip_kinematics import process_start

    (tmp_path / "swallowing_module.py").write_text(
        "import os, signal\n"
        "try:\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    for _ in range(10 ** 6):\n"
        "        pass\n"
        "except KeyboardInterrupt:\n"
        "    pass\n"
        "main = lambda: 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    previous = signal.getsignal(signal.SIGINT)
    try:
        assert process_start.run_main("swallowing_module") == 130
    finally:
        signal.signal(signal.SIGINT, previous)
        process_start.clear_stop_signals()
    assert "interrupted while starting" in capsys.readouterr().err


def test_a_ctrl_c_that_an_import_turns_into_an_import_error_still_stops_the_start(tmp_path, monkeypatch, capsys):
    """A KeyboardInterrupt inside a C extension's initialisation reaches the importer as ``ImportError:
    initialization failed`` (scipy's, seen under load): still a Ctrl-C at start-up, 130 without a traceback. The
    same error without a stop signal is a real failure and propagates."""
    from pip_kinematics import process_start

    (tmp_path / "c_extension_module.py").write_text(
        "import os, signal\n"
        "try:\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    for _ in range(10 ** 6):\n"
        "        pass\n"
        "except KeyboardInterrupt as exc:\n"
        "    raise ImportError('initialization failed') from exc\n"
        "main = lambda: 0\n")
    (tmp_path / "broken_module.py").write_text("raise ImportError('initialization failed')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    previous = signal.getsignal(signal.SIGINT)
    try:
        assert process_start.run_main("c_extension_module") == 130
        assert "interrupted while starting" in capsys.readouterr().err
        with pytest.raises(ImportError, match="initialization failed"):
            process_start.run_main("broken_module")
    finally:
        signal.signal(signal.SIGINT, previous)
        process_start.clear_stop_signals()


@pytest.mark.integration
@pytest.mark.parametrize("package, executable", [("pip_kinematics", "imu_ingest"), ("pip_kinematics", "kinematics"),
                                                 ("pip_physics", "physics"), ("pip_bringup_scripts", "pip_suite")])
def test_node_stops_on_sigint_in_its_first_second_without_a_traceback(tmp_path, package, executable):
    """0.5 s after the start the executable is importing its node module (rclpy, numpy, scipy: ~1 s and more);
    a Ctrl-C then, or at any later moment, ends it with 0 or 130 and no traceback."""
    proc = start_process([find_executable(package, executable)], name=executable, env=dict(os.environ),
                         log_dir=tmp_path)
    try:
        time.sleep(0.5)
        code = _sigint(proc)
    finally:
        stop_process(proc)
    log = proc.read_log()
    assert code in (0, 130) and "Traceback" not in log, log


def test_node_refuses_an_unknown_executor_before_starting():
    env = dict(os.environ, PIP_EXECUTOR="threads")
    res = subprocess.run([find_executable("pip_kinematics", "imu_ingest")], capture_output=True, text=True,
                         timeout=120, env=env)
    assert res.returncode == 2 and "PIP_EXECUTOR='threads' is not one of single, events" in res.stderr, res.stderr


@pytest.mark.integration
def test_nodes_run_on_the_events_executor(ros_node, tmp_path):
    """``PIP_EXECUTOR=events``: the ingest comes up (ready true, its timers and subscriptions served) and a Ctrl-C
    stops it cleanly."""
    from std_msgs.msg import Bool

    from pip_bringup_scripts.ros_wait import spin_until
    from pip_kinematics.ros.node_common import LATCHED_QOS

    node, executor = ros_node
    states: list[bool] = []
    node.create_subscription(Bool, "/pip/imu_ingest/ready", lambda m: states.append(bool(m.data)), LATCHED_QOS)
    proc = start_process([find_executable("pip_kinematics", "imu_ingest")], name="imu_ingest",
                         env=dict(os.environ, PIP_EXECUTOR="events"), log_dir=tmp_path)
    try:
        assert spin_until(executor, lambda: True in states or proc.poll() is not None, 60.0), proc.read_log()
        assert True in states, f"ready states {states}\n{proc.read_log()}"
        code = _sigint(proc)
    finally:
        stop_process(proc)
    log = proc.read_log()
    assert code in (0, 130) and "Traceback" not in log, log


def test_replay_waits_on_the_imu_topics_and_names_the_unread_ones():
    from pip_bringup_scripts.replay import wait_topics

    topics = {"/imu/pelvis": ("sensor_msgs/msg/Imu", 10), "/imu/head": ("sensor_msgs/msg/Imu", 10),
              "/pip/ground_truth": ("pip_msgs/msg/BodyPose", 10)}
    assert wait_topics(topics, "imu") == ["/imu/pelvis", "/imu/head"]
    assert wait_topics(topics, "all") == list(topics)
    poses = {"/pip/ground_truth": ("pip_msgs/msg/BodyPose", 10)}
    assert wait_topics(poses, "imu") == ["/pip/ground_truth"]          # no IMU topic: every one waits


def test_replay_namespace_moves_the_pip_topics():
    from pip_bringup_scripts.replay import parse_args, published_name

    assert published_name("/pip/imu/pelvis", "alice") == "/alice/imu/pelvis"
    assert published_name("/pip/imu/pelvis", "people/bob") == "/people/bob/imu/pelvis"
    assert published_name("/other/imu", "alice") == "/other/imu" and published_name("/pip/x", None) == "/pip/x"
    assert parse_args(["bag", "--namespace", "/alice/"]).namespace == "alice"
    for bad in ("", "/", "al ice", "1x"):
        with pytest.raises(SystemExit):
            parse_args(["bag", "--namespace", bad])


def _replay(tmp_path, name: str, *args, timeout: float = 120.0) -> tuple[int, str]:
    """Run pip-replay on the sample bag to its end: (exit status, log)."""
    proc = start_process(_module("replay", SAMPLE_BAG, *args), name=name, env=dict(os.environ), log_dir=tmp_path)
    try:
        code = proc.popen.wait(timeout)
    finally:
        stop_process(proc)
    return code, proc.read_log()


@pytest.mark.integration
def test_replay_without_subscribers_names_only_the_imu_topics(tmp_path):
    code, log = _replay(tmp_path, "replay", "--wait-timeout", "1")
    assert code == 3, log
    error = next(line for line in log.splitlines() if "error:" in line)
    assert "/pip/imu/pelvis" in error and "/pip/ground_truth" not in error, log  # the ground truth is not waited on
    code, log = _replay(tmp_path, "replay0", "--wait-for-subscribers", "0", "--settle", "0", "--as-fast-as-possible",
                        "--linger", "0")
    assert code == 0, log
    assert "publishing without a subscriber:" in log and "/pip/ground_truth" in log, log
