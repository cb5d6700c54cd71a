"""The solvers behind ``planners.nlp``: which CasADi plugins load, IPOPT's and FATROP's
options, just-in-time compilation, the one call a solve makes, and the vocabulary of
their return statuses and timings.  Knows nothing of the problem but its sizes and bounds."""

from __future__ import annotations

from .base import INACCURATE, OK
from .casadi_util import InPlace

# Solver return statuses -> the toolkit's vocabulary (anything else is a failure).
SOLVER_STATUS = {
    "Solve_Succeeded": OK,
    "Solved_To_Acceptable_Level": INACCURATE,
    "Feasible_Point_Found": INACCURATE,
}
RTI_STATUS = {"Maximum_Iterations_Exceeded": OK}


def plugin_available(kind: str, name: str) -> tuple:
    """``(ok, message)``: whether the installed CasADi loads the solver plugin ``name``."""
    import casadi as ca

    loads = ca.has_nlpsol(name) if kind == "nlpsol" else ca.has_conic(name)
    return loads, f"the installed CasADi ({ca.__version__}) has no {kind} plugin {name!r}"


def jit_options(options) -> dict:
    """CasADi's just-in-time compilation through the system's C compiler, at -O1: of -O0,
    -O1 and -O2, the level whose faster steps repay its compile time soonest
    (docs/performance.md has the figures)."""
    if not options.jit:
        return {}
    return {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}}


def solver_options(options, nlp, cold: bool = False, searched: bool = False) -> dict:
    """The ``nlpsol`` options of IPOPT or FATROP for the ``NLPOptions`` ``options`` on the
    ``HorizonNLP`` ``nlp`` (FATROP takes its stage ``structure()``).  ``cold``: IPOPT's own
    start (no warm-start pushes, its default barrier ``mu_init`` of 0.1), for a solve that
    has no previous plan.  ``searched``: the warm-start options with the probing barrier
    oracle, for a first step started from the start search's plan (whose zero multipliers
    the adaptive oracle's quality function reads as far from optimal)."""
    common = {**jit_options(options), "print_time": False, "error_on_fail": False}
    lifted = nlp.layout is not None
    if options.solver == "fatrop":
        return {**common, "structure_detection": "manual", **nlp.structure(),
                "fatrop": {"print_level": 0, "max_iter": options.max_iter or 100, "tol": 1e-6,
                           "mu_init": 1e-4,
                           # CasADi hands FATROP the variables' bounds as inequality rows, each with
                           # a slack that FATROP pushes bound_push into the interior while the
                           # variable stays on the bound: the warm start's zero clearance slacks
                           # become rows 1e-2 off, which the slack weight rewards pushing further
                           # out; its line search then stalls and its restoration phase can loop
                           # without end (its inertia correction has no cap).  Pushed little, as
                           # IPOPT's warm start is.
                           "bound_push": 1e-8, "bound_frac": 1e-8}}
    cap = {} if options.max_time_s is None else {"max_wall_time": options.max_time_s}
    if cold:
        return {**common, "calc_lam_p": False, "ipopt": {
            **cap, "print_level": 0, "sb": "yes", "max_iter": options.max_iter or 100, "tol": 1e-6,
            "acceptable_tol": 1e-4, "mu_strategy": "adaptive",
            "mumps_permuting_scaling": 0, "mumps_scaling": 0, "mumps_pivot_order": 0}}
    return {**common, "calc_lam_p": False, "ipopt": {
        **cap, "print_level": 0, "sb": "yes", "max_iter": options.max_iter or 100,
        "tol": 1e-6, "acceptable_tol": 1e-4,
        "mu_strategy": "adaptive", "mu_init": 1e-4,
        # a warm start from the shifted plan, primal and dual (the slack bounds' multipliers
        # too: about slack_weight when a slack is zero), pushed little; the bound multipliers
        # 1e-5 into the interior (without the slacks' multipliers a solve takes more iterations,
        # and a push of 1e-9 takes bad steps)
        "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
        "warm_start_mult_bound_push": 1e-5, "warm_start_slack_bound_push": 1e-9,
        # a KKT system of some 100 rows: MUMPS's scaling and ordering analyses cost more than
        # they save (the iterates and objectives are the same without them)
        "mumps_permuting_scaling": 0, "mumps_scaling": 0, "mumps_pivot_order": 0,
        # multiple shooting: its multipliers are consistent (the costates) and the bound
        # multipliers pushed 1e-9 in keep a warm solve at 3-4 iterations, against 5-6 at 1e-5
        **({"warm_start_mult_bound_push": 1e-9} if lifted else {}),
        # a searched first step: the probing oracle takes the barrier from the affine step,
        # which from that start is short; with the quality function a first step walked
        # many times the iterations probing takes (docs/performance.md)
        **({"mu_oracle": "probing"} if searched else {}),
    }}


def stacked_solve(solver, nlp) -> InPlace:
    """One call per solve of ``solver`` on the ``HorizonNLP`` ``nlp``: its stacked input
    (``nlp.input_vector``) in one vector, its stacked output (``nlp.output_vector``) in
    another, the bounds inside (each array that crosses from NumPy into CasADi has a fixed
    cost, and a plain solver call passes eight)."""
    import casadi as ca

    stacked = ca.MX.sym("stacked", 2 * nlp.n_x + nlp.n_p + nlp.n_g)
    x0_, p_, lam_x0_, lam_g0_ = nlp.split_input(stacked)
    sol = solver(x0=x0_, p=p_, lam_x0=lam_x0_, lam_g0=lam_g0_, lbx=nlp.lbx, ubx=nlp.ubx, lbg=nlp.lbg, ubg=nlp.ubg)
    return InPlace(ca.Function("solve", [stacked], [nlp.output_vector(sol["x"], sol["f"], sol["lam_x"],
                                                                      sol["lam_g"])]))


def casadi_seconds(stats: dict) -> float:
    """Wall time of one solve spent in CasADi's evaluations of the problem's functions."""
    if "t_wall_casadi" in stats:  # the real-time iteration's own count
        return stats["t_wall_casadi"]
    return float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_")))
