"""Benchmarks of one planning step on replayed closed-loop requests (never timed tests):
one engine (``bench``) and the per-planner benchmarks as its ``Preset``s."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from models import load_scenario
from models.safety import interventions
from planners import make_planner

from ..simulate import simulate
from ..testing import bench_scenario, replayed_requests
from .steps import step_summary, time_in_order


def time_plan(planner, requests, repeat: int = 20) -> tuple[np.ndarray, list]:
    """Per-request time of ``planner.plan`` (s), the mean of ``repeat`` calls each, and
    each request's last plan (a planner that keeps no state between steps)."""
    times, plans = np.empty(len(requests)), []
    for i, request in enumerate(requests):
        start = time.perf_counter()
        for _ in range(repeat):
            plan = planner.plan(request)
        times[i] = (time.perf_counter() - start) / repeat
        plans.append(plan)
    return times, plans


@dataclass(frozen=True)
class Preset:
    """One planner benchmark for ``bench``: the planner, the grid of its options (a row
    per entry and platform count), whose closed-loop run gives the requests (``None``:
    the planner's own), how they are met (``in_order``: once each, in order, warm-started;
    else each repeated, for a planner without state) and the columns of its own it adds
    (``extra(planner, plans, times_ms) -> dict``)."""

    planner: str
    grid: tuple = ({},)
    requests_from: str | None = None
    in_order: bool = False
    extra: Callable | None = None


def _times_summary(preset: Preset, planner, requests) -> tuple[dict, list, np.ndarray]:
    """``bench``'s timing of one row: its summary (ms), the plans and every time (ms).  In
    order: every request once (``steps.time_in_order``), the cold first step apart from
    the warm median (``steps.step_summary``); repeated: the median over the requests."""
    if preset.in_order:
        times, plans = time_in_order(planner, requests)
        summary = {k: v for k, v in step_summary(times).items() if k != "steps"}
        return summary, plans, 1e3 * np.asarray(times)
    times, plans = time_plan(planner, requests)
    t = 1e3 * times
    summary = {"median_ms": float(np.median(t)), "mean_ms": float(t.mean()), "p95_ms": float(np.percentile(t, 95))}
    return summary, plans, t


def bench(preset: Preset, counts, steps: int = 100, requests_by_n: dict | None = None) -> list[dict]:
    """Print and return one row per platform count and grid entry of ``preset`` (on
    ``requests_by_n[N]`` where given, else replayed here): the plan times (ms: met in
    order, the cold first step, the warm median after it, the mean and p95 over every
    step; repeated, the median, mean and p95 over the requests; the max), the build time
    (s), fallbacks and inaccurate plans, the machine's 1-minute load average after the
    row (timings on a loaded machine are not comparable), and the preset's own columns."""
    print(f"{preset.planner}: one planning step on {steps} replayed requests of paper-a variants"
          + (" (in order, warm-started)" if preset.in_order else ""))
    rows = []
    for n in counts:
        scenario = bench_scenario(n)
        shared = (requests_by_n or {}).get(n)
        if shared is None and preset.requests_from:  # one closed-loop run for the whole grid
            shared = replayed_requests(preset.requests_from, scenario, steps)
        for options in preset.grid:
            requests = shared if shared is not None else replayed_requests(preset.planner, scenario, steps, **options)
            start = time.perf_counter()
            planner = make_planner(preset.planner, **options)
            planner.reset(scenario)
            build_s = time.perf_counter() - start
            summary, plans, t = _times_summary(preset, planner, requests)
            statuses = [p.status for p in plans]
            row = {"N": n, **options, **summary, "max_ms": float(t.max()), "build_s": build_s,
                   "fallbacks": statuses.count("fallback"), "inaccurate": statuses.count("inaccurate"),
                   **(preset.extra(planner, plans, t) if preset.extra else {}), "load": os.getloadavg()[0]}
            print(_row_text(row, header=not rows), flush=True)
            rows.append(row)
    return rows


def _row_text(row: dict, header: bool) -> str:
    """One row of ``bench``'s printed table (with the column names above the first)."""
    cells = [f"{v:.3f}" if isinstance(v, float) else str(v) for v in row.values()]
    widths = [max(len(k), len(c)) for k, c in zip(row, cells)]
    line = "  ".join(c.rjust(w) for c, w in zip(cells, widths))
    return ("  ".join(k.rjust(w) for k, w in zip(row, widths)) + "\n" + line) if header else line


def bench_planner(name: str, counts=(1, 3, 10), steps: int = 100, **options) -> list[dict]:
    """Any planner on the requests of its own closed-loop run, each request repeated."""
    return bench(Preset(name, (options,)), counts, steps)


def bench_nlp(counts=(1, 3), horizons=(1, 2, 5, 10, 20), solvers=("ipopt", "sqp"), steps: int = 100,
              **options) -> list[dict]:
    """The NLP planner per solver and horizon on the requests of a greedy closed-loop run,
    in order; ``options`` go to every planner (e.g. ``jit=True``)."""
    grid = tuple({"solver": solver, "horizon": horizon, **options} for solver in solvers for horizon in horizons)
    return bench(Preset("nlp", grid, requests_from="greedy", in_order=True), counts, steps)


def _closed_loop_mse(name: str, options: dict, scenario, seeds, at_steps) -> dict:
    """Empirical MSE (mean of sq_err over seeds) at ``at_steps`` of closed-loop runs."""
    K = max(at_steps)
    sq_err, filt, plan_time, statuses, intervened = [], [], [], [], 0
    for seed in seeds:
        run = simulate(scenario, make_planner(name, **options), seed=seed, steps=K)
        sq_err.append(run.sq_err[list(at_steps)])
        filt.append(run.mse_filter[list(at_steps)])
        plan_time.append(run.plan_time_s)
        statuses.extend(run.statuses)
        intervened += int(interventions(run).any(axis=1).sum())
    return {"sq_err": np.array(sq_err), "mse_filter": np.array(filt), "plan_time_s": np.concatenate(plan_time),
            "statuses": {s: statuses.count(s) for s in sorted(set(statuses))}, "intervened_steps": intervened}


def bench_convex(counts=(1, 3), horizons=(1, 5, 10), models=("qp", "sdp"), iterations=(1, 3), steps: int = 100,
                 seeds: int = 50, mse_steps=(50, 100, 200), mse_horizon: int = 10,
                 mse_planners=None) -> dict:
    """Print and return the convex planner's per-step times on the requests of a greedy
    closed-loop run of paper-a variants (in order, warm-started), split into
    linearisation (CasADi and the parameter values), the modelling layer (the parameters
    applied to the compiled problem, results unpacked) and solver time, with the
    one-off build and compile times; the NLP planner (IPOPT) at N = 3, H = 10 on the
    same requests; and the closed-loop MSE on paper-a over ``seeds`` seeds at
    ``mse_steps`` for the convex planner (one iteration) and the NLP at ``mse_horizon``.
    """
    import casadi  # noqa: F401  (imported before any build is timed)
    import cvxpy  # noqa: F401

    print("times in ms: total median / p95 / max, then the medians of its parts; build and compile once, in s")
    timing, requests_by_n = _convex_timing(counts, models, horizons, iterations, steps)
    comparison = _convex_against_nlp(timing, requests_by_n, horizons, mse_horizon)
    mse = _convex_closed_loop(seeds, mse_steps, mse_horizon, mse_planners)
    return {"timing": timing, "comparison": comparison, "mse": mse}


def _convex_parts(planner, plans, times_ms) -> dict:
    """``bench_convex``'s own columns: the medians of a step's parts (ms), the one-off
    build and compile times (s), and the accepted share of its iterations."""
    parts = {f"{k[:-2]}_ms": 1e3 * float(np.median([p.diagnostics.get(k, 0.0) for p in plans]))
             for k in ("linearise_s", "modelling_s", "solver_s")}
    accepted = np.mean([p.diagnostics.get("accepted", 0) / max(p.iterations, 1) for p in plans])
    return {**parts, **planner.setup_times, "accepted_fraction": float(accepted)}


def _convex_timing(counts, models, horizons, iterations, steps: int) -> tuple:
    """``bench_convex``'s timing table: (its rows, the replayed requests by N)."""
    grid = tuple({"model": model, "horizon": horizon, "iterations": its}
                 for model in models for horizon in horizons for its in iterations)
    requests_by_n = {n: replayed_requests("greedy", bench_scenario(n), steps) for n in counts}
    timing = bench(Preset("convex", grid, requests_from="greedy", in_order=True, extra=_convex_parts), counts, steps,
                   requests_by_n)
    for row in timing:
        row["H"] = row.pop("horizon")
    return timing, requests_by_n


COMPARED = ("cold_ms", "median_ms", "mean_ms", "p95_ms", "max_ms", "fallbacks")  # _convex_against_nlp's columns


def _convex_against_nlp(timing: list, requests_by_n: dict, horizons, mse_horizon: int) -> list:
    """``bench_convex``'s comparison with the NLP (IPOPT) on the same requests, N = 3."""
    comparison = []
    if 3 in requests_by_n and mse_horizon in horizons:
        print(f"\nsame requests, N = 3, H = {mse_horizon}: convex (one iteration) against nlp (IPOPT)")
        nlp = make_planner("nlp", horizon=mse_horizon)
        nlp.reset(bench_scenario(3))
        t_nlp, plans = time_in_order(nlp, requests_by_n[3])
        summary = step_summary(t_nlp)
        comparison.append({"planner": "nlp ipopt",
                           **{k: summary[k] for k in ("cold_ms", "median_ms", "mean_ms", "p95_ms")},
                           "max_ms": 1e3 * max(t_nlp), "fallbacks": [p.status for p in plans].count("fallback")})
        for row in timing:
            if row["N"] == 3 and row["H"] == mse_horizon and row["iterations"] == 1:
                comparison.append({"planner": f"convex {row['model']} it=1", **{k: row[k] for k in COMPARED}})
        print("planner            cold (ms)   warm median (ms)   mean (ms)   p95 (ms)   max (ms)   fallbacks"
              "   mean / nlp's")
        for row in comparison:
            print(f"{row['planner']:18s} {row['cold_ms']:9.2f}   {row['median_ms']:16.2f}   {row['mean_ms']:9.2f}"
                  f"   {row['p95_ms']:8.2f}   {row['max_ms']:8.2f}   {row['fallbacks']:9d}"
                  f"   {row['mean_ms'] / comparison[0]['mean_ms']:12.2f}")
    return comparison


def _convex_closed_loop(seeds: int, mse_steps, mse_horizon: int, mse_planners) -> dict:
    """``bench_convex``'s closed-loop MSE on paper-a over ``seeds`` seeds, and the paired differences."""
    mse = {}
    if seeds:
        scenario = load_scenario("paper-a")
        at = tuple(mse_steps)
        planners = mse_planners or [("convex", {"horizon": mse_horizon, "iterations": 1}),
                                    ("nlp", {"horizon": mse_horizon})]
        print(f"\nclosed loop on paper-a, seeds 0..{seeds - 1}: empirical MSE (m^2, mean of sq_err over seeds "
              f"+- its standard error) at steps {', '.join(map(str, at))}; the filter's mean trace beside it")
        for name, options in planners:
            label = name + "".join(f" {k}={v}" for k, v in options.items())
            result = mse[label] = _closed_loop_mse(name, options, scenario, range(seeds), at)
            e = result["sq_err"]
            cells = "   ".join(f"k={k}: {m:9.2f} +- {s:7.2f} (filter {f:8.2f})" for k, m, s, f in zip(
                at, e.mean(axis=0), e.std(axis=0, ddof=1) / np.sqrt(len(e)), result["mse_filter"].mean(axis=0)))
            pt = result["plan_time_s"] * 1e3
            print(f"{label}: {cells}\n    plan time median {np.median(pt):.2f} ms, mean {pt.mean():.2f} ms,"
                  f" p95 {np.percentile(pt, 95):.2f} ms;"
                  f" statuses {result['statuses']}; steps with a safety-layer intervention {result['intervened_steps']}")
        labels = list(mse)
        if len(labels) >= 2:
            base = mse[labels[-1]]["sq_err"]
            for label in labels[:-1]:
                diff = mse[label]["sq_err"] - base  # paired: the same truth and noise for a seed
                cells = "   ".join(f"k={k}: {m:+9.2f} +- {s:7.2f}" for k, m, s in zip(
                    at, diff.mean(axis=0), diff.std(axis=0, ddof=1) / np.sqrt(len(diff))))
                print(f"{label} minus {labels[-1]} (paired over seeds): {cells}")
    return mse
