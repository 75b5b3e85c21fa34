"""The compiled kernels of pip_kinematics (``_kernels.c``: forward kinematics, matrix -> quaternion, the int8
network step), imported in one place so that a missing build is reported once, with its remedy. The import also
reads ``PIP_INT8_PATH`` (the int8 product, see :mod:`.step_int8`): a bad value is a ValueError, not a missing
build."""
from __future__ import annotations

try:
    from pip_kinematics.core import _kernels
except ImportError as exc:  # pragma: no cover - a build problem, reported with its remedy
    raise ImportError("pip_kinematics.core._kernels is not built: run `make setup` (or `pip install -e "
                      "pip_kinematics` with a C compiler and the Python headers)") from exc

__all__ = ["_kernels"]
