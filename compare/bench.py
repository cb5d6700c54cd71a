"""Benchmarks of one planning step on replayed closed-loop requests (never timed tests)."""

from __future__ import annotations

import time

import numpy as np

from models import load_scenario
from planners import make_planner

from .simulate import simulate


class _Recorder:
    """Wraps a planner and keeps every request it is handed."""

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
    """The requests of one closed-loop run (seed 0)."""
    recorder = _Recorder(make_planner(planner_name, **options))
    simulate(scenario, recorder, seed=0, steps=steps)
    return recorder.requests


def time_plan(planner, requests, repeat: int = 20) -> np.ndarray:
    """Per-request time of ``planner.plan`` (s): the mean of ``repeat`` calls each."""
    times = np.empty(len(requests))
    for i, request in enumerate(requests):
        start = time.perf_counter()
        for _ in range(repeat):
            planner.plan(request)
        times[i] = (time.perf_counter() - start) / repeat
    return times


def bench_planner(name: str, counts=(1, 3, 10), steps: int = 100, **options) -> list[dict]:
    """Print and return median/p95/max plan-step times for each platform count."""
    print(f"{name}: one planning step on {steps} replayed requests of paper-a variants")
    print("   N   median (us)   p95 (us)   max (us)")
    results = []
    for n in counts:
        scenario = bench_scenario(n)
        requests = replayed_requests(name, scenario, steps, **options)
        planner = make_planner(name, **options)
        planner.reset(scenario)
        t = time_plan(planner, requests) * 1e6
        row = {"N": n, "median_us": float(np.median(t)), "p95_us": float(np.percentile(t, 95)),
               "max_us": float(t.max())}
        results.append(row)
        print(f"{n:4d}   {row['median_us']:11.1f}   {row['p95_us']:8.1f}   {row['max_us']:8.1f}")
    return results


def time_sequence(planner, requests):
    """Time (s) and status of ``planner.plan`` on each request in order, once: the
    way a receding-horizon planner meets them, warm-started from its previous plan."""
    times, statuses = np.empty(len(requests)), []
    for i, request in enumerate(requests):
        start = time.perf_counter()
        statuses.append(planner.plan(request).status)
        times[i] = time.perf_counter() - start
    return times, statuses


def bench_nlp(counts=(1, 3), horizons=(1, 2, 5, 10, 20), solvers=("ipopt", "sqp"), steps: int = 100) -> list[dict]:
    """Print and return NLP solve times (median, p95, max) per solver, N and H, on
    the requests of a greedy closed-loop run of paper-a variants, with the build time."""
    print(f"nlp: one solve per step on {steps} replayed requests of paper-a variants (in order, warm-started)")
    print("solver     N    H   median (ms)   p95 (ms)   max (ms)   build (s)   fallbacks")
    results = []
    for n in counts:
        scenario = bench_scenario(n)
        requests = replayed_requests("greedy", scenario, steps)
        for solver in solvers:
            for horizon in horizons:
                start = time.perf_counter()
                planner = make_planner("nlp", horizon=horizon, solver=solver)
                planner.reset(scenario)
                build = time.perf_counter() - start
                t, statuses = time_sequence(planner, requests)
                t = t * 1e3
                row = {"solver": solver, "N": n, "H": horizon, "median_ms": float(np.median(t)),
                       "p95_ms": float(np.percentile(t, 95)), "max_ms": float(t.max()), "build_s": build,
                       "fallbacks": statuses.count("fallback")}
                results.append(row)
                print(f"{solver:8s} {n:3d} {horizon:4d}   {row['median_ms']:11.2f}   {row['p95_ms']:8.2f}"
                      f"   {row['max_ms']:8.2f}   {build:9.2f}   {row['fallbacks']:9d}")
    return results
