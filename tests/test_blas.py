"""The command line and every task of a run keep BLAS on one thread (compare.run.blas),
unless the user set the thread count; checked in fresh processes, since the limit is
the process's."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from compare.run.blas import OWN_SETTINGS

PROBE = ("import json, sys, threadpoolctl\n"
         "from compare.cli import main\n"
         "main(['scenarios'])\n"
         "import scipy.linalg\n"  # loaded after the limit was set, as a planner's first eigh loads it
         "print(json.dumps([i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas']))\n")


def _blas_threads(**env) -> list[int]:
    clean = {k: v for k, v in os.environ.items() if k not in OWN_SETTINGS}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env}, capture_output=True, text=True,
                         check=True, timeout=60)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_command_line_keeps_blas_on_one_thread():
    threads = _blas_threads()
    assert threads and all(n == 1 for n in threads), threads


def test_a_users_own_thread_count_is_kept():
    assert _blas_threads(OPENBLAS_NUM_THREADS="2") == [2] * len(_blas_threads())
