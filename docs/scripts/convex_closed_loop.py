"""The convex planner's plan time against the NLP planner's in closed loop, for
docs/performance.md: paper-a, H = 1, 5, 10, 20, seeds 0..SEEDS-1, 200 steps, both with
their defaults, the two run alternately seed by seed; the summed plan times and ratios.

    python docs/scripts/convex_closed_loop.py SEEDS
"""

import sys

from compare import simulate
from models import load_scenario
from planners import make_planner


def main(seeds: int) -> None:
    scenario = load_scenario("paper-a")
    total = {"nlp": 0.0, "convex": 0.0}
    for horizon in (1, 5, 10, 20):
        spent = {"nlp": 0.0, "convex": 0.0}
        for seed in range(seeds):
            for name in spent:
                run = simulate(scenario, make_planner(name, horizon=horizon), seed=seed, steps=200)
                spent[name] += float(run.plan_time_s.sum())
        print(f"H={horizon}: nlp {spent['nlp']:.1f} s, convex {spent['convex']:.1f} s, "
              f"ratio {spent['convex'] / spent['nlp']:.2f}", flush=True)
        for name in total:
            total[name] += spent[name]
    print(f"summed over H: nlp {total['nlp']:.1f} s, convex {total['convex']:.1f} s, "
          f"ratio {total['convex'] / total['nlp']:.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]))
