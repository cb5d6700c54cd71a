"""HPIPM called directly for the real-time iteration's stage-structured QPs
(``planners.rti_hpipm``): its solution against qpOASES and CasADi's own HPIPM interface
on the same QPs (the objective, the step, and the KKT conditions its multipliers must
meet), a reused solver against a fresh one, and the screened QP against the full one."""

import numpy as np
import pytest

from planners import make_planner
from planners.rti_hpipm import ConicStageQP, HpipmQPs, StageQP

TIGHT = {"iter_max": 300, "tol_stat": 1e-11, "tol_eq": 1e-11, "tol_ineq": 1e-11, "tol_comp": 1e-11}


@pytest.fixture(scope="module")
def captured():
    """The real-time iteration (HPIPM, N = 3, H = 5) after three replayed greedy requests,
    and the QP data ``(h, grad, jac, lba, uba, lbx, ubx)`` it handed HPIPM on each."""
    from compare.testing import bench_scenario, replayed_requests

    scenario = bench_scenario(3)
    planner = make_planner("nlp", horizon=5, solver="sqp", qp_solver="hpipm")
    planner.reset(scenario)
    rti, calls = planner.solve, []
    solve = rti.hpipm.solve
    rti.hpipm.solve = lambda *data: calls.append(data) or solve(*data)
    for request in replayed_requests("greedy", scenario, 3):
        assert planner.plan(request).status == "ok"
    assert len(calls) == 3
    return rti, calls


def _every(rti):
    return np.arange(rti.n_x), np.arange(rti.n_g)


def _dense(sparsity, nonzeros):
    import casadi as ca

    return np.array(ca.DM(sparsity, nonzeros))


def _qpoases(rti, data):
    """The QP's step and multipliers by qpOASES (an active-set method, exact on its active set)."""
    import casadi as ca

    h, grad, jac, lba, uba, lbx, ubx = data
    qp = ca.conic("reference", "qpoases", {"h": rti.h_sp, "a": rti.jac_sp}, {"printLevel": "none"})
    out = qp(h=ca.DM(rti.h_sp, h), g=grad, a=ca.DM(rti.jac_sp, jac), lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    assert qp.stats()["success"]
    return tuple(np.ravel(out[k].full()) for k in ("x", "lam_x", "lam_a"))


def test_direct_hpipm_solves_the_qp_qpoases_and_casadis_hpipm_solve(captured):
    # the stage blocks are taken by index maps, the first state eliminated, the one-sided
    # rows held at +-inf, and the dynamics' multipliers rebuilt from stationarity: any slip
    # in one of those changes the solution or breaks the KKT conditions checked here
    rti, calls = captured
    nlp = rti.nlp
    direct = StageQP(nlp, rti.h_sp, rti.jac_sp, *_every(rti), "robust", TIGHT)
    through_casadi = ConicStageQP(nlp, rti.h_sp, rti.jac_sp, *_every(rti), nlp.structure(),
                                  {"mode": "robust", "inf": 1e4, **TIGHT})
    for data in calls:
        h, grad, jac, lba, uba, lbx, ubx = data
        H, J = _dense(rti.h_sp, h), _dense(rti.jac_sp, jac)
        want = _qpoases(rti, data)
        objective = lambda d: 0.5 * d @ H @ d + grad @ d  # noqa: E731
        # (CasADi's interface boxes every variable at +-inf = 1e4, whose barrier terms move
        # the solution of these flat QPs, curvatures down to the 1e-6 floor, by 4e-5 relative)
        for solver, rtol in ((direct, 1e-5), (through_casadi, 1e-4)):
            step, lam_x, lam_g = solver.solve(*data)
            assert solver.stats()["success"]
            scale = np.abs(want[0]).max()
            assert np.abs(step - want[0]).max() <= rtol * scale
            assert abs(objective(step) - objective(want[0])) <= 1e-9 * max(1.0, abs(objective(want[0])))
            rows = J @ step
            assert (lba - rows).max() <= 1e-8 * scale and (rows - uba).max() <= 1e-8 * scale
            # stationarity in CasADi's sign convention, H d + g + J' lam_g + lam_x = 0, and
            # each multiplier's sign where its side is active
            residual = H @ step + grad + J.T @ lam_g + lam_x
            assert np.abs(residual).max() <= 1e-6 * np.abs(grad).max()
            for got, ref in ((lam_x, want[1]), (lam_g, want[2])):
                assert np.abs(got - ref).max() <= 1e-5 * max(1.0, np.abs(ref).max())


def test_a_reused_hpipm_solver_gives_the_bits_of_a_fresh_one(captured):
    # HPIPM's memory is kept between solves; its interior point starts cold every solve, so
    # the answer to a QP cannot depend on the QPs solved before it
    rti, calls = captured
    reused = rti.hpipm.fork()
    for data in calls:
        got = reused.solve(*data)
    fresh = rti.hpipm.fork().solve(*calls[-1])
    for a, b in zip(got, fresh):
        assert np.array_equal(a, b)
    # the full QP too (the screened one is kept on these requests)
    full = StageQP(rti.nlp, rti.h_sp, rti.jac_sp, *_every(rti), "speed", {"tol_stat": 1e-8})
    for data in calls:
        got = full.solve(*data)
    fresh = StageQP(rti.nlp, rti.h_sp, rti.jac_sp, *_every(rti), "speed", {"tol_stat": 1e-8}).solve(*calls[-1])
    for a, b in zip(got, fresh):
        assert np.array_equal(a, b)


def test_screened_hpipm_qp_is_the_full_qp_where_it_is_kept(captured):
    # the real-time iteration hands HPIPM the lifted QP without its clearance rows and
    # slacks first, and keeps that step where it meets the dropped rows with the slacks at
    # zero: it must then be the full QP's solution (both solved tightly here, so that their
    # interior-point paths do not differ), and a step that breaks a dropped row is refused
    rti, calls = captured
    qps: HpipmQPs = rti.hpipm
    screen, nlp = qps.screen, rti.nlp
    reduced = StageQP(nlp, rti.h_sp, rti.jac_sp, screen.keep, screen.rows, "robust", TIGHT)
    full = StageQP(nlp, rti.h_sp, rti.jac_sp, *_every(rti), "robust", TIGHT)
    kept = 0
    for data in calls:
        h, grad, jac, lba, uba, lbx, ubx = data
        want = full.solve(*data)
        got = screen.complete(*reduced.solve(*data), h, grad, jac, lba, lbx)
        if got is None:
            continue
        kept += 1
        for a, b in zip(got, want):  # to 1e-4: curvatures down to the 1e-6 floor leave tight solves apart
            assert np.abs(a - b).max() <= 1e-4 * np.abs(b).max()
    assert kept == len(calls)
    h, grad, jac, lba, uba, lbx, ubx = calls[-1]
    blocked = lba.copy()  # a clearance row that asks for more than the kept step gives
    blocked[screen.dropped[0]] = 1e3
    assert screen.complete(*reduced.solve(h, grad, jac, blocked, uba, lbx, ubx), h, grad, jac, blocked, lbx) is None


def test_hpipm_interface_chooses_the_qp_and_both_plan():
    # the option that keeps CasADi's interface reachable (to measure the direct one
    # against it) builds its QPs there, and both plan within the turn limit; that the two
    # solve the same QP is the first test's (tightly: at the default tolerance each stops
    # at its own point of the QP's flat directions)
    from compare.testing import bench_scenario, replayed_requests

    scenario = bench_scenario(3)
    requests = replayed_requests("greedy", scenario, 2)
    for interface, kind in (("direct", StageQP), ("casadi", ConicStageQP)):
        planner = make_planner("nlp", horizon=4, solver="sqp", qp_solver="hpipm", hpipm_interface=interface)
        planner.reset(scenario)
        qps = planner.solve.hpipm
        assert all(isinstance(qp, kind) for qp in (qps.screened, qps.full, qps.retry))
        for request in requests:
            plan = planner.plan(request)
            assert plan.status == "ok"
            turns = np.abs(np.angle(np.exp(1j * (plan.headings_rad - request.headings_rad))))
            assert turns.max() <= scenario.max_turn_rad * (1.0 + 1e-9)
    with pytest.raises(Exception, match="hpipm_interface must be one of direct, casadi"):
        make_planner("nlp", horizon=4, solver="sqp", qp_solver="hpipm", hpipm_interface="ctypes")
