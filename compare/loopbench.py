"""The closed loop's own cost per step against the planner's (a benchmark, never a test).

    python -m compare.loopbench [--planner greedy] [--scenario paper-a] [--seeds 10] [--steps 200]

Per step: the planner (``plan_time_s``, timed inside the loop), the rest of
the loop (truth, bearings, EKF, safety layer, bookkeeping, the posterior CRLB
and geometry bound of the run), and writing the run to a suite's store (tidy
rows, CSV text, atomic write).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from models import load_scenario
from planners import make_planner

from .results import csv_text, run_rows, write_atomic
from .simulate import simulate


def loop_cost(planner: str = "greedy", scenario: str = "paper-a", seeds: int = 10, steps: int = 200) -> dict:
    s = load_scenario(scenario)
    simulate(s, make_planner(planner), seed=0, steps=10)  # warm up
    plan, loop, write = [], [], []
    with tempfile.TemporaryDirectory() as folder:
        for seed in range(seeds):
            start = time.perf_counter()
            run = simulate(s, make_planner(planner), seed=seed, steps=steps)
            total = time.perf_counter() - start
            plan.append(run.plan_time_s.sum())
            loop.append(total - run.plan_time_s.sum())
            start = time.perf_counter()
            write_atomic(Path(folder) / f"{seed}.csv", csv_text(run_rows(run)))
            write.append(time.perf_counter() - start)
    per_step = {name: float(np.median(v)) / steps * 1e6 for name, v in
                (("plan_us", plan), ("loop_us", loop), ("write_us", write))}
    per_step["ratio"] = (per_step["loop_us"] + per_step["write_us"]) / per_step["plan_us"]
    return per_step


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m compare.loopbench", description=__doc__.splitlines()[0])
    parser.add_argument("--planner", default="greedy")
    parser.add_argument("--scenario", default="paper-a")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args(argv)
    r = loop_cost(args.planner, args.scenario, args.seeds, args.steps)
    print(f"{args.scenario} / {args.planner}, {args.seeds} runs of {args.steps} steps, per step (median run):")
    print(f"  planner {r['plan_us']:8.1f} us")
    print(f"  loop    {r['loop_us']:8.1f} us  (truth, bearings, EKF, safety layer, bookkeeping, bounds)")
    print(f"  writing {r['write_us']:8.1f} us  (tidy rows, CSV, atomic write)")
    print(f"  loop + writing = {r['ratio']:.2f} x the planner")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
