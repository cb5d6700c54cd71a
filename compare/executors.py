"""Running a suite's runs: serially, on local processes, or on a Dask cluster.

A run is ``execute(task)``: a pure function of its task, returning the run's
tidy CSV text or the error its planner raised.  Executors only decide where it
is computed; the driver writes each result to the store as it arrives, and
runs.csv is assembled afterwards in the suite's order, so the results are the
same to the bit whichever executor ran them and in whatever order they
finished (``plan_time_s`` aside: it is wall time).
"""

from __future__ import annotations

import os
import signal
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

from models import InputError, Scenario

from .results import csv_text, run_rows
from .simulate import simulate


@dataclass(frozen=True)
class Task:
    """What a worker needs for one run: the spec and the scenario itself (as data,
    so a remote worker needs no files)."""

    spec: object  # compare.suite.RunSpec
    scenario: Scenario


@dataclass(frozen=True)
class Outcome:
    key: str
    text: str | None  # the run's CSV, or None if it failed
    error: dict | None = None


def execute(task: Task) -> Outcome:
    """One closed-loop run.  Anything the planner (or the loop) raises is returned as
    a failure, with its traceback, so that the rest of the suite goes on."""
    from planners import make_planner

    spec = task.spec
    try:
        planner = make_planner(spec.planner_name, **dict(spec.options))
        run = simulate(task.scenario, planner, seed=spec.seed, steps=spec.steps,
                       noise_scale=spec.noise_scale)
        run.planner_name = spec.planner_label
        run.scenario_name = spec.scenario_label
        return Outcome(spec.key, csv_text(run_rows(run, spec.horizon)))
    except Exception as exc:  # noqa: BLE001 - recorded, never swallowed
        return Outcome(spec.key, None, {
            "key": spec.key, "error": f"{type(exc).__name__}: {exc}".splitlines()[0],
            "traceback": traceback.format_exc(),
        })


def run_serial(tasks) -> Iterator[Outcome]:
    for task in tasks:
        yield execute(task)


def _ignore_interrupts() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle


def run_processes(tasks, jobs: int) -> Iterator[Outcome]:
    """On ``jobs`` local worker processes; outcomes in the order they finish.

    At most ``2 * jobs`` runs are in flight, so the pool never holds the whole
    suite; on an interrupt the queued ones are cancelled and the running ones
    (one per worker) are waited for, their results dropped.
    """
    tasks = iter(tasks)
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_interrupts)
    pending = set()
    try:
        for task in tasks:
            pending.add(pool.submit(execute, task))
            if len(pending) >= 2 * jobs:
                break
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield future.result()
                nxt = next(tasks, None)
                if nxt is not None:
                    pending.add(pool.submit(execute, nxt))
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextmanager
def dask_client(scheduler: str, jobs: int | None):
    """A Dask client: ``scheduler`` is an address (tcp://host:port) or ``local`` for a
    ``distributed.LocalCluster`` on the loopback interface with ``jobs`` single-threaded
    worker processes.  The workers need this package (and the suite's planners)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'aoa-pathopt[dask]'") from None
    if scheduler == "local":
        with LocalCluster(n_workers=jobs or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as cluster, Client(cluster) as client:
            yield client
        return
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, ValueError, TimeoutError) as exc:
        raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    try:
        yield client
    finally:
        client.close()


def run_dask(tasks, client) -> Iterator[Outcome]:
    """On a Dask cluster; outcomes in the order they finish.  A run that kills its
    worker every time (Dask gives up: ``KilledWorker``) is recorded as failed."""
    from distributed import as_completed

    tasks = {f"aoa-{t.spec.key}": t for t in tasks}
    futures = [client.submit(execute, task, key=key, pure=False) for key, task in tasks.items()]
    try:
        for future in as_completed(futures):
            try:
                yield future.result()
            except Exception as exc:  # noqa: BLE001 - the worker died on this run
                key = tasks[future.key].spec.key
                yield Outcome(key, None, {"key": key, "error": f"{type(exc).__name__}: {exc}".splitlines()[0],
                                          "traceback": ""})
    finally:
        client.cancel(futures)
