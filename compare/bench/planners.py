"""Benchmarks of one planning step on replayed closed-loop requests (never timed tests)."""

from __future__ import annotations

import os
import time

import numpy as np

from models import load_scenario
from planners import make_planner

from ..simulate import simulate
from ..testing import bench_scenario, replayed_requests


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


def bench_nlp(counts=(1, 3), horizons=(1, 2, 5, 10, 20), solvers=("ipopt", "sqp"), steps: int = 100,
              **options) -> list[dict]:
    """Print and return NLP solve times (median, p95, max) per solver, N and H, on
    the requests of a greedy closed-loop run of paper-a variants, with the build time
    and the machine's 1-minute load average after each row (timings on a loaded
    machine are not comparable).  ``options`` go to every planner (e.g. ``jit=True``)."""
    print(f"nlp: one solve per step on {steps} replayed requests of paper-a variants (in order, warm-started)"
          + "".join(f", {k}={v}" for k, v in options.items()))
    print("solver     N    H   median (ms)   p95 (ms)   max (ms)   build (s)   fallbacks   load")
    results = []
    for n in counts:
        scenario = bench_scenario(n)
        requests = replayed_requests("greedy", scenario, steps)
        for solver in solvers:
            for horizon in horizons:
                start = time.perf_counter()
                planner = make_planner("nlp", horizon=horizon, solver=solver, **options)
                planner.reset(scenario)
                build = time.perf_counter() - start
                t, statuses = time_sequence(planner, requests)
                t = t * 1e3
                row = {"solver": solver, "N": n, "H": horizon, "median_ms": float(np.median(t)),
                       "p95_ms": float(np.percentile(t, 95)), "max_ms": float(t.max()), "build_s": build,
                       "fallbacks": statuses.count("fallback"), "load": os.getloadavg()[0]}
                results.append(row)
                print(f"{solver:8s} {n:3d} {horizon:4d}   {row['median_ms']:11.2f}   {row['p95_ms']:8.2f}"
                      f"   {row['max_ms']:8.2f}   {build:9.2f}   {row['fallbacks']:9d}   {row['load']:4.2f}")
    return results


def _sequence_plans(planner, requests):
    """``planner.plan`` on each request in order, once: (wall times in s, plans)."""
    times, plans = np.empty(len(requests)), []
    for i, request in enumerate(requests):
        start = time.perf_counter()
        plans.append(planner.plan(request))
        times[i] = time.perf_counter() - start
    return times, plans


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
        intervened += int((run.rotated | run.clamped | run.recovered).any(axis=1).sum())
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

    print(f"convex: one plan per step on {steps} replayed requests of paper-a variants (in order, warm-started)")
    print("times in ms: total median / p95 / max, then the medians of its parts; build and compile once, in s")
    print("model  it   N    H   median     p95     max   linearise   model.   solver   first   build  compile"
          "   fallback  inaccurate  accepted")
    timing, requests_by_n = _convex_timing(counts, models, horizons, iterations, steps)
    comparison = _convex_against_nlp(timing, requests_by_n, horizons, mse_horizon)
    mse = _convex_closed_loop(seeds, mse_steps, mse_horizon, mse_planners)
    return {"timing": timing, "comparison": comparison, "mse": mse}


def _convex_timing(counts, models, horizons, iterations, steps: int) -> tuple:
    """``bench_convex``'s timing table: (its rows, the replayed requests by N)."""
    timing, requests_by_n = [], {}
    for n in counts:
        scenario = bench_scenario(n)
        requests = requests_by_n[n] = replayed_requests("greedy", scenario, steps)
        for model in models:
            for horizon in horizons:
                for its in iterations:
                    planner = make_planner("convex", horizon=horizon, model=model, iterations=its)
                    planner.reset(scenario)
                    t, plans = _sequence_plans(planner, requests)
                    t_ms = t * 1e3
                    part = {k: 1e3 * float(np.median([p.diagnostics.get(k, 0.0) for p in plans]))
                            for k in ("linearise_s", "modelling_s", "solver_s")}
                    statuses = [p.status for p in plans]
                    accepted = np.mean([p.diagnostics.get("accepted", 0) / max(p.iterations, 1) for p in plans])
                    row = {"model": model, "iterations": its, "N": n, "H": horizon,
                           "median_ms": float(np.median(t_ms)), "p95_ms": float(np.percentile(t_ms, 95)),
                           "max_ms": float(t_ms.max()), "first_ms": float(t_ms[0]),
                           "linearise_ms": part["linearise_s"], "modelling_ms": part["modelling_s"],
                           "solver_ms": part["solver_s"], **planner.setup_times,
                           "fallbacks": statuses.count("fallback"), "inaccurate": statuses.count("inaccurate"),
                           "accepted_fraction": float(accepted)}
                    timing.append(row)
                    print(f"{model:5s} {its:3d} {n:3d} {horizon:4d}   {row['median_ms']:6.2f}  {row['p95_ms']:6.2f}"
                          f"  {row['max_ms']:6.2f}   {row['linearise_ms']:9.2f}  {row['modelling_ms']:6.2f}"
                          f"   {row['solver_ms']:6.2f}  {row['first_ms']:6.2f}  {row['build_s']:6.2f}"
                          f"   {row['compile_s']:6.3f}   {row['fallbacks']:8d}  {row['inaccurate']:10d}"
                          f"  {row['accepted_fraction']:8.2f}")
    return timing, requests_by_n


def _convex_against_nlp(timing: list, requests_by_n: dict, horizons, mse_horizon: int) -> list:
    """``bench_convex``'s comparison with the NLP (IPOPT) on the same requests, N = 3."""
    comparison = []
    if 3 in requests_by_n and mse_horizon in horizons:
        print(f"\nsame requests, N = 3, H = {mse_horizon}: convex (one iteration) against nlp (IPOPT)")
        nlp = make_planner("nlp", horizon=mse_horizon)
        nlp.reset(bench_scenario(3))
        t_nlp, statuses = time_sequence(nlp, requests_by_n[3])
        t_nlp = t_nlp * 1e3
        comparison.append({"planner": "nlp ipopt", "median_ms": float(np.median(t_nlp)),
                           "p95_ms": float(np.percentile(t_nlp, 95)), "max_ms": float(t_nlp.max()),
                           "fallbacks": statuses.count("fallback")})
        for row in timing:
            if row["N"] == 3 and row["H"] == mse_horizon and row["iterations"] == 1:
                comparison.append({"planner": f"convex {row['model']} it=1", **{k: row[k] for k in
                                   ("median_ms", "p95_ms", "max_ms", "fallbacks")}})
        print("planner            median (ms)   p95 (ms)   max (ms)   fallbacks   median / nlp's")
        for row in comparison:
            print(f"{row['planner']:18s} {row['median_ms']:11.2f}   {row['p95_ms']:8.2f}   {row['max_ms']:8.2f}"
                  f"   {row['fallbacks']:9d}   {row['median_ms'] / comparison[0]['median_ms']:14.2f}")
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
            print(f"{label}: {cells}\n    plan time median {np.median(pt):.2f} ms, p95 {np.percentile(pt, 95):.2f} ms;"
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
