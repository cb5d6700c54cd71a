"""convex (with and without its restart) and nlp under keep-out (``hard_threats = true``),
for docs/performance.md: per scenario and horizon, the runs that entered a threat's
radius, the platform-steps inside, the plans that used a slack, the restarts, the
closest approach to a threat centre and the MSE at the last step.  ``walled-target`` is
threat-corridor with its threats moved beside the emitter (two keep-out circles that
touch and overlap the clearance circle: a pocket west of the target).

    python docs/scripts/convex_keep_out.py SCENARIO,SCENARIO,... SEEDS
"""

import sys
import time

import numpy as np

from compare import simulate
from compare.run.blas import single_threaded_blas
from models import load_scenario
from models.scenario_files import scenario_from_dict, scenario_to_dict
from planners import make_planner

CONFIGS = [("convex", {}), ("convex", {"restart": False}), ("nlp", {})]


def walled():
    data = scenario_to_dict(load_scenario("threat-corridor"))
    data["threats"] = [{"center_m": [8500.0, 1000.0], "kappa_m2": 1e6}, {"center_m": [8500.0, -1000.0], "kappa_m2": 1e6}]
    return scenario_from_dict({**data, "name": "walled-target"})


def main(names, seeds, configs=CONFIGS) -> None:
    for name in names:
        scenario = walled() if name == "walled-target" else load_scenario(name)
        for horizon in (5, 10):
            for planner, extra in configs:
                start, inside, steps_inside, slack, restarts, closest, mse = time.perf_counter(), 0, 0, 0, 0, [], []
                for seed in seeds:
                    run = simulate(scenario, make_planner(planner, horizon=horizon, hard_threats=True, **extra),
                                   seed=seed)
                    entered = run.threats_inside()
                    inside += bool(entered.any())
                    steps_inside += int(entered.sum())
                    slack += int(run.slack_used().sum())
                    restarts += sum(bool(d.get("restarted")) for d in run.diagnostics)
                    closest.append(np.nanmin(run.min_threat_distance_m()))
                    mse.append(run.sq_err[-1])
                label = planner + "".join(f" {k}={v}" for k, v in extra.items())
                print(f"{name:15s} H={horizon:2d} {label:22s} runs inside {inside:2d}/{len(seeds)}  platform-steps "
                      f"inside {steps_inside:4d}  slack plans {slack:4d}  restarts {restarts:4d}  closest "
                      f"{min(closest):7.1f} m  MSE(K) {np.mean(mse):9.2f} m^2  ({time.perf_counter() - start:.0f} s)",
                      flush=True)


if __name__ == "__main__":
    single_threaded_blas()
    main(sys.argv[1].split(","), range(int(sys.argv[2])))
