"""The real-time iteration with HPIPM in closed loop, for docs/performance.md: two
configurations of ``nlp_side_by_side.CONFIGS`` flown on the same seeds (each
seed's noise the same for both), the paired difference of the squared position error at
the steps asked, its mean (an MSE difference) and 95% interval over the seeds.

    python docs/scripts/rti_hpipm_closed_loop.py SCENARIO[,SCENARIO] H SEEDS STEP[,STEP] A B
"""

import sys

import numpy as np
from scipy import stats
from nlp_side_by_side import CONFIGS, configured

from compare import simulate
from models import load_scenario
from planners import FALLBACK, make_planner


def main(scenarios, horizon: int, seeds: int, steps, a: str, b: str) -> None:
    for name in scenarios:
        scenario = load_scenario(name)
        errors, fallbacks = {a: [], b: []}, {a: 0, b: 0}
        for seed in range(seeds):
            for label in (a, b) if seed % 2 == 0 else (b, a):
                planner_name, options, _ = CONFIGS[label]
                with configured(label, scenario) as own:
                    run = simulate(own, make_planner(planner_name, horizon=horizon, **options), seed=seed,
                                   steps=max(steps))
                errors[label].append(run.sq_err)
                fallbacks[label] += sum(status == FALLBACK for status in run.statuses)
        for k in steps:
            d = np.array([x[k] for x in errors[a]]) - np.array([x[k] for x in errors[b]])
            half = stats.t.ppf(0.975, seeds - 1) * d.std(ddof=1) / np.sqrt(seeds)
            mse_b = np.mean([x[k] for x in errors[b]])
            print(f"{name} H={horizon} k={k}: MSE({a}) - MSE({b}) = {d.mean():.4g} [{d.mean() - half:.4g}, "
                  f"{d.mean() + half:.4g}] m^2 over {seeds} seeds (MSE({b}) {mse_b:.4g} m^2); fallbacks {fallbacks}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1].split(","), int(sys.argv[2]), int(sys.argv[3]), [int(v) for v in sys.argv[4].split(",")],
         sys.argv[5], sys.argv[6])
