"""What every executable of the suite does first, before numpy loads (its console-script entry point calls
:func:`run_main`; nothing is done as a side effect of an import).

- **One BLAS / OpenMP thread per process** (:func:`single_thread_blas`): the suite runs several processes on few
  cores, and OpenBLAS's default of one spinning thread per core made each process's small matrix products wait for
  the others' threads: measured on 2 cores, the physics step took 7.5-8.3 ms per frame in the node against
  0.94 ms with one thread. A variable the user has set is kept. The child processes a tool starts inherit it.
- **Ctrl-C while starting**: a SIGINT that lands while the tool's modules are still being imported (numpy, scipy,
  rclpy, torch: the first seconds) ends the process with one line and exit status 130, not a traceback; the
  tool's own handling takes over once its ``main`` runs.

This module imports nothing but the standard library.
"""
from __future__ import annotations

import importlib
import os
import sys

THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_thread_blas(environ=os.environ) -> None:
    """Set every :data:`THREAD_VARIABLES` to 1 unless already set."""
    for var in THREAD_VARIABLES:
        environ.setdefault(var, "1")


def run_main(module: str, function: str = "main") -> int:
    """:func:`single_thread_blas`, import ``module`` and return ``module.function()``; 130 if interrupted while
    importing."""
    single_thread_blas()
    try:
        main = getattr(importlib.import_module(module), function)
    except KeyboardInterrupt:
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: interrupted while starting", file=sys.stderr)
        return 130
    return main()
