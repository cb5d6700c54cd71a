"""The receding-horizon base: the problem cache is keyed on every field of the scenario
and on the options, and never hands one thread's problem to another; the plan helpers;
the spec's limits and parameter layout."""

import dataclasses
import threading

import numpy as np
import pytest

from chance_reference import chance_radius_m
from models import InputError, load_scenario
from models.bearings import wrap_angle
from planners import make_planner
from planners.heading_plans import anchor, clamp_plan
from planners.problem_cache import scenario_fingerprint


def _perturbed(value):
    """A different value of the same kind, or None when there is no obvious one."""
    if isinstance(value, bool) or value is None:
        return None
    if isinstance(value, (int, float)):
        return value * 1.5 + 1
    if isinstance(value, str):
        return value + "-changed"
    if isinstance(value, np.ndarray):
        return value * 1.5 + 1.0 if value.size else None  # an empty array has no other value of its shape
    return None


def test_the_fingerprint_changes_with_every_field():
    scenario = load_scenario("paper-a")
    base = scenario_fingerprint(scenario)
    changed = 0
    for f in dataclasses.fields(scenario):
        value = _perturbed(getattr(scenario, f.name))
        if value is None:
            continue
        try:
            other = dataclasses.replace(scenario, **{f.name: value})
        except InputError:  # a perturbation the scenario refuses (a turn limit above pi, say)
            continue
        changed += 1
        assert scenario_fingerprint(other) != base, f"{f.name} is not in the fingerprint"
    assert changed >= 10
    assert scenario_fingerprint(load_scenario("paper-a")) == base


def test_the_cache_builds_again_for_a_changed_scenario_or_options_only():
    scenario = load_scenario("paper-c")
    first = make_planner("convex", horizon=2)
    first.reset(scenario)
    again = make_planner("convex", horizon=2)
    again.reset(load_scenario("paper-c"))
    assert again.problem is first.problem
    moved = make_planner("convex", horizon=2)
    moved.reset(scenario.replace(d_min_m=scenario.d_min_m * 1.1))
    assert moved.problem is not first.problem
    other = make_planner("convex", horizon=2, slack_weight=10.0)
    other.reset(scenario)
    assert other.problem is not moved.problem


def test_another_thread_builds_its_own_problem():
    scenario = load_scenario("paper-c")
    here = make_planner("nlp", horizon=2)
    here.reset(scenario)
    there = make_planner("nlp", horizon=2)
    thread = threading.Thread(target=there.reset, args=(scenario,))
    thread.start()
    thread.join()
    assert there.problem is not here.problem
    mine = make_planner("nlp", horizon=2)
    mine.reset(scenario)
    assert mine.problem is here.problem


def test_clamped_plans_keep_the_turn_limit_and_start_from_the_last_headings():
    rng = np.random.default_rng(1)
    last = rng.uniform(-np.pi, np.pi, 3)
    psi = last + np.cumsum(rng.normal(0.0, 1.5, (6, 3)), axis=0)
    out = clamp_plan(psi, last, 0.3)
    turns = np.diff(np.vstack([last, out]), axis=0)
    assert np.all(np.abs(turns) <= 0.3 + 1e-12)
    unclamped = clamp_plan(psi, last, np.pi)  # no limit: the anchored plan itself
    np.testing.assert_allclose(wrap_angle(unclamped - psi), 0.0, atol=1e-12)
    np.testing.assert_allclose(unclamped, anchor(psi, last))


def test_single_shooting_multipliers_shift_each_block_one_step():
    """The single-shooting problem's multipliers move one step on, each (H x N)-block of
    them (headings, slacks; turn, clearance rows) by itself, its last step repeated."""
    from models import CostModel
    from planners.horizon_nlp import single_shooting_problem
    from planners.nlp import NLPOptions

    scenario = load_scenario("paper-c")  # no threats: two blocks of variables, two of rows
    H, N = 3, scenario.n_platforms
    nlp = single_shooting_problem(NLPOptions(horizon=H).spec(scenario), CostModel(scenario))
    values = np.arange(2 * H * N, dtype=float)
    blocks = values.reshape(2, H, N)  # (block, step, platform)
    for shifted in nlp.shifted_multipliers(values, -values):
        shifted = np.abs(shifted).reshape(2, H, N)
        np.testing.assert_array_equal(shifted[:, :-1], blocks[:, 1:])
        np.testing.assert_array_equal(shifted[:, -1], blocks[:, -1])


def test_the_spec_applies_each_margin_once():
    """Every limit of the horizon problem, from the scenario and the margins: the turn bound
    inside the scenario's, the clearance and keep-out radii outside, by 1e-6 (1e-3 for the
    clearance of a real-time iteration, whose slack then counts from the true circle),
    the inflated clearance of ``inflate_clearance``."""
    from planners.horizon import CONSTRAINT_MARGIN, RTI_CLEARANCE_MARGIN, SLACK_USED
    from planners.nlp import NLPOptions

    scenario = load_scenario("threat-corridor").replace(clearance_model="estimate")  # keep-out threats, d_min
    plain = NLPOptions(horizon=2).spec(scenario)
    rti = NLPOptions(horizon=2, solver="sqp").spec(scenario)
    wide = NLPOptions(horizon=2, inflate_clearance=True).spec(scenario)
    assert plain.turn_limit_rad == rti.turn_limit_rad == scenario.max_turn_rad * (1 - CONSTRAINT_MARGIN)
    assert plain.clearance_radius_m(1) == scenario.d_min_m * (1 + CONSTRAINT_MARGIN)
    assert rti.clearance_radius_m(0) == scenario.d_min_m * (1 + RTI_CLEARANCE_MARGIN)
    step = scenario.speed_mps * scenario.dt_s
    assert wide.clearance_radius_m(0) == np.sqrt(scenario.d_min_m ** 2 + step ** 2 / 4) * (1 + CONSTRAINT_MARGIN)
    np.testing.assert_array_equal(plain.clearance_radii_m(), [plain.clearance_radius_m(0)] * 2)
    assert plain.hard_threats and not plain.soft_threats and len(plain.keep_out_circles) == len(scenario.threats)
    for circle, threat in zip(rti.keep_out_circles, scenario.threats):
        assert circle.radius_m == np.sqrt(threat.kappa_m2) * (1 + RTI_CLEARANCE_MARGIN)
        assert circle.radius_m2 == pytest.approx(circle.radius_m ** 2, rel=1e-15)
    assert plain.slack_used == SLACK_USED
    assert rti.slack_used == pytest.approx((1 + RTI_CLEARANCE_MARGIN) ** 2 - 1 + SLACK_USED, rel=1e-15)
    soft = NLPOptions(horizon=2, hard_threats=False).spec(scenario)
    assert soft.soft_threats and not soft.keep_out_circles


def test_the_chance_clearance_radius_holds_the_predicted_covariance():
    """Under ``clearance_model = "chance"`` the spec's radius is the chance margin about
    each stage's predicted target with the predicted covariance P_{k+1|k} held, with the
    margin; without a plan it is d_min's tightened radius (the least it can be)."""
    from planners.horizon import CONSTRAINT_MARGIN
    from planners.nlp import NLPOptions
    from planners.testing import sample_requests

    scenario = load_scenario("single-platform-bot").replace(clearance_model="chance", clearance_confidence=0.999)
    spec = NLPOptions(horizon=3).spec(scenario)
    assert spec.chance and not NLPOptions(horizon=3).spec(scenario.replace(clearance_model="estimate")).chance
    rng = np.random.default_rng(4)
    for request in sample_requests(scenario, count=3):
        positions = request.positions_m + rng.uniform(-3000.0, 3000.0, (3, scenario.n_platforms, 2))
        expected, _ = chance_radius_m(request, positions, scenario.d_min_m, 0.999)
        np.testing.assert_allclose(spec.clearance_radii_m(request, positions), expected * (1 + CONSTRAINT_MARGIN),
                                   rtol=1e-12)
    np.testing.assert_array_equal(spec.clearance_radii_m(), [scenario.d_min_m * (1 + CONSTRAINT_MARGIN)] * 3)


@pytest.mark.parametrize("options", [{}, {"transcription": "multiple"}], ids=["single", "multiple"])
def test_nlp_plans_keep_the_chance_radius(options):
    """Where the nlp planner's optimum rides the clearance circle (the last steps of its own
    closed loop on single-platform-bot, where the estimate's circle is flown), under
    ``"chance"`` every planned position keeps the chance radius written out in the test
    (d_min alone left them 11-14% inside it)."""
    from compare.testing import replayed_requests

    scenario = load_scenario("single-platform-bot").replace(safety_rule="paper", clearance_model="chance")
    requests = replayed_requests("nlp", scenario, 40, horizon=5)[-4:]
    planner = make_planner("nlp", horizon=5, **options)
    for request in requests:
        planner.reset(scenario)
        plan = planner.plan(request)
        assert plan.status == "ok" and not plan.diagnostics["slack_used"]
        radius, distance = chance_radius_m(request, plan.planned_positions_m, scenario.d_min_m,
                                            scenario.clearance_confidence)
        assert np.all(distance >= radius * (1 - 1e-7))
        assert np.any(distance <= radius * (1 + 1e-3))  # riding it: the chance radius is what binds


def test_the_parameter_layout_is_one_definition():
    """The named slots build the symbols, pack a request and read it back; together they
    name every entry of the vector once."""
    import casadi as ca

    from planners.horizon import ParameterLayout
    from planners.nlp import NLPOptions
    from planners.testing import sample_requests

    scenario = load_scenario("paper-a")
    request = sample_requests(scenario, count=1)[0]
    spec = NLPOptions(horizon=3, objective="mse", stage="terminal").spec(scenario)
    layout = spec.parameters
    assert layout == ParameterLayout(3) and layout.size == 2 * 3 + 3 + 4 + 16 + 1 + 1
    values = spec.parameter_vector(request)
    np.testing.assert_array_equal(layout.read(values, "positions_m"), request.positions_m.ravel())
    np.testing.assert_array_equal(layout.read(values, "target_covariance"), request.posterior.P)
    mse = request.cost.predicted_mse(request.predicted)
    assert layout.read(values, "tracking_scale") == mse and layout.read(values, "predicted_mse_m2") == mse
    symbols = layout.symbols()
    where = ca.Function("where", [symbols.vector], [ca.vec(symbols.target_covariance)])
    np.testing.assert_array_equal(np.asarray(where(values)).ravel(), request.posterior.P.ravel(order="F"))
    covered = np.concatenate([np.arange(layout.size)[layout.slice(name)] for name, _, _ in layout.slots])
    np.testing.assert_array_equal(covered, np.arange(layout.size))
