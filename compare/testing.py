"""The planner contract, every check in one place for plugin authors::

    from compare.testing import check_lockstep, check_planner, check_run, check_threads

    def test_my_planner_keeps_the_contract():
        check_planner(lambda: MyPlanner(horizon=3))     # sampled requests
        check_lockstep(lambda: MyPlanner(horizon=3))    # instances asked in turn
        check_threads(lambda: MyPlanner(horizon=3))     # instances on several threads

``check_planner`` and its pieces need no simulator and live in ``planners.testing``
(re-exported here); the checks below run the closed loop (``compare.simulate``), so
they live on this side of the import arrow (``compare`` imports ``planners``, never
the reverse).  Any failure raises ``AssertionError`` with what went wrong.

``replayed_requests(name, scenario, steps)`` gives the requests of one closed-loop
run (``RequestRecorder`` keeps them), for a test or a benchmark to replay;
``bench_scenario(N)`` is paper-a with N platforms on an arc.
"""

from __future__ import annotations

import sys
import threading
from typing import Callable

import numpy as np

from models import load_scenario
from models.safety import step_positions
from planners import Planner, make_planner
from planners.testing import (DEFAULT_SCENARIOS, check_plan, check_planner, check_step, fresh_planner,
                              sample_requests)

from .simulate import simulate, simulate_batch

__all__ = ["DEFAULT_SCENARIOS", "RequestRecorder", "bench_scenario", "check_lockstep", "check_plan", "check_planner",
           "check_run", "check_step", "check_threads", "replayed_requests", "sample_requests"]

COMPARED = ("positions", "estimate", "objective")  # what two runs of one seed must share to the bit


# ---------------------------------------------------------------- recorded requests


class RequestRecorder:
    """Wraps a planner in a closed-loop run and keeps every request it is handed."""

    def __init__(self, planner):
        self.planner, self.requests, self.name = planner, [], planner.name

    def reset(self, scenario, seed=0):
        self.planner.reset(scenario, seed=seed)

    def plan(self, request):
        self.requests.append(request)
        return self.planner.plan(request)


def bench_scenario(n_platforms: int, base: str = "paper-a"):
    """``base`` with ``n_platforms`` platforms spread on an arc 4 km from the target."""
    scenario = load_scenario(base)
    if n_platforms == scenario.n_platforms:
        return scenario
    angles = np.linspace(0.6 * np.pi, 1.4 * np.pi, n_platforms)
    target = scenario.target_state0[[0, 2]]
    positions = target + 4000.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return scenario.replace(name=f"{base}-N{n_platforms}", platform_positions0=positions,
                            platform_headings0=None)


def replayed_requests(planner_name: str, scenario, steps: int = 100, **options):
    """The requests of one closed-loop run (seed 0) of ``planner_name``: what the tests
    and the benchmarks replay."""
    recorder = RequestRecorder(make_planner(planner_name, **options))
    simulate(scenario, recorder, seed=0, steps=steps)
    return recorder.requests



# ---------------------------------------------------------------- the checks


def check_run(run, scenario) -> None:
    """The contract along a closed-loop run: speed, turn rate, and every clearance
    breach (to ``x_{k|k-1}``) reported in ``run.violated``."""
    for k in range(run.steps):
        label = f"{run.planner_name} on {scenario.name}, seed {run.seed}, step {k}: "
        check_step(run.positions[k], run.headings[k], run.headings[k + 1], scenario, label)
        expected = step_positions(run.positions[k], run.headings[k + 1], scenario.speed_mps, scenario.dt_s)
        assert np.allclose(run.positions[k + 1], expected, rtol=0, atol=1e-6), f"{label}positions do not follow the headings"
    clearance = run.clearance_est_m()[1:]
    breach = clearance < scenario.d_min_m * (1.0 - 1e-6)
    assert not np.any(breach & ~run.violated), (
        f"{run.planner_name} on {scenario.name}: an unreported clearance breach at steps "
        f"{np.flatnonzero((breach & ~run.violated).any(axis=1)).tolist()}")


def _assert_same_runs(runs, alone, seeds, scenario, how: str) -> None:
    for run, single, seed in zip(runs, alone, seeds):
        assert not isinstance(run, BaseException) and hasattr(run, "positions"), f"seed {seed}: {run!r}"
        for name in COMPARED:
            assert np.array_equal(getattr(run, name), getattr(single, name), equal_nan=True), (
                f"{run.planner_name} on {scenario.name}, seed {seed}: {name} differs between the run {how} "
                "and the run alone (do instances share state?)")


def check_lockstep(factory: str | Callable[[], Planner], scenario="paper-c", seeds=(3, 4, 3),
                   steps: int = 30) -> None:
    """Runs of fresh instances in lockstep (as suites run the seeds of a cell,
    ``simulate_batch``) equal the runs each instance makes alone, to the bit (the
    same seed twice included)."""
    scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
    batch = simulate_batch(scenario, [fresh_planner(factory) for _ in seeds], seeds, steps=steps)
    alone = [simulate(scenario, fresh_planner(factory), seed=seed, steps=steps) for seed in seeds]
    _assert_same_runs(batch, alone, seeds, scenario, "in lockstep with other instances")


def check_threads(factory: str | Callable[[], Planner], scenario="paper-c", seeds=(3, 4, 3),
                  steps: int = 30) -> None:
    """Fresh instances planning at once, one thread each (as on a threaded Dask worker),
    make the runs each makes alone, to the bit.

    The threads start together and the interpreter switches between them far more often
    than by default while they run (restored after), so state shared between instances
    (a class-level cache, a solver's workspace) is met mid-use.
    """
    scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
    alone = [simulate(scenario, fresh_planner(factory), seed=seed, steps=steps) for seed in seeds]
    runs: list = [None] * len(seeds)
    barrier = threading.Barrier(len(seeds))

    def run(i: int, seed: int) -> None:
        try:
            planner = fresh_planner(factory)
            barrier.wait()
            runs[i] = simulate(scenario, planner, seed=seed, steps=steps)
        except BaseException as exc:  # noqa: BLE001  (reported by the assertion below)
            runs[i] = exc
            barrier.abort()

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        threads = [threading.Thread(target=run, args=(i, seed)) for i, seed in enumerate(seeds)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        sys.setswitchinterval(interval)
    _assert_same_runs(runs, alone, seeds, scenario, "on a thread beside other instances")
