"""The convexified planner's lifted subproblem (``subproblem = "lifted"``): its model is the
exact cost's to first order (the gradient and the positions' Jacobian, against finite
differences of the single-shooting cost and positions), its curvature positive
semidefinite; converged, it reaches the condensed form's optimum; the ``auto`` rule;
a step that still uses a slack plans again from the first guess (``restart``); and under
the chance clearance both forms' rows and plans keep the inflated radius."""

import numpy as np
import pytest

from chance_reference import chance_radius_m
from compare.testing import check_lockstep, check_planner, check_threads, replayed_requests
from models.ops import NUMPY
from models.scenario_files import scenario_from_dict, scenario_to_dict
from planners import make_planner
from planners.convex import AUTO_LIFTED_FROM_HORIZON, AUTO_LIFTED_ONE_PLATFORM_FROM_HORIZON, ConvexOptions

LIFTED = {"subproblem": "lifted", "curvature": "exact"}


def _reduced(values, layout):
    """From a lifted subproblem's values: the state increments as linear maps of the
    heading increments (the gaps' recursion, ``z_{j+1} = [A_j B_j] [z_j; d_j]``, z_0 = 0),
    ``T`` (``[d; z] = T d``), and the curvature ``sum_j |R_j [z_j; d_j]|^2`` as a matrix in d."""
    H, N, c = layout.H, layout.N, layout.n_curved
    n = H * N
    z, states, hess = np.zeros((c, n)), [], np.zeros((n, n))
    for j in range(H):
        v = np.vstack([z, np.eye(n)[j * N:(j + 1) * N]])
        hess += (values["R"][j] @ v).T @ (values["R"][j] @ v)
        z = values["gap"][j] @ v
        states.append(z)
    return np.vstack([np.eye(n), *states]), hess


@pytest.mark.parametrize("options", [{"horizon": 4}, {"horizon": 3, "hard_threats": True},
                                     {"horizon": 4, "objective": "logdet", "stage": "terminal"}])
def test_the_lifted_model_is_the_exact_costs_to_first_order(paper_a, requests_a, options):
    """At the nominal plan of three requests: the linear term on the lifted variables,
    through the linearised dynamics, is the gradient of the single-shooting cost (central
    differences); the position increments of the lifted states are the Jacobian of the
    positions flown (central differences); the curvature is positive semidefinite."""
    planner = make_planner("convex", **options, **LIFTED)
    planner.reset(paper_a)
    layout, lin = planner.problem.layout, planner.problem.lin
    for request in requests_a[7:40:15]:
        model = planner.problem.step(request)
        psi = planner.nominal(request)[0]
        values, _ = model.linearise(model.evaluate(psi), planner.options.trust_region_rad)
        T, hess = _reduced(values, layout)
        grad = T.T @ values["grad"]
        n = psi.size
        step = lambda i, sign, h: (psi.ravel() + sign * h * np.eye(n)[i])  # noqa: E731
        cost = lambda x: float(lin.cost(x, model.params)[0][0, 0])  # noqa: E731
        # h = 1e-3: the rolled-out cost's own rounding (about 1e-12 of it) outweighs the
        # truncation below that
        fd = np.array([(cost(step(i, 1, 1e-3)) - cost(step(i, -1, 1e-3))) / 2e-3 for i in range(n)])
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
        flown = lambda x: np.asarray(lin.cost(x, model.params)[1]).ravel()  # noqa: E731
        fd_pos = np.stack([(flown(step(i, 1, 1e-5)) - flown(step(i, -1, 1e-5))) / 2e-5 for i in range(n)], axis=1)
        z = (T[n:] @ np.eye(n)).reshape(layout.H, layout.n_curved, n)[:, :2 * layout.N] * layout.position_unit_m
        np.testing.assert_allclose(z.reshape(-1, n), fd_pos, rtol=0, atol=1e-6 * np.abs(fd_pos).max())
        eigenvalues = np.linalg.eigvalsh(0.5 * (hess + hess.T))
        assert eigenvalues.min() >= -1e-12 * eigenvalues.max()


def _exact_cost(request, positions):
    steps = [(p[:, 0], p[:, 1]) for p in positions]
    cost = request.cost
    return float(sum(cost.horizon_stages(NUMPY, request.posterior.P, request.posterior.x, steps))
                 + sum(cost.threat_term(NUMPY, px, py) for px, py in steps))


def test_converged_the_lifted_form_reaches_the_condensed_forms_optimum(paper_a, requests_a):
    """Run to convergence on ten replayed requests (H = 5), the two forms' plans have the
    same exact horizon cost: median relative difference at most 1e-6, each at most 1e-5
    (measured on these requests: median 4e-12, largest 2.6e-6, on the first request,
    whose optimum is flat)."""
    planners = {form: make_planner("convex", horizon=5, iterations=50, subproblem=form)
                for form in ("condensed", "lifted")}
    for planner in planners.values():
        planner.reset(paper_a)
    relative = []
    for request in requests_a[::10]:
        a, b = (planners[form].plan(request) for form in ("condensed", "lifted"))
        relative.append(_exact_cost(request, b.planned_positions_m) / _exact_cost(request, a.planned_positions_m) - 1)
    assert np.median(np.abs(relative)) <= 1e-6 and np.abs(relative).max() <= 1e-5


def test_the_auto_rule_lifts_long_horizons_of_several_platforms():
    choose = lambda **o: ConvexOptions(**o).resolved_subproblem  # noqa: E731
    assert choose(horizon=AUTO_LIFTED_FROM_HORIZON)(3) == "lifted"
    assert choose(horizon=AUTO_LIFTED_FROM_HORIZON - 1)(3) == "condensed"
    assert choose(horizon=AUTO_LIFTED_FROM_HORIZON)(1) == "condensed"
    assert choose(horizon=AUTO_LIFTED_ONE_PLATFORM_FROM_HORIZON)(1) == "lifted"
    assert choose(horizon=AUTO_LIFTED_FROM_HORIZON, model="sdp")(3) == "condensed"
    assert choose(horizon=2, subproblem="lifted")(1) == "lifted"


def test_the_contract_of_the_lifted_form():
    check_planner(lambda: make_planner("convex", horizon=2, subproblem="lifted"))
    check_threads(lambda: make_planner("convex", horizon=2, subproblem="lifted", iterations=1), steps=12)
    check_lockstep(lambda: make_planner("convex", horizon=2, subproblem="lifted", backend="cvxpy",
                                        iterations=1), steps=12)


def _walled_target():
    """threat-corridor with its threats moved beside the emitter: two keep-out circles that
    touch each other and overlap the clearance circle, a pocket west of the target."""
    from models import load_scenario

    data = scenario_to_dict(load_scenario("threat-corridor"))
    data["threats"] = [{"center_m": [8500.0, 1000.0], "kappa_m2": 1e6}, {"center_m": [8500.0, -1000.0], "kappa_m2": 1e6}]
    return scenario_from_dict({**data, "name": "walled-target"})


def test_a_step_still_inside_a_circle_plans_again_from_the_first_guess():
    """On the requests of a closed loop that keeps flying its shifted plans into the pocket
    (``restart = False``, which enters the keep-out circles), the first step whose plan from
    the shifted previous plan still uses a slack: with ``restart`` the planner plans again
    from the first guess and keeps that plan, of lower exact merit and outside every
    circle; without, it keeps the plan inside."""
    scenario = _walled_target()
    options = {"horizon": 5, "iterations": 3}
    requests = replayed_requests("convex", scenario, steps=60, restart=False, **options)
    planners = {flag: make_planner("convex", restart=flag, **options) for flag in (True, False)}
    for planner in planners.values():
        planner.reset(scenario, 0)
    for request in requests:
        with_restart, without = (planners[flag].plan(request) for flag in (True, False))
        if with_restart.diagnostics["restarted"]:
            break
        assert np.array_equal(with_restart.headings_rad, without.headings_rad)
    else:
        pytest.fail("no step restarted")
    assert without.diagnostics["slack_used"] and not with_restart.diagnostics["slack_used"]
    assert with_restart.objective < without.objective
    assert with_restart.diagnostics["first_guess"] == "greedy heading held"


@pytest.mark.parametrize("subproblem", ["condensed", "lifted"])
def test_under_chance_the_rows_and_plans_keep_the_inflated_radius(subproblem):
    """On the last requests of nlp's closed loop on single-platform-bot under
    ``clearance_model = "chance"`` (the clearance circle is flown there): each clearance
    row's half-plane and tightening use the chance radius at its nominal point (8-33%
    beyond d_min there), and the converged plans keep that radius everywhere and ride it
    (planned for d_min alone they went 11-14% inside it)."""
    from models import load_scenario
    from planners.horizon import CONSTRAINT_MARGIN

    scenario = load_scenario("single-platform-bot").replace(safety_rule="paper", clearance_model="chance")
    requests = replayed_requests("nlp", scenario, 40, horizon=5)[-4:]
    planner = make_planner("convex", horizon=5, iterations=50, subproblem=subproblem)
    for request in requests:
        planner.reset(scenario)
        model = planner.problem.step(request)
        nominal = model.evaluate(planner.nominal(request)[0])
        values, _ = model.linearise(nominal, planner.options.trust_region_rad)
        radius, distance = chance_radius_m(request, nominal.positions, scenario.d_min_m, scenario.clearance_confidence)
        radius *= 1.0 + CONSTRAINT_MARGIN
        assert radius.min() > 1.05 * scenario.d_min_m
        np.testing.assert_allclose(values["b_clear"], (distance / radius).ravel(), rtol=1e-10)
        half_step = 0.5 * scenario.speed_mps * scenario.dt_s
        np.testing.assert_allclose(values["bend_clear"], (half_step / radius).ravel(), rtol=1e-10)
        plan = planner.plan(request)
        assert plan.status == "ok" and not plan.diagnostics["slack_used"]
        radius, distance = chance_radius_m(request, plan.planned_positions_m, scenario.d_min_m,
                                            scenario.clearance_confidence)
        assert np.all(distance >= radius * (1 - 1e-7))
        assert np.any(distance <= radius * (1 + 1e-3))
