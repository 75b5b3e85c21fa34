#!/usr/bin/env python3
"""Create and update the project's virtual environment (`make setup`).

Run with any Python 3.11 (standard library only). Steps, each skipped when its inputs are unchanged
(stamp files under ``.venv/.pip_setup/`` hold a SHA-256 of the step's inputs):

1. ``venv``     ``python3.11 -m venv .venv``
2. ``wheels``   ``pip install -r requirements.txt`` (pip and setuptools first), then the CMake path fix: the
                ros-jazzy wheels' exported CMake files hard-code ``/opt/python/cp311-cp311/...`` include
                paths (Python and numpy headers of the machine they were built on); they are rewritten to
                ``sysconfig.get_paths()['include']`` and ``numpy.get_include()`` of the venv.
3. ``pip_msgs``, ``tf2_msgs``  plain cmake builds of the interface packages (``pip_msgs/``, and
                ``third_party/tf2_msgs/`` = Jazzy's tf2 interfaces, which no wheel provides), installed into the
                venv prefix (no colcon); tf2_msgs is skipped when a ROS installation on ``AMENT_PREFIX_PATH``
                already has it (then that one is used).
4. ``python``   editable installs of the three ament_python packages, then the ament layout that ``ros2 run``
                and ``ament_index_python`` expect in the venv prefix: the resource-index marker,
                ``share/<pkg>/package.xml`` (+ ``config/``, ``launch/``) and ``lib/<pkg>/<executable>`` wrappers.
5. ``activate`` appends ``AMENT_PREFIX_PATH`` to ``.venv/bin/activate``.

Usage: ``python3.11 tools/bootstrap.py [--venv .venv] [--python python3.11] [--force]``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PYTHON_PACKAGES = ("pip_kinematics", "pip_physics", "pip_bringup_scripts")
#: Interface packages built with cmake: (name, source folder, import check, a ROS installation's copy is used).
INTERFACE_PACKAGES = (
    ("pip_msgs", REPO / "pip_msgs",
     "import pip_msgs.msg, pip_msgs.srv; pip_msgs.msg.ImuFrame(); pip_msgs.srv.Calibrate.Request()", False),
    ("tf2_msgs", REPO / "third_party" / "tf2_msgs", "import tf2_msgs.msg; tf2_msgs.msg.TFMessage()", True),
)
WHEEL_BUILD_PREFIX = "/opt/python/cp311-cp311"
NUMPY_INCLUDE_RE = re.compile(
    re.escape(WHEEL_BUILD_PREFIX) + r"/lib/python3\.11/site-packages/numpy/(?:_core/|core/)?include")
ACTIVATE_MARK = "# >>> pip_ros2 (tools/bootstrap.py) >>>"
PYTHON_STEP_VERSION = "compat-1"  # bump to rerun only the editable-install step
STAMP_VERSION = "1"  # bump to force every step to rerun after a change of this script's logic


def log(msg: str) -> None:
    print(f"[setup] {msg}", flush=True)


def run(cmd: list[str], env: dict | None = None, quiet_log: Path | None = None) -> None:
    """Run a command; with ``quiet_log`` its output goes to that file and is shown only on failure."""
    if quiet_log is None:
        subprocess.run(cmd, check=True, env=env, cwd=REPO)
        return
    quiet_log.parent.mkdir(parents=True, exist_ok=True)
    with open(quiet_log, "w") as fh:
        proc = subprocess.run(cmd, env=env, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        sys.stderr.write(quiet_log.read_text()[-8000:])
        sys.stderr.write(f"\n[setup] FAILED: {' '.join(cmd)}\n[setup] full log: {quiet_log}\n")
        raise SystemExit(proc.returncode)


def hash_paths(paths: list[Path], extra: str = "") -> str:
    """SHA-256 over the relative names and contents of the given files (directories are walked)."""
    h = hashlib.sha256()
    h.update(STAMP_VERSION.encode())
    h.update(extra.encode())
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            files.extend(f for f in sorted(p.rglob("*")) if f.is_file() and "__pycache__" not in f.parts)
        elif p.is_file():
            files.append(p)
    for f in files:
        h.update(str(f.relative_to(REPO)).encode())
        h.update(b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


class Stamps:
    def __init__(self, venv: Path) -> None:
        self.dir = venv / ".pip_setup"

    def fresh(self, step: str, digest: str) -> bool:
        f = self.dir / f"{step}.sha256"
        return f.is_file() and f.read_text().strip() == digest

    def write(self, step: str, digest: str) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / f"{step}.sha256").write_text(digest + "\n")

    def clear(self, step: str) -> None:
        (self.dir / f"{step}.sha256").unlink(missing_ok=True)


# --------------------------------------------------------------------------- steps


def step_venv(venv: Path, python: str) -> bool:
    vpy = venv / "bin" / "python"
    if vpy.exists():
        out = subprocess.run([str(vpy), "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                             capture_output=True, text=True)
        if out.returncode == 0 and out.stdout.strip() == "3.11":
            return False
        log(f"{venv} is broken or not Python 3.11: recreating it")
        shutil.rmtree(venv)
    log(f"creating {venv.relative_to(REPO) if venv.is_relative_to(REPO) else venv} ({python} -m venv)")
    run([python, "-m", "venv", str(venv)])
    return True


def venv_env(venv: Path) -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    env.pop("PYTHONPATH", None)
    env.pop("PYTHONHOME", None)
    # Started from a python of some ros-jazzy venv (a test, another checkout)? Its ros_wheels_bootstrapper set
    # LD_LIBRARY_PATH for THAT venv and a flag that stops this venv's python from setting its own: drop both.
    if env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None):
        env.pop("LD_LIBRARY_PATH", None)
    return env


def step_wheels(venv: Path, stamps: Stamps, logs: Path) -> bool:
    req = REPO / "requirements.txt"
    digest = hash_paths([req])
    if stamps.fresh("wheels", digest):
        return False
    for name, *_ in INTERFACE_PACKAGES:  # a new ROS toolchain means a rebuild of the interfaces
        stamps.clear(name)
    vpy = str(venv / "bin" / "python")
    tooling = [line.split("#")[0].strip() for line in req.read_text().splitlines()]
    tooling = [t for t in tooling if t.split("==")[0] in ("pip", "setuptools")]
    t0 = time.monotonic()
    log("installing pinned wheels (first run ~1 min)...")
    if tooling:
        run([vpy, "-m", "pip", "install", "--disable-pip-version-check", *tooling],
            env=venv_env(venv), quiet_log=logs / "pip_tooling.log")
    run([vpy, "-m", "pip", "install", "--disable-pip-version-check", "-r", str(req)],
        env=venv_env(venv), quiet_log=logs / "pip_install.log")
    log(f"wheels installed in {time.monotonic() - t0:.0f} s")
    fix_cmake_paths(venv)
    stamps.write("wheels", digest)
    return True


def fix_cmake_paths(venv: Path) -> int:
    """Rewrite the wheel-build include paths baked into exported CMake files. Returns the files changed."""
    vpy = str(venv / "bin" / "python")
    out = subprocess.run(
        [vpy, "-c", "import sysconfig, numpy; print(sysconfig.get_paths()['include']); print(numpy.get_include())"],
        capture_output=True, text=True, check=True, env=venv_env(venv))
    py_inc, np_inc = out.stdout.split()
    old_py = f"{WHEEL_BUILD_PREFIX}/include/python3.11"
    changed = 0
    leftovers = []
    for top in (venv / "share", venv / "lib"):
        for root, _dirs, files in os.walk(top):
            for name in files:
                if not name.endswith(".cmake"):
                    continue
                path = Path(root) / name
                try:
                    text = path.read_text()
                except (UnicodeDecodeError, OSError):
                    continue
                if WHEEL_BUILD_PREFIX not in text:
                    continue
                new = NUMPY_INCLUDE_RE.sub(lambda _m: np_inc, text.replace(old_py, py_inc))
                if WHEEL_BUILD_PREFIX in new:
                    leftovers.append(path)
                path.write_text(new)
                changed += 1
    log(f"CMake path fix: rewrote {changed} exported CMake file(s) to {py_inc} and {np_inc}")
    for p in leftovers:
        log(f"WARNING: {p} still mentions {WHEEL_BUILD_PREFIX}")
    return changed


def provided_elsewhere(name: str, venv: Path) -> Path | None:
    """The prefix of a ROS installation on ``AMENT_PREFIX_PATH`` (other than ``venv``) that has package ``name``."""
    for entry in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        prefix = Path(entry) if entry else None
        if prefix and prefix.resolve() != venv.resolve() and (prefix / "share" / name / "package.xml").is_file():
            return prefix
    return None


def step_interfaces(venv: Path, stamps: Stamps, logs: Path, name: str, src: Path, import_check: str,
                    system_ok: bool) -> bool:
    digest = hash_paths([src, REPO / "requirements.txt"])
    if stamps.fresh(name, digest) and (venv / "share" / name / "package.xml").is_file():
        return False
    if system_ok and (system := provided_elsewhere(name, venv)) is not None:
        log(f"{name}: using the one of {system} (not built)")
        return False
    if shutil.which("cmake") is None:
        raise SystemExit("[setup] cmake not found: install cmake and a C/C++ compiler (e.g. apt-get install cmake g++)")
    build = REPO / "build" / name
    env = venv_env(venv)
    env["AMENT_PREFIX_PATH"] = str(venv)
    env.pop("CMAKE_PREFIX_PATH", None)
    t0 = time.monotonic()
    log(f"building {name} with cmake (~10-30 s)...")
    vpy = str(venv / "bin" / "python")
    run(["cmake", "-S", str(src), "-B", str(build),
         f"-DCMAKE_INSTALL_PREFIX={venv}", f"-DCMAKE_PREFIX_PATH={venv}",
         f"-DPython3_EXECUTABLE={vpy}", "-DPython3_FIND_VIRTUALENV=ONLY",
         "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release"],
        env=env, quiet_log=logs / f"{name}_configure.log")
    jobs = str(max(1, min(4, os.cpu_count() or 1)))
    run(["cmake", "--build", str(build), "--parallel", jobs], env=env, quiet_log=logs / f"{name}_build.log")
    run(["cmake", "--install", str(build)], env=env, quiet_log=logs / f"{name}_install.log")
    run([vpy, "-c", import_check], env=env, quiet_log=logs / f"{name}_import.log")
    log(f"{name} built and installed in {time.monotonic() - t0:.0f} s")
    stamps.write(name, digest)
    return True


def python_inputs() -> list[Path]:
    paths = [REPO / "requirements.txt"]
    for pkg in PYTHON_PACKAGES:
        d = REPO / pkg
        paths += [d / "setup.py", d / "setup.cfg", d / "package.xml", d / "resource", d / "config", d / "launch"]
        paths += sorted((d / pkg).rglob("*.c"))   # C sources of extensions: a change rebuilds them
    return paths


WRAPPER_TEMPLATE = """#!{python}
# Generated by tools/bootstrap.py (make setup): ament layout wrapper for `ros2 run {pkg} {name}`.
import sys
from {module} import {attr}
if __name__ == "__main__":
    sys.exit({call}())
"""


def step_python(venv: Path, stamps: Stamps, logs: Path) -> bool:
    digest = hash_paths(python_inputs(), extra=str(venv) + PYTHON_STEP_VERSION)
    if stamps.fresh("python", digest):
        return False
    vpy = str(venv / "bin" / "python")
    log("installing pip_kinematics, pip_physics, pip_bringup_scripts (editable)...")
    # editable_mode=compat: a plain .pth path entry per package. The default (strict finder hook) makes
    # `python` started in the repo root import the OUTER folder pip_kinematics/ as a namespace package
    # (its __init__.py never runs), because the cwd entry is searched before the meta-path hook.
    cmd = [vpy, "-m", "pip", "install", "--disable-pip-version-check", "--no-deps", "--no-build-isolation",
           "--config-settings", "editable_mode=compat"]
    for pkg in PYTHON_PACKAGES:
        cmd += ["-e", str(REPO / pkg)]
    run(cmd, env=venv_env(venv), quiet_log=logs / "pip_editable.log")
    install_ament_layout(venv)
    stamps.write("python", digest)
    return True


def _copy_if_changed(src: Path, dst: Path) -> None:
    if dst.is_symlink() or (dst.exists() and not dst.is_file()):
        if dst.is_dir() and not dst.is_symlink():
            shutil.rmtree(dst)
        else:
            dst.unlink()
    if dst.is_file() and dst.read_bytes() == src.read_bytes():
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)


def install_ament_layout(venv: Path) -> None:
    """Marker, share/<pkg>/ files and lib/<pkg>/<exe> wrappers for the editable ament_python packages.

    An editable (PEP 660) install neither honours setup.cfg's ``script_dir`` nor reliably installs data_files, so
    the layout that ``colcon build`` would produce is written here from the packages' own files and entry points.
    """
    vpy = str(venv / "bin" / "python")
    probe = (
        "import importlib.metadata as md, json, sys\n"
        "out = {}\n"
        "for pkg in sys.argv[1:]:\n"
        "    d = md.distribution(pkg)\n"
        "    out[pkg] = [(e.name, e.value) for e in d.entry_points if e.group == 'console_scripts']\n"
        "print(json.dumps(out))\n"
    )
    res = subprocess.run([vpy, "-c", probe, *PYTHON_PACKAGES], capture_output=True, text=True,
                         env=venv_env(venv), check=True)
    import json
    entry_points = json.loads(res.stdout.strip().splitlines()[-1])
    index = venv / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True, exist_ok=True)
    for pkg in PYTHON_PACKAGES:
        src = REPO / pkg
        _copy_if_changed(src / "resource" / pkg, index / pkg)
        share = venv / "share" / pkg
        _copy_if_changed(src / "package.xml", share / "package.xml")
        for sub, pattern in (("config", "*.yaml"), ("launch", "*.py")):
            wanted = sorted((src / sub).glob(pattern)) if (src / sub).is_dir() else []
            for f in wanted:
                _copy_if_changed(f, share / sub / f.name)
            if (share / sub).is_dir():  # drop files removed from the source
                names = {f.name for f in wanted}
                for old in (share / sub).iterdir():
                    if old.name not in names and old.is_file():
                        old.unlink()
        libdir = venv / "lib" / pkg
        libdir.mkdir(parents=True, exist_ok=True)
        names = set()
        for name, value in entry_points[pkg]:
            module, _, attr = value.partition(":")
            attr = attr.strip() or "main"
            wrapper = libdir / name
            wrapper.write_text(WRAPPER_TEMPLATE.format(python=vpy, pkg=pkg, name=name, module=module.strip(),
                                                       attr=attr.split(".")[0], call=attr))
            wrapper.chmod(0o755)
            names.add(name)
        for old in libdir.iterdir():
            if old.is_file() and old.name not in names and "Generated by tools/bootstrap.py" in old.read_text(
                    errors="ignore"):
                old.unlink()
        log(f"ament layout: {pkg}: {len(names)} executable(s) in lib/{pkg}/")


def step_activate(venv: Path) -> bool:
    act = venv / "bin" / "activate"
    text = act.read_text()
    if ACTIVATE_MARK in text:
        return False
    block = (
        f"\n{ACTIVATE_MARK}\n"
        "# ROS 2 lookups (ament_index_python, ros2 run) find this venv's packages, pip_msgs and tf2_msgs included.\n"
        'case ":${AMENT_PREFIX_PATH:-}:" in\n'
        '  *":$VIRTUAL_ENV:"*) ;;\n'
        '  *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;\n'
        "esac\n"
        "# <<< pip_ros2 <<<\n"
    )
    act.write_text(text + block)
    return True


def check(venv: Path) -> int:
    """The ``--check`` mode: which steps are stale (nothing is changed)."""
    stamps = Stamps(venv)
    stale = []
    if not (venv / "bin" / "python").exists():
        stale.append("venv")
    if not stamps.fresh("wheels", hash_paths([REPO / "requirements.txt"])):
        stale.append("wheels")
    for name, src, _, system_ok in INTERFACE_PACKAGES:
        if not stamps.fresh(name, hash_paths([src, REPO / "requirements.txt"])) and not (
                system_ok and provided_elsewhere(name, venv)):
            stale.append(name)
    if not stamps.fresh("python", hash_paths(python_inputs(), extra=str(venv) + PYTHON_STEP_VERSION)):
        stale.append("python")
    if not (venv / "bin" / "activate").is_file() or ACTIVATE_MARK not in (venv / "bin" / "activate").read_text():
        stale.append("activate")
    log("stale steps: " + ", ".join(stale) if stale else "up to date")
    return 1 if stale else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--venv", default=str(REPO / ".venv"))
    ap.add_argument("--python", default=os.environ.get("PYTHON", "python3.11"))
    ap.add_argument("--force", action="store_true", help="rerun every step")
    ap.add_argument("--check", action="store_true",
                    help="change nothing; list the steps that would run; exit 1 if any would")
    args = ap.parse_args(argv)
    venv = Path(args.venv).absolute()
    if args.check:
        return check(venv)
    t0 = time.monotonic()
    stamps = Stamps(venv)
    created = step_venv(venv, args.python)
    if args.force or created:
        for step in ("wheels", "python", *(name for name, *_ in INTERFACE_PACKAGES)):
            stamps.clear(step)
    logs = REPO / "build" / "setup_logs"
    did = [
        step_wheels(venv, stamps, logs),
        *(step_interfaces(venv, stamps, logs, *package) for package in INTERFACE_PACKAGES),
        step_python(venv, stamps, logs),
        step_activate(venv),
    ]
    if any(did) or created:
        log(f"done in {time.monotonic() - t0:.0f} s")
    else:
        log("up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
