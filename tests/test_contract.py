"""The planner contract suite, over every registered planner."""

import pytest

from compare import simulate
from models import load_scenario
from planners import make_planner, planner_names
from planners.testing import check_planner, check_run


@pytest.fixture(params=planner_names())
def planner_name(request):
    return request.param


def test_contract_on_sampled_requests(planner_name):
    check_planner(planner_name)


@pytest.mark.parametrize("scenario_name", ["paper-a", "paper-c"])
def test_contract_along_a_closed_loop_run(planner_name, scenario_name):
    scenario = load_scenario(scenario_name)
    run = simulate(scenario, make_planner(planner_name), seed=3, steps=120)
    check_run(run, scenario)


def test_same_seed_same_run(planner_name):
    scenario = load_scenario("paper-c")
    a = simulate(scenario, make_planner(planner_name), seed=5, steps=40)
    b = simulate(scenario, make_planner(planner_name), seed=5, steps=40)
    assert (a.positions == b.positions).all() and (a.estimate == b.estimate).all()
