"""The threat model on threat-corridor, for docs/library.md: seeds 0:30, the MSE half-way
(k = 30) and at the last step with its 95% interval, its paired difference to straight at
the last step, the threat exposure and the median plan time, as a Markdown table.

    python docs/scripts/corridor_threat_model.py     # some minutes: nlp and convex at H = 10

The scenario is keep-out; nlp and convex are given hard_threats = true (keep-out, what
the scenario asks) and, once, false (eq. 26's penalty, the paper's threat model).
"""

import time

import numpy as np
from scipy import stats

from compare.simulate import simulate_batch
from models import load_scenario
from planners import make_planner

SEEDS = list(range(30))
HALF = 30  # the step shown besides the last
LOGDET_T = {"objective": "logdet", "stage": "terminal", "horizon": 10}
PLANNERS = [  # label, planner, options; the first is the reference of the paired differences
    ("straight", "straight", {}),
    ("greedy (eq. 26, cannot keep out)", "greedy", {}),
    ("orbit", "orbit", {}),
    ("lattice H=1 (keep-out)", "lattice", {}),
    ("nlp logdet terminal H=10, hard_threats=false (eq. 26)", "nlp", {**LOGDET_T, "hard_threats": False}),
    ("nlp logdet terminal H=10, keep-out", "nlp", {**LOGDET_T, "hard_threats": True}),
    ("nlp mse terminal H=10, keep-out", "nlp", {"objective": "mse", "stage": "terminal", "horizon": 10,
                                                "hard_threats": True}),
    ("nlp mse sum H=10, keep-out", "nlp", {"objective": "mse", "stage": "sum", "horizon": 10, "hard_threats": True}),
    ("convex qp H=10, keep-out", "convex", {"horizon": 10, "hard_threats": True}),
]


def interval(values) -> tuple:
    """The mean's 95% Student-t interval over seeds (the mean itself for constant values)."""
    if np.ptp(values) == 0:
        return float(values[0]), float(values[0])
    return stats.t.interval(0.95, len(values) - 1, values.mean(), stats.sem(values))


def main() -> None:
    scenario = load_scenario("threat-corridor")
    print(f"| planner | MSE at k = {HALF} (m²) | MSE at k = {scenario.steps} [95% CI] (m²) "
          "| minus straight, paired [95% CI] (m²) | platform-steps inside per run | runs that enter "
          "| closest approach (m) | median plan ms |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    reference = None
    for label, name, options in PLANNERS:
        start = time.perf_counter()
        runs = simulate_batch(scenario, [make_planner(name, **options) for _ in SEEDS], SEEDS)
        sq = np.array([r.sq_err[-1] for r in runs])
        reference = sq if reference is None else reference
        inside = np.array([r.threats_inside().sum() for r in runs])
        closest = np.nanmin([r.min_threat_distance_m().min() for r in runs])
        plan_ms = 1e3 * np.median(np.concatenate([r.plan_time_s for r in runs]))
        (lo, hi), diff = interval(sq), sq - reference
        dlo, dhi = interval(diff)
        half = np.mean([r.sq_err[HALF] for r in runs])
        print(f"| {label} | {half:.4g} | {sq.mean():.1f} [{lo:.1f}, {hi:.1f}] | {diff.mean():+.1f} [{dlo:+.1f}, {dhi:+.1f}] "
              f"| {inside.mean():.2f} | {np.sum(inside > 0)} of {len(SEEDS)} | {closest:.0f} | {plan_ms:.3g} |",
              flush=True)
        print(f"<!-- {label}: {time.perf_counter() - start:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
