"""A planner's step with BLAS on one thread against OpenBLAS's default thread count, for
docs/performance.md: two instances of one planner on the replayed requests of a greedy
paper-a run with N platforms, alternating request by request in one process; the median
step of each, their ratio and the largest difference between their plans.

    python docs/scripts/blas_threads.py N H STEPS PLANNER [OPTION=VALUE ...]
"""
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits
from compare.testing import bench_scenario, replayed_requests
from planners import make_planner

N, H, steps, name = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
opts = dict(o.split("=") for o in sys.argv[5:])
opts = {k: (int(v) if v.isdigit() else v) for k, v in opts.items()}
s = bench_scenario(N)
reqs = replayed_requests("greedy", s, steps)
planners = {m: make_planner(name, horizon=H, **opts) for m in ("default", "one")}
for p in planners.values():
    p.reset(s, seed=0)
times = {m: [] for m in planners}
plans = {m: [] for m in planners}
for i, r in enumerate(reqs):
    order = ("default", "one") if i % 2 == 0 else ("one", "default")
    for m in order:
        ctx = threadpool_limits(1) if m == "one" else threadpool_limits(None)
        with ctx:
            t = time.perf_counter(); plan = planners[m].plan(r); times[m].append(time.perf_counter() - t)
        plans[m].append(np.asarray(plan.headings_rad))
d = max(float(np.max(np.abs(a - b))) for a, b in zip(plans["default"], plans["one"]))
med = {m: 1e3 * np.median(v[1:]) for m, v in times.items()}
print(f"{name} {opts} N={N} H={H}: median ms default {med['default']:.1f}, one thread {med['one']:.1f}, ratio {med['one']/med['default']:.2f}; largest plan difference {d:.1e} rad")
