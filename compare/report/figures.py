"""The figures of a results folder: which are drawn (one per scenario, a family's
first geometry), where they go (``figures/``, each path checked before anything is
drawn), and the one re-simulation of the suite's first seed behind the trajectory
figures of ``plot`` and ``report``; the drawing itself is ``plots``."""

from __future__ import annotations

import numpy as np

from . import accuracy, plots
from .grid import series_label
from .metrics import plan_time_summary
from .steps import as_steps


def first_seed_run(suite, entry, planner, horizon):
    """The suite's first seed of one planner (at ``horizon``) on scenario ``entry``, under
    the suite's first estimator, simulated again from its ``RunSpec`` (a run is a pure
    function of its spec, so this is the stored run)."""
    from planners import make_planner

    from ..simulate import simulate

    wanted = (entry.label, planner.label, horizon, suite.estimators[0].label)
    spec = next(s for s in suite.runs() if s.cell == wanted and s.seed == suite.seeds[0])
    run = simulate(entry.scenario, make_planner(spec.planner_name, **dict(spec.options)), seed=spec.seed,
                   steps=spec.steps, noise_scale=spec.noise_scale, estimator=spec.estimator_name,
                   estimator_options=dict(spec.estimator_options))
    run.planner_name = series_label(planner.label, horizon)
    run.scenario_name = entry.label
    return run


def first_seed_trajectories(results, entry, warn) -> list:
    """``(planner, horizon, figure, reproduced)`` of the trajectory of the suite's first
    seed of each planner (at its largest horizon) on scenario ``entry``, for each such
    run the store holds, simulated again; ``reproduced`` says whether it gave the stored
    errors to the bit.  A planner that cannot be rebuilt here, and a run that does not
    reproduce, is said by ``warn(line)``.  A planner that is neither built in nor an
    installed plugin (``module:Class``) is imported only if ``results.trust_planners``."""
    from models import InputError
    from planners.registry import is_registered

    suite, runs = results.suite, results.runs
    out = []
    for p in suite.planners:
        h = max(p.horizons) if p.takes_horizon else None
        stored = runs[(runs["scenario"] == entry.label) & (runs["planner"] == p.label)
                      & (runs["seed"] == suite.seeds[0]) & (runs["estimator"] == suite.estimators[0].label)
                      & (runs["horizon"].isna() if h is None else runs["horizon"] == h)]
        if stored.empty:  # failed, or not run yet: nothing to draw it against
            continue
        if not (getattr(results, "trust_planners", False) or is_registered(p.name)):
            warn(f"no trajectory of {p.label} on {entry.label}: planner {p.name!r} is neither built in nor an "
                 "installed plugin, and a store must not make this command import code: give "
                 "--trust-planners to import it")
            continue
        try:
            run = first_seed_run(suite, entry, p, h)
        except InputError as exc:
            warn(f"no trajectory of {p.label} on {entry.label}: {exc}")
            continue
        reproduced = np.array_equal(stored["sq_err"].to_numpy(float), run.sq_err)
        if not reproduced:
            warn(f"warning: seed {suite.seeds[0]} of {p.label} on {entry.label} does not reproduce the stored "
                 "run (were the packages or the code changed?)")
        out.append((p.label, h, plots.trajectory_figure(run, entry.scenario), reproduced))
    return out


def drawable_metrics(metrics, scenario: str, warn):
    """``metrics`` without scenario ``scenario``'s series (a planner at a horizon) whose MSE
    has no finite positive value, which no log axis can show (every error 0, as with
    noise-free bearings from a prior at the truth): each one left out is said by
    ``warn(line)``."""
    import numpy as np
    import pandas as pd

    m = metrics[metrics["scenario"] == scenario]
    shown = np.isfinite(m["mse"].to_numpy(float)) & (m["mse"].to_numpy(float) > 0)
    drop = []
    for (planner, horizon), rows in m.assign(shown=shown).groupby(["planner", "horizon"], dropna=False, sort=False):
        if not rows["shown"].any():
            warn(f"{scenario}: {series_label(planner, None if pd.isna(horizon) else int(horizon))} left out of "
                 "the figures: no finite positive MSE to draw on a log axis")
            drop.extend(rows.index)
    return metrics.drop(index=drop) if drop else metrics


def _check_figure_paths(folder, suite, pdf: bool) -> None:
    """Refuse, before any figure is drawn, a ``figures`` folder that is a symbolic link or
    not a folder, and a figure's path that is not a regular file (``results.check_output``)."""
    from models import InputError

    from ..results import check_not_linked, check_output

    check_not_linked(folder, "plot:")
    if folder.exists() and not folder.is_dir():
        raise InputError(f"plot: {folder}: not a folder")
    if not folder.is_dir():
        return
    stems = ["plan_time"]
    for entry in figure_entries(suite):
        stems += [plots.figure_stem(kind, entry.label) for kind in ("mse", "mse_vs_horizon", "accuracy")]
        stems += [plots.figure_stem("trajectory", entry.label, p.label, max(p.horizons) if p.takes_horizon else None)
                  for p in suite.planners]
    for stem in stems:
        for fmt in ("png", "pdf") if pdf else ("png",):
            check_output(folder / f"{stem}.{fmt}", "plot:")


def figure_entries(suite) -> list:
    """The scenario entries a suite's figures are drawn for: each scenario, and of a
    family its first geometry only."""
    out, families = [], set()
    for entry in suite.scenarios:
        if entry.family is not None:
            if entry.family in families:
                continue
            families.add(entry.family)
        out.append(entry)
    return out


def suite_figures(results, out, steps=None, pdf: bool = False, trajectories: bool = True, last: bool = False) -> list:
    """Every figure of a results folder (``reading.Results``) into ``out/figures`` (names by
    ``figure_stem``): ``trajectory__<scenario>__<planner>[__H<h>]`` (the suite's first seed
    of each planner, at its largest horizon), ``mse__<scenario>``,
    ``mse_vs_horizon__<scenario>`` (when a planner takes a horizon; at the scenario's
    steps: a ``steps.Steps``, or the list and ``last`` it is chosen from),
    ``accuracy__<scenario>`` (``accuracy.accuracy_compute_figure``, as in the report) and
    ``plan_time``; under the suite's first estimator."""
    import sys
    from pathlib import Path

    from models import InputError

    suite = results.suite
    results = results.of_estimator(suite.estimators[0].label)
    if results.runs.empty:
        raise InputError(f"{out}: no finished runs under the estimator {suite.estimators[0].label}")
    steps = as_steps(results.runs, steps, last)  # checked before anything is written
    for scen, note in steps.notes.items():
        print(f"aoa-compare: plot: {scen}: {note}", file=sys.stderr)
    folder = Path(out) / "figures"
    _check_figure_paths(folder, suite, pdf)
    folder.mkdir(exist_ok=True)
    times = plan_time_summary(results.runs)
    written = []
    for entry in figure_entries(suite):
        scen = entry.label
        warn = lambda line: print(f"aoa-compare: {line}", file=sys.stderr)  # noqa: E731
        if trajectories:
            for label, h, fig, _ in first_seed_trajectories(results, entry, warn):
                written += plots.save_figure(fig, folder, plots.figure_stem("trajectory", scen, label, h), pdf)
        metrics = drawable_metrics(results.metrics, scen, warn)
        written += plots.save_figure(plots.mse_evolution_figure(metrics, scen, suite), folder, plots.figure_stem("mse", scen), pdf)
        if suite.horizon_planners:
            written += plots.save_figure(plots.mse_vs_horizon_figure(metrics, scen, suite, steps.of(scen)), folder,
                             plots.figure_stem("mse_vs_horizon", scen), pdf)
        written += plots.save_figure(accuracy.accuracy_compute_figure(results, scen), folder,
                                     plots.figure_stem("accuracy", scen), pdf)
    written += plots.save_figure(plots.plan_time_figure(times, suite), folder, "plan_time", pdf)
    return written
