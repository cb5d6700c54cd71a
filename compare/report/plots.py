"""Figures in the style of the paper: trajectories (Figs 1-4) and MSE evolution.

Everything inside is SI; the axes show km, converted here, at the edge.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from models.scenario import FIXED  # noqa: E402

from .metrics import t_half_width  # noqa: E402
from .grid import series_label  # noqa: E402


KM_PER_M = 1e-3
FINAL_MARKERS = ["*", "+", "x", "o", "s", "^", "v", "D", "p", "h"]


def plain_text(text) -> str:
    """``text`` as matplotlib shows it literally: a ``$`` would start TeX math (and an odd
    one, or a bad command, fails the drawing), so every ``$`` is escaped.  For every name
    that comes from a user (scenario, planner) in a figure."""
    return str(text).replace("$", r"\$")


def png_bytes(fig) -> bytes:
    """The figure as PNG (120 dpi), closed afterwards."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def trajectory_png(run, scenario) -> bytes:
    """Platform paths, the target's true path and final estimate, threats and the
    d_min circle around the final true target position; final positions marked."""
    return png_bytes(trajectory_figure(run, scenario))


def trajectory_figure(run, scenario):
    """The figure of ``trajectory_png``; its title counts the platform-steps flown inside a
    threat's keep-out radius, if any."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    draw_trajectory(ax, run, scenario)
    inside = int(run.threats_inside().sum())
    exposure = f"\n{inside} platform-steps inside a threat's radius" if inside else ""
    ax.set_title(f"{plain_text(run.scenario_name)}, {plain_text(run.planner_name)}, seed {run.seed}, "
                 f"{run.steps} steps{exposure}")
    return fig


def draw_trajectory(ax, run, scenario, upto: int | None = None) -> None:
    """Into ``ax``: the platforms' paths and the target's true path up to step ``upto``
    (default the last), the estimate then, each threat with its keep-out radius
    ``sqrt(kappa)``, and the d_min circle around the true target at ``upto``; the
    platforms' positions at ``upto`` marked (axes in km)."""
    k = run.steps if upto is None else upto
    km = KM_PER_M
    truth = run.truth[:k + 1, [0, 2]] * km
    ax.plot(truth[:, 0], truth[:, 1], "k-", lw=1.5, label="target (true)")
    ax.plot(truth[-1, 0], truth[-1, 1], "ko", ms=5)
    est = run.estimate[k, [0, 2]] * km
    ax.plot(est[0], est[1], "r.", ms=8, label="estimate" if upto is not None else "final estimate")
    circle = plt.Circle(tuple(truth[-1]), scenario.d_min_m * km, fill=False, ls="--", color="gray",
                        label=r"$d_{\min}$ circle")
    ax.add_patch(circle)
    for i, threat in enumerate(scenario.threats):
        c = threat.center_m * km
        ax.plot(c[0], c[1], "rX", ms=9, label="threat" if i == 0 else None)
        ax.add_patch(plt.Circle(tuple(c), np.sqrt(threat.kappa_m2) * km, color="r", alpha=0.15,
                                label=r"threat radius $\sqrt{\kappa}$" if i == 0 else None))
    for i in range(run.positions.shape[1]):
        path = run.positions[:k + 1, i] * km
        line, = ax.plot(path[:, 0], path[:, 1], lw=1.0, label=f"platform {i + 1}")
        ax.plot(path[-1, 0], path[-1, 1], FINAL_MARKERS[i % len(FINAL_MARKERS)], color=line.get_color(),
                ms=11, mew=2)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def mse_png(runs, scenario_name: str, planner_name: str) -> bytes:
    """Monte Carlo MSE of the position over time, on a log axis, with the
    filter's own trace, the posterior CRLB and the geometry bound (means over seeds)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    draw_monte_carlo_mse(ax, runs)
    ax.set_title(f"{plain_text(scenario_name)}, {plain_text(planner_name)}")
    return png_bytes(fig)


def crlb_label(scenario) -> str:
    """The posterior CRLB's legend: with a fixed prior mean it bounds a filter whose initial
    error is drawn from the prior, not this Monte Carlo MSE, which can sit below it."""
    if scenario.prior_mean == FIXED:
        return "posterior CRLB (fixed prior mean: the MSE can sit below it)"
    return "posterior CRLB"


def draw_monte_carlo_mse(ax, runs, interval: bool = False) -> None:
    """Into ``ax``, on a log axis: the empirical MSE over the runs' seeds (with its 95%
    Student-t band if ``interval``), the mean filter trace, posterior CRLB and
    geometry bound."""
    sq = np.array([r.sq_err for r in runs])
    steps = np.arange(sq.shape[1])
    mse = sq.mean(axis=0)
    ax.semilogy(steps, mse, "b-", lw=1.5, label=f"empirical MSE ({len(runs)} seeds)")
    if interval and len(runs) > 1:
        half = t_half_width(sq.std(axis=0, ddof=1), len(runs))
        # a band whose lower end reaches 0 runs off the bottom of the log axis
        ax.fill_between(steps, np.maximum(mse - half, mse * 1e-3), mse + half, color="b", alpha=0.15, lw=0,
                        label="95% interval")
    ax.semilogy(steps, np.mean([r.mse_filter for r in runs], axis=0), "g--", lw=1, label="filter trace")
    ax.semilogy(steps, np.mean([r.crlb for r in runs], axis=0), "m-.", lw=1, label=crlb_label(runs[0].scenario))
    ax.semilogy(steps, np.mean([r.bound for r in runs], axis=0), "k:", lw=1.2, label="geometry bound")
    ax.set_xlabel("waypoint update k")
    ax.set_ylabel(r"position MSE (m$^2$)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


# ---------------------------------------------------------------- figures of a suite's results folder

MAX_HORIZON_LINES = 6  # per planner in the MSE-evolution figure; more would hide each other
EXPOSED_LABEL = " (in a threat radius)"  # legend suffix of a series that flew inside sqrt(kappa)


def save_figure(fig, folder, stem: str, pdf: bool) -> list:
    from ..results import write_output

    paths = []
    for fmt in ("png", "pdf") if pdf else ("png",):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=120, bbox_inches="tight")
        path = folder / f"{stem}.{fmt}"
        write_output(path, buf.getvalue())
        paths.append(path)
    plt.close(fig)
    return paths


def figure_stem(kind: str, scenario: str, planner: str | None = None, horizon=None) -> str:
    """A figure's file name without suffix: its kind, scenario and planner labels and
    horizon joined by ``__``.  Labels never hold ``__`` and start with a letter or digit,
    and no kind ends in ``_``, so two figures never get one name."""
    parts = [kind, scenario] + ([] if planner is None else [planner]) + ([] if horizon is None else [f"H{horizon}"])
    return "__".join(parts)


def _shown_horizons(horizons: list) -> list:
    """At most MAX_HORIZON_LINES of a planner's horizons, the smallest and largest included."""
    if len(horizons) <= MAX_HORIZON_LINES:
        return horizons
    idx = np.unique(np.round(np.linspace(0, len(horizons) - 1, MAX_HORIZON_LINES)).astype(int))
    return [horizons[i] for i in idx]


def _series(m, planner: str, horizon):
    """The metrics rows of one planner at one horizon (None: no horizon), by step."""
    s = m[(m["planner"] == planner) & (m["horizon"].isna() if horizon is None else m["horizon"] == horizon)]
    return s.sort_values("step")


def _exposed(s) -> bool:
    """Whether a series' planner flew inside a threat's keep-out radius in some run."""
    return "exposed_steps" in s and bool((s["exposed_steps"] > 0).any())


BAND_FLOOR = 0.1  # a band's lower end is drawn no lower than this share of its MSE


def _band(ax, s, colour) -> None:
    # on a log axis a lower end at or near 0 would run off the bottom and swamp the panel
    lo = np.maximum(s["mse_lo"].to_numpy(float), s["mse"].to_numpy(float) * BAND_FLOOR)
    ax.fill_between(s["step"], lo, s["mse_hi"], color=colour, alpha=0.13, lw=0)


def _mse_line(ax, s, label: str, colour, alpha: float = 1.0, lw: float = 1.6, zorder: float = 3):
    """The MSE of series ``s``, dashed when its planner flew inside a threat radius."""
    exposed = _exposed(s)
    line, = ax.semilogy(s["step"], s["mse"], ls="--" if exposed else "-", lw=lw, color=colour, alpha=alpha,
                        label=label + (EXPOSED_LABEL if exposed else ""), zorder=zorder)
    return line


def _panels(suite) -> list:
    """The panels of the MSE-evolution figure: (title, [(planner, horizon), ...])."""
    panels = []
    refs = [(p.label, None) for p in suite.reference_planners if p.label != suite.baseline]
    if refs or not suite.horizon_planners:
        panels.append(("planners without a horizon", refs))
    for p in suite.horizon_planners:
        shown = _shown_horizons(list(p.horizons))
        panels.append((p.label, [(p.label, h) for h in shown if not (p.label == suite.baseline and len(shown) == 1)]))
    return panels


def mse_evolution_figure(metrics, scenario: str, suite):
    """Small multiples of the empirical MSE over k on a shared log axis: a panel of the
    planners without a horizon and one per planner that takes a horizon (at most
    MAX_HORIZON_LINES horizons each, fading with H).  Every panel shows the baseline in
    grey with its 95% band and its geometry bound (dotted), under the panel's lines;
    each panel's best series at the last step gets its band too, the others are lines
    only, so the bands never swamp the lines.  A series whose planner flew inside a
    threat radius is dashed."""
    m = metrics[metrics["scenario"] == scenario]
    base_planner = suite.planner(suite.baseline)
    base = _series(m, suite.baseline, base_planner.horizons[0])
    panels = _panels(suite)
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), sharex=True, sharey=True, squeeze=False)
    floor = np.inf
    for ax, (title, series) in zip(axes.flat, panels):
        if not base.empty:  # under the panel's own lines
            _mse_line(ax, base, f"{series_label(suite.baseline, base_planner.horizons[0])} (baseline)", "0.25",
                      lw=1.0, zorder=2)
            _band(ax, base, "0.5")
            ax.semilogy(base["step"], base["bound"], ":", color="0.25", lw=1.0, label="geometry bound (baseline)")
            floor = min(floor, float(base["mse"].min()), float(base["bound"].min()))
        drawn = []
        for j, (planner, h) in enumerate(series):
            s = _series(m, planner, h)
            if s.empty:
                continue
            fade = 1.0 - 0.6 * j / max(len(series) - 1, 1) if h is not None else 1.0
            colour = planner_colour(suite, planner)
            drawn.append((_mse_line(ax, s, series_label(planner, h), colour, alpha=fade), s))
            floor = min(floor, float(s["mse"].min()))
        if drawn:
            line, s = min(drawn, key=lambda d: float(d[1]["mse"].iloc[-1]))
            _band(ax, s, line.get_color())
        ax.set_title(title, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper right")
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    if np.isfinite(floor) and floor > 0:
        axes.flat[0].set_ylim(bottom=floor / 3)
    for ax in axes[-1]:
        ax.set_xlabel("waypoint update k")
    for ax in axes[:, 0]:
        ax.set_ylabel(r"position MSE (m$^2$)")
    low, high = (int(m["n"].min()), int(m["n"].max())) if len(m) else (0, 0)
    n = f"{high}" if low == high else f"{low}-{high}"
    fig.suptitle(f"{plain_text(scenario)}: empirical MSE ({n} seeds)\nbands: 95% CI of the baseline (grey) and of each "
                 f"panel's best,\ndrawn down to {BAND_FLOOR:g} x MSE at most", fontsize=9)
    fig.tight_layout()
    return fig


def planner_colour(suite, label: str) -> str:
    """One colour per planner, by its place in the suite, the same in every figure."""
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return colours[[p.label for p in suite.planners].index(label) % len(colours)]


def mse_vs_horizon_figure(metrics, scenario: str, suite, steps: list):
    """MSE against H at the chosen steps, with 95% intervals (a colour per planner, a
    line style per step); planners without a horizon as horizontal reference lines.  A
    planner that flew inside a threat radius has hollow markers and says so."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    m = metrics[(metrics["scenario"] == scenario) & metrics["step"].isin(steps)]
    styles, markers = ["-", "--", ":", "-."], ["o", "s", "^", "D"]
    takes = suite.horizon_planners
    for j, k in enumerate(steps):
        for i, p in enumerate(takes):
            s = m[(m["planner"] == p.label) & (m["step"] == k)].sort_values("horizon")
            if s.empty:
                continue
            h = s["horizon"].to_numpy(float) + 0.06 * (i - (len(takes) - 1) / 2)  # dodge the bars
            low = s["mse"] - np.maximum(s["mse_lo"], s["mse"] * 1e-3)
            colour, exposed = planner_colour(suite, p.label), _exposed(s)
            ax.errorbar(h, s["mse"], yerr=[low, s["mse_hi"] - s["mse"]], color=colour,
                        ls=styles[j % len(styles)], marker=markers[j % len(markers)], ms=4, capsize=3, lw=1.2,
                        mfc="white" if exposed else colour,
                        label=f"{p.label}, k={k}" + (EXPOSED_LABEL if exposed else ""))
        for p in suite.reference_planners:
            s = m[(m["planner"] == p.label) & (m["step"] == k)]
            if not s.empty:
                ax.axhline(float(s["mse"].iloc[0]), color=planner_colour(suite, p.label), lw=0.9,
                           ls=styles[j % len(styles)], alpha=0.8,
                           label=f"{p.label}, k={k}" + (EXPOSED_LABEL if _exposed(s) else ""))
    ax.set_yscale("log")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("horizon H (steps)")
    ax.set_ylabel(r"position MSE (m$^2$)")
    ax.set_title(f"{plain_text(scenario)}: MSE versus horizon (95% CI)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def plan_clock(times) -> tuple[str, str]:
    """The plan-time columns of ``metrics.plan_time_summary`` a figure draws, and what they
    measure: the thread CPU time of the plans after the first (``plan_cpu_*``), or, in a
    store that did not record it (format 3 or older), the wall time (``plan_time_*``)."""
    if len(times) and times["plan_cpu_median_s"].notna().any():
        return "plan_cpu", "thread CPU time"
    return "plan_time", "wall time"


def plan_time_figure(times, suite):
    """Median plan time per step against H (bars to p95 and max), over every scenario
    (``plan_clock``: thread CPU time where the store records it); planners without a
    horizon as horizontal lines."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    clock, what = plan_clock(times)
    columns = [f"{clock}_median_s", f"{clock}_p95_s", f"{clock}_max_s"]
    for p in suite.planners:
        t = times[times["planner"] == p.label]
        c = planner_colour(suite, p.label)
        if t.empty:
            continue
        if not p.takes_horizon:
            ax.axhline(float(t[columns[0]].median()) * 1e3, ls="--", lw=1, color=c, label=f"{p.label} (median)")
            continue
        g = t.groupby("horizon")[columns].median()
        h = g.index.to_numpy(float)
        line, = ax.plot(h, g[columns[0]].to_numpy() * 1e3, "o-", ms=4, color=c, label=f"{p.label} median")
        ax.plot(h, g[columns[1]].to_numpy() * 1e3, "^--", ms=3, lw=0.8, color=line.get_color(),
                label=f"{p.label} p95")
        ax.plot(h, g[columns[2]].to_numpy() * 1e3, "v:", ms=3, lw=0.8, color=line.get_color(),
                label=f"{p.label} max")
    ax.set_yscale("log")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("horizon H (steps)")
    ax.set_ylabel(f"plan {what} per step (ms)")
    ax.set_title(f"plan {what} versus horizon (median over scenarios)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return fig
