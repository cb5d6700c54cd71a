"""BLAS on the calling thread only, for the processes the toolkit runs in.

NumPy's and SciPy's OpenBLAS split a large enough product or eigen-decomposition over
threads of their own.  When the cores are already busy (``run --jobs`` on as many
processes as cores, a Dask worker with several threads, any other load) those threads
wait for each other, and a small eigen-decomposition can take many times its
single-threaded time (docs/performance.md has the measurement).  The planners' matrices
are small enough that one thread loses next to nothing on an idle machine, and the
results are the same bits.  (The OpenBLAS inside CasADi is set to one thread by the nlp
planner itself, ``planners.casadi_util.single_threaded_casadi_blas``: that copy is
CasADi's alone, while NumPy's and SciPy's belong to the user's whole process.)
"""

from __future__ import annotations

import os

OWN_SETTINGS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas() -> bool:
    """Limit every BLAS loaded in this process to one thread, for the rest of the
    process, unless the user has set one of ``OWN_SETTINGS`` (theirs is kept).
    Returns whether the limit was set.  Called by the command line and by each task
    of ``run`` (whatever executor it runs on); a library user calls it, or sets
    ``OPENBLAS_NUM_THREADS=1``, as they see fit."""
    if any(name in os.environ for name in OWN_SETTINGS):
        return False
    import scipy.linalg  # noqa: F401  (SciPy's own OpenBLAS, loaded now: the limit reaches loaded libraries only)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    return True
