"""What a speed figure was measured on: CPU model, SIMD features, int8 product, BLAS libraries, torch threads.

:func:`describe` returns a JSON-able dict that ``pip-bench`` writes into its JSON and condenses
(:func:`summary_line`) into its table header. Everything is read from this process as it runs:

* ``/proc/cpuinfo``: the first ``model name`` and the SIMD ``flags`` the kernels choose between
  (:data:`SIMD_FLAGS`);
* the int8 product :mod:`pip_kinematics.core.nets.step_int8` runs now (``avx512f``, ``avx2`` or ``generic``; it may have
  been forced to a lower one);
* every OpenBLAS loaded into the process (numpy and scipy each bring their own ``scipy_openblas``): found in
  ``/proc/self/maps`` and asked through ctypes for its kernel set (``*_get_corename``: the one its
  ``DYNAMIC_ARCH`` dispatch picked for this CPU, or ``OPENBLAS_CORETYPE``'s), its build configuration and its
  thread count, as threadpoolctl does (which is not a dependency);
* torch: version, intra-/inter-op threads, the ATen CPU capability (its own SIMD dispatch) and its BLAS;
* the environment variables that change any of these, and the process's CPU affinity.
"""
from __future__ import annotations

import ctypes
import os
import re
from pathlib import Path
from typing import Any

__all__ = ["SIMD_FLAGS", "ENV_VARS", "cpu_model_and_flags", "openblas_libraries", "describe", "summary_line"]

SIMD_FLAGS = ("avx512f", "avx2", "fma")
ENV_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "PIP_INT8_PATH",
            "ATEN_CPU_CAPABILITY")
# symbol prefixes of OpenBLAS builds: plain, scipy-openblas 32-bit int, scipy-openblas ILP64 (suffix 64_)
_PREFIXES = (("openblas_", ""), ("scipy_openblas_", ""), ("scipy_openblas_", "64_"), ("openblas_", "64_"))


def cpu_model_and_flags(cpuinfo: str | None = None) -> tuple[str, dict[str, bool]]:
    """(model name, {flag: present} for :data:`SIMD_FLAGS`) from ``/proc/cpuinfo`` text (default: this machine's);
    ("unknown", all False) where it cannot be read."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    model = re.search(r"^model name\s*:\s*(.+)$", cpuinfo, re.M)
    flags = re.search(r"^flags\s*:\s*(.+)$", cpuinfo, re.M)
    have = set(flags.group(1).split()) if flags else set()
    return (model.group(1).strip() if model else "unknown"), {f: f in have for f in SIMD_FLAGS}


def _loaded_libraries(pattern: str) -> list[str]:
    """Paths of the shared objects mapped into this process whose file name matches ``pattern``."""
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return []
    paths = {line.split(None, 5)[5] for line in maps if len(line.split(None, 5)) == 6}
    return sorted(p for p in paths if re.search(pattern, os.path.basename(p), re.I))


def _call(lib: ctypes.CDLL, names: list[str], restype) -> Any:
    for name in names:
        fn = getattr(lib, name, None)
        if fn is not None:
            fn.restype = restype
            fn.argtypes = []
            value = fn()
            return value.decode(errors="replace").strip() if isinstance(value, bytes) else value
    return None


def openblas_libraries() -> list[dict[str, Any]]:
    """One record per OpenBLAS loaded now: {"path", "owner" (the package whose ``*.libs`` holds it), "corename",
    "config", "threads"}; fields it does not export are None. Import numpy / scipy.linalg first."""
    out = []
    for path in _loaded_libraries(r"openblas"):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        names = lambda stem: [f"{p}{stem}{s}" for p, s in _PREFIXES]  # noqa: E731
        owner = Path(path).parent.name
        out.append({"path": path, "owner": owner[:-5] if owner.endswith(".libs") else owner,
                    "corename": _call(lib, names("get_corename"), ctypes.c_char_p),
                    "config": _call(lib, names("get_config"), ctypes.c_char_p),
                    "threads": _call(lib, names("get_num_threads"), ctypes.c_int)})
    return out


def _torch_facts() -> dict[str, Any]:
    try:
        import torch
    except ImportError:
        return {"version": None}
    blas = re.search(r"BLAS_INFO=(\w+)", torch.__config__.show())
    return {"version": torch.__version__, "threads": torch.get_num_threads(),
            "interop_threads": torch.get_num_interop_threads(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "blas": blas.group(1) if blas else None}


def _int8_path() -> str | None:
    try:
        from pip_kinematics.core.nets.step_int8 import int8_path
    except ImportError:   # kernels not built: the record says so instead of failing the benchmark
        return None
    return int8_path()


def describe() -> dict[str, Any]:
    """The facts listed in the module docstring, as a JSON-able dict."""
    import numpy  # noqa: F401  - load the BLAS libraries that the benchmarks use, so that they are found
    import scipy.linalg  # noqa: F401

    model, simd = cpu_model_and_flags()
    try:
        affinity = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        affinity = []
    return {"model": model, "simd": simd, "logical_cpus": os.cpu_count(), "affinity": affinity,
            "int8_path": _int8_path(), "blas": openblas_libraries(), "torch": _torch_facts(),
            "env": {v: os.environ.get(v) for v in ENV_VARS}}


def summary_line(info: dict[str, Any]) -> str:
    """One line of :func:`describe`'s record for a table header."""
    simd = " ".join(f for f, on in info["simd"].items() if on) or "none of " + "/".join(SIMD_FLAGS)
    blas = ", ".join(f"{b['owner']} OpenBLAS {b['corename'] or '?'} x{b['threads'] or '?'}" for b in info["blas"])
    t = info["torch"]
    forced = {k: v for k, v in info["env"].items() if v is not None and k in ("OPENBLAS_CORETYPE", "PIP_INT8_PATH",
                                                                          "ATEN_CPU_CAPABILITY")}
    env = ("; set: " + " ".join(f"{k}={v}" for k, v in forced.items())) if forced else ""
    return (f"CPU {info['model']} ({simd}); int8 product {info['int8_path']}; BLAS {blas or 'none found'}; "
            f"torch {t['version']} x{t.get('threads')} ({t.get('cpu_capability')}, {t.get('blas')}){env}")
