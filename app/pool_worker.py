"""What a local process-pool worker (:class:`app.executor.ProcessExecutor`) loads before its first task.

The pool's workers are forked from a fork server (``multiprocessing``'s ``forkserver``: a fresh, single
-threaded process, never the parent, which may hold torch's, OpenMP's and numba's threads). The server
imports this module once, and every worker forked from it inherits the result instead of paying for it
itself: the task modules (numpy, scipy, numba, the filter and evaluation code, the modules a run imports
on first use included; not torch, which only a training imports) and one thread per worker for torch /
OpenMP / BLAS / numba (the pool provides the parallelism; set before any of them is imported here).
Where there is no fork server (not POSIX), spawned workers import it themselves.
"""

from __future__ import annotations

import os
import sys

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")


def one_thread() -> None:
    """One thread for torch / OpenMP / BLAS / numba in this process (effective for what is imported later;
    torch's own count also when it is already imported)."""
    for k in THREAD_VARIABLES:
        os.environ[k] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


one_thread()
from filters import tracker  # noqa: E402, F401  (what app.evaluate.run_variant imports on first use)

from . import scoring, tasks  # noqa: E402, F401
