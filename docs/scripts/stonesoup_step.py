"""The cost of a step (update, belief, predict) of our EKF and of Stone Soup's filters
(the stonesoup extra), for docs/stonesoup.md: the bearings and positions of greedy
paper-a runs replayed to each filter in turn, round by round; the median per run-step
and its ratio to the EKF's.  The particle filter is timed with its default move (all
bearings) and with Stone Soup's (``move=stonesoup``).  Our EKF filters the runs in one batch; Stone Soup's
filters take them one by one.

    python docs/scripts/stonesoup_step.py [--runs 4] [--steps 200] [--rounds 3]
"""

import argparse
import statistics
import time

import numpy as np

from compare.simulate import measured_bearings, simulate
from models import load_scenario
from models.estimators import make_estimator, stonesoup_estimator_names
from planners import make_planner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    scenario = load_scenario("paper-a")
    runs = [simulate(scenario, make_planner("greedy"), seed=s, steps=args.steps) for s in range(args.runs)]
    z = np.stack([measured_bearings(r) for r in runs])
    positions = np.stack([r.positions for r in runs])
    filters = {name: (name, {}) for name in ["ekf"] + stonesoup_estimator_names()}
    filters["stonesoup-pf move=stonesoup"] = ("stonesoup-pf", {"move": "stonesoup"})
    names = list(filters)
    times = {name: [] for name in names}
    for _ in range(args.rounds):
        for name in names:
            est = make_estimator(filters[name][0], scenario, **filters[name][1])
            state = est.start(list(range(args.runs)))
            start = time.perf_counter()
            for k in range(args.steps + 1):
                state = est.update(state, z[:, k], positions[:, k])
                est.belief(state)
                state = est.predict(state)
            times[name].append((time.perf_counter() - start) / ((args.steps + 1) * args.runs))
    base = statistics.median(times["ekf"])
    for name in names:
        m = statistics.median(times[name])
        print(f"| {name} | {m * 1e3:.3f} | {m / base:.1f}x |")


if __name__ == "__main__":
    main()
