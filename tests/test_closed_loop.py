"""Closed loop on the paper scenarios: the measured band, the bounds, common random numbers."""

import json
from pathlib import Path

import numpy as np
import pytest

from compare import simulate
from models import load_scenario
from planners import make_planner

GOLDEN = json.loads((Path(__file__).parent / "golden" / "paper_a_greedy.json").read_text())
SEEDS = range(24)


@pytest.fixture(scope="module")
def paper_a_runs():
    scenario = load_scenario("paper-a")
    return [simulate(scenario, make_planner("greedy"), seed=s) for s in SEEDS]


@pytest.mark.parametrize("step", ["50", "100", "200"])
def test_greedy_paper_a_mse_in_measured_band(paper_a_runs, step):
    """The mean over seeds 0:24 lies within 4 standard errors of the mean measured on
    200 other seeds (100:300), so the band is checked on runs that did not set it."""
    ref = GOLDEN["steps"][step]
    mse = np.mean([r.sq_err[int(step)] for r in paper_a_runs])
    half_width = 4.0 * ref["sd_m2"] / np.sqrt(len(SEEDS))
    assert abs(mse - ref["mse_m2"]) <= half_width, (mse, ref)


def test_greedy_paper_a_never_below_geometry_bound(paper_a_runs):
    mse = np.mean([r.sq_err for r in paper_a_runs], axis=0)
    bound = paper_a_runs[0].bound
    assert np.all(mse >= bound)


def test_filter_is_consistent_by_the_end_on_a_stationary_target(paper_a_runs):
    """With no process noise the EKF is consistent by the end: the mean position NEES at
    k = 200 lies in the chi-square band of a consistent filter over these seeds."""
    from compare.report.metrics import nees_band
    from compare.results import position_nees

    nees = np.mean([position_nees(r)[-1] for r in paper_a_runs])
    lo, hi = nees_band(len(paper_a_runs))
    assert lo <= nees <= hi, (nees, lo, hi)


def test_common_random_numbers_across_planners():
    """Every planner sees the same target truth for a seed."""
    scenario = load_scenario("paper-c")
    a = simulate(scenario, make_planner("greedy"), seed=7, steps=30)
    b = simulate(scenario, make_planner("greedy", gradient="exact"), seed=7, steps=30)
    assert np.array_equal(a.truth, b.truth)
    c = simulate(scenario, make_planner("greedy"), seed=8, steps=30)
    assert not np.array_equal(a.truth, c.truth)


def test_noise_free_bearings_are_deterministic_and_converge():
    scenario = load_scenario("paper-a")
    a = simulate(scenario, make_planner("greedy"), seed=1, noise_scale=0.0, steps=150)
    b = simulate(scenario, make_planner("greedy"), seed=2, noise_scale=0.0, steps=150)
    assert np.array_equal(a.positions, b.positions)  # no process noise either: seed is irrelevant
    assert a.sq_err[-1] < 1e-3 * a.sq_err[0]


def test_threat_is_avoided_on_paper_a(paper_a_runs):
    """The soft constraint keeps platforms away from the threat (paper Fig. 1):
    at least twice as far as the same runs without the penalty get."""
    scenario = load_scenario("paper-a")
    threat = scenario.threats[0]
    closest = min(np.linalg.norm(r.positions - threat.center_m, axis=-1).min() for r in paper_a_runs[:5])
    unpenalised = scenario.replace(threat_weight_m2=0.0)
    closest_without = min(
        np.linalg.norm(simulate(unpenalised, make_planner("greedy"), seed=s).positions - threat.center_m,
                       axis=-1).min()
        for s in range(5))
    assert closest > 2.0 * closest_without


def test_run_shapes():
    scenario = load_scenario("paper-b")
    run = simulate(scenario, make_planner("greedy"), seed=0, steps=10)
    assert run.positions.shape == (11, 1, 2) and run.headings.shape == (11, 1)
    assert run.truth.shape == run.estimate.shape == (11, 4)
    assert run.covariance.shape == (11, 4, 4) and run.plan_time_s.shape == (10,)
    assert len(run.statuses) == 10 and run.rotated.shape == (10, 1)
