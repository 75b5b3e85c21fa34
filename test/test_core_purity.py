"""The algorithm cores never import ROS: no rclpy, no message/interface packages, no rosidl, no node layer.

Checked two ways, over every module under ``pip_kinematics/pip_kinematics/core`` and ``pip_physics/pip_physics/core``:

- statically: an AST scan of every import statement (absolute and relative, plus ``importlib.import_module`` /
  ``__import__`` calls with a literal name), so a guarded or lazy ``import rclpy`` inside a function is caught too;
- dynamically: a fresh interpreter imports every core module and then no ROS module may be in ``sys.modules``
  (catches ROS pulled in indirectly through a third-party or project module).

The scanners are tested on files that break the rule, so the test cannot pass vacuously.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CORE_DIRS = {  # package root (put on sys.path) -> core package
    REPO / "pip_kinematics": "pip_kinematics.core",
    REPO / "pip_physics": "pip_physics.core",
}

FORBIDDEN_EXACT = {"rclpy", "rcl", "rcutils", "rmw", "rpyutils", "ament_index_python", "launch", "launch_ros",
                   "message_filters", "tf2_ros", "rosbag2_py", "diagnostic_updater"}
FORBIDDEN_PREFIXES = ("rosidl", "rclpy", "rcl_", "rmw_")
FORBIDDEN_SUFFIXES = ("_msgs", "_srvs", "_interfaces", "_actions")
# the project's own ROS layers (a core module importing them would drag rclpy in): any "<package>.ros[...]"
# (pip_kinematics.ros, pip_physics.ros) and the bringup package
FORBIDDEN_PROJECT = ("pip_bringup_scripts",)


def is_forbidden(module: str) -> bool:
    """True if importing ``module`` (dotted name) means depending on ROS."""
    top = module.split(".")[0]
    if top in FORBIDDEN_EXACT or top.startswith(FORBIDDEN_PREFIXES) or top.endswith(FORBIDDEN_SUFFIXES):
        return True
    parts = module.split(".")
    if len(parts) > 1 and parts[1] == "ros":
        return True
    return any(module == p or module.startswith(p + ".") for p in FORBIDDEN_PROJECT)


def module_name(path: Path, package_root: Path) -> str:
    parts = list(path.relative_to(package_root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(path: Path, package_root: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) for every import in the file, relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    this = module_name(path, package_root)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                prefix = ".".join(base)
                mod = f"{prefix}.{node.module}" if node.module else prefix
            else:
                mod = node.module or ""
            found.append((node.lineno, mod))
            found += [(node.lineno, f"{mod}.{alias.name}") for alias in node.names if alias.name != "*"]
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def scan_tree(core_dir: Path, package_root: Path) -> list[str]:
    """Violations ('file:line imports X') for every .py file under ``core_dir``."""
    violations = []
    for path in sorted(core_dir.rglob("*.py")):
        for line, mod in imported_modules(path, package_root):
            if is_forbidden(mod):
                violations.append(f"{path.relative_to(package_root.parent)}:{line} imports {mod}")
    return violations


DYNAMIC_PROBE = textwrap.dedent("""
    import importlib, json, pkgutil, sys
    roots, packages, forbidden_src = sys.argv[1], sys.argv[2], sys.argv[3]
    sys.path[:0] = roots.split("|")
    exec(forbidden_src)  # defines is_forbidden
    errors, imported = [], []
    for pkg_name in packages.split("|"):
        pkg = importlib.import_module(pkg_name)
        names = [pkg_name] + [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg_name + ".")]
        for name in names:
            try:
                importlib.import_module(name)
                imported.append(name)
            except Exception as exc:
                errors.append(f"{name}: {type(exc).__name__}: {exc}")
    ros = sorted(m for m in sys.modules if is_forbidden(m))
    print(json.dumps({"imported": imported, "errors": errors, "ros_modules": ros}))
""")


def dynamic_check(package_roots: list[Path], packages: list[str]) -> dict:
    """Import every module of ``packages`` in a fresh interpreter; report ROS modules left in sys.modules."""
    import inspect

    forbidden_src = "\n".join([
        f"FORBIDDEN_EXACT = {FORBIDDEN_EXACT!r}", f"FORBIDDEN_PREFIXES = {FORBIDDEN_PREFIXES!r}",
        f"FORBIDDEN_SUFFIXES = {FORBIDDEN_SUFFIXES!r}", f"FORBIDDEN_PROJECT = {FORBIDDEN_PROJECT!r}",
        inspect.getsource(is_forbidden)])
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.setdefault("OMP_NUM_THREADS", "1")
    out = subprocess.run([sys.executable, "-c", DYNAMIC_PROBE, "|".join(map(str, package_roots)),
                          "|".join(packages), forbidden_src],
                         capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------------ the rule


@pytest.mark.parametrize("package_root", list(CORE_DIRS), ids=lambda p: p.name)
def test_core_has_no_ros_imports_statically(package_root):
    core_dir = package_root / CORE_DIRS[package_root].replace(".", "/")
    assert core_dir.is_dir(), f"missing {core_dir}"
    assert scan_tree(core_dir, package_root) == []


def test_importing_every_core_module_loads_no_ros():
    result = dynamic_check(list(CORE_DIRS), list(CORE_DIRS.values()))
    assert "pip_kinematics.core" in result["imported"] and "pip_physics.core" in result["imported"]
    assert result["errors"] == [], "core modules must import without ROS (and at all)"
    assert result["ros_modules"] == [], f"importing the cores loaded ROS modules: {result['ros_modules']}"
    assert "rclpy" not in result["ros_modules"]


# ------------------------------------------------------------------------------------- the scanners themselves


def _fake_package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "src"
    for rel, text in files.items():
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(textwrap.dedent(text))
    return root


def test_static_scanner_flags_every_form_of_ros_import(tmp_path):
    root = _fake_package(tmp_path, {
        "fakepkg/__init__.py": "",
        "fakepkg/ros/__init__.py": "",
        "fakepkg/ros/node.py": "",
        "fakepkg/core/__init__.py": "",
        "fakepkg/core/clean.py": "import numpy as np\nfrom scipy.spatial.transform import Rotation\n"
                                 "from . import sibling\nfrom .sibling import thing\nimport rosbags\n",
        "fakepkg/core/sibling.py": "thing = 1\n",
        "fakepkg/core/bad_plain.py": "import rclpy\n",
        "fakepkg/core/bad_from.py": "from rclpy.node import Node\n",
        "fakepkg/core/bad_msgs.py": "from std_msgs.msg import Header\nimport sensor_msgs.msg as sm\n",
        "fakepkg/core/bad_rosidl.py": "import rosidl_runtime_py\n",
        "fakepkg/core/bad_lazy.py": "def f():\n    import rclpy\n    return rclpy\n",
        "fakepkg/core/bad_dynamic.py": "import importlib\nm = importlib.import_module('rclpy')\n",
        "fakepkg/core/sub/__init__.py": "",
        "fakepkg/core/sub/bad_relative.py": "from ...ros import node\n",
    })
    found = scan_tree(root / "fakepkg" / "core", root)
    flagged = {v.split(":")[0].rsplit("/", 1)[-1] for v in found}
    assert flagged == {"bad_plain.py", "bad_from.py", "bad_msgs.py", "bad_rosidl.py", "bad_lazy.py",
                       "bad_dynamic.py", "bad_relative.py"}, found
    assert any("sensor_msgs.msg" in v for v in found) and any("fakepkg.ros" in v for v in found)


def test_is_forbidden_names():
    for bad in ("rclpy", "rclpy.node", "std_msgs.msg", "pip_msgs", "builtin_interfaces.msg", "rosidl_parser",
                "std_srvs.srv", "pip_kinematics.ros.node_common", "rcl_interfaces.msg"):
        assert is_forbidden(bad), bad
    for ok in ("numpy", "scipy.spatial", "torch", "pinocchio", "osqp", "rosbags", "pip_kinematics.core.body.skeleton",
               "roma", "msgpack"):
        assert not is_forbidden(ok), ok


def test_dynamic_check_catches_indirect_rclpy(tmp_path):
    import rclpy  # noqa: F401  (the check must find it installed)

    root = _fake_package(tmp_path, {
        "fakepkg2/__init__.py": "",
        "fakepkg2/helper.py": "import rclpy  # not in core: only reached indirectly\n",
        "fakepkg2/core/__init__.py": "",
        "fakepkg2/core/innocent.py": "from fakepkg2 import helper\n",
    })
    result = dynamic_check([root], ["fakepkg2.core"])
    assert "fakepkg2.core.innocent" in result["imported"]
    assert "rclpy" in result["ros_modules"]
