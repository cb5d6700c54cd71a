"""The nlp planner's options side by side on the bench's replayed requests, for
docs/performance.md: the start search on and off; the real-time iteration with HPIPM
directly or through CasADi, in its default mode or in speed mode to 1e-8.  The greedy
paper-a run's requests (``bench_scenario(N)``, seed 0), each configuration planning
request k before any plans k + 1 (the order rotating, so all see the same load), each
warm-started from its own last plan as in closed loop.  Per configuration: the cold
first step, the warm median, the mean and p95 over every step
(``compare.bench.steps.step_summary``), the fallbacks, the largest violation, the
solver's iterations on the cold step and the warm steps' median, the far steps, and the
mean's ratio to the first configuration's; for a real-time iteration, where its steps'
time went (the nlp diagnostics' ``casadi_s``, ``convexify_s``, ``qp_s``,
``qp_solver_s``) and HPIPM's iterations.

    python docs/scripts/nlp_side_by_side.py N,N H,H STEPS CONFIG[,CONFIG...] [REPLAY]

CONFIG names one of ``CONFIGS`` (the first one is the ratios' base); REPLAY ``greedy``
(default) or ``nlp``: the default nlp planner's own closed loop at each horizon (as
``aoa-compare bench frameworks --replay nlp``)."""

import contextlib
import sys

import numpy as np
from alternating import plan_alternately

from compare.bench.frameworks import violation
from compare.bench.steps import step_summary
from compare.testing import bench_scenario, replayed_requests
from planners import FALLBACK, make_planner
from planners.rti import RealTimeIteration

RTI = {"transcription": "multiple", "solver": "sqp", "qp_solver": "hpipm"}
# HPIPM's options in its speed mode to 1e-8, in place of the default speed_abs to 1e-6
SPEED = {"mode": "speed", "inf": 1e4, "iter_max": 100, "tol_stat": 1e-8, "tol_eq": 1e-8, "tol_ineq": 1e-8,
         "tol_comp": 1e-8}
# label -> (planner, options, HPIPM's options in place of RealTimeIteration.QP_OPTIONS' or None)
CONFIGS = {"search-on": ("nlp", {"start_search": True}, None), "search-off": ("nlp", {"start_search": False}, None),
           "rti-direct": ("nlp", RTI, None), "rti-casadi": ("nlp", {**RTI, "hpipm_interface": "casadi"}, None),
           "rti-direct-speed": ("nlp", RTI, SPEED),
           "rti-casadi-speed": ("nlp", {**RTI, "hpipm_interface": "casadi"}, SPEED)}


@contextlib.contextmanager
def configured(label: str, scenario):
    """The scenario to reset ``label``'s planner on: ``scenario`` itself, or with HPIPM
    options of its own a renamed copy (the problem cache's key: a problem of its own),
    ``RealTimeIteration.QP_OPTIONS`` holding them meanwhile."""
    hpipm = CONFIGS[label][2]
    if hpipm is None:
        yield scenario
        return
    saved = RealTimeIteration.QP_OPTIONS
    RealTimeIteration.QP_OPTIONS = {**saved, "hpipm": hpipm}
    try:
        yield scenario.replace(name=f"{scenario.name} ({label})")
    finally:
        RealTimeIteration.QP_OPTIONS = saved


def build(label: str, horizon: int, scenario):
    """The planner of ``label`` reset on ``scenario`` (``configured``)."""
    name, options, _ = CONFIGS[label]
    planner = make_planner(name, horizon=horizon, **options)
    with configured(label, scenario) as own:
        planner.reset(own)
    return planner


def main(counts, horizons, steps: int, labels, replay: str = "greedy") -> None:
    for n in counts:
        scenario = bench_scenario(n)
        for horizon in horizons:
            requests = replayed_requests(replay, scenario, steps, **({"horizon": horizon} if replay == "nlp" else {}))
            planners = {label: build(label, horizon, scenario) for label in labels}
            times, parts, plans = ({k: [] for k in labels} for _ in range(3))
            plan_alternately(planners, requests, times, parts, plans=plans)
            base = np.mean(times[labels[0]])
            for label in labels:
                s, p = step_summary(times[label]), plans[label]
                its = [q.iterations for q in p]
                far = sum(bool(q.diagnostics.get("far_step")) for q in p[1:])
                worst = max((violation(r, q.planned_positions_m) for r, q in zip(requests, p)
                             if q.status != FALLBACK and q.planned_positions_m is not None), default=0.0)
                print(f"{replay} N={n} H={horizon} {label:16s} cold {s['cold_ms']:8.1f} median {s['median_ms']:7.1f} "
                      f"mean {s['mean_ms']:7.1f} p95 {s['p95_ms']:8.1f} ms  mean/{labels[0]} "
                      f"{np.mean(times[label]) / base:.2f}  fallbacks {sum(q.status == FALLBACK for q in p)}  "
                      f"violation {worst:.1e}  iterations cold {its[0]} warm median {np.median(its[1:]):.0f} "
                      f"max {max(its[1:])}  far steps {far}  start {p[0].diagnostics.get('first_guess')}",
                      flush=True)
                if "qp_s" in p[0].diagnostics:  # a real-time iteration: where its steps' time went
                    shares = {k: sum(q.diagnostics[k] for q in p) / sum(times[label])
                              for k in ("casadi_s", "convexify_s", "qp_s", "qp_solver_s")}
                    qp_iterations = [q.diagnostics.get("qp_iterations", 0) for q in p]
                    print(f"    time: CasADi {shares['casadi_s']:.0%}, convexification {shares['convexify_s']:.0%}, "
                          f"QP {shares['qp_s']:.0%} (HPIPM's solve {shares['qp_solver_s']:.0%}), the rest "
                          f"{1 - shares['casadi_s'] - shares['convexify_s'] - shares['qp_s']:.0%}; HPIPM iterations "
                          f"median {np.median(qp_iterations):.0f}", flush=True)


if __name__ == "__main__":
    main([int(v) for v in sys.argv[1].split(",")], [int(v) for v in sys.argv[2].split(",")], int(sys.argv[3]),
         sys.argv[4].split(","), *sys.argv[5:6])
