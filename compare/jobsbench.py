"""Wall time of ``aoa-compare run`` with ``--jobs 1`` against ``--jobs N`` (a benchmark, never a test).

    python -m compare.jobsbench [--suite paper] [--planners greedy] [--jobs 2] [--repeats 5]

Each repeat runs the whole command in a fresh interpreter (start-up, imports,
the runs, runs.csv and metrics.csv: what a user waits for), into a new
folder, once with one job and once with N, alternating so that a change of
the machine's speed hits both; the speed-up is the ratio of the medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time


def wall_time_s(suite: str, planners: str | None, jobs: int) -> float:
    """One ``aoa-compare run`` in a new process, into a new folder; its wall time."""
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, "-m", "compare", "run", suite, "--out", os.path.join(folder, "out"),
                   "--jobs", str(jobs)] + (["--planners", planners] if planners else [])
        start = time.perf_counter()
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - start


def speedup(suite: str = "paper", planners: str | None = "greedy", jobs: int = 2, repeats: int = 5) -> dict:
    """Median wall times (s) of ``--jobs 1`` and ``--jobs N`` over ``repeats`` alternating pairs."""
    serial, parallel, loads = [], [], []
    for _ in range(repeats):
        serial.append(wall_time_s(suite, planners, 1))
        parallel.append(wall_time_s(suite, planners, jobs))
        loads.append(os.getloadavg()[0])
    t1, tn = statistics.median(serial), statistics.median(parallel)
    return {"jobs1_s": t1, "jobsN_s": tn, "speedup": t1 / tn, "serial_s": serial, "parallel_s": parallel,
            "load": loads}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m compare.jobsbench", description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="paper")
    parser.add_argument("--planners", default="greedy", help="comma-separated; '' for every planner")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    r = speedup(args.suite, args.planners or None, args.jobs, args.repeats)
    print(f"aoa-compare run {args.suite}" + (f" --planners {args.planners}" if args.planners else "")
          + f", {args.repeats} alternating pairs (load {min(r['load']):.2f}-{max(r['load']):.2f}):")
    print(f"  --jobs 1        median {r['jobs1_s']:.2f} s  ({', '.join(f'{t:.2f}' for t in r['serial_s'])})")
    print(f"  --jobs {args.jobs:<8d} median {r['jobsN_s']:.2f} s  ({', '.join(f'{t:.2f}' for t in r['parallel_s'])})")
    print(f"  speed-up {r['speedup']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
