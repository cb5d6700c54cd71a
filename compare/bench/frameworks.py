"""``aoa-compare bench frameworks``: every backend of every receding-horizon planner on the
same replayed closed-loop requests, side by side in one process (a benchmark, never a
timed test).

Per (N, H, backend): the one-off build, the per-step median and p95, where a step's
time goes (our own code, CasADi's evaluations, the modelling layer, the solver proper),
iterations, the objective's gap to the best converged objective of any backend on the
same request, and the largest constraint violation of the plans.
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path

import numpy as np

from models import InputError
from models.bearings import wrap_angle
from models.ops import NUMPY
from planners import FALLBACK, make_planner

from ..testing import bench_scenario, replayed_requests

CONVERGED_ITERATIONS = 50  # SCP iterations at most for "converged" (it stops when the model's decrease vanishes)
COLUMNS = ("backend", "N", "H", "build_s", "median_ms", "p95_ms", "ours", "casadi", "modelling", "solver",
           "iterations", "gap_median", "gap_p95", "max_violation", "fallbacks", "steps", "load")


def backends(jit: bool = False) -> list[tuple[str, str, dict, bool]]:
    """``(label, planner, options, converged)`` of every backend benchmarked: IPOPT (and
    with JIT), the real-time iteration, and the convex models at one iteration and
    converged with each backend and each installed conic solver that fits the model."""
    import cvxpy as cp

    out = [("nlp ipopt", "nlp", {}, True)]
    if jit:
        out.append(("nlp ipopt jit", "nlp", {"jit": True}, True))
    out.append(("nlp sqp (rti)", "nlp", {"solver": "sqp"}, False))
    # conic solvers CVXPY can hand the subproblems (second-order cones; PSD cones for sdp)
    conic = [s for s in ("CLARABEL", "SCS", "ECOS", "MOSEK") if s in cp.installed_solvers()]
    for model in ("qp", "sdp"):
        # SCS (first-order) needs so many iterations on the sdp model's PSD cones that a
        # converged step takes far longer than any other backend's (docs/performance.md): qp model only
        solvers = [s for s in conic if model == "qp" or s in ("CLARABEL", "MOSEK")]
        for iterations, converged in ((1, False), (CONVERGED_ITERATIONS, True)):
            its = "1 it" if iterations == 1 else "converged"
            out.append((f"convex {model} {its} clarabel", "convex", {"model": model, "iterations": iterations}, converged))
            for solver in solvers:
                out.append((f"convex {model} {its} cvxpy+{solver.lower()}", "convex",
                            {"model": model, "iterations": iterations, "backend": "cvxpy", "solver": solver}, converged))
    return out


def exact_cost(request, positions) -> float:
    """The horizon cost of planned positions (H, N, 2), m^2: the shared cost model's
    predicted MSE summed over the steps plus eq. 26 (what every horizon planner minimises)."""
    steps = [(p[:, 0], p[:, 1]) for p in positions]
    cost = request.cost
    return float(sum(cost.horizon_stages(NUMPY, request.posterior.P, request.posterior.x, steps))
                 + sum(cost.threat_term(NUMPY, px, py) for px, py in steps))


def violation(request, positions) -> float:
    """The largest violation of the planned positions (H, N, 2): a turn beyond the limit
    (relative to it) or a clearance to ``F^j x_{k|k}`` short of d_min (relative to it)."""
    s = request.scenario
    legs = np.diff(np.concatenate([request.positions_m[None], positions]), axis=0)
    headings = np.arctan2(legs[..., 1], legs[..., 0])
    turns = np.abs(wrap_angle(np.diff(np.vstack([request.headings_rad, headings]), axis=0)))
    x, centres = request.posterior.x, []
    for _ in range(len(positions)):
        x = request.cost.F @ x
        centres.append(x[[0, 2]])
    clearance = np.linalg.norm(positions - np.array(centres)[:, None, :], axis=-1)
    return float(max(0.0, (turns.max() - s.max_turn_rad) / s.max_turn_rad, (1.0 - clearance / s.d_min_m).max()))


def _parts(plan, total: float) -> tuple[float, float, float]:
    """Seconds of one step in CasADi, in the modelling layer, in the solver proper."""
    d = plan.diagnostics
    if "solve_s" in d:  # nlp: CasADi evaluates the functions inside the solve call
        return d["casadi_s"], 0.0, d["solve_s"] - d["casadi_s"]
    return d.get("linearise_s", 0.0), d.get("modelling_s", 0.0), d.get("solver_s", 0.0)


def run_backend(name: str, options: dict, scenario, requests, budget_s: float = float("inf")) -> dict:
    """One backend on ``requests`` in order (warm-started as in closed loop), stopping
    after the step that takes it past ``budget_s`` of planning (the row says how many)."""
    start = time.perf_counter()
    planner = make_planner(name, horizon=options.pop("horizon"), **options)
    planner.reset(scenario)
    build = time.perf_counter() - start
    times, parts, plans = [], [], []
    for request in requests:
        tic = time.perf_counter()
        plan = planner.plan(request)
        times.append(time.perf_counter() - tic)
        parts.append(_parts(plan, times[-1]))
        plans.append(plan)
        if sum(times) > budget_s:
            break
    return {"build_s": build, "times": np.array(times), "parts": np.array(parts), "plans": plans}


def _row(label, n, horizon, result, requests, best) -> dict:
    times, parts, plans = result["times"], result["parts"], result["plans"]
    total = times.sum()
    casadi, modelling, solver = parts.sum(axis=0) / total
    planned = [(i, p) for i, p in enumerate(plans) if p.status != FALLBACK and p.planned_positions_m is not None]
    gaps = [exact_cost(requests[i], p.planned_positions_m) / best[i] - 1.0 for i, p in planned if np.isfinite(best[i])]
    return {"backend": label, "N": n, "H": horizon, "build_s": result["build_s"],
            "median_ms": 1e3 * float(np.median(times)), "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "ours": 1.0 - casadi - modelling - solver, "casadi": casadi, "modelling": modelling, "solver": solver,
            "iterations": float(np.mean([p.iterations for p in plans])),
            "gap_median": float(np.median(gaps)) if gaps else float("nan"),
            "gap_p95": float(np.percentile(gaps, 95)) if gaps else float("nan"),
            "max_violation": max((violation(requests[i], p.planned_positions_m) for i, p in planned), default=0.0),
            "fallbacks": sum(p.status == FALLBACK for p in plans), "steps": len(plans), "load": os.getloadavg()[0]}


def bench_frameworks(counts=(1, 3), horizons=(1, 5, 10, 20), steps: int = 30, jit: bool = False,
                     out: str | Path | None = None, only=None, budget_s: float = 10.0) -> list[dict]:
    """Benchmark every backend (``backends``; ``only``: labels containing one of these
    words) on paper-a variants with ``counts`` platforms, the requests of a greedy
    closed-loop run of ``steps`` steps (fewer for a backend past ``budget_s`` of planning
    on one configuration); print a Markdown table, write it and a CSV to ``out``
    (``frameworks.md``, ``frameworks.csv``); returns the rows."""
    if steps < 1 or min(horizons) < 1 or min(counts) < 1:
        raise InputError("bench frameworks: --steps, --horizons and --platforms must be at least 1")
    chosen = [b for b in backends(jit) if not only or any(word in b[0] for word in only)]
    if not chosen:
        raise InputError(f"bench frameworks: no backend matches {', '.join(only)}")
    rows = []
    for n in counts:
        scenario = bench_scenario(n)
        requests = replayed_requests("greedy", scenario, steps)
        for horizon in horizons:
            results = {label: run_backend(name, {**options, "horizon": horizon}, scenario, requests, budget_s)
                       for label, name, options, _ in chosen}
            best = _best_costs(results, chosen, requests)
            for label, *_ in chosen:
                rows.append(_row(label, n, horizon, results[label], requests, best))
                print(_markdown([rows[-1]], header=len(rows) == 1), flush=True)
    if out is not None:
        write_tables(rows, Path(out))
    return rows


def _best_costs(results, chosen, requests) -> np.ndarray:
    """Per request, the lowest exact cost of a converged backend's plan."""
    best = np.full(len(requests), np.inf)
    for label, _, _, converged in chosen:
        for i, plan in enumerate(results[label]["plans"]):
            if converged and plan.status != FALLBACK and plan.planned_positions_m is not None:
                best[i] = min(best[i], exact_cost(requests[i], plan.planned_positions_m))
    return best


def _markdown(rows, header: bool = True) -> str:
    lines = []
    if header:
        lines += ["| backend | N | H | build (s) | median (ms) | p95 (ms) | ours | CasADi | modelling | solver "
                  "| iterations | gap median | gap p95 | max violation | fallbacks |",
                  "|" + " --- |" * 15]
    for r in rows:
        lines.append(f"| {r['backend']} | {r['N']} | {r['H']} | {r['build_s']:.2f} | {r['median_ms']:.2f} | "
                     f"{r['p95_ms']:.2f} | {r['ours']:.0%} | {r['casadi']:.0%} | {r['modelling']:.0%} | "
                     f"{r['solver']:.0%} | {r['iterations']:.1f} | {r['gap_median']:+.1e} | {r['gap_p95']:+.1e} | "
                     f"{r['max_violation']:.1e} | {r['fallbacks']} |")
    return "\n".join(lines)


FILES = ("frameworks.md", "frameworks.csv")  # what write_tables writes into its folder


def write_tables(rows, folder: Path) -> None:
    """``folder/frameworks.md`` (the Markdown table) and ``folder/frameworks.csv``, each
    written atomically (a failure is a ``results.WriteError`` of one line)."""
    from ..results import write_output

    folder.mkdir(parents=True, exist_ok=True)
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: r[k] for k in COLUMNS} for r in rows)
    write_output(folder / "frameworks.md", _markdown(rows) + "\n")
    write_output(folder / "frameworks.csv", text.getvalue())
