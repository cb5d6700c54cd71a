"""The stage-structured (multiple-shooting) horizon problem of ``planners.stages``: at any
plan whose states follow its headings, its objective and constraints are the
single-shooting ones; its Hessian is block diagonal by stage; its layouts name every entry;
and the nlp options that choose it are checked."""

import numpy as np
import pytest

from models import CostModel, InputError, load_scenario
from models.bearings import wrap_angle
from planners import make_planner
from planners.horizon_nlp import single_shooting_problem
from planners.nlp_warm import initial_guess, shifted_plan
from planners.stages import StageLayout, stage_problem
from planners.nlp import NLPOptions
from planners.testing import sample_requests
from compare.testing import check_planner, check_threads


def _planned_headings(request, plan):
    """The headings (H, N) of a plan, from its planned positions (wrapped)."""
    legs = np.diff(np.concatenate([request.positions_m[None], plan.planned_positions_m]), axis=0)
    return np.arctan2(legs[..., 1], legs[..., 0])


@pytest.mark.parametrize("scenario_name", ["cluttered", "paper-a"])  # N = 1 (5 threats), N = 3 (1 threat)
@pytest.mark.parametrize("horizon", [1, 5])
@pytest.mark.parametrize("objective, stage, hard", [("mse", "sum", False), ("logdet", "terminal", True),
                                                     ("mse", "terminal", True), ("logdet", "sum", False)])
def test_structured_problem_equals_single_shooting(scenario_name, horizon, objective, stage, hard):
    _check_structured_equals_single(load_scenario(scenario_name), horizon, objective, stage, hard)


@pytest.mark.parametrize("scenario_name, horizon, hard", [("cluttered", 1, True), ("paper-a", 5, False)])
def test_structured_problem_equals_single_shooting_under_the_chance_clearance(scenario_name, horizon, hard):
    # the chance radius depends on each position's line to the target: the same rows in both
    scenario = load_scenario(scenario_name).replace(clearance_model="chance")
    _check_structured_equals_single(scenario, horizon, "mse", "sum", hard)


def _check_structured_equals_single(scenario, horizon, objective, stage, hard):
    import casadi as ca

    spec = NLPOptions(horizon=horizon, objective=objective, stage=stage, hard_threats=hard).spec(scenario)
    phi = spec.turn_limit_rad
    cost = CostModel(scenario)
    single, sp = single_shooting_problem(spec, cost), stage_problem(spec, cost)
    single_fg = ca.Function("s", [single.x, single.p], [single.f, single.g])
    multiple_fg = ca.Function("m", [sp.x, sp.p], [sp.f, sp.g])
    lift, complete = sp.complete_function, single.complete_function
    rng = np.random.default_rng(horizon)
    for request in sample_requests(scenario, count=3):
        params = spec.parameter_vector(request)
        turns = rng.uniform(-phi, phi, (horizon, scenario.n_platforms))  # within the turn limit
        psi = request.headings_rad + np.cumsum(turns, axis=0)
        x_single = np.asarray(complete(psi.ravel(), params)).ravel()
        x_multiple = np.asarray(lift(psi.ravel(), params)).ravel()
        f1, g1 = (np.asarray(v).ravel() for v in single_fg(x_single, params))
        f2, g2 = (np.asarray(v).ravel() for v in multiple_fg(x_multiple, params))
        assert f2[0] == pytest.approx(f1[0], rel=1e-10, abs=1e-12)
        # the path rows are the single-shooting rows, in its order: turns, clearances, keep-outs
        path = np.concatenate([sp.rows["turn"], sp.rows["clearance"], sp.rows["keep_out"]])
        np.testing.assert_allclose(g2[path], g1, rtol=1e-10, atol=1e-12)
        # the gaps and the initial rows are met: the states follow the headings
        scale = np.maximum(1.0, np.abs(x_multiple[:sp.layout.n_state]).max())
        assert np.abs(g2[np.concatenate([sp.rows["gap"], sp.rows["initial"]])]).max() <= 1e-10 * scale
        # and the slacks are the least the constraints need: both feasible
        assert np.all(g1 >= single.lbg - 1e-12) and np.all(g1 <= single.ubg + 1e-12)
        assert np.all(g2 >= sp.lbg - 1e-10 * scale) and np.all(g2 <= sp.ubg + 1e-10 * scale)
        np.testing.assert_array_equal(x_multiple[sp.layout.index("headings")], psi.ravel())
        # the planned positions and the unpacked plan agree between the transcriptions
        positions = [ca.Function("p", [nlp.x, nlp.p], [nlp.positions]) for nlp in (single, sp)]
        np.testing.assert_allclose(*[np.asarray(f(x, params)).ravel() for f, x in
                                     zip(positions, (x_single, x_multiple))], rtol=1e-12)
        for nlp, x in ((single, x_single), (sp, x_multiple)):
            solution = nlp.unpack(nlp.output_vector(x, 0.0, np.zeros(nlp.n_x), np.zeros(nlp.n_g)))
            np.testing.assert_array_equal(solution.headings, psi)
            np.testing.assert_array_equal(solution.slacks, x[nlp.slack_index])


def test_position_unit_changes_only_the_positions_scale():
    """The lifted positions in km (as IPOPT's problem has them): at the same headings the
    objective and every row but the position gaps are the metre problem's, the lifted
    positions are the metre ones / 1000, and the state-defining rows are met."""
    import casadi as ca

    scenario = load_scenario("paper-a")
    spec = NLPOptions(horizon=4, hard_threats=True).spec(scenario)
    cost, phi = CostModel(scenario), scenario.max_turn_rad
    problems = [stage_problem(spec, cost, unit) for unit in (1.0, 1000.0)]
    lifts = [problem.complete_function for problem in problems]
    request = sample_requests(scenario, count=1)[0]
    params = spec.parameter_vector(request)
    psi = request.headings_rad + np.cumsum(np.random.default_rng(1).uniform(-phi, phi, (4, 3)), axis=0)
    (f_m, g_m), (f_km, g_km) = [[np.asarray(v).ravel() for v in ca.Function("fg", [sp.x, sp.p], [sp.f, sp.g])(
        np.asarray(lift(psi.ravel(), params)).ravel(), params)] for sp, lift in zip(problems, lifts)]
    assert f_km[0] == pytest.approx(f_m[0], rel=1e-12)
    path = np.concatenate([problems[0].rows[k] for k in ("turn", "clearance", "keep_out")])
    np.testing.assert_allclose(g_km[path], g_m[path], rtol=1e-12, atol=1e-12)
    defining = np.concatenate([problems[0].rows["gap"], problems[0].rows["initial"]])
    assert np.abs(g_km[defining]).max() <= 1e-12 and np.abs(g_m[defining]).max() <= 1e-8
    x_m, x_km = (np.asarray(lift(psi.ravel(), params)).ravel() for lift in lifts)
    positions = problems[0].layout.index("positions")
    np.testing.assert_allclose(x_km[positions], x_m[positions] / 1000.0, rtol=1e-14)
    assert problems[1].layout.position_unit_m == 1000.0


def test_ipopt_lifts_positions_in_km_and_the_others_in_metres():
    from planners.nlp import IPOPT_POSITION_UNIT_M

    scenario = load_scenario("paper-a")
    units = {}
    for solver, extra in (("ipopt", {}), ("fatrop", {}), ("sqp", {"qp_solver": "hpipm"})):
        planner = make_planner("nlp", horizon=2, transcription="multiple", solver=solver, **extra)
        planner.reset(scenario)
        units[solver] = planner.problem.nlp.layout.position_unit_m
    assert units == {"ipopt": IPOPT_POSITION_UNIT_M, "fatrop": 1.0, "sqp": 1.0} and IPOPT_POSITION_UNIT_M == 1000.0


def test_hessian_is_block_diagonal_by_stage():
    import casadi as ca

    scenario = load_scenario("paper-a")
    sp = stage_problem(NLPOptions(horizon=4, hard_threats=True).spec(scenario), CostModel(scenario))
    lam = ca.SX.sym("lam", sp.g.shape[0])
    hessian = ca.hessian(sp.f + ca.dot(lam, sp.g), sp.x)[0].sparsity()
    layout, stage = sp.layout, np.empty(sp.layout.size, dtype=int)
    for j in range(layout.horizon + 1):
        stage[layout.state(j)] = j
        if j < layout.horizon:
            stage[layout.control(j)] = j
    rows, cols = hessian.get_triplet()
    assert len(rows) and all(stage[r] == stage[c] for r, c in zip(rows, cols))
    slacks = np.concatenate([layout.index("clearance_slacks"), layout.index("threat_slacks")])
    assert not set(rows) & set(slacks.tolist())  # the slacks enter linearly


def test_layouts_name_every_entry():
    layout = StageLayout(horizon=3, n_platforms=2, n_threat_slacks=1)
    named = np.concatenate([layout.index(part) for part in ("positions", "last_headings", "covariance", "headings",
                                                            "clearance_slacks", "threat_slacks")])
    assert sorted(named.tolist()) == list(range(layout.size))


@pytest.mark.parametrize("bad", [{"transcription": "triple"}, {"solver": "snopt"}, {"qp_solver": "gurobi"},
                                 {"solver": "fatrop", "transcription": "single"},
                                 {"solver": "sqp", "qp_solver": "hpipm", "transcription": "single"}])
def test_bad_solver_options_are_one_line(bad):
    with pytest.raises(InputError, match="planner nlp") as info:
        make_planner("nlp", **bad)
    assert "\n" not in str(info.value)


def test_bad_solver_option_on_the_command_line_is_status_2(tmp_path, capsys):
    from compare.cli import main

    suite = tmp_path / "bad.toml"
    suite.write_text('name = "bad"\nscenarios = ["paper-a"]\nseeds = "0:1"\nsteps = 2\n\n[[planners]]\n'
                     'name = "nlp"\noptions = { transcription = "multiple", qp_solver = "nope" }\n')
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "qp_solver" in err and "\n" not in err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("options", [{"transcription": "multiple"}, {"transcription": "multiple", "solver": "fatrop"},
                                     {"transcription": "multiple", "solver": "sqp", "qp_solver": "hpipm"},
                                     {"solver": "sqp", "qp_solver": "daqp"}],
                         ids=["ipopt-multiple", "fatrop", "sqp-hpipm", "sqp-daqp"])
def test_contract_for_each_new_solver_option(options):
    def factory():
        return make_planner("nlp", horizon=3, **options)

    check_planner(factory, scenarios=("paper-a",), count=4)
    check_threads(factory, steps=10)


def test_an_unavailable_plugin_is_one_line_naming_it(monkeypatch):
    import casadi

    monkeypatch.setattr(casadi, "has_nlpsol", lambda name: name != "fatrop")
    monkeypatch.setattr(casadi, "has_conic", lambda name: name != "hpipm")
    for options, name in [({"transcription": "multiple", "solver": "fatrop"}, "'fatrop'"),
                          ({"transcription": "multiple", "solver": "sqp", "qp_solver": "hpipm"}, "'hpipm'")]:
        with pytest.raises(InputError, match="planner nlp") as info:
            make_planner("nlp", **options)
        assert name in str(info.value) and "plugin" in str(info.value) and "\n" not in str(info.value)


def _cluttered_first_request():
    """The first request of a greedy closed loop on ``cluttered`` (one platform, five soft threats)
    under the paper's setting, the request these tests were written for (under the chance
    clearance FATROP's restoration phase can loop on it without end, the upstream hang
    docs/planners.md describes)."""
    from compare.testing import replayed_requests

    scenario = load_scenario("cluttered").replace(safety_rule="paper", clearance_model="estimate")
    return scenario, replayed_requests("greedy", scenario, 1)[0]


def test_fatrop_keeps_the_warm_starts_slacks_on_their_bounds():
    # CasADi hands FATROP the bounds as inequality rows whose slacks FATROP pushes inside;
    # pushed by its default 1e-2, the zero clearance slacks of the warm start became -1e-2
    # after one iteration, the slack weight rewarding the violation (and, further on, a
    # restoration phase that never returned)
    scenario, request = _cluttered_first_request()
    planner = make_planner("nlp", horizon=10, transcription="multiple", solver="fatrop", max_iter=1)
    planner.reset(scenario)
    nlp = planner.problem.nlp
    params = planner.spec.parameter_vector(request)
    x0, lam_x, lam_g, _ = initial_guess(nlp, None, request, params, None, planner.first_guess)
    solution = nlp.unpack(planner.solve(nlp.input_vector(x0, params, lam_x, lam_g)))
    assert solution.slacks.min() >= -1e-6


def test_fatrop_solves_a_cluttered_request_within_the_constraints():
    from compare.bench.frameworks import violation

    scenario, request = _cluttered_first_request()
    planner = make_planner("nlp", horizon=10, transcription="multiple", solver="fatrop", max_iter=30)
    planner.reset(scenario)
    plan = planner.plan(request)  # this request hung FATROP (restoration without end) before
    assert plan.status == "ok" and plan.iterations < 30
    assert violation(request, plan.planned_positions_m) <= 1e-6


@pytest.mark.parametrize("options", [{"transcription": "multiple", "qp_solver": "hpipm"}, {"qp_solver": "daqp"}],
                         ids=["multiple-hpipm", "single-daqp"])
def test_a_real_time_iteration_starts_and_stays_within_the_turn_limits(options):
    # a request whose headings are not those the last plan flew (a replayed request, a
    # disturbance): the shifted plan breaks the turn limit there, and a line-search step
    # shorter than one left that in the plan
    import dataclasses

    from compare.bench.frameworks import violation

    scenario = load_scenario("paper-a")
    first, second = sample_requests(scenario, count=2)
    planner = make_planner("nlp", horizon=5, solver="sqp", **options)
    planner.reset(scenario)
    plan = planner.plan(first)
    turned = dataclasses.replace(second, headings_rad=second.headings_rad + 1.5)
    limit = planner.spec.turn_limit_rad
    psi = shifted_plan(_planned_headings(first, plan), turned, limit)  # where the next solve starts
    turns = np.diff(np.vstack([turned.headings_rad, psi]), axis=0)
    assert np.abs(turns).max() <= limit * (1.0 + 1e-12)
    plan = planner.plan(turned)
    turns = np.abs(wrap_angle(np.diff(np.vstack([turned.headings_rad, _planned_headings(turned, plan)]), axis=0)))
    assert plan.status == "ok" and turns.max() <= scenario.max_turn_rad * (1.0 + 1e-9)
    # the real-time iteration meets the clearance to first order only (a step of 0.8 rad here
    # enters d_min by 0.3% at HPIPM's tolerance, 2% at the QP's optimum): a plan that
    # enters it must say so
    assert violation(turned, plan.planned_positions_m) <= 1e-6 or plan.diagnostics["slack_used"]


@pytest.mark.parametrize("options, expected", [
    ({"horizon": 10}, "single"), ({"horizon": 29}, "single"), ({"horizon": 30}, "multiple"),
    ({"horizon": 40, "transcription": "single"}, "single"), ({"horizon": 3, "transcription": "multiple"}, "multiple"),
    ({"horizon": 3, "solver": "fatrop"}, "multiple"),
    ({"horizon": 3, "solver": "sqp", "qp_solver": "hpipm"}, "multiple"),
    ({"horizon": 40, "solver": "sqp"}, "single")])
def test_auto_transcription_follows_its_documented_rule(options, expected):
    from planners.nlp import AUTO_MULTIPLE_FROM_HORIZON

    assert AUTO_MULTIPLE_FROM_HORIZON == 30  # the rule docs/planners.md states
    assert NLPOptions(**options).resolved_transcription() == expected
    if options["horizon"] > 10:
        return  # building it takes seconds; the problem follows resolved_transcription as below
    planner = make_planner("nlp", **options)
    planner.reset(load_scenario("paper-a"))
    assert planner.problem.transcription == expected


def test_the_first_step_of_a_long_lifted_horizon_converges():
    # from the first guess over 40 steps, IPOPT with the warm-start options (bound
    # multipliers pushed 1e-9 in, barrier 1e-4) ran into its 100-iteration cap here; without
    # the start search the first step solves from IPOPT's own start, with it from the
    # searched plan
    from compare.testing import bench_scenario, replayed_requests

    scenario = bench_scenario(3)
    request = replayed_requests("greedy", scenario, 1)[0]
    for search, start in ((False, "greedy heading held"), (True, "greedy heading held, searched")):
        planner = make_planner("nlp", horizon=40, transcription="multiple", start_search=search)
        planner.reset(scenario)
        plan = planner.plan(request)
        assert plan.status == "ok" and plan.diagnostics["first_guess"] == start
        assert plan.diagnostics["cold"] and plan.diagnostics["far_step"]



def test_hpipm_real_time_iteration_flies_the_single_shooting_closed_loop_at_horizon_one():
    # At H = 1 the multiple-shooting QP, the states eliminated, is the single-shooting QP
    # in the headings: the stage-structured convexification (planners.rti_stages.StageRiccati)
    # reflects the eigenvalues of the reduced heading block R + B'Q_1 B as single shooting
    # reflects those of its heading block, so the two real-time iterations take the same
    # steps up to the QP solvers' tolerances, and fly the same closed loop.  The block-wise
    # reflection of the lifted states' curvature it replaced flew off on this seed (its MSE
    # at k = 60 was about 4,000 times the single-shooting one's over ten seeds; 15 km apart here).
    from compare.simulate import simulate

    scenario = load_scenario("single-platform-bot")
    options = {"horizon": 1, "objective": "logdet", "stage": "terminal", "solver": "sqp"}
    runs = [simulate(scenario, make_planner("nlp", **options, **extra), seed=1, steps=40)
            for extra in ({"qp_solver": "hpipm", "transcription": "multiple"},
                          {"qp_solver": "daqp", "transcription": "single"})]
    error = [np.linalg.norm(run.positions - runs[1].positions, axis=-1).max() for run in runs]
    assert error[0] <= 1.0  # m, over 40 steps of about 250 m


def _reference_convexification(problem, h_sp, nz, jac_nz, floor):
    """The stage blocks the Riccati convexification must hand the QP solver, from its
    definition on the whole states (every state entry carried, every block's eigenvalues
    reflected and floored by NumPy's eigh): ``(K_j, Sb_j, Rt_j)`` for j = 0..H-1."""
    import casadi as ca

    sp = problem
    layout, H = sp.layout, sp.layout.horizon
    W = np.array(ca.DM(h_sp, nz))
    J = np.array(ca.DM(ca.jacobian(sp.g, sp.x).sparsity(), jac_nz))
    gap = sp.rows["gap"].reshape(H, layout.n_state)
    index = np.arange(layout.size)

    def reflected(m):
        w, V = np.linalg.eigh(0.5 * (m + m.T))
        return (V * np.maximum(np.abs(w), floor)) @ V.T

    blocks = []
    P = W[np.ix_(index[layout.state(H)], index[layout.state(H)])]
    for j in range(H - 1, -1, -1):
        s, u = index[layout.state(j)], index[layout.headings(j)]
        A, B = -J[np.ix_(gap[j], s)], -J[np.ix_(gap[j], u)]
        Rt = reflected(W[np.ix_(u, u)] + B.T @ P @ B)
        Sb = W[np.ix_(u, s)] + B.T @ P @ A
        K = Sb.T @ np.linalg.solve(Rt, Sb)
        P = reflected(W[np.ix_(s, s)] + A.T @ P @ A - K)
        blocks.append((K, Sb, Rt))
    return blocks[::-1]


@pytest.mark.parametrize("scenario_name, n_platforms", [("paper-a", 3), ("cluttered", 1)])
def test_stage_riccati_convexification_follows_its_definition(scenario_name, n_platforms):
    # the real-time iteration's convexification carries only the curved state entries and
    # skips the decompositions a Cholesky test finds unneeded; the blocks it hands HPIPM must
    # be those of the recursion on the whole states.  The backward pass amplifies rounding
    # (eigh against LAPACK's dsyevd: up to 8e-6 relative at stage 0 over four stages, the
    # same for the whole-state implementation this replaced); dropping the floor that the
    # uncurved entries of P_{j+1} add to the heading blocks fails it (paper-a, N = 3)
    import casadi as ca
    from compare.testing import bench_scenario, replayed_requests

    scenario = bench_scenario(n_platforms, scenario_name)
    planner = make_planner("nlp", horizon=4, solver="sqp", qp_solver="hpipm")
    planner.reset(scenario)
    stages, seen = planner.solve.stages, []
    convexified = stages.convexified
    stages.convexified = lambda nz, jac, floor=None: seen.append((nz, jac, convexified(nz, jac))) or seen[-1][2]
    for request in replayed_requests("greedy", scenario, 3):
        planner.plan(request)
    assert len(seen) == 3
    h_sp, problem = planner.solve.h_sp, planner.problem.nlp
    layout, index = problem.layout, np.arange(problem.layout.size)
    for nz, jac, out in seen:
        W = np.array(ca.DM(h_sp, out))
        expected = _reference_convexification(problem, h_sp, nz, jac, planner.solve.EIGEN_FLOOR)
        for j, (K, Sb, Rt) in enumerate(expected):
            s, u = index[layout.state(j)], index[layout.headings(j)]
            for got, want in ((W[np.ix_(s, s)], K), (W[np.ix_(u, s)], Sb), (W[np.ix_(u, u)], Rt)):
                assert np.abs(got - want).max() <= 1e-4 * np.abs(want).max()
        s_H = index[layout.state(layout.horizon)]
        assert not W[np.ix_(s_H, s_H)].any()  # shifted by -P_H: nothing left at s_H

