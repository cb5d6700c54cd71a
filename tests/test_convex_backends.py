"""The convexified planner's backends: every registered backend keeps the contract
(``conic.Backend``), solves each subproblem and plans as a reference does (CVXPY's own
``Problem.solve`` of the CVXPY model, registered here as a third backend); the clarabel
backend's own conic data equal CVXPY's compiled data of the same subproblem (up to the
order of rows and cones) and its re-used solver answers as a fresh one does whatever was
solved before; and the convex model of every objective and stage is the exact cost's."""

import numpy as np
import pytest

from compare.testing import check_lockstep, check_planner, check_threads, replayed_requests
from models import load_scenario
from models.ops import NUMPY
from planners import FAILED, INACCURATE, OK, make_planner
from planners.conic import CLARABEL_SETTINGS, Backend, Result, objective_scale, scale_objective
from planners.conic_cvxpy import CvxpySolve, quiet_cvxpy
from planners.convex import BACKENDS
from planners.convex_model import STAGE_CURVATURE_FROM

CASES = [{"model": "qp", "horizon": 5}, {"model": "sdp", "horizon": 3},
         {"model": "qp", "horizon": 4, "subproblem": "lifted"},
         {"model": "qp", "horizon": 3, "hard_threats": True, "subproblem": "lifted"},
         {"model": "qp", "horizon": 4, "objective": "logdet", "stage": "terminal", "subproblem": "lifted"},
         {"model": "qp", "horizon": 3, "hard_threats": True},
         {"model": "sdp", "horizon": 3, "stage": "terminal", "hard_threats": True},
         {"model": "qp", "horizon": 4, "objective": "logdet", "stage": "terminal"},
         {"model": "sdp", "horizon": 3, "objective": "logdet"},
         {"model": "sdp", "horizon": 3, "objective": "logdet", "stage": "terminal", "hard_threats": True}]


def _subproblem_values(scenario, requests, **options):
    """The planner and the parameter values of every subproblem it solves on ``requests``."""
    planner = make_planner("convex", **options)
    planner.reset(scenario)
    backend, seen = planner.problem.backend, []
    backend.solve = lambda values: (seen.append(values), type(backend).solve(backend, values))[1]
    try:
        for request in requests:
            planner.plan(request)
    finally:
        del backend.solve  # the problem is this thread's, shared with later planners
    return planner, seen


def _cone_blocks(A, b, kinds):
    """``{kind: [rows of (b | A) of one cone]}`` for cones ``kinds``: [(kind, rows)]."""
    blocks, row = {}, 0
    for kind, size in kinds:
        blocks.setdefault(kind, []).append(np.hstack([b[row:row + size, None], A[row:row + size]]))
        row += size
    assert row == A.shape[0]
    return blocks


def _same_blocks_up_to_order(ours, theirs, kind):
    assert len(ours) == len(theirs), kind
    free = list(range(len(theirs)))
    for block in ours:  # each of our cones is one of theirs, each of theirs used once
        scale = 1.0 + np.abs(block).max()
        match = [i for i in free if theirs[i].shape == block.shape and np.abs(theirs[i] - block).max() <= 1e-12 * scale]
        assert match, f"a {kind} cone of ours is not in CVXPY's data"
        free.remove(match[0])


def _our_kinds(form) -> list:
    """``(kind, rows)`` of each cone of the clarabel backend's data, in order."""
    kinds = []
    for cone in form.cones:
        kind = type(cone).__name__
        if kind == "ZeroConeT":
            kinds += [("zero", 1)] * cone.dim
        elif kind == "NonnegativeConeT":
            kinds += [("nonneg", 1)] * cone.dim
        elif kind == "SecondOrderConeT":
            kinds.append(("soc", cone.dim))
        elif kind == "ExponentialConeT":
            kinds.append(("exp", 3))
        else:  # a PSD triangle of an n x n matrix
            kinds.append(("psd", cone.dim * (cone.dim + 1) // 2))
    return kinds


def _equalities(A, b, n_zero, extra):
    """The equality rows ``(b | A)`` of the first ``n_zero`` rows on the shared columns, each
    signed so that its first nonzero is positive (an equality holds either way), split by
    whether they involve the ``extra`` columns (a side's own auxiliaries)."""
    rows = np.hstack([b[:n_zero, None], A[:n_zero]])
    signs = np.sign(rows[np.arange(n_zero), np.argmax(np.abs(rows) > 0, axis=1)])
    involved = np.abs(extra[:n_zero]).sum(axis=1) > 0 if extra.size else np.zeros(n_zero, dtype=bool)
    rows = rows * np.where(signs == 0, 1.0, signs)[:, None]
    return list(rows[~involved, None]), list(rows[involved, None])


@pytest.mark.parametrize("options", CASES)
def test_direct_data_equal_cvxpys_compiled_data_up_to_row_order(paper_a, requests_a, options):
    """A, b and the cones built by the clarabel backend are CVXPY's own compilation of the
    cvxpy backend's model (public ``get_problem_data``) for the same values, row for row
    up to the order of rows and of cones (and the sign of an equality), on the columns of
    the shared variables; CVXPY's other columns (its auxiliary ``R x`` of the quadratic)
    appear only in its equality rows, and those rows are the lifted form's ``y`` rows
    (the condensed form has none: its P is the Hessian); the objective is CVXPY's
    objective expression at random points."""
    _check_data_against_cvxpy(*_subproblem_values(paper_a, requests_a[:3], **options))


@pytest.fixture(scope="module")
def chance_a():
    """paper-a under the chance clearance, and replayed requests of its greedy closed loop."""
    scenario = load_scenario("paper-a").replace(clearance_model="chance")
    return scenario, replayed_requests("greedy", scenario, steps=24)


@pytest.mark.parametrize("subproblem", ["condensed", "lifted"])
def test_under_chance_the_data_and_answers_are_the_references(chance_a, subproblem):
    """Under ``clearance_model = "chance"`` each clearance row's tightening is a value of the
    subproblem (``bend_clear``): the clarabel backend's data with it are CVXPY's
    compilation (as ``test_direct_data_equal_cvxpys_compiled_data_up_to_row_order``), and
    both backends answer as the reference on requests 20-23 (values within 1e-7, increments
    within 1e-5 rad)."""
    scenario, requests = chance_a
    planner, seen = _subproblem_values(scenario, requests[20:23], horizon=4, subproblem=subproblem)
    assert all("bend_clear" in values for values in seen)
    _check_data_against_cvxpy(planner, seen)
    for backend in sorted(BACKENDS):
        planner, seen = _subproblem_values(scenario, requests[20:23], horizon=4, subproblem=subproblem,
                                           backend=backend)
        other = ReferenceBackend(planner.problem.layout, planner.options)
        for values in seen:
            a, b = planner.problem.backend.solve(values), other.solve(values)
            assert a.status == b.status == OK
            assert a.value == pytest.approx(b.value, abs=1e-7)
            np.testing.assert_allclose(a.d, b.d, rtol=0, atol=1e-5)


def _check_data_against_cvxpy(planner, seen) -> None:
    """``test_direct_data_equal_cvxpys_compiled_data_up_to_row_order``'s check of the
    subproblems ``seen`` by ``planner``."""
    form, layout = planner.problem.backend.form, planner.problem.layout
    sub = BACKENDS["cvxpy"](layout, planner.options).sub
    shared = [name for name in layout.columns if sub.variables.get(name) is not None]
    ours_columns = np.concatenate([np.arange(layout.n_x)[layout.columns[name]] for name in shared])
    ours_extra = np.setdiff1d(np.arange(layout.n_x), ours_columns)  # the lifted form's y
    rng = np.random.default_rng(0)
    for raw in seen[::2]:
        c = objective_scale(layout, raw)
        values, _ = scale_objective(layout, raw)  # as the cvxpy backend sets them
        with quiet_cvxpy():
            sub.set(values)
            data, _, inverse = sub.problem.get_problem_data("CLARABEL", enforce_dpp=True, solver_opts={})
        offsets = [i.var_offsets for i in inverse if sub.d.id in getattr(i, "var_offsets", {})][-1]
        columns = np.concatenate([offsets[sub.variables[name].id] + np.arange(sub.variables[name].size)
                                  for name in shared])
        theirs_A = data["A"].toarray()
        others = np.setdiff1d(np.arange(theirs_A.shape[1]), columns)
        dims = data["dims"]
        involved = np.flatnonzero(np.abs(theirs_A[:, others]).sum(axis=1)) if others.size else np.array([], int)
        assert np.all(involved < dims.zero)  # only the auxiliary's own equalities
        kinds = ([("zero", 1)] * dims.zero + [("nonneg", 1)] * dims.nonneg + [("soc", k) for k in dims.soc]
                 + [("psd", k * (k + 1) // 2) for k in dims.psd] + [("exp", 3)] * dims.exp)
        theirs = _cone_blocks(theirs_A[:, columns], data["b"], kinds)
        theirs_plain, theirs_aux = _equalities(theirs_A[:, columns], data["b"], dims.zero, theirs_A[:, others])
        P, q, A, b = form.data(raw, c)  # as the clarabel backend hands them to Clarabel
        ours_A = form.A.matrix(A).toarray()
        our_kinds = _our_kinds(form)
        ours = _cone_blocks(ours_A[:, ours_columns], b, our_kinds)
        n_zero = sum(kind == "zero" for kind, _ in our_kinds)
        ours_plain, ours_aux = _equalities(ours_A[:, ours_columns], b, n_zero, ours_A[:, ours_extra])
        for side in (ours, theirs):
            side.pop("zero", None)
        assert sorted(ours) == sorted(theirs)
        for kind in ours:
            _same_blocks_up_to_order(ours[kind], theirs[kind], kind)
        _same_blocks_up_to_order(ours_plain, theirs_plain, "equality")
        if layout.form == "lifted":  # y_j = sqrt(c) R_j [z_j; d_j]: CVXPY's auxiliary rows
            _same_blocks_up_to_order(ours_aux, theirs_aux, "factor")
        else:
            assert not ours_aux
        for _ in range(3):  # the objective at random points
            x = rng.normal(size=layout.n_x)
            for name in shared:
                sub.variables[name].value = x[layout.columns[name]]
            if layout.form == "lifted":  # y where its rows put it
                x[ours_extra] = 0.0
                x[ours_extra] = -(ours_A[:n_zero] @ x)[np.abs(ours_A[:n_zero, ours_extra]).sum(axis=1) > 0]
            with quiet_cvxpy():
                expected = sub.problem.objective.value
            assert _objective_of(form, P, q, x) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def _objective_of(form, P, q, x):
    """``x' P x / 2 + q' x`` of the data handed to Clarabel (P by its upper triangle)."""
    upper = form.P.matrix(P).toarray()
    return 0.5 * x @ (upper + upper.T - np.diag(np.diag(upper))) @ x + q @ x


UNREUSED = {"model": "sdp", "horizon": 3, "stage": "terminal", "hard_threats": True}


@pytest.mark.parametrize("options", [case for case in CASES if case != UNREUSED])
def test_a_reused_solver_answers_as_a_fresh_one_whatever_came_before(paper_a, requests_a, options):
    """Subproblems A, B, A through one re-used Clarabel solver: both answers to A are the
    bits of a fresh Clarabel solver on A's data; and a planner instance that planned
    other requests before plans request A as a fresh instance does."""
    planner, seen = _subproblem_values(paper_a, requests_a[:6], **options)
    backend = planner.problem.backend
    a, b = seen[1], seen[-1]
    first, _, again = backend.solve(a), backend.solve(b), backend.solve(a)
    fresh = backend.fresh(*backend.form.data(a, objective_scale(planner.problem.layout, a))).solve()
    for answer in (first, again):
        assert answer.status == OK
        assert np.array_equal(answer.d, np.asarray(fresh.x)[planner.problem.layout.columns["d"]])
        assert answer.value == first.value
    used = make_planner("convex", **options)
    plans = []
    for request in (requests_a[3], requests_a[5], requests_a[3]):
        used.reset(paper_a)
        plans.append(used.plan(request))
    alone = make_planner("convex", **options)
    alone.reset(paper_a)
    reference = alone.plan(requests_a[3])
    for plan in (plans[0], plans[2]):
        assert np.array_equal(plan.headings_rad, reference.headings_rad) and plan.objective == reference.objective


@pytest.mark.parametrize("options", [{"horizon": 10}, {"horizon": 6, "subproblem": "lifted", "curvature": "exact"}])
def test_a_solver_handed_only_what_changed_answers_as_a_fresh_one(paper_a, requests_a, options):
    """The subproblems of four steps in order through one re-used solver: it is handed
    only the parts of the data that changed (a step's later subproblems keep its first
    one's P under ``curvature="first"``; the lifted form's P, the identity, never
    changes) and of A only the entries that depend on the values; yet every answer is the bits of a fresh Clarabel solver on the whole data,
    and its value (Clarabel's ``obj_val``) is ``x' P x / 2 + q' x`` of that data at the
    answer, unscaled."""
    planner, seen = _subproblem_values(paper_a, requests_a[:4], **options)
    backend, layout, spies = planner.problem.backend, planner.problem.layout, []

    class Spy:  # the kept solver, recording what update() is handed
        def __init__(self, solver):
            self.solver, self.handed = solver, []

        def update(self, **data):
            self.handed.append({key: len(value[0]) if isinstance(value, tuple) else len(value)
                                for key, value in data.items()})
            self.solver.update(**data)

        def solve(self):
            return self.solver.solve()

    fresh_solver = backend.fresh
    backend.fresh = lambda *data: spies.append(Spy(fresh_solver(*data))) or spies[-1]  # the next solver kept
    backend.solver = None
    try:
        for values in seen:
            answer = backend.solve(values)
            c = objective_scale(layout, values)
            P, q, A, b = backend.form.data(values, c)
            fresh = fresh_solver(P, q, A, b).solve()
            x = np.asarray(fresh.x)
            assert answer.status == OK
            assert np.array_equal(answer.d, x[layout.columns["d"]]) and answer.value == fresh.obj_val / c
            assert answer.value == pytest.approx(_objective_of(backend.form, P, q, x) / c, rel=1e-12, abs=1e-12)
    finally:
        del backend.fresh
        backend.solver = None  # the problem is this thread's: its next solve builds a fresh solver
    spy, = spies  # one solver built, then only updated
    if layout.form == "lifted":  # P is the identity on y, held from the first data
        assert all("P" not in h for h in spy.handed)
    else:
        assert backend.form.P.nnz in [h.get("P") for h in spy.handed] and any("P" not in h for h in spy.handed)
    varying = backend.form.A_varying_slots.size  # handed alone when under a third of A, else A whole
    expected = varying if 3 * varying < backend.form.A.nnz else backend.form.A.nnz
    assert varying < backend.form.A.nnz and all(h["A"] == expected for h in spy.handed)


def test_a_refused_update_builds_a_fresh_solver_with_the_same_answer(paper_a, requests_a):
    planner, seen = _subproblem_values(paper_a, requests_a[:3], horizon=3)
    backend = planner.problem.backend
    expected = backend.solve(seen[0])

    class Refusing:
        def update(self, **data):
            raise ValueError("pattern changed")

    backend.solver = Refusing()
    answer = backend.solve(seen[0])
    assert np.array_equal(answer.d, expected.d) and not isinstance(backend.solver, Refusing)


QP_CASES = [case for case in CASES if case["model"] == "qp"]


class ReferenceBackend:
    """CVXPY's own ``Problem.solve`` of the CVXPY model, by Clarabel with the backends'
    settings: the reference every registered backend answers as (a backend of the
    contract, registered by the tests that use it)."""

    def __init__(self, layout, options):
        self.sub = CvxpySolve(layout, options).sub  # the cvxpy backend's model of the layout

    def compile(self) -> float:
        return 0.0

    def solve(self, values: dict) -> Result:
        scaled, c = scale_objective(self.sub.layout, values)
        problem = self.sub.problem
        with quiet_cvxpy():
            self.sub.set(scaled)
            problem.solve(solver="CLARABEL", **CLARABEL_SETTINGS)
        status = {"optimal": OK, "optimal_inaccurate": INACCURATE}.get(problem.status, FAILED)
        if status == FAILED:
            return Result(status, problem.status, None, float("nan"), 0.0, 0.0)
        return Result(status, problem.status, self.sub.d.value, problem.value / c, 0.0, 0.0)


@pytest.fixture
def with_reference(monkeypatch):
    monkeypatch.setitem(BACKENDS, "reference", ReferenceBackend)


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_every_backend_keeps_the_contract(paper_a, requests_a, backend):
    """Built and compiled by the planner, a ``Backend``; its answers in the toolkit's
    status words; values it cannot use (a NaN) a failed ``Result``, never an exception."""
    planner, seen = _subproblem_values(paper_a, requests_a[:2], horizon=3, backend=backend)
    solver = planner.problem.backend
    assert isinstance(solver, Backend) and planner.setup_times["compile_s"] >= 0.0
    answer = solver.solve(seen[0])
    assert answer.status in (OK, INACCURATE) and answer.d.shape == (planner.spec.n_headings,)
    assert np.isfinite(answer.value) and isinstance(answer.detail, str)
    broken = solver.solve({**seen[0], "b_clear": np.full_like(seen[0]["b_clear"], np.nan)})
    assert broken.status == FAILED and broken.d is None and np.isnan(broken.value)
    assert planner.problem.layout.value_shapes() == {name: np.shape(v) for name, v in seen[0].items()}


@pytest.mark.parametrize("backend", sorted(BACKENDS))
@pytest.mark.parametrize("options", QP_CASES)
def test_every_backend_plans_as_the_reference_does(paper_a, requests_a, options, backend, with_reference):
    """The same statuses and headings within 1e-6 rad on 12 replayed requests (for the
    lifted form from request 20 on: ``_first``)."""
    plans, first = {}, _first(options)
    for name in (backend, "reference"):
        planner = make_planner("convex", backend=name, **options)
        planner.reset(paper_a)
        plans[name] = [planner.plan(request) for request in requests_a[first:first + 12]]
    for a, b in zip(plans[backend], plans["reference"]):
        assert a.status == b.status and a.status in (OK, INACCURATE)
        np.testing.assert_allclose(a.headings_rad, b.headings_rad, rtol=0, atol=1e-6)


def test_the_backends_plan_sdp_logdet_alike_at_tight_tolerances(paper_a, requests_a, monkeypatch):
    """The sdp models' optimum is flat in some increments and the sdp-logdet model's
    scaled values are about 1e-5, so at Clarabel's default tolerances (1e-8) the two
    backends' plans differ by up to a few 1e-3 rad on these requests (measured;
    ``docs/planners.md``); with the tolerances at 1e-11 on both they agree within 2e-5
    rad (4.4e-6 measured), the same statuses: the difference is the solver's tolerance."""
    from planners import conic

    tight = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "tol_ktratio": 1e-9}
    for key, value in tight.items():
        monkeypatch.setitem(conic.CLARABEL_SETTINGS, key, value)
    options, plans = {"model": "sdp", "objective": "logdet", "horizon": 3}, {}
    for backend in ("clarabel", "cvxpy"):
        planner = make_planner("convex", backend=backend, **options)
        planner.reset(paper_a)
        solve = planner.problem.backend  # shared by the thread's planners: restored after the test
        monkeypatch.setattr(solve, "solver" if backend == "clarabel" else "options",
                            None if backend == "clarabel" else {**solve.options, **tight})
        plans[backend] = [planner.plan(request) for request in requests_a[:12]]
    for a, b in zip(plans["clarabel"], plans["cvxpy"]):
        assert a.status == b.status and a.status in (OK, INACCURATE)
        np.testing.assert_allclose(a.headings_rad, b.headings_rad, rtol=0, atol=2e-5)


@pytest.mark.parametrize("backend", sorted(BACKENDS))
@pytest.mark.parametrize("options", CASES)
def test_every_backend_solves_a_subproblem_as_the_reference_does(paper_a, requests_a, options, backend):
    """Each subproblem of 4 requests solved by the backend and the reference: the same status, the
    model's optimal value within 1e-7 (the sdp-logdet model's, whose scaled values are
    about 1e-5, within Clarabel's gap tolerance: ``_value_tolerance``), and the
    increments within 1e-6 rad for the qp model (1e-5 in the lifted form, from request 20 on:
    ``_first``).  The sdp model's optimum can be flat
    in some increments (its objective sees them only through the information of its
    stages; with ``stage="terminal"``, the last one's): there the two optimal points
    differ by 1e-5 to 2e-3 rad at the same optimal value, so only the value is compared."""
    first = _first(options)
    planner, seen = _subproblem_values(paper_a, requests_a[first:first + 4], backend=backend, **options)
    other = ReferenceBackend(planner.problem.layout, planner.options)
    for values in seen:
        a, b = planner.problem.backend.solve(values), other.solve(values)
        assert a.status == b.status == OK
        assert a.value == pytest.approx(b.value, abs=_value_tolerance(planner.problem.layout, values))
        if options["model"] == "qp":  # the lifted form's KKT systems are worse conditioned: 1.1e-6 measured
            np.testing.assert_allclose(a.d, b.d, rtol=0, atol=1e-5 if options.get("subproblem") == "lifted" else 1e-6)


def _first(options) -> int:
    """The first replayed request a comparison of answers starts at: 0, or 20 for the lifted
    form.  On paper-a's first requests (the prior's spread is kilometres) the model's
    optimum is flat in some increments at Clarabel's tolerance: the clarabel backend's
    data equal CVXPY's up to the order of rows and columns (tested), and that order alone
    moves the answer by up to 0.1 rad there (the condensed form's data are the same in
    both orders, so are its answers); from request 20 on the backends' plans agree within
    6e-7 rad (measured)."""
    return 20 if options.get("subproblem") == "lifted" else 0


def _value_tolerance(layout, values):
    """1e-7, or for the sdp-logdet model twice Clarabel's default gap tolerance (1e-8
    absolute plus relative, of the scaled objective) in unscaled units: its values are
    the small changes of ``log det`` from the nominal plan's, and the objective scale
    (``1 / slack_weight``) leaves them near 1e-5 in the solver."""
    if not layout.logdet:
        return 1e-7
    return 2 * 2e-8 / objective_scale(layout, values)


@pytest.mark.parametrize("options", [case for case in CASES if case["model"] == "sdp" and case.get("objective")])
@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_the_sdp_logdet_optimum_is_minus_log_det_of_the_schur_complement(paper_a, requests_a, options, backend):
    """Each sdp-logdet subproblem's optimal value (either backend) is, within the solver's
    tolerance, the weighted ``-log det`` of the Schur complement of each objective
    stage's information ``Y~_j(d)`` (``C + B d`` of its values) at the solution ``d``,
    computed here in NumPy, plus the exact L1 penalty of the half-planes with ``u = d^2``;
    and that, less the nominal plan's, is the exact change of ``sum log det`` of the
    stages' position covariances ``E G_j Y_j(d)^-1 G_j' E'`` (the unnormalised
    information of ``convex_sdp.information``, a separate path)."""
    from planners.convex_sdp import information

    planner, seen = _subproblem_values(paper_a, requests_a[:3], **{**options, "backend": backend})
    layout, backend_ = planner.problem.layout, planner.problem.backend
    m = len(layout.stages)
    schur = lambda Y: Y[:2, :2] - Y[:2, 2:] @ np.linalg.inv(Y[2:, 2:]) @ Y[2:, :2]
    for values in seen:
        answer = backend_.solve(values)
        assert answer.status == OK
        d = answer.d
        Y = values["C"].reshape(m, 4, 4) + (values["B"] @ d).reshape(m, 4, 4)
        model = -values["stage_weight"] * sum(np.linalg.slogdet(schur(0.5 * (y + y.T)))[1] for y in Y)
        u = d ** 2
        margin = values["A_clear"] @ d + values["b_clear"] - layout.bend_clear() @ u
        penalty = np.maximum(1.0 - margin, 0.0).sum()
        if layout.K:
            margin = values["A_threat"] @ d + values["b_threat"] - layout.bend_threat() @ u
            penalty += np.maximum(1.0 - margin, 0.0).sum()
        assert answer.value == pytest.approx(model + layout.slack_weight * penalty,
                                             abs=_value_tolerance(layout, values))
        Y0 = values["C"].reshape(m, 4, 4)
        assert np.abs(Y0 - np.eye(4)).max() < 1e-12  # normalised at the nominal plan
    # the normalisation only moves log det by a constant: the change from the nominal plan
    # is the one of the position covariances of the unnormalised information
    request = requests_a[2]
    fresh = make_planner("convex", **{**options, "backend": backend})
    fresh.reset(paper_a)
    params, psi = fresh.problem.step(request).params, fresh.nominal(request)[0]  # the first subproblem's nominal
    values = _subproblem_values(paper_a, [request], **{**options, "backend": backend})[1][0]
    H, n = layout.H, layout.n
    out = [np.asarray(v) for v in fresh.problem.lin.linearise(psi.ravel(), params)]
    scale = float(fresh.spec.parameters.read(params, "tracking_scale"))
    _, C, B, G = information(request, scale, H, out[0].reshape(H, 3), out[1].reshape(H, 3, n))
    C, B, G = C[layout.stages], B[layout.stages], G[layout.stages]
    E = np.eye(4)[[0, 2]]

    def log_det_covariances(d):
        Y = C + B @ d
        return sum(np.linalg.slogdet(E @ g @ np.linalg.inv(y) @ g.T @ E.T)[1] for g, y in zip(G, Y))

    def normalised(d):
        Y = values["C"].reshape(m, 4, 4) + (values["B"] @ d).reshape(m, 4, 4)
        return -sum(np.linalg.slogdet(schur(0.5 * (y + y.T)))[1] for y in Y)

    rng = np.random.default_rng(1)
    for d in [fresh.problem.backend.solve(values).d, 0.1 * rng.normal(size=n)]:
        assert normalised(d) == pytest.approx(log_det_covariances(d) - log_det_covariances(np.zeros(n)),
                                              rel=1e-9, abs=1e-12)


def _exact(request, psi, options, params):
    """The exact scaled horizon cost of headings ``psi`` (H, N) in NumPy: the shared cost
    model's stages (objective, stage) over the positions flown, plus the eq. 26 excess
    (unless the threats are hard), each divided as the planner's parameters ``params`` say."""
    from planners.horizon import ParameterLayout

    s = request.scenario
    steps, p = [], request.positions_m
    for heading in psi:
        p = p + s.speed_mps * s.dt_s * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        steps.append((p[:, 0], p[:, 1]))
    cost = request.cost
    stages = cost.horizon_stages(NUMPY, request.posterior.P, request.posterior.x, steps, options["objective"])
    tracking = sum(stages) if options["stage"] == "sum" else stages[-1]
    layout = ParameterLayout(s.n_platforms)
    scale, mse = (layout.read(params, name) for name in ("tracking_scale", "predicted_mse_m2"))
    if options.get("hard_threats"):
        return tracking / scale
    threat = sum(cost.threat_term(NUMPY, px, py) for px, py in steps)
    threat -= cost.threat_weight_m2 * len(cost.threats) * s.n_platforms * len(steps)
    return tracking / scale + threat / mse


@pytest.mark.parametrize("options", [{"objective": "mse", "stage": "sum"},
                                     {"objective": "logdet", "stage": "terminal"},
                                     {"objective": "mse", "stage": "terminal", "hard_threats": True}])
def test_the_qp_models_hessian_is_the_exact_costs(paper_a, requests_a, options):
    """The qp model's gradient and Hessian (computed on the stage-structured problem at
    this horizon) equal the exact horizon cost's: the gradient by central differences of the NumPy
    cost apart, the Hessian by central differences of the rolled-out cost's gradient
    (CasADi's reverse mode, a separate path); the Jacobian of the positions by central
    differences of the positions flown."""
    planner = make_planner("convex", horizon=STAGE_CURVATURE_FROM, curvature="first", **options)
    planner.reset(paper_a)
    request = requests_a[30]
    model = planner.problem.step(request)
    params, psi = model.params, planner.nominal(request)[0]
    lin, n = planner.problem.lin, psi.size
    grad, hess, jac = lin.linearise(psi.ravel(), params)
    step = lambda i, sign, h: psi + sign * h * np.eye(n)[i].reshape(psi.shape)
    fd_grad = np.array([(_exact(request, step(i, 1, 1e-4), options, params)
                         - _exact(request, step(i, -1, 1e-4), options, params)) / 2e-4 for i in range(n)])
    np.testing.assert_allclose(grad, fd_grad, rtol=1e-5, atol=1e-6 * np.abs(fd_grad).max())
    rolled = lambda x: lin.gradient(x.ravel(), params)[0].ravel()
    np.testing.assert_allclose(rolled(psi), grad, rtol=1e-12, atol=1e-12 * np.abs(grad).max())
    fd = np.stack([(rolled(step(i, 1, 1e-5)) - rolled(step(i, -1, 1e-5))) / 2e-5 for i in range(n)], axis=1)
    np.testing.assert_allclose(hess, fd, rtol=0, atol=1e-6 * np.abs(fd).max())
    flown = lambda x: model.evaluate(x).positions.ravel()
    fd_jac = np.stack([(flown(step(i, 1, 1e-5)) - flown(step(i, -1, 1e-5))) / 2e-5 for i in range(n)], axis=1)
    np.testing.assert_allclose(jac, fd_jac, rtol=0, atol=1e-6 * np.abs(fd_jac).max())


@pytest.mark.parametrize("objective", ["mse", "logdet"])
@pytest.mark.parametrize("stage", ["sum", "terminal"])
def test_the_qp_model_is_the_exact_costs_value_and_gradient(paper_a, requests_a, objective, stage):
    """At the nominal plan the convex model's value and gradient equal the exact horizon
    cost's, computed apart in NumPy (central finite differences for the gradient)."""
    options = {"objective": objective, "stage": stage}
    planner = make_planner("convex", horizon=4, **options)
    planner.reset(paper_a)
    for request in requests_a[10:40:10]:
        params = planner.problem.step(request).params
        psi = planner.nominal(request)[0]
        J, _ = planner.problem.lin.cost(psi.ravel(), params)
        assert float(J[0, 0]) == pytest.approx(_exact(request, psi, options, params), rel=1e-10, abs=1e-12)
        grad = planner.problem.lin.linearise(psi.ravel(), params)[0].ravel()
        h, fd = 1e-4, np.empty(psi.size)
        for i in range(psi.size):
            e = np.zeros(psi.size)
            e[i] = h
            fd[i] = (_exact(request, psi + e.reshape(psi.shape), options, params)
                     - _exact(request, psi - e.reshape(psi.shape), options, params)) / (2 * h)
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


@pytest.mark.parametrize("options", [{"objective": "logdet", "stage": "terminal", "horizon": 2},
                                     {"model": "sdp", "stage": "terminal", "horizon": 2, "iterations": 1},
                                     {"backend": "cvxpy", "objective": "logdet", "horizon": 2, "iterations": 1},
                                     {"model": "sdp", "objective": "logdet", "horizon": 2, "iterations": 1}])
def test_the_contract_for_the_new_options(options):
    check_planner(lambda: make_planner("convex", **options))
    check_threads(lambda: make_planner("convex", **options), steps=12)
    check_lockstep(lambda: make_planner("convex", **options), steps=12)
