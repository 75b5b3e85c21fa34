"""Start and stop PIP ROS processes safely on this machine (demo, pipeline runner, benchmarks, tests).

Every ROS process of one run must share ONE ``ROS_DOMAIN_ID`` and run with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (without it Fast DDS multicasts on the network interface).
:func:`ros_env` builds that environment; :func:`start_node` starts an executable of an ament package in its own
process group with output to a log file; :func:`stop_process` stops it with SIGINT, then SIGKILL after a timeout.

This module does not import rclpy: it only manages processes and environments. A process that itself uses rclpy
(the demo, a test) must apply the same environment to ``os.environ`` BEFORE ``rclpy.init()``:
``os.environ.update(ros_env())`` (or :func:`apply_ros_env`).

Example::

    env = apply_ros_env()                       # this process and its children share the domain
    proc = start_node("pip_kinematics", "imu_ingest", log_dir="demo_output/logs")
    ...
    code = stop_process(proc)                   # 0 on a clean SIGINT shutdown
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

from pip_kinematics.process_start import single_thread_blas

DOMAIN_ID_MIN = 1
DOMAIN_ID_MAX = 100
"""Domain ids this project picks from (Fast DDS on Linux accepts 0..101 with default ports; 0 is everyone's)."""


def domain_looks_free(domain_id: int) -> bool:
    """True when no DDS participant on this machine holds ``domain_id``'s first unicast discovery port.

    The first Fast DDS participant of domain d binds UDP port ``7400 + 250 * d + 10`` (RTPS default port mapping,
    participant 0) exclusively; if it can be bound, the domain has no participant here yet.
    """
    import socket

    port = 7400 + 250 * int(domain_id) + 10
    for host in ("127.0.0.1", "0.0.0.0"):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError:
            return False
        finally:
            sock.close()
    return True


def choose_domain_id(environ: Mapping[str, str] | None = None, pid: int | None = None) -> int:
    """``ROS_DOMAIN_ID`` from ``environ`` when set (and valid), else a free domain in 1..100.

    The search starts at ``1 + pid % 100`` (so concurrent runs start apart) and takes the first domain that
    :func:`domain_looks_free`. Set ``ROS_DOMAIN_ID`` explicitly to share a domain with an outside process.
    """
    environ = os.environ if environ is None else environ
    value = environ.get("ROS_DOMAIN_ID", "").strip()
    if value:
        try:
            domain = int(value)
        except ValueError as exc:
            raise ValueError(f"ROS_DOMAIN_ID={value!r} is not an integer") from exc
        if not 0 <= domain <= 232:
            raise ValueError(f"ROS_DOMAIN_ID={domain} is out of range 0..232")
        return domain
    pid = os.getpid() if pid is None else pid
    span = DOMAIN_ID_MAX - DOMAIN_ID_MIN + 1
    start = pid % span
    for k in range(span):
        domain = DOMAIN_ID_MIN + (start + k) % span
        if domain_looks_free(domain):
            return domain
    return DOMAIN_ID_MIN + start  # all look busy: fall back to the pid-derived one


def exits_130_on_sigint(prog: str) -> Callable:
    """Decorator of a tool's ``main``: a Ctrl-C (KeyboardInterrupt) that ``main`` does not handle itself (while
    it imports, reads its input, starts) ends it with one line on stderr and exit status 130, not a traceback.

    Tools that use rclpy pair it with ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``: rclpy's own
    handler shuts the context down from another thread at any moment, so that a publish racing it fails with
    ``RCLError: publisher's context is invalid``; without it SIGINT is a KeyboardInterrupt in the main thread,
    between two Python statements, and the context stays valid until the tool shuts it down.
    """
    def wrap(main: Callable[..., int]) -> Callable[..., int]:
        @functools.wraps(main)
        def guarded(*args, **kwargs) -> int:
            try:
                return main(*args, **kwargs)
            except KeyboardInterrupt:
                signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C must not interrupt the message
                print(f"{prog}: interrupted", file=sys.stderr, flush=True)
                return 130
        return guarded
    return wrap


def venv_prefix() -> Path:
    """The install prefix of the running interpreter (``.venv``), where pip_msgs and the ament layout live."""
    return Path(sys.prefix)


def ros_env(domain_id: int | None = None, base: Mapping[str, str] | None = None,
            extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for the ROS processes of one run.

    Copies ``base`` (default ``os.environ``), then sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
    ``ROS_DOMAIN_ID`` (``domain_id`` or :func:`choose_domain_id`), ``PYTHONUNBUFFERED=1``, one BLAS thread
    (:func:`~pip_kinematics.process_start.single_thread_blas`, unless set), and prepends the venv
    prefix to ``AMENT_PREFIX_PATH``; removes the deprecated ``ROS_LOCALHOST_ONLY`` (it conflicts with the
    discovery range).
    """
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(choose_domain_id(env) if domain_id is None else int(domain_id))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    single_thread_blas(env)
    prefix = str(venv_prefix())
    parts = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if prefix not in parts:
        parts.insert(0, prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(parts)
    if extra:
        env.update(extra)
    return env


def apply_ros_env(domain_id: int | None = None) -> dict[str, str]:
    """Put :func:`ros_env` into ``os.environ`` (call before ``rclpy.init()``); returns the environment."""
    env = ros_env(domain_id)
    os.environ.clear()
    os.environ.update(env)
    return env


def find_executable(package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>`` for the first prefix of ``AMENT_PREFIX_PATH`` that has it.

    The venv prefix is searched first. Raises FileNotFoundError naming the places searched.
    """
    prefixes = [str(venv_prefix())] + [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    searched = []
    for prefix in dict.fromkeys(prefixes):
        path = Path(prefix) / "lib" / package / executable
        searched.append(str(path))
        if path.is_file() and os.access(path, os.X_OK):
            return path
    raise FileNotFoundError(f"no executable {package}/{executable}; searched: {', '.join(searched)} "
                            "(run `make setup`)")


@dataclass
class ManagedProcess:
    """A started process: its Popen, a display name and the log file holding its stdout and stderr."""

    name: str
    popen: subprocess.Popen
    log_path: Path | None
    command: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def read_log(self) -> str:
        """Everything the process has written so far ('' without a log file)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 10.0, kill_timeout: float = 5.0) -> int:
        return stop_process(self, timeout=timeout, kill_timeout=kill_timeout)


def start_process(command: Sequence[str], name: str | None = None, env: Mapping[str, str] | None = None,
                  log_dir: str | Path | None = None, cwd: str | Path | None = None) -> ManagedProcess:
    """Start ``command`` in its own process group (a new session) with the ROS environment.

    ``env`` defaults to :func:`ros_env` (so a caller that already applied it to ``os.environ`` passes nothing).
    Output (stdout and stderr together) goes to ``<log_dir>/<name>.log``; with ``log_dir=None`` to a file in a
    fresh temporary directory. stdin is closed.
    """
    import tempfile

    command = [str(c) for c in command]
    name = name or Path(command[0]).name
    env = dict(ros_env() if env is None else env)
    log_root = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="pip_proc_"))
    log_root.mkdir(parents=True, exist_ok=True)
    log_path = log_root / f"{name}.log"
    with open(log_path, "wb") as log:
        popen = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                 env=env, cwd=cwd, start_new_session=True)
    return ManagedProcess(name=name, popen=popen, log_path=log_path, command=command)


def start_node(package: str, executable: str, args: Sequence[str] = (), ros_args: Sequence[str] = (),
               name: str | None = None, env: Mapping[str, str] | None = None,
               log_dir: str | Path | None = None) -> ManagedProcess:
    """Start ``lib/<package>/<executable>`` (as ``ros2 run`` would) in its own process group.

    ``args`` go before ``--ros-args``; ``ros_args`` after it (e.g. ``["-p", "frame_id:=world", "-r", "__ns:=/x"]``).
    """
    command = [str(find_executable(package, executable)), *args]
    if ros_args:
        command += ["--ros-args", *ros_args]
    return start_process(command, name=name or executable, env=env, log_dir=log_dir)


def stop_process(proc: ManagedProcess | subprocess.Popen, timeout: float = 10.0, kill_timeout: float = 5.0) -> int:
    """Stop a process started by :func:`start_process`: SIGINT to its process group, wait ``timeout`` s, then
    SIGKILL the group and wait ``kill_timeout`` s. Returns the exit code (0 for a clean shutdown; negative =
    killed by that signal). Safe to call on a process that already exited.
    """
    popen = proc.popen if isinstance(proc, ManagedProcess) else proc
    if popen.poll() is not None:
        return popen.returncode
    for sig, wait_s in ((signal.SIGINT, timeout), (signal.SIGKILL, kill_timeout)):
        try:
            os.killpg(popen.pid, sig)
        except ProcessLookupError:
            break
        try:
            return popen.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            continue
    return popen.wait(timeout=kill_timeout)


def stop_all(procs: Sequence[ManagedProcess], timeout: float = 10.0, kill_timeout: float = 5.0) -> dict[str, int]:
    """SIGINT every process first (they shut down in parallel), then collect each exit code as :func:`stop_process`."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    codes = {}
    for p in procs:
        try:
            codes[p.name] = p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            codes[p.name] = stop_process(p, timeout=0.0, kill_timeout=kill_timeout)
    return codes
