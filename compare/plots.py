"""Figures in the style of the paper: trajectories (Figs 1-4) and MSE evolution.

Everything inside is SI; the axes show km, converted here, at the edge.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

KM_PER_M = 1e-3
FINAL_MARKERS = ["*", "+", "x", "o", "s", "^", "v", "D", "p", "h"]


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def trajectory_png(run, scenario) -> bytes:
    """Platform paths, the target's true path and final estimate, threats and the
    d_min circle around the final true target position; final positions marked."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    km = KM_PER_M
    truth = run.truth[:, [0, 2]] * km
    ax.plot(truth[:, 0], truth[:, 1], "k-", lw=1.5, label="target (true)")
    ax.plot(truth[-1, 0], truth[-1, 1], "ko", ms=5)
    est = run.estimate[-1, [0, 2]] * km
    ax.plot(est[0], est[1], "r.", ms=8, label="final estimate")
    circle = plt.Circle(tuple(truth[-1]), scenario.d_min_m * km, fill=False, ls="--", color="gray",
                        label=r"$d_{\min}$ circle")
    ax.add_patch(circle)
    for i, threat in enumerate(scenario.threats):
        c = threat.center_m * km
        ax.plot(c[0], c[1], "rX", ms=9, label="threat" if i == 0 else None)
        ax.add_patch(plt.Circle(tuple(c), np.sqrt(threat.kappa_m2) * km, color="r", alpha=0.15))
    for i in range(run.positions.shape[1]):
        path = run.positions[:, i] * km
        line, = ax.plot(path[:, 0], path[:, 1], lw=1.0, label=f"platform {i + 1}")
        ax.plot(path[-1, 0], path[-1, 1], FINAL_MARKERS[i % len(FINAL_MARKERS)], color=line.get_color(),
                ms=11, mew=2)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.set_title(f"{run.scenario_name}, {run.planner_name}, seed {run.seed}, {run.steps} steps")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _png(fig)


def mse_png(runs, scenario_name: str, planner_name: str) -> bytes:
    """Monte Carlo MSE of the position over time, on a log axis, with the
    filter's own trace, the posterior CRLB and the geometry bound (means over seeds)."""
    sq = np.array([r.sq_err for r in runs])
    steps = np.arange(sq.shape[1])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.semilogy(steps, sq.mean(axis=0), "b-", lw=1.5, label=f"empirical MSE ({len(runs)} seeds)")
    ax.semilogy(steps, np.mean([r.mse_filter for r in runs], axis=0), "g--", lw=1, label="filter trace")
    ax.semilogy(steps, np.mean([r.crlb for r in runs], axis=0), "m-.", lw=1, label="posterior CRLB")
    ax.semilogy(steps, np.mean([r.bound for r in runs], axis=0), "k:", lw=1.2, label="geometry bound")
    ax.set_xlabel("waypoint update k")
    ax.set_ylabel(r"position MSE (m$^2$)")
    ax.set_title(f"{scenario_name}, {planner_name}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _png(fig)
