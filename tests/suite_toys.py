"""Toy planners for the suite tests (``suite_toys:Class``; this folder must be on the path).

They are cheap and independent of which real planners are registered.
"""

from dataclasses import dataclass

from planners import Plan
from planners.greedy import GreedyPlanner


class LookaheadToy(GreedyPlanner):
    """Greedy's heading turned by ``0.05 (H - 1)`` rad: a planner with a horizon whose
    results differ from one horizon to the next."""

    name = "lookahead-toy"
    description = "greedy, turned by 0.05 (H - 1) rad (tests only)"

    @dataclass(frozen=True)
    class Options:
        horizon: int = 3
        gradient: str = "fd"
        objective: str = "mse"
        fail_seed: int = -1  # reset raises on this seed
        fail_horizon: int = -1  # reset raises on every seed at this horizon

    def reset(self, scenario, seed: int = 0) -> None:
        if seed == self.options.fail_seed:
            raise RuntimeError(f"toy failure on seed {seed}")
        if self.options.horizon == self.options.fail_horizon:
            raise RuntimeError(f"toy failure at horizon {self.options.horizon}")
        super().reset(scenario, seed)

    def plan(self, request) -> Plan:
        plan = super().plan(request)
        return Plan(plan.headings_rad + 0.05 * (self.options.horizon - 1), plan.status, plan.objective,
                    iterations=1)


class SlowToy(GreedyPlanner):
    """Greedy that sleeps a little each step: runs long enough to be interrupted."""

    name = "slow-toy"
    description = "greedy with a 4 ms sleep per step (tests only)"

    def plan(self, request) -> Plan:
        import time

        time.sleep(0.004)
        return super().plan(request)


class BadToy(GreedyPlanner):
    """Greedy, except on seed ``seed`` at step ``step``, where it does what ``bad`` says:
    ``objective`` (a plan whose objective is text), ``status`` (a status outside the
    vocabulary), ``cost`` (writes into, then rebinds, the cost model it is handed),
    ``sysexit`` (raises SystemExit), ``exit`` (``os._exit(0)``), ``segv`` (kills its own
    process with SIGSEGV)."""

    name = "bad-toy"
    description = "greedy that misbehaves once (tests only)"

    @dataclass(frozen=True)
    class Options:
        gradient: str = "fd"
        objective: str = "mse"
        bad: str = ""
        seed: int = 1
        step: int = 2

    def reset(self, scenario, seed: int = 0) -> None:
        super().reset(scenario, seed)
        self.seed = seed

    def plan(self, request) -> Plan:
        plan = super().plan(request)
        if self.seed != self.options.seed or request.step != self.options.step:
            return plan
        import os
        import signal

        import numpy as np

        bad = self.options.bad
        if bad == "objective":
            return Plan(plan.headings_rad, objective="abc")
        if bad == "status":
            return Plan(plan.headings_rad, status="great")
        if bad == "cost":
            try:
                request.cost.F[0, 1] = 0.0
            except ValueError:
                pass
            request.cost.F = np.eye(4)  # its own cost model from now on
        if bad == "sysexit":
            raise SystemExit(3)
        if bad == "exit":
            os._exit(0)
        if bad == "segv":
            import faulthandler

            faulthandler.disable()  # the crash is deliberate: no traceback dump in the tests' output
            os.kill(os.getpid(), signal.SIGSEGV)
        return plan


class StuckToy(GreedyPlanner):
    """Greedy whose first plan marks ``marker/stuck-<pid>`` and then sleeps for a minute:
    a planner stuck in a long solve, to be interrupted."""

    name = "stuck-toy"
    description = "greedy stuck for 60 s in its first plan (tests only)"

    @dataclass(frozen=True)
    class Options:
        gradient: str = "fd"
        marker: str = ""

    def plan(self, request) -> Plan:
        import os
        import time
        from pathlib import Path

        Path(self.options.marker, f"stuck-{os.getpid()}").touch()
        time.sleep(60)
        return super().plan(request)
