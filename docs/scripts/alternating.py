"""The one side-by-side loop of the docs' measurement scripts: planners asked the same
replayed requests in one process, every planner planning request k before any plans
k + 1, the order rotating, so that all of them see the same load."""

import time


def plan_alternately(planners: dict, requests, times: dict, parts: dict, headings: dict | None = None,
                     plans: dict | None = None) -> None:
    """Plan ``requests`` with each of ``planners`` (label -> planner) in turn; append to
    ``times[label]`` each step's seconds, to ``parts[label]`` its ``[linearise, modelling,
    solver, whole]`` seconds (from the plan's diagnostics), and, with ``headings``, to
    ``headings[label]`` the planned headings, with ``plans``, to ``plans[label]`` the plans."""
    labels = list(planners)
    for i, request in enumerate(requests):
        for label in labels[i % len(labels):] + labels[:i % len(labels)]:
            start = time.perf_counter()
            plan = planners[label].plan(request)
            elapsed = time.perf_counter() - start
            d = plan.diagnostics
            times[label].append(elapsed)
            parts[label].append([d.get("linearise_s", 0.0), d.get("modelling_s", 0.0), d.get("solver_s", 0.0),
                                 elapsed])
            if headings is not None:
                headings[label].append(plan.headings_rad)
            if plans is not None:
                plans[label].append(plan)
