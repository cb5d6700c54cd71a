"""Gordon, Salmond & Smith (1993), the bootstrap filter's bearings-only example
(``gordon-1993``): our EKF and Stone Soup's particle filter (``stonesoup-pf``) on the
same truth and bearings, seed by seed, as docs/published.md quotes them.

    python docs/scripts/gordon_1993.py --seeds 0:100 --particles 5000

Prints, per filter, the RMSE of the position at a few steps, the share of runs whose
position error at the last step exceeds ``--divergence-m``, the mean NEES of the
position at the last step, and the paired difference of the squared errors at the last
step (the EKF's less the particle filter's, a 95% normal interval over the seeds).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from compare.simulate import simulate_batch
from models import load_scenario
from planners import make_planner

STEPS_SHOWN = (0, 5, 10, 15, 20, 23)


def runs_of(scenario, estimator: str, seeds, options: dict):
    """The runs of ``seeds`` with ``estimator``; the observer is fixed (``straight`` at 1e-9 m/s)."""
    planners = [make_planner("straight") for _ in seeds]
    return simulate_batch(scenario, planners, seeds, estimator=estimator, estimator_options=options)


def position_nees(run, k: int) -> float:
    """The position NEES at step ``k``: the error against the filter's position covariance."""
    e = (run.estimate[k] - run.truth[k])[[0, 2]]
    P = run.covariance[k][np.ix_([0, 2], [0, 2])]
    return float(e @ np.linalg.solve(P, e))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:100", help="a half-open range A:B")
    parser.add_argument("--particles", type=int, default=5000)
    parser.add_argument("--divergence-m", type=float, default=1000.0)
    args = parser.parse_args(argv)
    lo, hi = (int(v) for v in args.seeds.split(":"))
    seeds = list(range(lo, hi))
    scenario = load_scenario("gordon-1993")
    last = scenario.steps
    sq = {}
    for name, options in (("ekf", {}), ("stonesoup-pf", {"particles": args.particles})):
        runs = runs_of(scenario, name, seeds, options)
        errors = np.array([r.sq_err for r in runs])  # (S, K+1), m^2
        sq[name] = errors[:, last]
        rmse = {k: math.sqrt(errors[:, k].mean()) for k in STEPS_SHOWN}
        diverged = np.mean(np.sqrt(errors[:, last]) > args.divergence_m)
        nees = np.mean([position_nees(r, last) for r in runs])
        print(f"{name:13s} RMSE (m) " + "  ".join(f"k={k}: {v:8.1f}" for k, v in rmse.items())
              + f"  diverged {100 * diverged:.0f}%  NEES {nees:.2f} (2 if consistent)")
    d = sq["ekf"] - sq["stonesoup-pf"]
    half = 1.96 * d.std(ddof=1) / math.sqrt(len(d))
    print(f"paired sq. error at k = {last}, ekf - stonesoup-pf: {d.mean():.4g} [{d.mean() - half:.4g}, "
          f"{d.mean() + half:.4g}] m^2 over {len(seeds)} seeds")


if __name__ == "__main__":
    main()
