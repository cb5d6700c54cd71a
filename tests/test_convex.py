"""The convexified receding-horizon planner: converged, it reaches the NLP planner's
cost; its subproblem is DPP and compiled once; it keeps its constraints in closed
loop; it accepts only steps that lower the exact cost; and it survives a failing solver."""

import numpy as np
import pytest

from compare import simulate
from compare.testing import replayed_requests
from models import InputError, load_scenario
from models.bearings import wrap_angle
from models.ops import NUMPY
from models.safety import step_positions
from planners import FAILED, FALLBACK, INACCURATE, OK, make_planner
from planners.conic import Result
from compare.testing import check_run

CONVERGED = {"iterations": 50}  # SCP iterations until the predicted decrease vanishes


def exact_cost(request, positions, stage="sum"):
    """The horizon cost of planned positions (H, N, 2): the shared cost model's
    predicted MSE summed over the steps (or the last one's) plus eq. 26, m^2 (what both
    planners minimise)."""
    steps = [(p[:, 0], p[:, 1]) for p in positions]
    cost = request.cost
    stages = cost.horizon_stages(NUMPY, request.posterior.P, request.posterior.x, steps)
    return (sum(stages) if stage == "sum" else stages[-1]) + sum(cost.threat_term(NUMPY, px, py) for px, py in steps)


@pytest.mark.parametrize("model, every", [("qp", 1), ("sdp", 4)])
@pytest.mark.parametrize("horizon", [1, 5])
def test_converged_cost_within_1_percent_of_nlp(paper_a, requests_a, horizon, model, every):
    """Median over the 100 replayed requests (the sdp model, slower to converge, on every 4th)."""
    nlp = make_planner("nlp", horizon=horizon)
    convex = make_planner("convex", horizon=horizon, model=model, **CONVERGED)
    nlp.reset(paper_a)
    convex.reset(paper_a)
    relative = []
    for request in requests_a[::every]:
        a, b = nlp.plan(request), convex.plan(request)
        assert a.status == OK and b.status in (OK, INACCURATE)  # sdp: "almost solved" on the first step
        relative.append(exact_cost(request, b.planned_positions_m) / exact_cost(request, a.planned_positions_m) - 1)
    assert abs(np.median(relative)) <= 0.01
    assert np.percentile(relative, 90) <= 0.01


def test_sdp_model_is_the_exact_cost_without_process_noise():
    """With Q = 0 (paper-b: stationary target, no threat) the Schur-complement model at
    the nominal plan is the cost itself; with process noise (paper-c) it is close."""
    for name, rtol, stage in [("paper-b", 1e-9, "sum"), ("paper-b", 1e-9, "terminal"), ("paper-c", 1e-2, "sum")]:
        scenario = load_scenario(name)
        planner = make_planner("convex", horizon=5, model="sdp", stage=stage)
        planner.reset(scenario)
        for request in replayed_requests("greedy", scenario, steps=40)[5::10]:
            model = planner.problem.step(request)
            nominal = model.evaluate(planner.nominal(request)[0])
            values, model0 = model.linearise(nominal, 0.1)
            model0 -= planner.options.slack_weight * np.maximum(1.0 - values["b_clear"], 0.0).sum()
            scale = planner.spec.parameters.read(model.params, "tracking_scale")  # the planner's scale
            exact = exact_cost(request, nominal.positions, stage) / scale
            assert model0 == pytest.approx(exact, rel=rtol)


@pytest.mark.parametrize("model", ["qp", "sdp"])
def test_the_cvxpy_subproblem_is_dpp_and_a_resolve_does_not_recompile(paper_a, requests_a, model, monkeypatch):
    from cvxpy.reductions.solvers.solving_chain import SolvingChain

    planner = make_planner("convex", horizon=5, model=model, iterations=2, backend="cvxpy")
    planner.reset(paper_a)
    problem = planner.problem.backend.sub.problem
    assert problem.is_dpp()  # compiled when the planner was reset: no solve goes through the chain again
    compilations = []
    original = SolvingChain.apply
    monkeypatch.setattr(SolvingChain, "apply", lambda self, *a, **k: compilations.append(1) or original(self, *a, **k))
    plans = [planner.plan(request) for request in requests_a[:10]]
    assert sum(p.iterations for p in plans) >= 10 and all(p.status in (OK, INACCURATE) for p in plans)
    assert not compilations, "a re-solve went through CVXPY's reduction chain again"


@pytest.mark.parametrize("options", [{"model": "qp"}, {"model": "sdp", "iterations": 1},
                                     {"model": "qp", "iterations": 1, "horizon": 10}])
def test_closed_loop_constraints(paper_a, options):
    run = simulate(paper_a, make_planner("convex", **options), seed=0, steps=200)
    check_run(run, paper_a)  # speed exact, turn rate within phi, every clearance breach reported
    slack = np.array([d.get("slack_used", False) for d in run.diagnostics])
    ok = np.array([s == OK for s in run.statuses])
    clearance = run.clearance_est_m()[1:].min(axis=1)
    assert np.all((clearance >= paper_a.d_min_m - 1e-3) | slack)
    intervened = (run.rotated | run.clamped | run.recovered).any(axis=1)
    assert not np.any(intervened & ok & ~slack)  # the plan itself keeps turn rate and clearance
    assert slack.mean() < 0.05
    assert ok.mean() > 0.95


def test_headings_and_planned_positions_follow_the_exact_kinematics(paper_a, requests_a):
    planner = make_planner("convex", horizon=4)
    planner.reset(paper_a)
    for request in requests_a[:20]:
        plan = planner.plan(request)
        first = step_positions(request.positions_m, plan.headings_rad, paper_a.speed_mps, paper_a.dt_s)
        np.testing.assert_allclose(plan.planned_positions_m[0], first, atol=1e-9)
        legs = np.linalg.norm(np.diff(plan.planned_positions_m, axis=0), axis=-1)
        np.testing.assert_allclose(legs, paper_a.speed_mps * paper_a.dt_s, rtol=1e-12)
        turn = wrap_angle(plan.headings_rad - request.headings_rad)
        assert np.all(np.abs(turn) <= paper_a.max_turn_rad)


def test_a_step_is_accepted_only_if_the_exact_cost_decreases(paper_a, requests_a, monkeypatch):
    """With the model's gradient reversed every proposed step goes uphill: all are
    rejected, the trust region shrinks and the nominal plan is returned."""
    from planners.convex_model import StepModel

    planner = make_planner("convex", horizon=3, iterations=4)
    planner.reset(paper_a)
    planner.plan(requests_a[0])
    original = StepModel.linearise

    def uphill(*args):
        values, model0 = original(*args)
        return {**values, "grad": -values["grad"]}, model0

    monkeypatch.setattr(StepModel, "linearise", uphill)
    request = requests_a[1]
    nominal = planner.problem.step(request).evaluate(planner.nominal(request)[0])
    plan = planner.plan(request)
    assert plan.diagnostics["accepted"] == 0 and plan.diagnostics["rejected"] >= 1
    assert plan.diagnostics["radius_rad"] < planner.options.trust_region_rad
    assert plan.objective == nominal.merit
    np.testing.assert_allclose(plan.planned_positions_m, nominal.positions)


def _failing(*args, **kwargs):
    return Result(FAILED, "error: forced failure", None, float("nan"), 0.0, 0.0)


def test_a_failing_solver_falls_back(paper_a, requests_a, monkeypatch):
    planner = make_planner("convex", horizon=4)
    planner.reset(paper_a)
    monkeypatch.setattr(planner.problem.backend, "solve", _failing)
    first = planner.plan(requests_a[0])
    assert first.status == FALLBACK and first.diagnostics["fallback"] == "greedy heading held"
    monkeypatch.undo()
    planned = planner.plan(requests_a[1])
    assert planned.status == OK
    monkeypatch.setattr(planner.problem.backend, "solve", _failing)
    second = planner.plan(requests_a[2])
    assert second.status == FALLBACK and second.diagnostics["fallback"] == "shifted previous plan"
    legs = np.diff(planned.planned_positions_m, axis=0)
    np.testing.assert_allclose(wrap_angle(second.headings_rad - np.arctan2(legs[0, :, 1], legs[0, :, 0])), 0.0,
                               atol=1e-9)  # the second heading of the previous plan (within the turn limit here)
    run = simulate(paper_a, planner, seed=0, steps=10)  # a whole run of failures never crashes
    assert run.statuses.count(FALLBACK) == 10
    check_run(run, paper_a)


def test_almost_solved_is_accepted_and_counted(paper_a, requests_a, monkeypatch):
    planner = make_planner("convex", horizon=3, iterations=1)
    planner.reset(paper_a)
    backend = planner.problem.backend
    original = backend.solve
    monkeypatch.setattr(backend, "solve", lambda values: Result(INACCURATE, *original(values)[1:]))
    plan = planner.plan(requests_a[0])
    assert plan.status == INACCURATE and plan.diagnostics["inaccurate"] == 1


def test_hard_threats_keep_out(paper_a):
    run = simulate(paper_a, make_planner("convex", horizon=3, hard_threats=True), seed=0, steps=120)
    threat = paper_a.threats[0]
    assert np.linalg.norm(run.positions - threat.center_m, axis=-1).min() >= np.sqrt(threat.kappa_m2) * 0.999


def test_another_conic_solver_by_name(paper_a, requests_a):
    planner = make_planner("convex", horizon=3, model="sdp", backend="cvxpy", solver="scs", iterations=2)
    planner.reset(paper_a)
    plans = [planner.plan(request) for request in requests_a[:3]]
    assert all(p.status in (OK, INACCURATE) for p in plans)


@pytest.mark.parametrize("bad, words", [
    ({"horizon": 0}, "horizon"), ({"model": "lp"}, "model"), ({"iterations": 0}, "iterations"),
    ({"trust_region_rad": 0.0}, "trust_region_rad"), ({"backend": "cvxpy", "solver": "nosuchsolver"}, "not installed"),
    ({"slack_weight": -1.0}, "slack_weight"), ({"backend": "cvxpygen"}, "backend must be one of 'clarabel', 'cvxpy'"),
    ({"solver": "SCS"}, "backend 'clarabel' solves with Clarabel only"), ({"objective": "aopt"}, "objective"),
    ({"stage": "last"}, "stage"),
])
def test_bad_options(bad, words):
    with pytest.raises(InputError, match=f"planner convex: .*{words}"):
        make_planner("convex", **bad)


def test_a_solver_without_psd_cones_is_refused_for_the_sdp_model(paper_a):
    with pytest.raises(InputError, match="cannot solve the 'sdp' subproblem"):
        make_planner("convex", model="sdp", backend="cvxpy", solver="OSQP").reset(paper_a)


@pytest.mark.parametrize("argv, words", [
    (["--option", "backend=cvxpygen"], "backend must be one of 'clarabel', 'cvxpy'"),
    (["--option", "solver=SCS"], "needs backend='cvxpy'"),
    (["--option", "backend=cvxpy", "--option", "solver=nosuch"], "not installed"),
])
def test_a_bad_backend_is_one_line_status_2_nothing_written(argv, words, tmp_path, capsys):
    from compare.cli import main

    out = tmp_path / "out"
    assert main(["simulate", "paper-a", "--planner", "convex", *argv, "--steps", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists()


def test_a_missing_clarabel_names_the_package(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "clarabel" else real(name, *a))
    with pytest.raises(InputError, match=r"needs the clarabel package \(pip install clarabel\)"):
        make_planner("convex")
    make_planner("convex", backend="cvxpy", solver="SCS")  # another backend still works


def test_a_later_subproblem_that_fails_ends_the_step_without_marking_it_inaccurate(paper_a, requests_a):
    """"inaccurate" says a subproblem was solved to a loose tolerance; a later one that
    errors only ends the step's iterations, and the plan so far keeps "ok"."""
    planner = make_planner("convex", horizon=3, iterations=3)
    planner.reset(paper_a)
    backend, calls = planner.problem.backend, []

    def second_fails(values):
        calls.append(1)
        return _failing() if len(calls) == 2 else type(backend).solve(backend, values)

    backend.solve = second_fails
    try:
        plan = planner.plan(requests_a[0])
    finally:
        del backend.solve
    assert len(calls) == 2 and plan.iterations == 1
    assert plan.status == OK and plan.diagnostics["solver_status"] == "error: forced failure"


def test_first_guess_is_one_policy_for_both_horizon_planners():
    """nlp and convex start from the same plan on a first step (the base's ``first_guess``),
    and both name it in their diagnostics."""
    from planners.horizon import FIRST_GUESS

    scenario = load_scenario("cluttered").replace(clearance_model="estimate")
    request = replayed_requests("greedy", scenario, steps=1)[0]
    guesses = []
    for name in ("nlp", "convex"):
        planner = make_planner(name, horizon=4)
        planner.reset(scenario, 0)
        guesses.append(planner.first_guess(request)[0])
        plan = planner.plan(request)
        assert plan.diagnostics["first_guess"] == FIRST_GUESS
    np.testing.assert_array_equal(guesses[0], guesses[1])
    assert guesses[0].shape == (4, scenario.n_platforms)
    np.testing.assert_array_equal(guesses[0][0], guesses[0][-1])  # held over the horizon
