"""The ``viable`` safety rule: the backup manoeuvre against a brute force over heading
sequences, the least viable change against a brute force over the turn window, and the
rule in closed loop (Dogancay 2012's eqs. 48-50 against it are in the published pack,
tests/test_published.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from compare.simulate import simulate, simulate_batch
from models import Belief, load_scenario, shipped_scenarios
from models.safety import SAFETY_RULES, apply_safety, interventions, step_positions
from models.viability import Clearance, backup_margin, start_allows, viable_headings
from planners import make_planner

# L = 300 m, phi = 30 deg, d = 1 km; the clearance about the estimate
SCENARIO = load_scenario("emitter-approach").replace(safety_rule="viable", clearance_model="estimate")
L = SCENARIO.speed_mps * SCENARIO.dt_s
PHI, D = SCENARIO.max_turn_rad, SCENARIO.d_min_m


def test_the_rule_is_one_of_the_choices():
    assert "viable" in SAFETY_RULES and SCENARIO.safety_rule == "viable"
    assert L == 300.0 and PHI == pytest.approx(math.radians(30.0)) and D == 1000.0


# ---------------------------------------------------------------- brute force


def sequences(steps: int, points: int = 5) -> np.ndarray:
    """Every heading-change sequence of ``steps`` steps with changes on a grid of the turn window."""
    return np.array(list(itertools.product(np.linspace(-PHI, PHI, points), repeat=steps)))


def escapes(position, heading, velocity, changes) -> bool:
    """Brute force: does some sequence of ``changes`` keep every position it reaches (the
    start too) at least D from a target moving at ``velocity`` from the origin, and end
    moving away (its last leg, relative to the target, opens the distance)?"""
    psi = heading + np.cumsum(changes, axis=1)
    legs = L * np.stack([np.cos(psi), np.sin(psi)], axis=-1) - SCENARIO.dt_s * np.asarray(velocity)
    q = np.asarray(position) + np.cumsum(legs, axis=1)  # offsets from the moving target
    clear = (np.hypot(q[..., 0], q[..., 1]) >= D * (1 - 1e-9)).all(axis=1) & (math.hypot(*position) >= D)
    away = np.einsum("qi,qi->q", q[:, -1], legs[:, -1]) >= 0.0
    return bool((clear & away).any())


def random_states(rng, n, spread):
    r = rng.uniform(D - L, D + spread, n)
    a, h = rng.uniform(-math.pi, math.pi, n), rng.uniform(-math.pi, math.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1), h


@pytest.mark.parametrize("velocity", [(0.0, 0.0), (6.0, -4.0)])
def test_a_viable_state_is_one_some_heading_sequence_keeps_clear(velocity):
    """Sound: where the rule finds a backup, the brute force over every sequence of heading
    changes within the turn limit (a grid of five, every step) finds a clear escape; and
    where it finds none, neither does the brute force, on these states (the full-rate turn
    is the best escape from a circle)."""
    positions, headings = random_states(np.random.default_rng(5), 60, 3 * L)
    _, ok, _ = backup_margin(positions, headings, np.zeros(2), np.asarray(velocity), Clearance(D), SCENARIO)
    changes = sequences(int(math.ceil(math.pi / 2 / PHI)) + 2)  # a quarter turn and more
    brute = np.array([escapes(p, h, velocity, changes) for p, h in zip(positions, headings)])
    assert ok.any() and (~ok).any()  # both kinds of state are in the sample
    assert not np.any(ok & ~brute), "a state the rule calls viable has no clear escape"
    assert np.array_equal(ok, brute)


def backup_alone(position, heading, velocity, direction) -> float:
    """The rule's backup, written here: turn by ``direction`` phi a step until the leg moves
    away from the (moving) target; the least distance to spare over it (-inf if a full turn
    does not get there)."""
    q, psi, spare = np.array(position, dtype=float), float(heading), math.hypot(*position) - D
    for _ in range(int(math.ceil(2 * math.pi / PHI)) + 2):
        leg = L * np.array([math.cos(psi), math.sin(psi)]) - SCENARIO.dt_s * np.asarray(velocity)
        if q @ leg >= 0.0:
            return spare
        psi += direction * PHI
        q = q + L * np.array([math.cos(psi), math.sin(psi)]) - SCENARIO.dt_s * np.asarray(velocity)
        spare = min(spare, math.hypot(*q) - D)
    return -math.inf


def viable_alone(position, heading, velocity) -> bool:
    return max(backup_alone(position, heading, velocity, s) for s in (1, -1)) >= -D * 1e-9


@pytest.mark.parametrize("velocity", [(0.0, 0.0), (5.0, 3.0)])
def test_the_heading_chosen_is_the_least_viable_change(velocity):
    """Against a brute force over 501 headings of the turn window (each checked with the
    backup written in the test): the rule's heading is viable, and no viable heading is
    nearer the wanted one by more than the rule's resolution 2 phi / 16^3."""
    rng = np.random.default_rng(11)
    positions, previous = random_states(rng, 20, 2 * L)
    wanted = previous + rng.uniform(-PHI, PHI, len(previous))
    headings, averted = viable_headings(positions[:, None], previous[:, None], wanted[:, None], np.zeros((1, 2)),
                                        np.asarray(velocity), Clearance(D), SCENARIO)
    window = np.linspace(-PHI, PHI, 501)
    checked = 0
    for p, prev, want, h, av in zip(positions, previous, wanted, headings[:, 0], averted[:, 0]):
        viable = [viable_alone(step_positions(p, prev + o, L, 1.0), prev + o, velocity) for o in window]
        if not any(viable):
            continue  # no viable heading: the fallback, not tested here
        checked += 1
        assert viable_alone(step_positions(p, h, L, 1.0), h, velocity)
        nearest = min(abs(o - (want - prev)) for o, v in zip(window, viable) if v)
        chosen = abs(math.remainder(h - want, 2 * math.pi))
        assert chosen <= nearest + 2 * PHI / 16**3 + 1e-12
        assert av == (chosen > 1e-12)
    assert checked >= 10


settings_ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@settings_
@given(st.floats(D, D + 4 * L), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi),
       st.floats(-math.pi, math.pi), st.floats(0.0, 20.0), st.floats(-math.pi, math.pi))
def test_viability_is_kept_from_a_viable_state(r, a, heading, wish, speed, course):
    """Recursive: from a viable state, whatever heading is wanted, the rule's heading leads
    to a viable state (the predicted path followed exactly: a target at constant velocity)."""
    position = np.array([r * math.cos(a), r * math.sin(a)])
    velocity = speed * np.array([math.cos(course), math.sin(course)])
    _, ok, _ = backup_margin(position, heading, np.zeros(2), velocity, Clearance(D), SCENARIO)
    if not ok:
        return
    wanted = heading + math.remainder(wish - heading, 2 * math.pi) * PHI / math.pi
    centre = SCENARIO.dt_s * velocity  # the target one step on, where the next position is checked
    h, _ = viable_headings(position[None], np.array([heading]), np.array([wanted]), centre[None], velocity,
                           Clearance(D), SCENARIO)
    nxt = step_positions(position, h[0], L, 1.0)
    _, ok_next, _ = backup_margin(nxt, h[0], centre, velocity, Clearance(D), SCENARIO)
    assert ok_next and math.hypot(*(nxt - centre)) >= D * (1 - 1e-9)


# ---------------------------------------------------------------- the rule in the loop


def test_shipped_starts_allow_the_rule_and_a_start_at_the_circle_does_not():
    for name in shipped_scenarios():
        # about the estimate: under the chance model the broad priors' radius holds most starts (deviation 19)
        s = load_scenario(name).replace(safety_rule="viable", clearance_model="estimate")
        fixed_observer = s.speed_mps * s.dt_s < 1e-6  # gordon-1993: it cannot turn away from a target passing by
        assert bool(start_allows(s)) == (not fixed_observer), name
    at_circle = SCENARIO.replace(platform_positions0=[[8000.0, 2000.0 - D - 10.0]] * 1,
                                 platform_headings0=[math.pi / 2])  # 10 m outside, heading straight at it
    assert not start_allows(at_circle)


def test_no_violated_step_on_the_shipped_scenarios_whose_start_allows_it():
    """Greedy under ``viable`` on every shipped scenario (two seeds, 60 steps): no next
    position inside d_min of the estimate it was steered around (under the paper's rule
    the same runs leave 63 on ``manoeuvring-target`` and 3 on ``threat-corridor``; over
    20 seeds the rule leaves a few where the estimate jumps beyond its covariance,
    docs/deviations.md)."""
    for name in shipped_scenarios():
        s = load_scenario(name).replace(safety_rule="viable")
        if not start_allows(s):
            continue
        runs = simulate_batch(s, [make_planner("greedy") for _ in range(2)], [0, 1], steps=min(s.steps, 60))
        for run in runs:
            assert not run.violated.any(), (name, run.seed)
            assert np.all(run.clearance_est_m()[1:] >= s.d_min_m * (1 - 1e-9)), name


def test_the_rule_is_counted_as_an_intervention():
    s = load_scenario("paper-a").replace(safety_rule="viable")
    run = simulate(s, make_planner("straight"), seed=0, steps=60)
    assert run.averted.any() and not run.rotated.any() and not run.recovered.any()
    assert np.array_equal(interventions(run), run.clamped | run.averted)


def test_lockstep_runs_under_the_rule_are_the_runs_alone():
    s = load_scenario("threat-corridor").replace(safety_rule="viable", clearance_model="chance")
    seeds = [0, 1, 2]
    batch = simulate_batch(s, [make_planner("straight") for _ in seeds], seeds, steps=30)
    for seed, run in zip(seeds, batch):
        alone = simulate(s, make_planner("straight"), seed=seed, steps=30)
        assert run.averted.any()
        for name in ("positions", "headings", "estimate", "averted", "violated"):
            assert np.array_equal(getattr(run, name), getattr(alone, name)), name


def test_the_belief_sets_the_predicted_path():
    """A moving estimate is steered around where it will be: the same wish, with and without
    the velocity of the prediction, gives different headings near the circle."""
    p, h = np.array([[D + 3 * L, 0.0]]), np.array([math.pi])
    still = apply_safety(p, h, h, np.zeros(2), SCENARIO)
    moving = Belief([0.0, 20.0, 0.0, 0.0], np.diag([1.0, 1e-4, 1.0, 1e-4]))  # towards the platform, 20 m/s
    towards = apply_safety(p, h, h, np.zeros(2), SCENARIO, moving)
    assert not still.averted[0] and towards.averted[0]
