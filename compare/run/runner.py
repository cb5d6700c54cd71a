"""``aoa-compare run``: a suite's runs into a store, resumably, then its tables."""

from __future__ import annotations

import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass

from tqdm import tqdm

from . import cluster, executors, taskcost
from .assembly import ResultsWriter
from ..store.folder import Store
from ..store.manifest import package_versions
from ..suite.model import Suite


@dataclass
class RunCounts:
    total: int
    skipped: int  # finished (or failed) before this call
    written: int
    failed: int  # failed in this call
    failed_total: int
    seconds: float


def run_suite(suite: Suite, out, jobs: int = 1, scheduler: str | None = None,
              retry_failed: bool = False, progress: bool | None = None,
              batch: int = executors.BATCH) -> RunCounts:
    """Run what ``out`` does not hold yet, write each run as it finishes, then
    runs.csv, failures.csv and metrics.csv.  ``progress=None`` shows the bar on a
    terminal.  Runs of a cell are simulated ``batch`` seeds at a time in lockstep
    (the results do not depend on it)."""
    store = Store(out)
    start = time.perf_counter()
    with ExitStack() as stack:  # connect to a cluster before anything is written
        client = stack.enter_context(cluster.dask_client(scheduler, jobs)) if scheduler else None
        return _run(suite, store, start, jobs, client, retry_failed, progress, batch)


def _executor(tasks, client, workers: int):
    """The outcomes of ``tasks``: on the Dask ``client``, else on ``workers`` local
    processes, else serially in one worker process."""
    if client is not None:
        return cluster.run_dask(tasks, client)
    if workers > 1:
        return executors.run_processes(tasks, workers)
    return executors.run_serial(tasks)


def _run(suite, store, start, jobs, client, retry_failed, progress, batch) -> RunCounts:
    try:
        store.open(suite.resolved(), package_versions())
        specs = suite.runs()
        done, failed = store.settled(specs, say=lambda line: print(line, file=sys.stderr))
        skip = done | (set() if retry_failed else failed)
        todo = [s for s in specs if s.key not in skip]
        if client is None:
            workers = executors.local_workers(jobs, len(todo))
        else:
            workers = max(1, len(client.scheduler_info().get("workers", {})))
        scenarios = {e.label: e.scenario for e in suite.scenarios}
        shown = sys.stderr.isatty() if progress is None else progress
        model = None
        if todo and (workers > 1 or shown):  # tasks sized by cost, and an ETA the cost model makes
            recorded = taskcost.recorded_from_store(store, [s for s in specs if s.key in done], todo)
            model = taskcost.TaskCosts(suite, todo, min(batch, len(suite.seeds)), recorded)
        cut = model.task if model and workers > 1 else None
        batches = executors.batches(todo, batch, workers, scenarios, cut, suite.baseline)
        tasks = (executors.Task(b, suite.scenario(b[0].scenario_label)) for b in batches)
        outcomes = _executor(tasks, client, min(workers, len(batches)))
        writer = ResultsWriter(suite, specs, store)
        for spec in specs:
            if spec.key in skip:
                writer.add(spec.key, finished=spec.key in done)
        written = new_failures = 0
        # the bar counts estimated seconds of work where there is a cost model (its ETA then holds
        # when H goes from 1 to 20), else runs
        work = {s.key: model.run(s) if model else 1.0 for s in todo}
        bar = tqdm(total=sum(work.values()), unit="s" if model else "run", desc=suite.name,
                   disable=not shown, file=sys.stderr, smoothing=0.1,
                   bar_format="{l_bar}{bar}| {postfix} [{elapsed}<{remaining}]")
        finished_runs = len(specs) - len(todo)
        bar.set_postfix_str(f"{finished_runs}/{len(specs)} runs", refresh=False)
        try:
            for outcome in outcomes:
                if outcome.text is not None:
                    store.put(outcome.key, outcome.text)
                    written += 1
                else:
                    store.put_failure(outcome.key, outcome.error)
                    new_failures += 1
                    bar.write(f"aoa-compare: run {outcome.key} failed: {outcome.error['error']}", file=sys.stderr)
                finished_runs += 1
                bar.set_postfix_str(f"{finished_runs}/{len(specs)} runs", refresh=False)
                bar.update(work[outcome.key])
                writer.add(outcome.key, finished=outcome.text is not None, text=outcome.text)
        finally:
            bar.close()
            if hasattr(outcomes, "close"):
                outcomes.close()
        failed_total = writer.finish()
        return RunCounts(len(specs), len(specs) - len(todo), written, new_failures, failed_total,
                         time.perf_counter() - start)
    finally:
        store.close()
