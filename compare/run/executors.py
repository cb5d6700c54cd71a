"""Running a suite's runs: serially, or on local processes (a Dask cluster: ``compare.run.cluster``).

The unit of work is a ``Task``: a batch of runs of one cell (scenario,
planner, horizon) that differ only in their seeds, simulated in lockstep
(``simulate_batch``; each run is bit-identical to the run alone).
``execute(task)`` is a pure function of its task, returning each run's tidy
CSV text or the error its planner raised.  Executors only decide where it is
computed; the driver writes each result to the store as it arrives, and
runs.csv is written in the suite's order (``compare.run.assembly``), so the results are the
same to the bit whichever executor ran them, however the runs were batched,
and in whatever order they finished (``plan_time_s`` aside: it is wall time).

Tasks never run in the driver itself: serially they run in one ``Worker``
process, with ``--jobs`` in a process pool, so a planner that kills its
process fails its own run (``run_isolated``) and the suite goes on; every
worker exits when its driver dies (``_exit_with_parent``).
"""

from __future__ import annotations

import math
import os
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from itertools import groupby
from typing import Iterator

from models import Scenario

from ..results import runs_csv_text
from ..store.files import rows_problem
from .blas import single_threaded_blas
from ..simulate import BATCH, RunFailure, lockstep_limit, simulate_batch


@dataclass(frozen=True)
class Task:
    """What a worker needs for a batch of runs: their specs (one cell, several seeds)
    and the scenario itself (as data, so a remote worker needs no files)."""

    specs: tuple  # of compare.suite.RunSpec
    scenario: Scenario


@dataclass(frozen=True)
class Outcome:
    key: str
    text: str | None  # the run's CSV, or None if it failed
    error: dict | None = None


def _batch_key(spec):
    return (spec.scenario_label, spec.planner_label, spec.planner_name, spec.options, spec.horizon,
            spec.estimator_label, spec.estimator_name, spec.estimator_options, spec.steps, spec.noise_scale)


def batches(specs, batch: int = BATCH, workers: int = 1, scenarios: dict | None = None,
            task_cost=None, first: str | None = None) -> list[tuple]:
    """The specs cut into batches of one cell each, at most ``batch`` runs long.

    A batch is also cut to what ``lockstep_limit`` allows in memory (with ``scenarios``).
    A cell is cut further when the suite has too few cells to keep ``workers``
    workers busy to the end (fewer than two batches a worker): a longer batch
    costs less a run.  With ``task_cost`` (seconds of a batch, ``compare.run.taskcost``),
    a cell is also cut until no piece costs more than the suite's total over the
    workers, so that one long cell cannot hold a cluster up.  The batches come
    largest first (by ``task_cost``, else runs x steps x platforms), the cells of
    planner ``first`` (the baseline, whose runs every metric waits for) ahead of
    the rest; the results do not depend on the cut or the order.
    """
    cells = [tuple(group) for _, group in groupby(specs, key=_batch_key)]
    pieces = max(1, -(-2 * workers // max(1, len(cells))))  # per cell
    limit = sum(task_cost(c) for c in cells) / max(1, workers) if task_cost else None
    out = []
    for cell in cells:
        n = pieces if limit is None else max(pieces, math.ceil(task_cost(cell) / limit - 1e-9))
        size = max(1, min(batch, -(-len(cell) // n)))
        if scenarios:
            size = min(size, lockstep_limit(scenarios[cell[0].scenario_label].n_platforms, cell[0].steps))
        out.extend(cell[i:i + size] for i in range(0, len(cell), size))
    if task_cost:
        out.sort(key=lambda b: (b[0].planner_label != first, -task_cost(b)))
    elif scenarios:
        def work(b):
            return len(b) * b[0].steps * scenarios[b[0].scenario_label].n_platforms
        out.sort(key=work, reverse=True)
    return out


def failure_outcome(key, error: str, tb: str) -> Outcome:
    return Outcome(key, None, {"key": key, "error": error.splitlines()[0] if error else "", "traceback": tb})


def execute(task: Task) -> list[Outcome]:
    """The batch's closed-loop runs.  Anything a planner (or the loop) raises is
    returned as a failure of its run (or of the batch's runs), with its
    traceback, so that the rest of the suite goes on."""
    import traceback

    from planners import make_planner

    single_threaded_blas()  # in whatever process runs the task: a pool's, a Dask worker's
    first = task.specs[0]
    try:
        planners = [make_planner(s.planner_name, **dict(s.options)) for s in task.specs]
        results = simulate_batch(task.scenario, planners, [s.seed for s in task.specs], steps=first.steps,
                                 noise_scale=first.noise_scale, estimator=first.estimator_name,
                                 estimator_options=dict(first.estimator_options))
    except Exception as exc:  # noqa: BLE001 - recorded, never swallowed
        tb = traceback.format_exc()
        return [failure_outcome(s.key, f"{type(exc).__name__}: {exc}", tb) for s in task.specs]
    outcomes = []
    for spec, result in zip(task.specs, results):
        if isinstance(result, RunFailure):
            outcomes.append(failure_outcome(spec.key, f"{type(result.error).__name__}: {result.error}", result.traceback))
            continue
        result.planner_name, result.scenario_name = spec.planner_label, spec.scenario_label
        text = runs_csv_text([result], spec.horizon, spec.estimator_label)
        problem = rows_problem(text, spec)  # the check a resume makes: a run it would refuse has failed
        outcomes.append(Outcome(spec.key, text) if problem is None else
                        failure_outcome(spec.key, f"UnusableRun: {problem}", ""))
    return outcomes


WATCH_PARENT_S = 0.2  # how often a worker checks that its driver is alive (where prctl is missing)


def available_cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def local_workers(jobs: int, runs: int) -> int:
    """Worker processes for ``--jobs jobs`` and ``runs`` runs to do: never more than the
    runs, nor than the CPUs (more would only share them, and each costs a start)."""
    return max(1, min(jobs, runs, available_cpus()))


def _context():
    """The multiprocessing context of the workers: fork where there is one (cheap, and
    the driver is every worker's parent), else spawn (the driver is the parent too)."""
    import multiprocessing

    return multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")


def _exit_with_parent(parent: int) -> None:
    """End this process as soon as its parent, the driver of pid ``parent``, is gone,
    however it ended (SIGKILL included): at once on Linux (``PR_SET_PDEATHSIG``), and
    otherwise within ``WATCH_PARENT_S`` by a thread that watches the parent's pid."""
    import threading
    import time

    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # it died before the lines above
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(WATCH_PARENT_S)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="aoa-watch-parent").start()


def _worker_init(driver: int) -> None:
    """A worker process of the driver of pid ``driver``: Ctrl-C is the driver's to handle,
    and it never outlives the driver."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent(driver)


def _serve(conn, drivers_end, driver: int) -> None:
    """A worker's loop: run each task the driver sends, send back its outcomes.  Its copy
    of the driver's end of the pipe is closed first, so that the driver closing its own
    end ends the loop."""
    drivers_end.close()
    _worker_init(driver)
    while True:
        try:
            task = conn.recv()
        except EOFError:  # the driver is done with this worker
            return
        conn.send(execute(task))


def _died(exitcode) -> str:
    """How a run's process ended without returning its result, in words."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"ProcessDied: the run's process was killed by {name}"
    return f"ProcessDied: the run's process exited (status {exitcode}) without returning its result"


class Worker:
    """One child process that runs tasks one at a time, sent over a pipe.  It keeps its
    imports and caches from one task to the next, as the driver itself would; if it
    dies, ``run`` says so and the next task starts a new one."""

    def __init__(self):
        self.proc = self.conn = None

    def run(self, task) -> tuple[list | None, int | None]:
        """``execute(task)`` in the worker: (its outcomes, or None if the process died
        first; the exit code it died with)."""
        if self.proc is None:
            ctx = _context()
            self.conn, child = ctx.Pipe()
            self.proc = ctx.Process(target=_serve, args=(child, self.conn, os.getpid()), daemon=True)
            self.proc.start()
            child.close()
        try:
            self.conn.send(task)
            return self.conn.recv(), None
        except (EOFError, OSError):  # it died: EOF on the pipe, or a broken pipe
            self.conn.close()
            self.proc.join()
            exitcode, self.proc = self.proc.exitcode, None
            return None, exitcode
        except BaseException:  # an interrupt: the worker goes too, at once
            self.close(kill=True)
            raise

    def __enter__(self) -> "Worker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, kill: bool = False) -> None:
        """End the worker: let it finish (its pipe closed), or kill it."""
        if self.proc is not None:
            if kill:
                self.proc.kill()
            self.conn.close()
            self.proc.join()
            self.proc = None


def run_isolated(task, worker: Worker) -> list[Outcome]:
    """``execute(task)`` in ``worker``, so that a planner that kills its process (a
    segfault, ``os._exit``) fails its own run and not the suite: if the worker dies,
    each run of the batch is run again alone, and the one whose process dies alone is
    recorded as failed with how it died."""
    outcomes, exitcode = worker.run(task)
    if outcomes is not None:
        return outcomes
    if len(task.specs) == 1:
        return [failure_outcome(task.specs[0].key, _died(exitcode), "")]
    out = []
    for spec in task.specs:
        alone, exitcode = worker.run(Task((spec,), task.scenario))
        out.extend(alone if alone is not None else [failure_outcome(spec.key, _died(exitcode), "")])
    return out


def run_serial(tasks) -> Iterator[Outcome]:
    """One batch at a time, in one worker process (``run_isolated``)."""
    with Worker() as worker:
        for task in tasks:
            yield from run_isolated(task, worker)


def _pool(jobs: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=jobs, mp_context=_context(), initializer=_worker_init,
                               initargs=(os.getpid(),))


def run_processes(tasks, jobs: int) -> Iterator[Outcome]:
    """On ``jobs`` local worker processes; outcomes in the order their batches finish.

    At most ``2 * jobs`` batches are in flight, so the pool never holds the
    whole suite; on an interrupt (Ctrl-C) or when the caller stops early, the queued
    ones are cancelled and the workers are killed at once, as a SIGTERM to the driver
    ends them (``_exit_with_parent``): what a worker had not sent back is lost, what it
    had is the caller's (written to the store as it came).  A worker that
    dies (its planner killed the process) breaks the pool: the batches in flight
    then run again through ``run_isolated`` in a worker of their own (so only the
    guilty run fails) and a new pool takes the rest.  Workers exit when the driver
    dies.
    """
    from concurrent.futures.process import BrokenProcessPool

    import multiprocessing

    tasks = iter(tasks)
    earlier = set(multiprocessing.active_children())  # not this call's to end
    pool = _pool(jobs)
    inflight = {}
    finished_all = False
    try:
        while True:
            while len(inflight) < 2 * jobs and (task := next(tasks, None)) is not None:
                inflight[pool.submit(execute, task)] = task
            if not inflight:
                break
            finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
            broken = []
            for future in finished:
                task = inflight.pop(future)
                try:
                    outcomes = future.result()
                except BrokenProcessPool:
                    broken.append(task)
                    continue
                yield from outcomes
            if broken:  # every batch still in flight is lost with the pool
                for future in wait(inflight).done:
                    task = inflight.pop(future)
                    if future.exception() is None:
                        yield from future.result()
                    else:
                        broken.append(task)
                pool.shutdown(wait=True)
                with Worker() as worker:
                    for task in broken:
                        yield from run_isolated(task, worker)
                pool = _pool(jobs)
        finished_all = True
    finally:
        if not finished_all:  # interrupted: never wait for a batch in flight (a plan can take minutes)
            for process in set(multiprocessing.active_children()) - earlier:
                process.kill()
        # all done: the workers exit while the driver writes the tables (they are joined at exit)
        pool.shutdown(wait=not finished_all, cancel_futures=True)
