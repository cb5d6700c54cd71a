"""The planner contract checks that need no simulator: ``check_planner`` on sampled
requests, and the pieces it is made of.  Plugin authors import every contract check,
these and those that run the closed loop, from one place: ``compare.testing``::

    from compare.testing import check_lockstep, check_planner, check_threads
    def test_my_planner_keeps_the_contract():
        check_planner(lambda: MyPlanner(horizon=3))

``check_planner`` hands the planner varied requests (platforms near and far,
on the d_min circle and heading at it, beliefs after a few EKF updates) on
several scenarios and checks, after the shared safety layer: headings finite
and of the right shape, a known status, speed exact, turn rate within phi,
clearance kept wherever the turn limit allows (a breach only where no
turn-feasible heading keeps it, and then reported), the same answer for the
same seed, and the request left untouched.  The closed-loop checks
(``check_run``, ``check_lockstep``, ``check_threads``) live in ``compare.testing``,
since ``planners`` never imports ``compare``.  Any failure raises ``AssertionError``
with what went wrong.
"""

from __future__ import annotations

import copy
from typing import Callable

import numpy as np

from models import EKF, CostModel, load_scenario
from models.bearings import bearings, wrap_angle
from models.safety import CLEARANCE_RTOL, RECOVER_RULE, apply_safety, step_positions

from .base import STATUSES, Plan, Planner, PlanRequest, plan_request
from .registry import make_planner

TURN_ATOL_RAD = 1e-9
SPEED_RTOL = 1e-9
DEFAULT_SCENARIOS = ("paper-a", "paper-b", "paper-c")


def sample_requests(scenario, count: int = 12, seed: int = 0) -> list[PlanRequest]:
    """``count`` varied, plausible requests on ``scenario`` (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    ekf, cost = EKF(scenario), CostModel(scenario)
    target = scenario.target_state0[[0, 2]]
    step_m = scenario.speed_mps * scenario.dt_s
    requests = []
    for i in range(count):
        # ranges from just inside d_min + one step (clearance binds) to far away
        ranges = scenario.d_min_m + step_m * rng.uniform(-0.5, 1.5, scenario.n_platforms)
        if i % 2:
            ranges = rng.uniform(scenario.d_min_m + step_m, 6000.0, scenario.n_platforms)
        angles = rng.uniform(-np.pi, np.pi, scenario.n_platforms)
        positions = target + ranges[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        headings = wrap_angle(angles + np.pi + rng.normal(0.0, 1.0, scenario.n_platforms))
        prior = ekf.initial
        for _ in range(1 + i % 4):  # a few updates from noisy bearings at these positions
            z = bearings(target, positions) + scenario.bearing_sigma_rad * rng.standard_normal(len(positions))
            prior = ekf.predict(ekf.update(prior, z, positions))
        z = bearings(target, positions) + scenario.bearing_sigma_rad * rng.standard_normal(len(positions))
        posterior = ekf.update(prior, z, positions)
        requests.append(plan_request(i, prior, posterior, ekf.predict(posterior), positions, headings, scenario, cost))
    return requests


def fresh_planner(factory) -> Planner:
    """A new planner from a registered name or a factory callable."""
    planner = make_planner(factory) if isinstance(factory, str) else factory()
    assert isinstance(planner, Planner), f"{planner!r} is not a planners.Planner"
    return planner


def _snapshot(request: PlanRequest) -> list[np.ndarray]:
    return [np.array(a, copy=True) for a in (request.prior.x, request.prior.P, request.posterior.x,
                                             request.posterior.P, request.predicted.x, request.predicted.P,
                                             request.positions_m, request.headings_rad)]


def check_plan(plan, request: PlanRequest, label: str = "") -> None:
    """The checks on one plan for one request (shape, status, safety-layer invariants)."""
    s = request.scenario
    n = s.n_platforms
    assert isinstance(plan, Plan), f"{label}plan() returned {type(plan).__name__}, not a Plan"
    h = np.asarray(plan.headings_rad)
    assert h.shape == (n,), f"{label}headings have shape {h.shape}, expected ({n},)"
    assert np.all(np.isfinite(h)), f"{label}headings are not finite: {h}"
    assert plan.status in STATUSES, f"{label}status {plan.status!r} is not one of {STATUSES}"
    predicted = request.predicted
    center = predicted.position
    safety = apply_safety(request.positions_m, request.headings_rad, h, center, s, predicted)
    check_step(request.positions_m, request.headings_rad, safety.headings, s, label)
    if s.safety_rule == RECOVER_RULE:  # the paper's rule may leave a breach the turn limit allows
        for i in np.flatnonzero(safety.violated):
            assert not _clear_heading_exists(request.positions_m[i], request.headings_rad[i], center, s), (
                f"{label}platform {i} breaks clearance though a turn-feasible heading keeps it")
    clear = safety.clearance_m >= safety.radius_m * (1.0 - CLEARANCE_RTOL)
    assert np.all(clear | safety.violated), f"{label}a clearance breach was not reported"


def check_step(positions_m, previous_rad, headings_rad, scenario, label: str = "") -> None:
    """Speed exact and turn rate within phi for one step of headings."""
    nxt = step_positions(positions_m, headings_rad, scenario.speed_mps, scenario.dt_s)
    step = np.linalg.norm(nxt - positions_m, axis=1)
    expected = scenario.speed_mps * scenario.dt_s
    assert np.allclose(step, expected, rtol=SPEED_RTOL, atol=0.0), f"{label}step lengths {step} != {expected}"
    turn = np.abs(wrap_angle(np.asarray(headings_rad) - previous_rad))
    assert np.all(turn <= scenario.max_turn_rad + TURN_ATOL_RAD), (
        f"{label}turn {np.degrees(turn.max()):.6f} deg above the limit {np.degrees(scenario.max_turn_rad):.6f}")


def _clear_heading_exists(position, previous, center, scenario, samples: int = 2001) -> bool:
    """Brute force: does any heading within the turn limit keep clearance (with margin)?"""
    psi = previous + np.linspace(-scenario.max_turn_rad, scenario.max_turn_rad, samples)
    nxt = step_positions(np.broadcast_to(position, (samples, 2)), psi, scenario.speed_mps, scenario.dt_s)
    return bool(np.any(np.linalg.norm(nxt - center, axis=1) > scenario.d_min_m * (1.0 + 1e-6)))


def check_planner(factory: str | Callable[[], Planner], scenarios=DEFAULT_SCENARIOS,
                  count: int = 12, seed: int = 0) -> None:
    """Run the contract on ``factory`` (a registered name, or a callable returning a
    fresh planner) over ``count`` sampled requests per scenario."""
    for scenario in scenarios:
        scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        first, second = fresh_planner(factory), fresh_planner(factory)
        first.reset(scenario, seed=seed)
        second.reset(scenario, seed=seed)
        for request in sample_requests(scenario, count, seed):
            label = f"{first.name or type(first).__name__} on {scenario.name}, request {request.step}: "
            before = _snapshot(request)
            plan = first.plan(request)
            for a, b in zip(before, _snapshot(request)):
                assert np.array_equal(a, b), f"{label}the request was modified"
            check_plan(plan, request, label)
            again = second.plan(copy.copy(request))
            assert np.array_equal(np.asarray(plan.headings_rad), np.asarray(again.headings_rad)), (
                f"{label}not deterministic: {plan.headings_rad} then {again.headings_rad} for the same seed")
