"""Doğançay (2012) on its own scenario (``dogancay-2012``): the angular separation of the
UAVs as seen from the emitter, which the paper reports settling towards 60 and 120 deg,
for docs/published.md.

    python docs/scripts/dogancay_2012.py --seeds 0:200 --steps 15,30

For each planner and step: the three pairwise separations of the lines of sight from the
true emitter to the UAVs (as lines, modulo 180 deg, in [0, 90]: what the Fisher
information sees), sorted, as the mean and the 10th-90th percentiles over the seeds.  The
D-optimal geometry of three UAVs at equal range has its lines 60 deg apart (the UAVs 60
and 120 deg apart in direction): 60, 60, 60 here.
"""

from __future__ import annotations

import argparse

import numpy as np

from compare.simulate import simulate_batch
from models import load_scenario
from planners import make_planner

PLANNERS = (("greedy", {}), ("greedy-logdet", {"objective": "logdet"}), ("straight", {}))


def separations_deg(positions, target_xy) -> np.ndarray:
    """Sorted pairwise separations (S, 3) of three lines of sight, modulo 180 deg."""
    d = positions - target_xy  # (S, 3, 2)
    a = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    pairs = [np.abs((a[:, i] - a[:, j] + 90.0) % 180.0 - 90.0) for i, j in ((0, 1), (1, 2), (0, 2))]
    return np.sort(np.stack(pairs, axis=1), axis=1)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:200")
    parser.add_argument("--steps", default="15,30")
    args = parser.parse_args(argv)
    lo, hi = (int(v) for v in args.seeds.split(":"))
    steps = [int(k) for k in args.steps.split(",")]
    scenario = load_scenario("dogancay-2012")
    seeds = list(range(lo, hi))
    target = np.asarray(scenario.target_state0, dtype=float)[[0, 2]]
    for label, options in PLANNERS:
        name = label.split("-")[0]
        runs = simulate_batch(scenario, [make_planner(name, **options) for _ in seeds], seeds, steps=max(steps))
        for k in steps:
            sep = separations_deg(np.array([r.positions[k] for r in runs]), target)
            lo10, hi90 = np.percentile(sep, [10, 90], axis=0)
            cells = ", ".join(f"{m:.0f} [{a:.0f}, {b:.0f}]" for m, a, b in zip(sep.mean(0), lo10, hi90))
            print(f"{label:14s} k = {k:2d}: separations (deg) {cells}")


if __name__ == "__main__":
    main()
