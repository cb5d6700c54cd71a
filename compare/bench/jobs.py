"""Wall time of ``aoa-compare run`` with ``--jobs 1`` against ``--jobs N`` (a benchmark, never a test).

    python -m compare.bench.jobs [--suite paper] [--planners greedy] [--jobs 2] [--repeats 5]

Each repeat runs the whole command in a fresh interpreter (start-up, imports,
the runs, runs.csv and metrics.csv: what a user waits for), into a new
folder, once with one job and once with N, alternating so that a change of
the machine's speed hits both; the speed-up is the ratio of the medians.

A virtual machine's cores are not always all its own, and no speed-up of
ours can exceed what the machine gives.  Two readings of it are printed:
the hypervisor's *steal* time during each run (``/proc/stat``, Linux: CPU
time the machine wanted and did not get), and after each pair the machine's
own throughput: a closed-loop batch run alone and as N copies at once,
N x (time alone) / (mean time together).  docs/performance.md has the readings.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time


def _cpu_jiffies() -> tuple[int, int] | None:
    """(steal, total) CPU time of the machine so far, in clock ticks; None off Linux."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(v) for v in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    return fields[7], sum(fields)


def timed_run(suite: str, planners: str | None, jobs: int) -> tuple[float, float | None]:
    """One ``aoa-compare run`` in a new process, into a new folder: its wall time (s) and
    the share of the machine's CPU time stolen by the hypervisor meanwhile (None if unknown)."""
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, "-m", "compare", "run", suite, "--out", os.path.join(folder, "out"),
                   "--jobs", str(jobs)] + (["--planners", planners] if planners else [])
        before = _cpu_jiffies()
        start = time.perf_counter()
        done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - start
        if done.returncode != 0:  # the suite's own one-line error, as the command printed it
            lines = done.stderr.strip().splitlines()
            raise SystemExit(lines[-1] if lines else f"aoa-compare run exited with status {done.returncode}")
        after = _cpu_jiffies()
    if before is None or after is None or after[1] == before[1]:
        return wall, None
    return wall, (after[0] - before[0]) / (after[1] - before[1])


_PROBE = ("import sys, time; import compare.simulate; from models import load_scenario; "
          "from planners import make_planner; cs = sys.modules['compare.simulate']; "
          "s = load_scenario('paper-a'); t = time.perf_counter(); "
          "cs.simulate_batch(s, [make_planner('greedy') for _ in range(50)], list(range(50)), steps=200); "
          "print(time.perf_counter() - t)")


def machine_throughput(copies: int) -> float:
    """How many times the work of one process ``copies`` processes get done at once (at most
    ``copies``): a 50-run batch of greedy on paper-a alone, then ``copies`` of it together."""
    def run(n):
        procs = [subprocess.Popen([sys.executable, "-c", _PROBE], stdout=subprocess.PIPE, text=True)
                 for _ in range(n)]
        return [float(p.communicate()[0]) for p in procs]

    alone = run(1)[0]
    return copies * alone / statistics.mean(run(copies))


def speedup(suite: str = "paper", planners: str | None = "greedy", jobs: int = 2, repeats: int = 5) -> dict:
    """Median wall times (s) of ``--jobs 1`` and ``--jobs N`` over ``repeats`` alternating pairs,
    with each run's steal share and the machine's throughput after each pair."""
    runs, machine = {1: [], jobs: []}, []
    for _ in range(repeats):
        for n in (1, jobs):
            runs[n].append(timed_run(suite, planners, n))
        machine.append(machine_throughput(jobs))
    t1 = statistics.median(w for w, _ in runs[1])
    tn = statistics.median(w for w, _ in runs[jobs])
    return {"jobs1_s": t1, "jobsN_s": tn, "speedup": t1 / tn, "serial": runs[1], "parallel": runs[jobs],
            "pairs": [a[0] / b[0] for a, b in zip(runs[1], runs[jobs])], "machine": machine}


def _show(runs) -> str:
    return ", ".join(f"{w:.2f}" + ("" if s is None else f" ({100 * s:.0f}%)") for w, s in runs)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m compare.bench.jobs", description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="paper")
    parser.add_argument("--planners", default="greedy", help="comma-separated; '' for every planner")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.jobs < 2:
        parser.error(f"--repeats must be at least 1 and --jobs at least 2 (got {args.repeats} and {args.jobs})")
    r = speedup(args.suite, args.planners or None, args.jobs, args.repeats)
    print(f"aoa-compare run {args.suite}" + (f" --planners {args.planners}" if args.planners else "")
          + f", {args.repeats} alternating pairs; wall time in s (the hypervisor's steal share):")
    print(f"  --jobs 1        median {r['jobs1_s']:.2f}  ({_show(r['serial'])})")
    print(f"  --jobs {args.jobs:<8d} median {r['jobsN_s']:.2f}  ({_show(r['parallel'])})")
    print(f"  speed-up {r['speedup']:.2f}x  (pair by pair: {', '.join(f'{x:.2f}' for x in r['pairs'])})")
    print(f"  the machine: {args.jobs} processes at once did {statistics.median(r['machine']):.2f}x the work of one"
          f" (after each pair: {', '.join(f'{x:.2f}' for x in r['machine'])})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
