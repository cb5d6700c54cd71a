"""The paper's Figs 1-4 as this toolkit computes them, and a Markdown summary of the numbers.

Each figure shows the greedy steering of the paper on its scenario: the
trajectories of one seed fixed in advance (the first of the Monte Carlo seeds),
that run's own error and filter trace over time, and beside them the Monte
Carlo MSE over every seed with its 95% interval and the bounds.  The summary
also sets the paper's safety rule against the toolkit's ``"recover"`` rule,
run for run on the same seeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models import load_scenario
from models.safety import PAPER_RULE, RECOVER_RULE
from planners import make_planner

from ..results import write_atomic
from ..simulate import BATCH, RunFailure, simulate_batch

DIVERGENCE_M = 1000.0  # a run whose final error exceeds this has diverged (as the suites' default)
SUMMARY_STEPS = (50, 100, 200)


@dataclass(frozen=True)
class PaperFigure:
    stem: str  # file name without suffix
    scenario: str  # shipped scenario
    caption: str  # what the paper's figure shows
    snapshots: tuple  # steps at which the trajectories are drawn (the paper's panels)


FIGURES = (
    PaperFigure("fig1", "paper-a", "Fig. 1: three platforms geolocate a stationary target, one threat", (200,)),
    PaperFigure("fig2", "paper-b", "Fig. 2: one platform geolocates a stationary target", (200,)),
    PaperFigure("fig3", "paper-c", "Fig. 3: three platforms track a moving target", (50, 100, 200)),
    PaperFigure("fig4", "paper-d", "Fig. 4: one platform tracks a moving target", (200,)),
)


CRLB_CAVEAT = ("The posterior CRLB starts from the prior's information `P_{0|-1}⁻¹`: it bounds the MSE of a "
               "filter whose initial error is drawn from N(0, `P_{0|-1}`). With these scenarios' fixed prior "
               "mean every seed starts from the same initial error, and the Monte Carlo MSE can sit below it "
               "(docs/suites.md, \"The posterior CRLB and the prior mean\").")


def run_greedy(scenario, seeds: list, steps: int) -> list:
    """The paper's greedy steering on ``scenario`` for every seed, in lockstep batches;
    a run whose planner raised is dropped (and counted by the caller)."""
    runs = []
    for first in range(0, len(seeds), BATCH):
        chunk = seeds[first:first + BATCH]
        results = simulate_batch(scenario, [make_planner("greedy") for _ in chunk], chunk, steps=steps)
        runs += [r for r in results if not isinstance(r, RunFailure)]
    return runs


def figure(spec: PaperFigure, scenario, runs: list):
    """One paper figure: the first seed's trajectories at each snapshot, that run's error
    and filter trace over time, and the Monte Carlo MSE with its interval and bounds.
    One snapshot: the trajectory left, the two MSE panels stacked right; several: the
    trajectories in a row above the two MSE panels."""
    import matplotlib.pyplot as plt

    from .plots import draw_monte_carlo_mse, draw_trajectory

    K = runs[0].steps
    snapshots = [k for k in spec.snapshots if k <= K] or [K]
    if len(snapshots) == 1:
        fig = plt.figure(figsize=(13.0, 6.6), layout="constrained")
        grid = fig.add_gridspec(2, 2, width_ratios=[1.25, 1.0])
        paths = [fig.add_subplot(grid[:, 0])]
        run_ax, mc_ax = fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1])
    else:
        fig = plt.figure(figsize=(5.0 * len(snapshots), 9.6), layout="constrained")
        grid = fig.add_gridspec(2, 2 * len(snapshots), height_ratios=[1.1, 1.0])
        paths = [fig.add_subplot(grid[0, 2 * i:2 * i + 2]) for i in range(len(snapshots))]
        half = len(snapshots)
        run_ax, mc_ax = fig.add_subplot(grid[1, :half]), fig.add_subplot(grid[1, half:])
    shown = runs[0]
    for ax, k in zip(paths, snapshots):
        draw_trajectory(ax, shown, scenario, upto=k)
        ax.set_title(f"seed {shown.seed}, after {k} waypoint updates")
    steps = np.arange(K + 1)
    run_ax.semilogy(steps, shown.mse_filter, "g-", lw=1.3, label=r"filter trace $\mathrm{tr}_{pos} P_{k|k}$")
    run_ax.semilogy(steps, np.maximum(shown.sq_err, 1e-6), "b-", lw=0.8, alpha=0.7, label="squared error")
    run_ax.set_ylabel(r"position MSE (m$^2$)")
    run_ax.set_title(f"seed {shown.seed}: evolution of the MSE")
    run_ax.grid(True, which="both", alpha=0.3)
    run_ax.legend(fontsize=8)
    draw_monte_carlo_mse(mc_ax, runs, interval=True)
    mc_ax.set_title(f"Monte Carlo over seeds {runs[0].seed}..{runs[-1].seed}")
    fig.suptitle(f"{spec.caption} ({scenario.name}, greedy, safety rule {scenario.safety_rule!r})")
    return fig


def _interval(values) -> tuple:
    """Mean and 95% Student-t half-width over seeds."""
    from .metrics import t_half_width

    values = np.asarray(values, dtype=float)
    half = float(t_half_width(values.std(ddof=1), len(values))) if len(values) > 1 else float("nan")
    return float(values.mean()), half


def _fmt(mean: float, half: float) -> str:
    return f"{mean:.4g} ± {half:.2g}"


def scenario_summary(spec: PaperFigure, scenario, runs: list, failed: int) -> list:
    """Markdown lines: the Monte Carlo numbers of one figure's scenario."""
    K = runs[0].steps
    lines = [f"### {spec.caption} (`{scenario.name}`)", "",
             f"{len(runs)} seeds ({runs[0].seed}..{runs[-1].seed}), {K} steps, figure `{spec.stem}.png`"
             + (f"; {failed} runs failed and are left out" if failed else ""), "",
             "| k | MSE ± 95% (m²) | median (m²) | filter trace (m²) | posterior CRLB (m²) "
             "| geometry bound (m²) | MSE / bound |", "|---:|---:|---:|---:|---:|---:|---:|"]
    for k in [k for k in SUMMARY_STEPS if k <= K] or [K]:
        sq = np.array([r.sq_err[k] for r in runs])
        mean, half = _interval(sq)
        bound = np.mean([r.bound[k] for r in runs])
        lines.append(f"| {k} | {_fmt(mean, half)} | {np.median(sq):.4g} | "
                     f"{np.mean([r.mse_filter[k] for r in runs]):.4g} | {np.mean([r.crlb[k] for r in runs]):.4g} | "
                     f"{bound:.4g} | {mean / bound:.3g} |")
    diverged = sum(np.sqrt(r.sq_err[-1]) > DIVERGENCE_M for r in runs)
    lines += ["", f"Diverged (error above {DIVERGENCE_M:g} m at k = {K}): {diverged} of {len(runs)}; "
              f"clearance breaches after the turn clamp: {sum(int(r.violated.sum()) for r in runs)} "
              "platform-steps." + _exposure_text(scenario, runs), ""]
    return lines


def _exposure_text(scenario, runs: list) -> str:
    """A sentence on the platform-steps flown inside a threat's keep-out radius (none
    without threats)."""
    if not scenario.threats:
        return ""
    inside = [int(r.threats_inside().sum()) for r in runs]
    return (f" Inside a threat's keep-out radius √κ: {sum(inside)} platform-steps, in "
            f"{sum(n > 0 for n in inside)} of {len(runs)} runs.")


def rules_summary(scenario, paper_runs: list, recover_runs: list) -> list:
    """Markdown lines: the paper's safety rule against ``"recover"``, seed by seed."""
    by_seed = {r.seed: r for r in recover_runs}
    pairs = [(p, by_seed[p.seed]) for p in paper_runs if p.seed in by_seed]
    K = pairs[0][0].steps
    lines = [f"#### `{scenario.name}`: safety rule `paper` against `recover` ({len(pairs)} paired seeds)", "",
             "| | paper | recover |", "|---|---:|---:|"]

    def breaches(runs):
        return sum(int(r.violated.sum()) for r in runs), sum(bool(r.violated.any()) for r in runs)

    (bp, rp), (br, rr) = breaches([p for p, _ in pairs]), breaches([r for _, r in pairs])
    lines += [f"| clearance breaches (platform-steps) | {bp} | {br} |",
              f"| runs with a breach | {rp} | {rr} |",
              f"| recoveries (platform-steps) | 0 | {sum(int(r.recovered.sum()) for _, r in pairs)} |", "",
              "| k | MSE paper (m²) | MSE recover (m²) | recover − paper, paired (m²) |", "|---:|---:|---:|---:|"]
    for k in [k for k in SUMMARY_STEPS if k <= K] or [K]:
        a = np.array([p.sq_err[k] for p, _ in pairs])
        b = np.array([r.sq_err[k] for _, r in pairs])
        lines.append(f"| {k} | {_fmt(*_interval(a))} | {_fmt(*_interval(b))} | {_fmt(*_interval(b - a))} |")
    return lines + [""]


def reproduce(out, seeds: list, steps: int | None = None, progress=print) -> list:
    """Write ``fig1..fig4.png`` and ``summary.md`` into ``out``; returns the paths written.

    Every scenario is run with the greedy planner for every seed under its own
    (the paper's) safety rule, and again under ``"recover"`` for the comparison.
    Everything is computed before the first file is written.
    """
    from .plots import png_bytes

    files, sections, rules = {}, [], []
    for spec in FIGURES:
        scenario = load_scenario(spec.scenario)
        K = steps or scenario.steps
        runs = run_greedy(scenario, seeds, K)
        if not runs:
            progress(f"{spec.stem}: every run of {scenario.name} failed; no figure")
            continue
        files[f"{spec.stem}.png"] = png_bytes(figure(spec, scenario, runs))
        sections += scenario_summary(spec, scenario, runs, len(seeds) - len(runs))
        recover = run_greedy(scenario.replace(safety_rule=RECOVER_RULE), seeds, K)
        if recover and scenario.safety_rule == PAPER_RULE:
            rules += rules_summary(scenario, runs, recover)
        progress(f"{spec.stem}: {scenario.name}, {len(runs)} runs")
    head = ["# The paper's figures, reproduced", "",
            "Written by `aoa-compare reproduce`: greedy steering (the paper's eqs. 16-24) on the "
            "shipped paper scenarios, the paper's safety rule (section 4: rotate for clearance, "
            "then clamp the turn, which wins). Intervals are 95% Student-t over seeds; the "
            "trajectories are of the first seed.", "", CRLB_CAVEAT, ""]
    tail = ["## The safety rules compared", "",
            "The same seeds under the toolkit's `recover` rule, which mends a clearance the turn "
            "clamp broke where a turn-feasible heading keeps it; paired differences seed by seed.", ""]
    files["summary.md"] = "\n".join(head + sections + tail + rules)
    out = Path(out)
    for name, data in files.items():
        write_atomic(out / name, data)
    return [out / name for name in files]
