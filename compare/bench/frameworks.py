"""``aoa-compare bench frameworks``: every backend of every receding-horizon planner on the
same replayed closed-loop requests, side by side in one process (a benchmark, never a
timed test).

Per (N, H, backend): the one-off build; what the closed loop pays a step (the first,
cold step apart, the median of the warm steps after it, the mean and the 95th percentile
over every step: ``steps``' warm-up rule); where a step's time goes (our own code,
CasADi's evaluations, the modelling layer, the solver proper), iterations, the
objective's gap to the best converged objective of any backend on the same request, and
the largest constraint violation of the plans.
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
from .growth import growth_exponents, growth_markdown, work_curve_png
from .steps import MIN_WARM_STEPS, step_summary, time_in_order

CONVERGED_ITERATIONS = 50  # SCP iterations at most for "converged" (it stops when the model's decrease vanishes)
COLUMNS = ("backend", "N", "H", "build_s", "cold_ms", "median_ms", "mean_ms", "p95_ms", "ours", "casadi",
           "modelling", "solver", "iterations", "gap_median", "gap_p95", "max_violation", "fallbacks", "steps", "load",
           "replay")
REPLAYS = ("greedy", "nlp")  # whose closed loop's requests are replayed (bench_frameworks)


def backends(jit: bool = False, fatrop: bool = False) -> list[tuple[str, str, dict, bool]]:
    """``(label, planner, options, converged)`` of every backend benchmarked: IPOPT (and
    with JIT), IPOPT on the stage-structured problem (and FATROP, with ``fatrop``: its
    restoration phase can loop without end on single-platform requests, an upstream bug,
    so a default run leaves it out), the real-time iteration, and the convex models at one
    iteration and converged with each backend and each installed conic solver that fits
    the model (the qp model's subproblem in its default form, and lifted with Clarabel)."""
    import cvxpy as cp

    # the nlp planner's default ("auto": single shooting below AUTO_MULTIPLE_FROM_HORIZON, multiple
    # from there) beside both transcriptions it chooses between
    out = [("nlp ipopt", "nlp", {"transcription": "single"}, True),
           ("nlp ipopt default (auto)", "nlp", {}, True)]
    if jit:
        out.append(("nlp ipopt jit", "nlp", {"transcription": "single", "jit": True}, True))
    out += [b for b in structured_backends() if fatrop or b[2].get("solver") != "fatrop"]
    out.append(("nlp sqp (rti)", "nlp", {"transcription": "single", "solver": "sqp"}, False))
    out.append(("nlp sqp (rti) multiple hpipm", "nlp", {"transcription": "multiple", "solver": "sqp",
                                                        "qp_solver": "hpipm"}, False))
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
            if model == "qp":  # the subproblem's lifted form at every horizon (the default chooses it by "auto")
                out.append((f"convex {model} {its} clarabel lifted", "convex",
                            {"model": model, "iterations": iterations, "subproblem": "lifted"}, converged))
    return out


def structured_backends() -> list[tuple[str, str, dict, bool]]:
    """The nlp planner's solvers of the stage-structured (multiple-shooting) problem run to
    convergence: IPOPT (MUMPS on the banded KKT system) and FATROP (Riccati on the stages)."""
    return [("nlp ipopt multiple", "nlp", {"transcription": "multiple"}, True),
            ("nlp fatrop multiple", "nlp", {"transcription": "multiple", "solver": "fatrop"}, True)]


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
    """One backend on ``requests`` in order (warm-started as in closed loop): its cold
    first step, then warm steps until they pass ``budget_s`` of planning
    (``steps.time_in_order``; the row says how many steps ran)."""
    start = time.perf_counter()
    planner = make_planner(name, horizon=options.pop("horizon"), **options)
    planner.reset(scenario)
    build = time.perf_counter() - start
    times, plans = time_in_order(planner, requests, budget_s)
    parts = [_parts(plan, t) for plan, t in zip(plans, times)]
    return {"build_s": build, "times": np.array(times), "parts": np.array(parts), "plans": plans}


def _row(label, n, horizon, result, requests, best, replay: str = "greedy") -> dict:
    """One row of the table; ``times_ms`` (every step's time, in order) stays out of the
    files and gives the growth of the means over the steps two rows share."""
    times, parts, plans = result["times"], result["parts"], result["plans"]
    total = times.sum()
    casadi, modelling, solver = parts.sum(axis=0) / total
    planned = [(i, p) for i, p in enumerate(plans) if p.status != FALLBACK and p.planned_positions_m is not None]
    gaps = [exact_cost(requests[i], p.planned_positions_m) / best[i] - 1.0 for i, p in planned if np.isfinite(best[i])]
    return {"backend": label, "N": n, "H": horizon, "build_s": result["build_s"], **step_summary(times),
            "times_ms": tuple(1e3 * times), "ours": 1.0 - casadi - modelling - solver, "casadi": casadi,
            "modelling": modelling, "solver": solver,
            "iterations": float(np.mean([p.iterations for p in plans])),
            "gap_median": float(np.median(gaps)) if gaps else float("nan"),
            "gap_p95": float(np.percentile(gaps, 95)) if gaps else float("nan"),
            "max_violation": max((violation(requests[i], p.planned_positions_m) for i, p in planned), default=0.0),
            "fallbacks": sum(p.status == FALLBACK for p in plans), "load": os.getloadavg()[0], "replay": replay}


def bench_frameworks(counts=(1, 3, 10), horizons=(1, 5, 10, 20, 40), steps: int = 30, jit: bool = False,
                     out: str | Path | None = None, only=None, budget_s: float = 2.0,
                     replay: str = "greedy", fatrop: bool = False) -> list[dict]:
    """Benchmark every backend (``backends``; ``only``: labels containing one of these
    words) on paper-a variants with ``counts`` platforms, the requests of a closed-loop
    run of ``steps`` steps, met in order (the cold first step, then warm steps until they
    pass ``budget_s`` of planning: ``steps.time_in_order``): with ``replay="greedy"`` the
    greedy planner's (one run per N, every backend and horizon on the same requests), with
    ``"nlp"`` the default nlp planner's at each horizon (an added view: every warm start
    then starts where the nlp plan flew the platforms, as in an nlp closed loop); print a
    Markdown table, write it and a CSV to ``out`` (``frameworks.md``, ``frameworks.csv``),
    the growth exponents (``growth.growth_exponents``) under the table and the
    cost-versus-work figure beside it (``frameworks.png``, ``growth.work_curve_png``);
    returns the rows (each with ``times_ms``, every step's time, besides the columns)."""
    if not (len(horizons) and len(counts)):
        raise InputError("bench frameworks: --horizons and --platforms must each name at least one value")
    if steps < 1 or min(horizons) < 1 or min(counts) < 1:
        raise InputError("bench frameworks: --steps, --horizons and --platforms must be at least 1")
    chosen = [b for b in backends(jit, fatrop) if not only or any(word in b[0] for word in only)]
    if not chosen:
        raise InputError(f"bench frameworks: no backend matches {', '.join(only)}")
    if replay not in REPLAYS:
        raise InputError(f"bench frameworks: --replay must be one of {', '.join(REPLAYS)}, got {replay!r}")
    rows = []
    for n in counts:
        scenario = bench_scenario(n)
        requests = replayed_requests("greedy", scenario, steps) if replay == "greedy" else None
        for horizon in horizons:
            if replay == "nlp":
                requests = replayed_requests("nlp", scenario, steps, horizon=horizon)
            results = {label: run_backend(name, {**options, "horizon": horizon}, scenario, requests, budget_s)
                       for label, name, options, _ in chosen}
            best = _best_costs(results, chosen, requests)
            for label, *_ in chosen:
                rows.append(_row(label, n, horizon, results[label], requests, best, replay))
                print(_markdown([rows[-1]], header=len(rows) == 1), flush=True)
    growth = growth_exponents(rows)
    print(growth_markdown(growth), flush=True)
    if out is not None:
        write_tables(rows, growth, Path(out))
    return rows


def _best_costs(results, chosen, requests) -> np.ndarray:
    """Per request, the lowest exact cost of a converged backend's plan."""
    best = np.full(len(requests), np.inf)
    for label, _, _, converged in chosen:
        for i, plan in enumerate(results[label]["plans"]):
            if converged and plan.status != FALLBACK and plan.planned_positions_m is not None:
                best[i] = min(best[i], exact_cost(requests[i], plan.planned_positions_m))
    return best


def _ms(value: float) -> str:
    """A time in ms for the table; a missing one (a warm median over too few steps) as '-'."""
    return f"{value:.2f}" if np.isfinite(value) else "-"


def _markdown(rows, header: bool = True) -> str:
    lines = []
    if header:
        lines += ["| backend | N | H | build (s) | cold (ms) | warm median (ms) | mean (ms) | p95 (ms) | steps "
                  "| ours | CasADi | modelling | solver | iterations | gap median | gap p95 | max violation "
                  "| fallbacks |", "|" + " --- |" * 18]
    for r in rows:
        lines.append(f"| {r['backend']} | {r['N']} | {r['H']} | {r['build_s']:.2f} | {_ms(r['cold_ms'])} | "
                     f"{_ms(r['median_ms'])} | {_ms(r['mean_ms'])} | {_ms(r['p95_ms'])} | {r['steps']} | "
                     f"{r['ours']:.0%} | {r['casadi']:.0%} | {r['modelling']:.0%} | "
                     f"{r['solver']:.0%} | {r['iterations']:.1f} | {r['gap_median']:+.1e} | {r['gap_p95']:+.1e} | "
                     f"{r['max_violation']:.1e} | {r['fallbacks']} |")
    return "\n".join(lines)


FILES = ("frameworks.md", "frameworks.csv", "frameworks.png")  # what write_tables writes into its folder
WARM_UP_NOTE = (f"\nCold: a cell's first step after its planner's reset. Warm median: over the warm steps after it, "
                f"given with at least {MIN_WARM_STEPS} of them ('-': fewer). Mean and p95: over every step, the cold "
                f"one included. Steps: how many ran (`--budget` buys warm steps, counted after the cold one; a cold "
                f"step past the budget runs alone).\n")


def write_tables(rows, growth, folder: Path) -> None:
    """``folder/frameworks.md`` (the Markdown table, the growth exponents under it),
    ``folder/frameworks.csv`` and the cost-versus-work figure ``folder/frameworks.png``,
    each written atomically (a failure is a ``results.WriteError`` of one line)."""
    from ..results import write_output

    folder.mkdir(parents=True, exist_ok=True)
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: r[k] for k in COLUMNS} for r in rows)
    growth_text = ("\nGrowth of the step: it grows as (work)^exponent between the two values, from the warm "
                   "medians and from the means over the first steps both cells ran.\n\n"
                   + growth_markdown(growth) + "\n")
    replays = ", ".join(dict.fromkeys(r["replay"] for r in rows))
    replayed = f"\nRequests replayed: the closed loop of {replays} (`--replay`).\n"
    write_output(folder / "frameworks.md", _markdown(rows) + "\n" + WARM_UP_NOTE + replayed + growth_text)
    write_output(folder / "frameworks.csv", text.getvalue())
    write_output(folder / "frameworks.png", work_curve_png(rows))
