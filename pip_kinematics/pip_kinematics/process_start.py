"""What every executable of the suite does first, before numpy loads (its console-script entry point calls
:func:`run_main`; nothing is done as a side effect of an import).

- **One BLAS / OpenMP thread per process** (:func:`single_thread_blas`): the suite runs several processes on few
  cores, and OpenBLAS's default of one spinning thread per core made each process's small matrix products wait for
  the others' threads: measured on 2 cores, the physics step took 7.5-8.3 ms per frame in the node against
  0.94 ms with one thread. A variable the user has set is kept. The child processes a tool starts inherit it.
- **Ctrl-C while starting**: a SIGINT that lands while the tool's modules are still being imported (numpy, scipy,
  rclpy, torch: the first seconds) ends the process with one line and exit status 130, not a traceback; the
  tool's own handling takes over once its ``main`` runs. The signal is also RECORDED (:func:`stop_requested`):
  the KeyboardInterrupt it raises can be swallowed (one raised in an import's lock callback is only printed as
  ignored), and a node process that lost it would otherwise start and run until SIGKILL. The nodes' spin loop
  (``pip_kinematics.ros.node_common.spin_nodes``) stops on the same record.

This module imports nothing but the standard library.
"""
from __future__ import annotations

import importlib
import os
import signal
import sys

THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_thread_blas(environ=os.environ) -> None:
    """Set every :data:`THREAD_VARIABLES` to 1 unless already set."""
    for var in THREAD_VARIABLES:
        environ.setdefault(var, "1")


_stop_signals: list[int] = []   # the stop signals received (record_stop_signal), in order


def record_stop_signal(signum: int) -> bool:
    """Record that ``signum`` arrived; True if it is the first stop signal recorded."""
    _stop_signals.append(signum)
    return len(_stop_signals) == 1


def stop_requested() -> bool:
    """Whether a stop signal was recorded since the last :func:`clear_stop_signals`."""
    return bool(_stop_signals)


def clear_stop_signals() -> None:
    _stop_signals.clear()


def _interrupt(signum, _frame) -> None:
    """Python's SIGINT behaviour (a KeyboardInterrupt each time), plus the record."""
    record_stop_signal(signum)
    raise KeyboardInterrupt


def run_main(module: str, function: str = "main") -> int:
    """:func:`single_thread_blas`, import ``module`` and return ``module.function()``; 130 if interrupted while
    importing: also when the import swallowed the KeyboardInterrupt (:func:`stop_requested`), or turned it into
    another error (a KeyboardInterrupt inside a C extension's initialisation surfaces as ``ImportError:
    initialization failed``, seen with scipy under load); an import error without a stop signal propagates."""
    single_thread_blas()
    clear_stop_signals()
    signal.signal(signal.SIGINT, _interrupt)
    try:
        main = getattr(importlib.import_module(module), function)
        interrupted = stop_requested()
    except KeyboardInterrupt:
        interrupted = True
    except Exception:
        if not stop_requested():
            raise
        interrupted = True
    if interrupted:
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: interrupted while starting", file=sys.stderr)
        return 130
    return main()
