"""Wall time of ``aoa-compare run`` with ``--jobs 1`` against ``--jobs N`` (a benchmark, never a test).

    python -m compare.jobsbench [--suite paper] [--planners greedy] [--jobs 2] [--repeats 5]

Each repeat runs the whole command in a fresh interpreter (start-up, imports,
the runs, runs.csv and metrics.csv: what a user waits for), into a new
folder, once with one job and once with N, alternating so that a change of
the machine's speed hits both; the speed-up is the ratio of the medians.

Beside it, what the machine itself gives: the same closed-loop batch run
alone and as N copies at once (``machine_throughput``).  A shared virtual
machine does not always run N processes at N times the speed of one (seen
here: from 1.95 down to 1.2 for two), and no speed-up of ours can exceed it.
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


_PROBE = ("import sys, time; import compare.simulate; from models import load_scenario; "
          "from planners import make_planner; cs = sys.modules['compare.simulate']; "
          "s = load_scenario('paper-b'); t = time.perf_counter(); "
          "cs.simulate_batch(s, [make_planner('greedy') for _ in range(25)], list(range(25)), steps=100); "
          "print(time.perf_counter() - t)")


def machine_throughput(copies: int = 2) -> float:
    """How many times the work of one process ``copies`` processes get done at once:
    ``copies x`` (time alone) / (mean time of each copy run together)."""
    def run(n):
        procs = [subprocess.Popen([sys.executable, "-c", _PROBE], stdout=subprocess.PIPE, text=True)
                 for _ in range(n)]
        return [float(p.communicate()[0]) for p in procs]

    alone = run(1)[0]
    together = statistics.mean(run(copies))
    return copies * alone / together


def speedup(suite: str = "paper", planners: str | None = "greedy", jobs: int = 2, repeats: int = 5) -> dict:
    """Median wall times (s) of ``--jobs 1`` and ``--jobs N`` over ``repeats`` alternating pairs."""
    serial, parallel, machine, loads = [], [], [], []
    for _ in range(repeats):
        serial.append(wall_time_s(suite, planners, 1))
        parallel.append(wall_time_s(suite, planners, jobs))
        machine.append(machine_throughput(jobs))
        loads.append(os.getloadavg()[0])
    t1, tn = statistics.median(serial), statistics.median(parallel)
    return {"jobs1_s": t1, "jobsN_s": tn, "speedup": t1 / tn, "serial_s": serial, "parallel_s": parallel,
            "pairs": [a / b for a, b in zip(serial, parallel)], "machine": machine, "load": loads}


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
    print(f"  speed-up {r['speedup']:.2f}x  (pair by pair: {', '.join(f'{x:.2f}' for x in r['pairs'])})")
    print(f"  the machine: {args.jobs} processes at once do {statistics.median(r['machine']):.2f}x the work of one"
          f" ({', '.join(f'{x:.2f}' for x in r['machine'])})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
