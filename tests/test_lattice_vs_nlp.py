"""The optimality reference: a 1-degree heading lattice and the NLP at horizon 1 reach
the same one-step objective within the lattice's resolution."""

import math

import numpy as np

from compare.testing import replayed_requests
from models import EKF, load_scenario
from models.safety import apply_safety, step_positions
from planners import make_planner

GRID_DEG = 1.0


def _one_step_objective(request, headings):
    """J_c of the bearings at the next positions (after the safety layer), from
    the predicted belief: the lattice's and the NLP's horizon-1 objective."""
    s = request.scenario
    predicted = EKF(s).predict(request.posterior)
    flown = apply_safety(request.positions_m, request.headings_rad, headings, predicted.position, s).headings
    nxt = step_positions(request.positions_m, flown, s.speed_mps, s.dt_s)
    return float(request.cost.greedy_costs(predicted, nxt))


def _resolution(request, headings):
    """How much the objective moves when one heading moves by half a grid step."""
    base = _one_step_objective(request, headings)
    half = math.radians(GRID_DEG / 2)
    moved = []
    for i in range(len(headings)):
        for sign in (-1.0, 1.0):
            h = np.array(headings, dtype=float)
            h[i] += sign * half
            moved.append(abs(_one_step_objective(request, h) - base))
    return max(moved)


def test_lattice_and_nlp_horizon_1_agree_on_95_percent_of_34_requests():
    """Every third request of a 100-step greedy run: the early, wide beliefs and the
    late, narrow ones."""
    scenario = load_scenario("paper-a")
    requests = replayed_requests("greedy", scenario, steps=100)[::3]
    lattice, nlp = make_planner("lattice", grid_deg=GRID_DEG), make_planner("nlp", horizon=1)
    lattice.reset(scenario)
    nlp.reset(scenario)
    disagree = []
    for request in requests:
        best = lattice.plan(request)
        j_lattice = _one_step_objective(request, best.headings_rad)
        j_nlp = _one_step_objective(request, nlp.plan(request).headings_rad)
        if abs(j_nlp - j_lattice) > _resolution(request, best.headings_rad):
            disagree.append((request.step, j_lattice, j_nlp))
    assert len(requests) == 34
    assert len(disagree) <= 1, disagree
