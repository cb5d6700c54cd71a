"""The convex planner against IPOPT, for docs/performance.md: the replayed requests of a
greedy paper-a run (N platforms; qp3 is the default, curvature "first"), every planner planning request k before any plans
k + 1 (the order rotating, so all see the same load), REPEATS times; the median step,
its ratio to IPOPT's, the shares of linearisation, modelling layer and solver, and the
largest heading difference between the two backends.

    python docs/scripts/convex_side_by_side.py N H STEPS REPEATS [LABEL,LABEL,...]
"""

import sys

import numpy as np
from alternating import plan_alternately

from compare.testing import bench_scenario, replayed_requests
from planners import make_planner

CONFIGS = {"ipopt": ("nlp", {}), "qp1 clarabel": ("convex", {"iterations": 1}),
           "qp1 cvxpy": ("convex", {"iterations": 1, "backend": "cvxpy"}),
           "qp3 clarabel": ("convex", {}), "qp3 cvxpy": ("convex", {"backend": "cvxpy"}),
           "qp3 exact clarabel": ("convex", {"curvature": "exact"}),
           "qp3 exact cvxpy": ("convex", {"curvature": "exact", "backend": "cvxpy"}),
           "qp2 clarabel": ("convex", {"iterations": 2}),
           "qp1 condensed": ("convex", {"iterations": 1, "subproblem": "condensed"}),
           "qp1 lifted": ("convex", {"iterations": 1, "subproblem": "lifted"}),
           "qp1 lifted cvxpy": ("convex", {"iterations": 1, "subproblem": "lifted", "backend": "cvxpy"})}


def main(n: int, horizon: int, steps: int, repeats: int, only=None) -> None:
    configs = {k: v for k, v in CONFIGS.items() if not only or k in only or k == "ipopt"}
    scenario = bench_scenario(n)
    requests = replayed_requests("greedy", scenario, steps)
    times, parts, headings = ({k: [] for k in configs} for _ in range(3))
    for repeat in range(repeats):
        planners = {label: make_planner(name, horizon=horizon, **options) for label, (name, options) in configs.items()}
        for planner in planners.values():
            planner.reset(scenario)
        plan_alternately(planners, requests, times, parts, headings if repeat == 0 else None)
    base = np.median(times["ipopt"])
    for label in configs:
        share = np.sum(parts[label], axis=0)
        if "qp1 condensed" in configs and label == "qp1 lifted":
            print(f"N={n} H={horizon} qp1 lifted / qp1 condensed, median step: "
                  f"{np.median(times['qp1 lifted']) / np.median(times['qp1 condensed']):.2f}")
        print(f"N={n} H={horizon} {label:14s} median {1e3 * np.median(times[label]):7.2f} ms  "
              f"ratio/ipopt {np.median(times[label]) / base:.2f}  linearise {share[0] / share[3]:.0%} "
              f"modelling {share[1] / share[3]:.0%} solver {share[2] / share[3]:.0%}")
    for a, b in (("qp1 clarabel", "qp1 cvxpy"), ("qp3 clarabel", "qp3 cvxpy"), ("qp3 exact clarabel", "qp3 exact cvxpy"),
                 ("qp3 clarabel", "qp3 exact clarabel"), ("qp3 clarabel", "qp2 clarabel"),
                 ("qp1 lifted", "qp1 lifted cvxpy")):
        if a in headings and b in headings:
            largest = max(np.abs(x - y).max() for x, y in zip(headings[a], headings[b]))
            print(f"largest heading difference, {a} against {b}: {largest:.2e} rad")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:5]), sys.argv[5].split(",") if len(sys.argv) > 5 else None)
