"""Receding-horizon NLP planner (CasADi): the next H headings of every platform at once,
with the turn-rate and clearance constraints inside the problem.  Its solvers' options and
the one call a solve makes are in ``planners.nlp_solvers``."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import numpy as np

from models import CostModel
from models.bearings import wrap_angle
from models.options import option
from models.safety import rollout_positions
from models.scenario import KEEP_OUT, PENALTY

from .base import FALLBACK, OK, Plan, PlanRequest
from .casadi_util import quiet_stdout, single_threaded_casadi_blas
from .heading_plans import shift_plan
from .horizon import SHIFTED_PLAN, HorizonOptions, HorizonPlanner, HorizonSpec, horizon_spec
from .horizon_nlp import HorizonNLP, single_shooting_problem
from .nlp_solvers import (RTI_STATUS, SOLVER_STATUS, casadi_seconds, jit_options, plugin_available, solver_options,
                          stacked_solve)
from .nlp_search import StartSearch
from .nlp_warm import initial_guess
from .problem_cache import ProblemCache
from .rti import RealTimeIteration
from .rti_hpipm import INTERFACES
from .stages import stage_problem

TRANSCRIPTIONS = ("auto", "single", "multiple")
# "auto": the stage-structured problem from this horizon on (docs/planners.md says why)
AUTO_MULTIPLE_FROM_HORIZON = 30
# IPOPT's lifted positions in km, about 1 as the lifted covariance is (docs/planners.md)
IPOPT_POSITION_UNIT_M = 1000.0
SOLVERS = ("ipopt", "fatrop", "sqp")
# a step whose objective scale (the predicted MSE) changed by this factor since the last
# step planned is far from the shifted plan's optimum: IPOPT starts it from the start search
FAR_STEP_RATIO = 10.0
QP_SOLVERS = ("qpoases", "hpipm", "osqp", "daqp", "qrqp", "proxqp")  # a real-time iteration stops there by design


@dataclass(frozen=True)
class NLPOptions(HorizonOptions):
    transcription: str = option("auto", '"single" (headings only, the covariance rolled out in one expression), '
                                '"multiple" (stage states lifted, dynamics as equalities; stages.stage_problem), or '
                                '"auto" (multiple for fatrop, hpipm and horizons of 30 steps or more, else single)')
    solver: str = option("ipopt", '"ipopt" (to convergence, sparse KKT by MUMPS), "fatrop" (to convergence, Riccati '
                         'on the stages; multiple shooting only; it can hang on single-platform requests, '
                         'docs/planners.md), or "sqp" (real-time iterations: exact Hessian, convexified, one QP '
                         'by qp_solver)')
    qp_solver: str = option("qpoases", 'the real-time iteration\'s QP solver (sqp only): "qpoases", "hpipm" '
                            '(multiple shooting only), "osqp", "daqp", "qrqp", "proxqp"')
    hpipm_interface: str = option("direct", 'how the real-time iteration calls HPIPM (qp_solver "hpipm"): "direct" '
                                  '(its C interface, planners.rti_hpipm) or "casadi" (CasADi\'s conic interface, '
                                  'kept to measure against)')
    max_iter: int | None = option(None, "iterations of one solve: default 100 for ipopt, 1 for sqp",
                                  at_least=1, at_most=10_000)
    jit: bool = option(False, "compile the problem's functions to C (needs a C compiler; tens of seconds at "
                       "H = 10, in every thread that builds the problem)")
    # a time cap makes a run depend on the machine's load, and a seed must fix a run exactly
    max_time_s: float | None = option(None, "IPOPT's wall-time cap of one solve (ipopt only); off by default",
                                      above=0.0)
    inflate_clearance: bool = option(False, "keep the legs between waypoints outside d_min too")
    start_search: bool = option(True, "ipopt: start a run's first step, and a step after the estimate jumped "
                                "tenfold, from a search over turn-and-hold plans (nlp_search)")

    def spec(self, scenario) -> HorizonSpec:
        """The shared spec; a real-time iteration (``sqp``) meets the clearance to first
        order only (``horizon_spec``'s ``first_order``), and ``inflate_clearance`` widens it."""
        return horizon_spec(scenario, self, first_order=self.solver == "sqp", inflate_clearance=self.inflate_clearance)

    def resolved_transcription(self) -> str:
        """The transcription a problem is built in: ``transcription`` itself, or for
        ``"auto"`` the stage-structured problem where a solver needs it (FATROP, HPIPM) or
        where the horizon is ``AUTO_MULTIPLE_FROM_HORIZON`` steps or more (IPOPT), else
        single shooting (a real-time iteration on another QP solver stays single: the
        lifted QP is too large for a dense one)."""
        if self.transcription != "auto":
            return self.transcription
        if self.solver == "fatrop" or (self.solver == "sqp" and self.qp_solver == "hpipm"):
            return "multiple"
        if self.solver == "ipopt" and self.horizon >= AUTO_MULTIPLE_FROM_HORIZON:
            return "multiple"
        return "single"

    def __post_init__(self):
        self.check("nlp", [
            (self.transcription in TRANSCRIPTIONS,
             f"transcription must be one of {', '.join(TRANSCRIPTIONS)}, got {self.transcription!r}"),
            (self.solver in SOLVERS, f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}"),
            (self.qp_solver in QP_SOLVERS, f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {self.qp_solver!r}"),
            (self.hpipm_interface in INTERFACES,
             f"hpipm_interface must be one of {', '.join(INTERFACES)}, got {self.hpipm_interface!r}"),
            (self.solver != "fatrop" or self.transcription != "single",
             "solver 'fatrop' needs transcription = 'multiple' (it solves stage-structured problems)"),
            (self.solver != "sqp" or self.qp_solver != "hpipm" or self.transcription != "single",
             "qp_solver 'hpipm' needs transcription = 'multiple' (it solves stage-structured QPs)"),
            plugin_available("nlpsol", self.solver if self.solver != "sqp" else "ipopt"),
            plugin_available("conic", self.qp_solver if self.solver == "sqp" else "qpoases"),
            (self.max_iter is None or (isinstance(self.max_iter, int) and self.max_iter >= 1),
             f"max_iter must be an integer >= 1, got {self.max_iter!r}"),
            (self.max_time_s is None or self.max_time_s > 0, f"max_time_s must be positive, got {self.max_time_s!r}"),
            (isinstance(self.jit, bool), f"jit must be true or false, got {self.jit!r}"),
            (isinstance(self.start_search, bool), f"start_search must be true or false, got {self.start_search!r}"),
        ])


class NLPSolver:
    """The NLP of one (scenario, options), built once (``ProblemCache``) and re-solved with
    new parameters: ``nlp``, the ``HorizonNLP`` of ``options.transcription`` (single
    shooting, or ``stages.stage_problem`` with IPOPT's lifted positions in km), and
    ``solve``, one call per solve on its stacked input (``HorizonNLP.input_vector``):
    IPOPT's or FATROP's (``nlp_solvers.stacked_solve``), or a ``RealTimeIteration``
    (which each planner instance forks); ``first_solve()`` the one of a step with no
    previous plan."""

    def __init__(self, scenario, options: NLPOptions):
        import casadi as ca

        single_threaded_casadi_blas()
        self.spec = spec = options.spec(scenario)
        cost = CostModel(scenario)
        self.transcription = options.resolved_transcription()
        if self.transcription == "single":
            self.nlp = single_shooting_problem(spec, cost)
        else:
            self.nlp = stage_problem(spec, cost, IPOPT_POSITION_UNIT_M if options.solver == "ipopt" else 1.0)
        self.options, self._cold_solve, self._search = options, None, None
        if options.solver == "sqp":
            self.solve = RealTimeIteration(self.nlp, options.max_iter or 1, jit_options(options), options.qp_solver,
                                           options.hpipm_interface)
            return
        with quiet_stdout():
            solver = ca.nlpsol("aoa_nlp", options.solver, self._nlp_dict(), solver_options(options, self.nlp))
        self.solve = stacked_solve(solver, self.nlp)
        if options.solver == "ipopt" and options.start_search:  # built with the problem, not on a first step
            self.first_solve(), self.start_search()

    def _nlp_dict(self) -> dict:
        return {"x": self.nlp.x, "p": self.nlp.p, "f": self.nlp.f, "g": self.nlp.g}

    def first_solve(self):
        """The solve of a step with no previous plan.  For IPOPT started from the start
        search (``start_search``), the warm-start options with the probing barrier oracle
        (``solver_options(searched=True)``).  Without the search, on the lifted problem,
        IPOPT's own start (``solver_options(cold=True)``): from the first guess over a long
        horizon the warm-start options ran into the iteration cap (N = 3, H = 40: 100
        iterations unsolved, against 53 to the optimum cold).  Otherwise ``solve``.  Built on
        first use, once a problem."""
        searched = self.options.start_search
        if self.options.solver != "ipopt" or (self.nlp.layout is None and not searched):
            return self.solve
        if self._cold_solve is None:
            import casadi as ca

            with quiet_stdout():
                solver = ca.nlpsol("aoa_nlp_first", self.options.solver, self._nlp_dict(),
                                   solver_options(self.options, self.nlp, cold=not searched, searched=searched))
            self._cold_solve = stacked_solve(solver, self.nlp)
        return self._cold_solve

    def start_search(self) -> StartSearch:
        """The start search on this problem (``planners.nlp_search``), built on first use."""
        if self._search is None:
            self._search = StartSearch(self.nlp)
        return self._search


class NLPPlanner(HorizonPlanner):
    """Receding horizon: minimise the predicted covariance rolled over the next H
    steps (the shared cost model in CasADi symbols) over the headings, with
    ``|psi_j - psi_{j-1}| <= phi`` and ``|p_j - F^j x| >= d_min`` (with an L1
    slack) inside the problem, then fly the first heading.

    The problem is built once per (scenario, options) and re-solved each step,
    warm-started from the previous plan and multipliers shifted by one step:
    by IPOPT (``solver="ipopt"``) or FATROP (``"fatrop"``) to convergence, or by ``max_iter`` real-time SQP
    iterations (``solver="sqp"``, one by default; its clearance circle sits
    further out (``horizon_spec``'s ``first_order``), as it meets the constraint to first order
    only; its QP solver is ``qp_solver``).  ``transcription`` chooses the problem: the
    headings alone (``"single"``) or ``stages.stage_problem``'s states lifted stage by
    stage (``"multiple"``).  ``jit=True`` compiles the problem's functions to C first.  When the solver
    fails the planner flies the shifted previous plan, or the greedy heading if
    there is none, and says ``fallback``.  ``horizon=1`` is the exact one-step
    optimum that the greedy step approximates.
    """

    name = "nlp"
    threat_models = (PENALTY, KEEP_OUT)  # keep-out as constraint rows (slack only where none is feasible)
    description = ("receding-horizon NLP (CasADi; IPOPT, FATROP or real-time SQP; single or multiple shooting) "
                   "with turn-rate and clearance constraints")
    Options = NLPOptions
    cache = ProblemCache(NLPSolver)

    def reset(self, scenario, seed: int = 0) -> None:
        super().reset(scenario, seed)  # self._previous: (psi (H, N), lam_x, lam_g) of the last solve
        self._scale_m2 = None  # the predicted MSE of the last request planned (far_step)
        # the IPOPT solve keeps nothing between calls; a real-time iteration's QP solver does
        solve = self.problem.solve
        self.solve = solve.fork() if isinstance(solve, RealTimeIteration) else solve

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        nlp: HorizonNLP = self.problem.nlp
        params = self.spec.parameter_vector(request)
        turn_clamp = self.spec.turn_limit_rad if self.options.solver == "sqp" else None  # nlp_warm.shifted_plan
        cold, far = self._previous is None, self.far_step(request)
        search = self.problem.start_search() if far and self.options.start_search and self.options.solver == "ipopt" \
            else None
        x0, lam_x, lam_g, first_guess = initial_guess(nlp, self._previous, request, params, turn_clamp,
                                                      self.first_guess, search)
        solve = self.solve
        if self._previous is None and not isinstance(solve, RealTimeIteration):
            solve = self.problem.first_solve()
        quiet = quiet_stdout() if not solve.solved_once else contextlib.nullcontext()  # qpOASES's banner
        tic = time.perf_counter()
        try:
            with quiet:
                solution = nlp.unpack(solve(nlp.input_vector(x0, params, lam_x, lam_g)))
            solve.solved_once = True
            stats = solve.stats()
            status = self._status(stats, solution.x)
        except RuntimeError as exc:  # CasADi raises on NaN/Inf in evaluation
            stats, status = {"return_status": f"error: {exc}"}, FALLBACK
        solve_s = time.perf_counter() - tic
        iterations = int(stats.get("iter_count", 0))
        if status == FALLBACK:
            return self._fallback(request, start, stats, iterations)
        psi, slack = solution.headings, solution.slacks
        self._previous = (psi, solution.lam_x, solution.lam_g)
        s = request.scenario  # p_{k+1..k+H} (H, N, 2): the dynamics of the problem, eq. 13
        positions = rollout_positions(request.positions_m, psi, s.speed_mps, s.dt_s)
        return Plan(wrap_angle(psi[0]), status, float(solution.objective), positions, iterations,
                    time.perf_counter() - start,
                    {"slack_used": bool(slack.size and slack.max() > self.spec.slack_used),
                     "solver_status": str(stats.get("return_status", "")), "first_guess": first_guess, "solve_s": solve_s,
                     "casadi_s": casadi_seconds(stats), "cold": cold, "far_step": far,
                     **{name: stats[key] for name, key in (("convexify_s", "t_wall_convexify"), ("qp_s", "t_wall_qp"),
                                                             ("qp_solver_s", "t_wall_solver"),
                                                             ("qp_iterations", "qp_iterations"))
                        if key in stats}})

    # ------------------------------------------------------------ pieces

    def far_step(self, request: PlanRequest) -> bool:
        """Whether ``request`` is far from the last plan's optimum, so that its shifted plan
        is a poor start: a run's first step (no previous plan); a step whose objective
        scale, the predicted MSE, changed by ``FAR_STEP_RATIO`` or more since the last
        request planned (the first bearings collapse the prior a thousandfold); or one
        where a platform did not fly the plan (the plan's heading for this step is more than
        the turn limit from the heading flown: the safety layer turned it, or a replay), so
        that the shifted plan breaks the turn limit at its first step.  Records the scale."""
        scale, last = request.cost.predicted_mse(request.predicted), self._scale_m2
        self._scale_m2 = scale
        if self._previous is None or last is None or max(scale / last, last / scale) >= FAR_STEP_RATIO:
            return True
        planned = self._previous[0][min(1, len(self._previous[0]) - 1)]  # this step's row of the last plan
        return bool(np.max(np.abs(wrap_angle(planned - request.headings_rad))) > self.spec.turn_limit_rad)

    def _status(self, stats: dict, x: np.ndarray) -> str:
        if not np.all(np.isfinite(x)):
            return FALLBACK
        if self.options.solver == "fatrop":  # its statuses are numbers; CasADi says success
            return OK if stats.get("success", False) else FALLBACK
        table = {**SOLVER_STATUS, **(RTI_STATUS if self.options.solver == "sqp" else {})}
        return table.get(stats.get("return_status", ""), FALLBACK)

    def _fallback(self, request: PlanRequest, start: float, stats: dict, iterations: int) -> Plan:
        """The shifted previous plan's next heading, else the greedy heading."""
        solver_status = str(stats.get("return_status", ""))
        if self._previous is None:
            return self.fallback_plan(self.greedy_heading(request), "greedy heading", start, iterations,
                                       solver_status=solver_status)
        psi = self._previous[0]
        heading = wrap_angle(psi[1] if len(psi) > 1 else psi[0])
        self._previous = (shift_plan(psi), *self._previous[1:])
        return self.fallback_plan(heading, SHIFTED_PLAN, start, iterations, solver_status=solver_status)

