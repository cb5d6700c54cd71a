"""A cost model of a suite's tasks, and the wall time a schedule of them would take.

A run's cost is its steps times the cost of a step: the planner's plan time (a
short timed probe: the first steps of a closed-loop run, the first of which also
builds whatever the planner caches) plus the closed loop's own share (a probe
of the loop with the `straight` baseline, whose plans cost next to nothing,
with the cell's estimator: a particle filter's loop costs hundreds of times
the EKF's).
A task (one lockstep batch) costs its runs plus the planner's build time once.
Only built-in planners are probed (the probe runs in the driver, which a plugin
that kills its process must not take down); a plugin's cells cost the loop alone.
Where a store already holds finished runs of a cell, their recorded plan times
replace the probe.  ``project`` lays the tasks on W workers in their order,
each to the first free worker (as the executors hand them out), and returns the
time the last one ends; a run's wall time is that plus its fixed start
(``probe_startup``).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.estimators import DEFAULT_ESTIMATOR
from planners import make_planner

PROBE_STEPS = 24  # closed-loop steps timed per (scenario, planner, options)
LOOP_PROBE_STEPS = 20
LOOP_PROBE_BUDGET_S = 1.0  # the timed loop probe's runs are cut to fit this, by a small probe's cost
SMALL_PROBE = 2  # runs and steps of the small probe


@dataclass(frozen=True)
class CellCost:
    plan_step_s: float  # the planner's mean time a step
    build_s: float  # what its first call costs beyond a step (a problem built once a task)
    loop_step_s: float  # the closed loop's own time a run-step
    measured: bool  # plan_step_s from finished runs of the store, not the probe

    def run_s(self, steps: int) -> float:
        return steps * (self.plan_step_s + self.loop_step_s)


def probe_planner(scenario, name: str, options: tuple, steps: int) -> tuple[float, float]:
    """(mean plan time a step, build time) of planner ``name`` with ``options`` over the
    first ``PROBE_STEPS`` steps of a closed-loop run on ``scenario`` (so that a planner
    warm-started from its last plan is timed as it runs); the first step's excess over the
    mean is the build.  Means, not medians: a run's time is the sum of its steps'."""
    from ..simulate import simulate

    run = simulate(scenario, make_planner(name, **dict(options)), seed=0, steps=min(steps, PROBE_STEPS))
    times = run.plan_time_s
    step = float(np.mean(times[1:])) if len(times) > 1 else float(times[0])
    return step, max(float(times[0]) - step, 0.0)


def probe_loop(scenario, runs: int, steps: int, estimator: str = DEFAULT_ESTIMATOR,
               estimator_options: tuple = ()) -> float:
    """The closed loop's own time a run-step on ``scenario`` with ``estimator`` (and its
    sorted ``estimator_options`` pairs) in a lockstep batch of up to ``runs`` runs (the
    `straight` baseline), its CSV text included.  Two batches of ``SMALL_PROBE`` runs and
    steps first (a warm-up, then a measure of the step's cost); then one timed batch of as
    many runs as fit ``LOOP_PROBE_BUDGET_S`` by that measure, at least ``SMALL_PROBE``: an
    estimator that costs milliseconds a run-step is probed in a small batch, the
    batched EKF in a full one."""
    k = min(steps, LOOP_PROBE_STEPS)
    small = min(SMALL_PROBE, k)
    for _ in range(2):
        per_run_step = _loop_seconds(scenario, small, small, estimator, estimator_options) / (small * small)
    fit = int(LOOP_PROBE_BUDGET_S / max(per_run_step * k, 1e-9))
    runs = max(min(runs, fit), small)
    return _loop_seconds(scenario, runs, k, estimator, estimator_options) / (runs * k)


def _loop_seconds(scenario, runs: int, steps: int, estimator: str, estimator_options: tuple) -> float:
    """Seconds of one lockstep batch of ``runs`` `straight` runs of ``steps`` steps with
    ``estimator``, their CSV text included."""
    from ..results import runs_csv_text
    from ..simulate import simulate_batch

    start = time.perf_counter()
    results = simulate_batch(scenario, [make_planner("straight") for _ in range(runs)], list(range(runs)),
                             steps=steps, estimator=estimator, estimator_options=dict(estimator_options))
    for run in results:
        runs_csv_text([run])
    return time.perf_counter() - start


def probe_startup() -> float:
    """The fixed start of a run: a fresh Python process importing what the driver and a
    worker of ``aoa-compare run`` import (the command line, the executors, the
    planners, pandas and SciPy), timed whole."""
    import subprocess
    import sys

    code = ("import compare.cli, compare.run.runner, compare.run.executors, planners.nlp, planners.convex, pandas, "
            "scipy.special")
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.perf_counter() - start


def recorded_plan_steps(runs) -> dict:
    """Mean plan time a step of each (scenario, planner, horizon, estimator) cell in
    ``runs`` (rows of runs.csv)."""
    if runs is None or runs.empty:
        return {}
    g = runs.dropna(subset=["plan_time_s"]).groupby(["scenario", "planner", "horizon", "estimator"], dropna=False)
    import pandas as pd

    return {(s, p, None if pd.isna(h) else int(h), e): float(v)
            for (s, p, h, e), v in g["plan_time_s"].mean().items()}


def cell_costs(suite, specs, recorded: dict | None = None, batch_runs: int = 50) -> dict:
    """A ``CellCost`` for every cell of ``specs``, keyed by (scenario, planner, horizon,
    estimator) labels; probes where ``recorded`` (``recorded_plan_steps``) has no entry.
    The loop is probed once per (scenario, estimator) in batches of up to ``batch_runs``
    runs (a task's lockstep size)."""
    recorded = recorded or {}
    loops, probes, out = {}, {}, {}
    for spec in specs:
        cell = spec.cell
        if cell in out:
            continue
        scenario = suite.scenario(spec.scenario_label)
        loop = (spec.scenario_label, spec.estimator_name, spec.estimator_options)
        if loop not in loops:
            loops[loop] = probe_loop(scenario, batch_runs, spec.steps, spec.estimator_name, spec.estimator_options)
        key = (spec.scenario_label, spec.planner_name, spec.options)
        if key not in probes:
            probes[key] = _probe_if_builtin(scenario, spec)
        step, build = probes[key]
        measured = cell in recorded
        out[cell] = CellCost(recorded[cell] if measured else step, build, loops[loop], measured)
    return out


def _probe_if_builtin(scenario, spec) -> tuple[float, float]:
    """``probe_planner`` for a built-in planner; a plugin is not run in the driver (it
    might kill its process) and costs the loop alone."""
    from planners.registry import planner_source

    if planner_source(spec.planner_name) != "builtin":
        return 0.0, 0.0
    return probe_planner(scenario, spec.planner_name, spec.options, spec.steps)


RECORDED_RUNS_PER_CELL = 5  # finished runs of a cell read to time it on a resume


def recorded_from_store(store, done_specs, todo_specs) -> dict:
    """``recorded_plan_steps`` of the cells of ``todo_specs`` that have finished runs
    (``done_specs``) in ``store``: a few of each cell's run files, read and timed."""
    import io

    from ..results import HEADER
    from ..store.files import read_run_csv

    wanted = {s.cell for s in todo_specs}
    taken: dict = {}
    bodies = []
    for spec in done_specs:
        cell = spec.cell
        if cell in wanted and taken.get(cell, 0) < RECORDED_RUNS_PER_CELL:
            taken[cell] = taken.get(cell, 0) + 1
            bodies.append(store.run_text(spec.key)[len(HEADER):])
    return recorded_plan_steps(read_run_csv(io.StringIO(HEADER + "".join(bodies)))) if bodies else {}


class TaskCosts:
    """The cost model of a suite's runs (``cell_costs``): ``task(batch)`` is a batch's
    seconds (for ``compare.run.executors.batches``), ``run(spec)`` one run's without the build."""

    def __init__(self, suite, specs, batch_runs: int, recorded: dict | None = None):
        self.cells = cell_costs(suite, specs, recorded, batch_runs)

    def task(self, batch) -> float:
        return task_cost_s(batch, self.cells)

    def run(self, spec) -> float:
        return self.cells[spec.cell].run_s(spec.steps)


def task_cost_s(batch, costs: dict) -> float:
    """The cost of one task (a lockstep batch of one cell): its runs and one build."""
    first = batch[0]
    c = costs[first.cell]
    return c.build_s + len(batch) * c.run_s(first.steps)


def project(task_costs: list, workers: int) -> float:
    """The time the last of ``task_costs`` ends when each, in order, goes to the first free
    of ``workers`` workers."""
    free = [0.0] * max(1, workers)
    for cost in task_costs:
        heapq.heappush(free, heapq.heappop(free) + cost)
    return max(free)


def dry_run(suite, workers: int, batch: int, out=None) -> list[str]:
    """What ``run`` would do (``aoa-compare run --dry-run``), from this cost model, without
    running: two lines with the runs, tasks, estimated CPU time and the projected wall
    time on ``workers``; a store at ``out`` times the cells it has runs of."""
    from . import executors

    specs = suite.runs()
    capped = ""
    if workers > len(specs):  # no cut makes more tasks than runs: more workers would idle
        capped = f" (--workers {workers:,} capped at {len(specs):,}, the most tasks this suite can be cut into)"
        workers = len(specs)
    recorded = {}
    if out is not None and (Path(out) / "suite.json").is_file():  # a store: time from its runs
        from ..store.folder import Store
        from ..store.files import read_manifest, store_digest

        manifest = read_manifest(out)  # one line if it is damaged or of another format
        store = Store(out, store_digest(manifest["suite"], manifest["versions"]))
        done = [s for s in specs if store.run_problem(s) is None]  # damaged ones left out
        recorded = recorded_from_store(store, done, specs)
    scenarios = {e.label: e.scenario for e in suite.scenarios}
    start = time.perf_counter()
    model = TaskCosts(suite, specs, min(batch, len(suite.seeds)), recorded)
    probe_s = time.perf_counter() - start
    cut = model.task if workers > 1 else None  # as run cuts them
    batches = executors.batches(specs, batch, workers, scenarios, cut, suite.baseline)
    tasks = [model.task(b) for b in batches]
    total = sum(tasks)
    cells = model.cells
    measured = sum(c.measured for c in cells.values())
    source = f"{measured} timed from the runs in {out}, " if measured else ""
    lines = [f"{suite.name}: {len(specs)} runs in {len(tasks)} tasks; estimated CPU {total:.1f} s "
             f"({len(cells)} cells: {source}{len(cells) - measured} probed, in {probe_s:.1f} s)"]
    startup = probe_startup() + (probe_s if workers > 1 else 0.0)  # run probes too, to cut the tasks
    lines.append(f"projected wall on {workers} workers: {startup + project(tasks, workers):.1f} s "
                 f"({startup:.1f} s start-up and probes; longest task {max(tasks):.1f} s; "
                 f"CPU / workers {total / workers:.1f} s){capped}")
    return lines
