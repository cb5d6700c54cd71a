"""Tables of a store: Markdown, LaTeX (booktabs), HTML, or one tidy CSV.

Per scenario (and per estimator where a suite has several) a section of up to four
tables at the scenario's steps k (``scenario_steps``: by default up to its own final step):

- the **horizon table**: a row per (k, horizon H), a column per planner that takes a
  horizon and one of its median plan time (ms) beside it, each cell the metric with its 95% interval (``·`` where the suite does not
  run that planner at that horizon, "no runs" where none of its runs finished);
- the **lookahead table** (``_lookahead``): per step, planner and horizon above that
  planner's smallest, the paired difference of the MSE to the smallest horizon, its
  95% interval (marked * where it excludes 0), the pairs and the relative change;
- the **reference table**: a row per planner without a horizon (greedy first), a
  column per step;
- the **details table**: a row per planner (and horizon) and step: the ratio of the
  MSE to the geometry bound, the runs that diverged at k, the runs with a platform
  inside d_min of the true target at some step 0..k, the mean steps 0..k with one
  inside, the closest approach to the true target up to k, the plans up to k whose planner fell back or failed, the threat
  exposure (runs with a platform inside a threat's keep-out radius sqrt(kappa) at
  some step up to k, the mean platform-steps inside, the closest approach to a
  threat), and the median and p95 plan time over every step and seed.

A metric's cell is marked † when the planner flew inside a threat's keep-out radius
by step k in at least one run, so that a low MSE bought by ignoring the threats
shows next to the number.  A scenario without threats has no exposure columns.
Families are tabulated over their geometries by ``compare.report.family_tables``;
``estimator_tables`` sets the estimators side by side.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from models import InputError

from .metrics import lookahead_difference, plan_time_summary
from .steps import scenario_steps, steps_notes

# metric -> (value column, interval columns or None, label, unit); the seeds behind a value are
# ``n``, those of a paired difference ``diff_n`` (the seeds the baseline has too)
METRICS = {
    "mse": ("mse", ("mse_lo", "mse_hi"), "MSE [95% CI]", "m^2"),
    "rmse": ("rmse", ("rmse_lo", "rmse_hi"), "RMSE [95% CI]", "m"),
    "median": ("median", None, "median sq. error", "m^2"),
    "diff": ("diff", ("diff_lo", "diff_hi"), "MSE - baseline [95% CI]", "m^2"),
    "filter": ("mse_filter", None, "filter trace", "m^2"),
    "nees": ("nees", ("nees_lo", "nees_hi"), "NEES [95% band]", ""),
    "divergence": ("divergence_rate", None, "divergence rate", ""),
}
EXPOSED_MARK = "\u2020"  # dagger
EXPOSED_NOTE = "flew inside a threat's keep-out radius sqrt(kappa) in at least one run by step k"
SIGNIFICANT_MARK = "*"
SIGNIFICANT_NOTE = "the 95% paired interval excludes 0"
NOT_RUN = "\u00b7"  # the suite does not run this planner at this horizon
NO_RUNS = "no runs"  # the suite runs it, but none of its runs finished


@dataclass(frozen=True)
class Cell:
    """A metric over seeds: its value, 95% interval (NaN when it has none), the seeds
    behind it, and whether the planner flew inside a threat's keep-out radius."""

    value: float
    lo: float = math.nan
    hi: float = math.nan
    n: int = 0
    exposed: bool = False
    excludes_zero: bool = False  # a difference whose interval excludes 0 (marked ``SIGNIFICANT_MARK``)


@dataclass
class Grid:
    """One printed table (every table of ``table``, ``report`` and the family tables):
    ``keys`` head the row-label columns, ``columns`` the value columns; each row is (its
    labels, its values: a ``Cell``, a number, a text, or None for a combination the
    suite does not run).  ``seeds`` (0: none) is said in the title and marks a cell of
    fewer runs; ``numeric`` columns are right-aligned."""

    title: str
    keys: list
    columns: list
    rows: list
    seeds: int
    notes: list = field(default_factory=list)
    kind: str = ""  # "horizon", "reference", "details", "estimators", "family" or "page"
    numeric: bool = True

    @property
    def caption(self) -> str:
        return f"{self.title}; {self.seeds} seeds" if self.seeds else self.title

    @property
    def marked(self) -> bool:
        return any(isinstance(v, Cell) and v.exposed for _, values in self.rows for v in values)

    @property
    def significant(self) -> bool:
        return any(isinstance(v, Cell) and v.excludes_zero for _, values in self.rows for v in values)


@dataclass
class Section:
    """The tables of one scenario (under one estimator; None: side by side)."""

    heading: str
    grids: list
    scenario: str = ""
    estimator: str | None = None

    def without(self, *kinds: str) -> "Section":
        """The same section without its tables of ``kinds``."""
        return Section(self.heading, [g for g in self.grids if g.kind not in kinds], self.scenario, self.estimator)


# ---------------------------------------------------------------- the numbers


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise InputError(f"--metric: unknown metric {metric!r} (one of: {', '.join(METRICS)})")


def table_metrics(results, steps: list[int] | None = None, last: bool = False) -> pd.DataFrame:
    """The store's metrics at each scenario's steps (``scenario_steps``), with ``rmse_lo``/``rmse_hi``, ``closest_threat_m`` (the
    least ``min_threat_distance_m`` over the seeds and steps 0..k), ``fallback_plans``
    (the plans of steps 0..k, over the seeds, whose planner fell back or failed) and
    the plan times (``plan_time_median_s``, ``plan_time_p95_s`` over
    every step and seed of the planner at that horizon)."""
    m = results.metrics.copy()
    m["rmse_lo"], m["rmse_hi"] = np.sqrt(m["mse_lo"].clip(lower=0)), np.sqrt(m["mse_hi"])
    group = ["scenario", "planner", "horizon", "estimator"]
    by_step = m.sort_values("step", kind="stable")
    m["closest_threat_m"] = by_step.groupby(group, dropna=False, sort=False)["min_threat_distance_m"].cummin()
    m["closest_target_m"] = by_step.groupby(group, dropna=False, sort=False)["min_clearance_true_m"].cummin()
    fallbacks = (by_step["fallback_rate"].fillna(0.0) * by_step["n"]).round()  # plans at each step
    m["fallback_plans"] = fallbacks.groupby([by_step[c] for c in group], dropna=False, sort=False).cumsum()
    runs = results.runs
    shown = scenario_steps(runs, steps, last)
    chosen = pd.Series([k in shown.get(s, ()) for s, k in zip(m["scenario"], m["step"])], index=m.index, dtype=bool)
    times = plan_time_summary(runs)[group + ["plan_time_median_s", "plan_time_p95_s"]]
    m = m[chosen].drop(columns=["plan_time_median_s", "plan_time_p95_s"])
    return m.merge(times, on=group, how="left")



def lookahead_metrics(results, steps: list[int] | None = None, last: bool = False) -> pd.DataFrame:
    """``metrics.lookahead_difference`` of the store's runs at each scenario's steps
    (``scenario_steps``)."""
    runs = results.runs
    shown = scenario_steps(runs, steps, last)
    chosen = [k in shown.get(s, ()) for s, k in zip(runs["scenario"], runs["step"])]
    return lookahead_difference(runs[pd.Series(chosen, index=runs.index, dtype=bool)])


def _select(m: pd.DataFrame, planner: str, horizon, step: int):
    """The one metrics row of (planner, horizon, step) in ``m``, or None."""
    s = m[(m["planner"] == planner) & (m["step"] == step)
          & (m["horizon"].isna() if horizon is None else m["horizon"] == horizon)]
    return None if s.empty else s.iloc[0]


def _metric_cell(row, metric: str) -> Cell | None:
    if row is None:
        return None
    value, interval, _, _ = METRICS[metric]
    lo, hi = (row[interval[0]], row[interval[1]]) if interval else (math.nan, math.nan)
    exposed = bool(row["exposed_steps"] > 0)  # NaN (not recorded) compares False
    n = row["diff_n"] if metric == "diff" else row["n"]
    return Cell(float(row[value]), float(lo), float(hi), 0 if pd.isna(n) else int(n), exposed)


THREAT_OVERRIDES = {True: "keep-out", False: "penalty"}  # a planner entry's hard_threats, as its label says it


def planner_text(entry) -> str:
    """A suite planner entry's label as the tables show it: with ``(keep-out)`` or
    ``(penalty)`` where its options set ``hard_threats``, overriding the scenario's
    threat model, so that two MSEs of two different problems are not read as one."""
    override = entry.options.get("hard_threats")
    return entry.label if override is None else f"{entry.label} ({THREAT_OVERRIDES[bool(override)]})"


def series_label(planner: str, horizon) -> str:
    """A planner's label at a horizon, as tables, legends and captions show it."""
    return planner if horizon is None else f"{planner} H={horizon}"


# ---------------------------------------------------------------- the tables


def build_tables(results, steps: list[int] | None = None, metric: str = "mse", last: bool = False) -> list:
    """A ``Section`` per scenario (per estimator where the suite has several) of the store
    ``results`` (``reading.Results``) at each scenario's steps (``scenario_steps``: by
    default up to its own final step; the asked steps it does not have are said in a note)."""
    _check_metric(metric)
    m = table_metrics(results, steps, last)
    la = lookahead_metrics(results, steps, last)
    left_out = steps_notes(results.runs, steps)
    suite = results.suite
    estimators = [e.label for e in suite.estimators]
    sections = []
    for entry in suite.scenarios:
        if entry.family is not None:  # tabulated over its family's geometries (family_tables)
            continue
        for est in estimators:
            ms = m[(m["scenario"] == entry.label) & (m["estimator"] == est)]
            heading = entry.label if len(estimators) == 1 else f"{entry.label}, estimator {est}"
            section = _section(suite, heading, ms, metric, bool(entry.scenario.threats))
            lookahead = _lookahead(suite, heading, ms, la[(la["scenario"] == entry.label) & (la["estimator"] == est)])
            if lookahead is not None:  # after the horizon table
                section.grids.insert(1, lookahead)
            section.scenario, section.estimator = entry.label, est
            if entry.label in left_out and section.grids:
                section.grids[0].notes.append(left_out[entry.label])
            sections.append(section)
    return sections


def _section(suite, heading: str, ms: pd.DataFrame, metric: str, threats: bool) -> Section:
    steps = sorted(int(k) for k in ms["step"].unique())
    seeds = len(suite.seeds)
    _, _, label, unit = METRICS[metric]
    what = f"{label}{f' ({unit})' if unit else ''}"
    grids = []
    takes = suite.horizon_planners
    if takes:
        horizons = sorted({h for p in takes for h in p.horizons})
        rows = [([str(k), str(h)], [v for p in takes for v in _horizon_values(ms, p, h, k, metric)])
                for k in steps for h in horizons]
        columns = [c for p in takes for c in (planner_text(p), f"{planner_text(p)} plan ms")]
        grids.append(Grid(f"{heading}: {what} by horizon", ["k", "H"], columns, rows, seeds,
                          ["plan ms: the median plan time per step over every step and seed"], kind="horizon"))
    refs = suite.reference_planners
    if refs:
        rows = [([planner_text(p)], [_metric_cell(_select(ms, p.label, None, k), metric) or NO_RUNS for k in steps])
                for p in refs]
        grids.append(Grid(f"{heading}: {what}, planners without a horizon", ["planner"],
                          [f"k = {k}" for k in steps], rows, seeds, kind="reference"))
    grids.append(_details(suite, heading, ms, steps, threats))
    return Section(heading, grids)


LOOKAHEAD_KEYS = ["k", "planner", "H"]
LOOKAHEAD_COLUMNS = ["against H", "MSE(H) - MSE(against H) [95% paired CI] (m^2)", "pairs", "change"]


def _lookahead(suite, heading: str, ms: pd.DataFrame, la: pd.DataFrame) -> Grid | None:
    """Does looking ahead help: per step, horizon planner and horizon above its smallest,
    the paired difference to that smallest horizon (``metrics.lookahead_difference``),
    marked where its interval excludes 0, with the pairs and the relative change.
    None where no planner runs at two horizons."""
    if la.empty:
        return None
    rows = []
    for k in sorted(int(k) for k in la["step"].unique()):
        for p in suite.horizon_planners:
            for r in la[(la["step"] == k) & (la["planner"] == p.label)].sort_values("horizon").itertuples():
                row = _select(ms, p.label, r.horizon, k)
                exposed = row is not None and bool(row["exposed_steps"] > 0)
                cell = Cell(float(r.lookahead_diff), float(r.lookahead_lo), float(r.lookahead_hi),
                            int(r.lookahead_n), exposed, bool(r.lookahead_lo > 0 or r.lookahead_hi < 0))
                rows.append(([str(k), planner_text(p), str(int(r.horizon))],
                             [str(int(r.base_horizon)), cell, str(int(r.lookahead_n)),
                              f"{100 * r.lookahead_change:+.3g}%"]))
    notes = ["each horizon against the same planner's smallest, seed by seed; change: the difference over "
             "the smallest horizon's MSE"]
    return Grid(f"{heading}: lookahead, MSE against the planner's smallest horizon", LOOKAHEAD_KEYS,
                LOOKAHEAD_COLUMNS, rows, len(suite.seeds), notes, kind="lookahead")


def _horizon_values(ms: pd.DataFrame, planner, h: int, k: int, metric: str) -> list:
    """A horizon table's two values of ``planner`` at (k, H): the metric's cell and the
    median plan time in ms (None, None where the suite does not run it at H)."""
    if h not in planner.horizons:
        return [None, None]
    row = _select(ms, planner.label, h, k)
    if row is None:
        return [NO_RUNS, "-"]
    return [_metric_cell(row, metric), float(row["plan_time_median_s"]) * 1e3]


DETAIL_COLUMNS = ["MSE/bound", "diverged", "inside d_min", "steps inside d_min", "closest to target (m)",
                  "fallbacks", "plan ms", "p95 ms"]
EXPOSURE_DETAIL_COLUMNS = ["exposed runs", "steps inside", "closest threat (m)"]


def _details(suite, heading: str, ms: pd.DataFrame, steps: list, threats: bool) -> Grid:
    """Per planner (and horizon) and step: the ratio to the geometry bound, runs diverged
    at k, clearance to the true target up to k (runs inside d_min, steps, closest), exposure up to k (with threats), and the plan times."""
    rows = []
    series = _series(suite)
    shown = {p.label: planner_text(p) for p in suite.planners}
    for k in steps:
        for planner, h in series:
            row = _select(ms, planner, h, k)
            if row is not None:
                rows.append(([str(k), series_label(shown[planner], h)], _detail_values(row, threats)))
    columns = DETAIL_COLUMNS[:6] + (EXPOSURE_DETAIL_COLUMNS if threats else []) + DETAIL_COLUMNS[6:]
    notes = [] if threats else ["the scenario has no threats: no exposure to report"]
    if threats and ms["exposed_steps"].isna().all():
        notes.append("exposure -: the store was written before exposure was recorded (run the suite "
                     "into a new folder to have it)")
    return Grid(f"{heading}: details", ["k", "planner"], columns, rows, len(suite.seeds), notes, kind="details")


def _series(suite) -> list:
    """(planner label, horizon or None) of every planner and horizon: the planners
    without a horizon first (greedy first), then the others in the suite's order."""
    return [(p.label, None) for p in suite.reference_planners] + [
        (p.label, h) for p in suite.horizon_planners for h in p.horizons]


def _count(rate: float, n: int) -> str:
    """A share of ``n`` runs as ``runs/n`` ("-" when it is not known)."""
    return "-" if not math.isfinite(rate) else f"{round(rate * n)}/{n}"


def _detail_values(row, threats: bool) -> list:
    n = int(row["n"])
    values = [float(row["mse_over_bound"]), _count(row["divergence_rate"], n), _count(row["breach_rate_true"], n),
              float(row["breach_steps"]), float(row["closest_target_m"]), str(int(row["fallback_plans"]))]
    if threats:
        values += [_count(row["exposure_rate"], n), float(row["exposed_steps"]), float(row["closest_threat_m"])]
    return values + [float(row["plan_time_median_s"]) * 1e3, float(row["plan_time_p95_s"]) * 1e3]


def estimator_tables(results, steps: list[int] | None = None, metric: str = "mse", last: bool = False) -> list:
    """The estimators side by side: per scenario a table with a column per estimator
    and a row per step and planner (each horizon its own row)."""
    _check_metric(metric)
    m = table_metrics(results, steps, last)
    suite = results.suite
    series = _series(suite)
    shown = {p.label: planner_text(p) for p in suite.planners}
    estimators = [e.label for e in suite.estimators]
    _, _, label, unit = METRICS[metric]
    sections = []
    for entry in suite.scenarios:
        if entry.family is not None:
            continue
        ms = m[m["scenario"] == entry.label]
        rows = []
        for k in sorted(int(k) for k in ms["step"].unique()):
            for planner, h in series:
                values = [_metric_cell(_select(ms[ms["estimator"] == e], planner, h, k), metric) for e in estimators]
                if any(v is not None for v in values):
                    rows.append(([str(k), series_label(shown[planner], h)], [v or NO_RUNS for v in values]))
        title = f"{entry.label}: {label}{f' ({unit})' if unit else ''} by estimator"
        notes = [steps_notes(results.runs, steps)[entry.label]] if entry.label in steps_notes(results.runs, steps) else []
        grid = Grid(title, ["k", "planner"], estimators, rows, len(suite.seeds), notes, kind="estimators")
        sections.append(Section(entry.label, [grid], entry.label))
    return sections


# the columns of the CSV format: the key, the metric's value and interval, then these
CSV_COLUMNS = ["n", "diff_n", "mse_over_bound", "divergence_rate", "violation_rate_true", "breach_rate_true",
               "breach_steps", "closest_target_m", "fallback_plans",
               "exposed_steps", "exposure_rate", "closest_threat_m", "threat_penalty", "plan_time_median_s",
               "plan_time_p95_s"]


def csv_table(results, steps: list[int] | None = None, metric: str = "mse", last: bool = False) -> str:
    """One tidy CSV of every scenario (a family's geometries included), estimator, step,
    planner and horizon at the chosen steps: the metric with its interval,
    ``CSV_COLUMNS`` and the lookahead difference (``metrics.LOOKAHEAD_COLUMNS``, empty but
    for a horizon above the planner's smallest), numbers in full precision."""
    _check_metric(metric)
    value, interval, _, _ = METRICS[metric]
    m = table_metrics(results, steps, last)
    keys = ["scenario", "estimator", "step", "planner", "horizon"]
    columns = keys + [value] + (list(interval) if interval else []) + [c for c in CSV_COLUMNS if c != value]
    la = lookahead_metrics(results, steps, last)
    m = m[columns].merge(la, on=keys, how="left")  # the lookahead columns: NaN but above a smallest horizon
    for column in ("horizon", "base_horizon", "lookahead_n"):
        m[column] = m[column].astype("Int64")
    buf = io.StringIO()
    m.to_csv(buf, index=False, lineterminator="\n", float_format=lambda v: repr(float(v)))
    return buf.getvalue()

