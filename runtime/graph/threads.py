"""One BLAS thread for a process that runs scans.

The blocks' linear algebra is small: a DMC gain of m × p applied to a vector, a 2 × 2 matrix
exponential when a plant is built, FFTs of a few hundred samples in the predictive check. A
multi-threaded BLAS gains nothing on sizes like these, and its worker threads, spinning after each
call for the next one, take a core from the scan. On this project's 2-core machine with other work
running, that cost AWO-DMC's 1500-sample sim_a run 90 ms against 38 ms with one thread, and each
2 × 2 expm 4–8 ms against 0.02 ms (``python -m bench --only closed_loop`` with and without
``OPENBLAS_NUM_THREADS=1``). A scan engine wants its time deterministic as well as short.

:func:`single_threaded_blas` is entered by the entry points (the ``softdcs`` command, the bench, a
map's worker task) — never by a block or on import: how a process uses its cores is the process's
decision.
"""

from __future__ import annotations

import os
from contextlib import AbstractContextManager
from typing import Any

from threadpoolctl import threadpool_limits

# Read by each BLAS / OpenMP runtime when it is loaded: covers this process's libraries not yet
# imported and every child process (the engine's gateway, a map's worker pool).
ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas() -> AbstractContextManager[Any]:
    """Limit the BLAS libraries loaded now to one thread while inside; set the environment for
    those loaded later and for child processes.

    An ``OPENBLAS_NUM_THREADS`` the operator set is kept, and is then the limit here too.
    """
    for name in ENV_VARS:
        os.environ.setdefault(name, "1")
    wanted = os.environ["OPENBLAS_NUM_THREADS"]
    threads = int(wanted) if wanted.isdigit() and int(wanted) > 0 else 1
    limits: AbstractContextManager[Any] = threadpool_limits(limits=threads, user_api="blas")
    return limits
