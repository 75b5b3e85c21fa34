"""What `make setup` leaves in .venv: pip_msgs importable, the ament layout that `ros2 run` and
ament_index_python need (markers, share/<pkg>/package.xml, lib/<pkg>/<executable>), the activate hook,
the wheel CMake path fix, and an up-to-date stamp state.

Runs against the repo's .venv (each test fails, saying so, where `make setup` has not been run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
VENV = REPO / ".venv"
VPY = VENV / "bin" / "python"
PY_PACKAGES = ("pip_kinematics", "pip_physics", "pip_bringup_scripts")
ALL_PACKAGES = ("pip_msgs",) + PY_PACKAGES
NODE_EXECUTABLES = {"pip_kinematics": {"imu_ingest", "kinematics"}, "pip_physics": {"physics"},
                    "pip_bringup_scripts": {"pip-demo"}}


@pytest.fixture(autouse=True)
def _made_by_setup():
    if not (VENV / ".pip_setup").is_dir():
        pytest.fail(f"no .venv made by `make setup` at {VENV}: run `make setup`", pytrace=False)


def venv_run(code: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV))
    env.pop("PYTHONPATH", None)
    return subprocess.run([str(VPY), "-c", code], capture_output=True, text=True, env=env, timeout=timeout,
                          cwd=str(REPO))  # the repo root, where users run things


def test_pip_msgs_imports_in_the_venv():
    out = venv_run("import pip_msgs.msg, pip_msgs.srv\n"
                   "from pip_msgs.msg import ImuFrame, BodyKinematics, BodyPose, ContactPoint, ContactForces\n"
                   "from pip_msgs.srv import Calibrate\n"
                   "print(ContactForces.SOLVER_OK, ContactForces.SOLVER_FALLBACK, ContactForces.SOLVER_FAILED,"
                   " Calibrate.Request.HEADING, Calibrate.Request.TPOSE)")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["0", "1", "2", "0", "1"]


def test_packages_import_as_regular_packages_from_the_repo_root():
    """From the repo root the outer folders (pip_kinematics/ ...) must not shadow the packages as namespace
    packages (they would with setuptools' default strict editable mode)."""
    out = venv_run("import json, pip_kinematics, pip_physics, pip_bringup_scripts as b\n"
                   "print(json.dumps([m.__file__ for m in (pip_kinematics, pip_physics, b)]))")
    assert out.returncode == 0, out.stderr
    files = json.loads(out.stdout.strip().splitlines()[-1])
    for pkg, f in zip(PY_PACKAGES, files):
        assert f == str(REPO / pkg / pkg / "__init__.py")


def test_ament_index_lists_the_four_packages():
    out = venv_run("import json; from ament_index_python.packages import get_packages_with_prefixes, "
                   "get_package_share_directory as share\n"
                   f"pk = get_packages_with_prefixes(); names = {list(ALL_PACKAGES)!r}\n"
                   "print(json.dumps({n: [pk.get(n), share(n) if n in pk else None] for n in names}))")
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout.strip().splitlines()[-1])
    for pkg in ALL_PACKAGES:
        prefix, share = found[pkg]
        assert prefix == str(VENV), f"{pkg} not in the ament index of {VENV}"
        assert Path(share, "package.xml").is_file()


@pytest.mark.parametrize("pkg", PY_PACKAGES)
def test_share_holds_the_package_files(pkg):
    assert (VENV / "share" / pkg / "package.xml").read_bytes() == (REPO / pkg / "package.xml").read_bytes()
    for sub, pattern in (("config", "*.yaml"), ("launch", "*.py")):
        for f in (REPO / pkg / sub).glob(pattern):
            assert (VENV / "share" / pkg / sub / f.name).read_bytes() == f.read_bytes(), f


@pytest.mark.parametrize("pkg", PY_PACKAGES)
def test_every_console_script_is_an_executable_under_lib_pkg(pkg):
    out = venv_run(f"import importlib.metadata as md, json; d = md.distribution({pkg!r}); "
                   "print(json.dumps(sorted(e.name for e in d.entry_points if e.group == 'console_scripts')))")
    assert out.returncode == 0, out.stderr
    scripts = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert NODE_EXECUTABLES[pkg] <= scripts
    for name in scripts:
        exe = VENV / "lib" / pkg / name
        assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing or not executable"
        assert exe.read_text().startswith(f"#!{VPY}")


def test_a_wrapper_runs():
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV))
    out = subprocess.run([str(VENV / "lib" / "pip_bringup_scripts" / "pip-demo"), "--help"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "pip-demo" in out.stdout


def test_activate_exports_ament_prefix_path():
    out = subprocess.run(["bash", "-c", f"unset AMENT_PREFIX_PATH; source {VENV}/bin/activate; "
                                        "echo \"$AMENT_PREFIX_PATH\""],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().split(":")[0] == str(VENV)


def test_wheel_cmake_files_no_longer_point_at_the_build_machine():
    bad = [str(p) for p in (VENV / "share").rglob("*.cmake") if "/opt/python/cp311" in p.read_text(errors="ignore")]
    assert bad == []


def test_setup_stamps_are_up_to_date():
    """A second `make setup` would do nothing (the --check mode changes nothing)."""
    out = subprocess.run([sys.executable if sys.version_info[:2] == (3, 11) else "python3.11",
                          str(REPO / "tools" / "bootstrap.py"), "--venv", str(VENV), "--check"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "[setup] up to date" in out.stdout
