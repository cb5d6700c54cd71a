"""Convexified receding-horizon planner: sequential convex programming, each
subproblem a conic program, solved by Clarabel on data built here (``clarabel``
backend) or modelled by CVXPY (``cvxpy`` backend, DPP: compiled once, re-solved with
new parameter values; any installed conic solver).  The convex sibling of
``planners.nlp``: the same horizon problem on the same cost model, on the same base
(``planners.horizon``)."""

from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from models import CostModel, InputError
from models.bearings import wrap_angle
from models.options import option
from models.scenario import KEEP_OUT, PENALTY

from .base import INACCURATE, OK, Plan, PlanRequest
from .clarabel_solve import ClarabelSolve
from .conic import Backend, LiftedLayout, Layout
from .conic_cvxpy import CvxpySolve
from .convex_model import Linearisation, Nominal, StepModel
from .heading_plans import clamp_plan, shift_plan
from .horizon import SHIFTED_PLAN, HorizonOptions, HorizonPlanner
from .problem_cache import ProblemCache

# The backends by name (``conic.Backend``): each is built as ``cls(layout, options)``.
BACKENDS = {"clarabel": ClarabelSolve, "cvxpy": CvxpySolve}
SUBPROBLEMS = ("auto", "condensed", "lifted")
# "auto": the qp model's subproblem in lifted form from these horizons on (two platforms or more;
# one platform): below them the condensed form is faster (docs/performance.md)
AUTO_LIFTED_FROM_HORIZON = 50
AUTO_LIFTED_ONE_PLATFORM_FROM_HORIZON = 100
MIN_RADIUS_RAD = 1e-4  # a trust region this small ends the iterations of a step
CONVERGED = 1e-7  # a predicted decrease below this (the scaled objective is about 1) ends them too


@dataclass(frozen=True)
class ConvexOptions(HorizonOptions):
    model: str = option("qp", '"qp" (gradient + clipped Hessian) or "sdp" (information + Schur complement)')
    subproblem: str = option("auto", '"condensed" (onto the headings: a dense curvature in them), "lifted" (the '
                             'stage states as variables, the linearised dynamics as equalities, a curvature block '
                             'a stage; qp model only) or "auto" (lifted for the qp model from '
                             f'H = {AUTO_LIFTED_FROM_HORIZON}, H = {AUTO_LIFTED_ONE_PLATFORM_FROM_HORIZON} with one '
                             'platform, else condensed)')
    iterations: int = option(3, "subproblems per step at most; 1 is the real-time iteration", at_least=1,
                             at_most=100)
    curvature: str = option("first", '"first" (the qp model\'s Hessian of a step\'s first subproblem re-used by '
                            'its later ones, the gradient fresh) or "exact" (the Hessian at each subproblem\'s '
                            'nominal plan); the sdp model computes its terms at each')
    restart: bool = option(True, "where the plan from the shifted previous plan still enters a clearance or "
                           "keep-out circle (uses a slack), plan again from the first guess and keep the plan of "
                           "lower exact merit")
    trust_region_rad: float = option(0.3, "largest change of a heading from the nominal plan in one subproblem",
                                     above=MIN_RADIUS_RAD, at_most=np.pi)
    backend: str = option("clarabel", '"clarabel" (Clarabel on conic data built by the planner, one solver '
                          're-used) or "cvxpy" (CVXPY\'s own solve, with any installed conic solver)')
    solver: str = option("CLARABEL", 'the conic solver of the "cvxpy" backend, by CVXPY name (the "sdp" model '
                         'needs PSD cones)')

    def __post_init__(self):
        self.check("convex", [
            (self.model in ("qp", "sdp"), f"model must be 'qp' or 'sdp', got {self.model!r}"),
            (self.subproblem in SUBPROBLEMS,
             f"subproblem must be one of {', '.join(map(repr, SUBPROBLEMS))}, got {self.subproblem!r}"),
            (self.model == "qp" or self.subproblem != "lifted", "subproblem 'lifted' needs model = 'qp'"),
            (self.curvature in ("exact", "first"), f"curvature must be 'exact' or 'first', got {self.curvature!r}"),
            (isinstance(self.iterations, int) and self.iterations >= 1,
             f"iterations must be an integer >= 1, got {self.iterations!r}"),
            (self.trust_region_rad > MIN_RADIUS_RAD,
             f"trust_region_rad must be above {MIN_RADIUS_RAD}, got {self.trust_region_rad!r}"),
            (self.backend in BACKENDS, f"backend must be one of {', '.join(map(repr, BACKENDS))}, "
             f"got {self.backend!r}"),
            (isinstance(self.restart, bool), f"restart must be true or false, got {self.restart!r}"),
            (isinstance(self.solver, str) and bool(self.solver), f"solver must be a solver name, got {self.solver!r}"),
            (self.backend != "clarabel" or str(self.solver).upper() == "CLARABEL",
             f"backend 'clarabel' solves with Clarabel only; solver={self.solver!r} needs backend='cvxpy'"),
        ])
        if self.backend == "clarabel" and importlib.util.find_spec("clarabel") is None:
            raise InputError("planner convex: backend 'clarabel' needs the clarabel package (pip install "
                             "clarabel), or use backend='cvxpy'")
        if self.solver.upper() != "CLARABEL":
            import cvxpy as cp

            if self.solver.upper() not in cp.installed_solvers():
                raise InputError(f"planner convex: solver {self.solver!r} is not installed "
                                 f"(installed: {', '.join(cp.installed_solvers())})")

    def resolved_subproblem(self, n_platforms: int) -> str:
        """The subproblem's form: ``subproblem`` itself, or for ``"auto"`` the lifted form for
        the qp model from ``AUTO_LIFTED_FROM_HORIZON`` steps on
        (``AUTO_LIFTED_ONE_PLATFORM_FROM_HORIZON`` with one platform), else the condensed one."""
        if self.subproblem != "auto":
            return self.subproblem
        start = AUTO_LIFTED_FROM_HORIZON if n_platforms > 1 else AUTO_LIFTED_ONE_PLATFORM_FROM_HORIZON
        return "lifted" if self.model == "qp" and self.horizon >= start else "condensed"


def make_backend(layout: Layout, options: ConvexOptions) -> tuple[Backend, float]:
    """The backend ``options.backend`` (``BACKENDS``) of the subproblem ``layout``,
    compiled, and the seconds its compilation took."""
    backend = BACKENDS[options.backend](layout, options)
    return backend, backend.compile()


class Descent(NamedTuple):
    """One descent of ``ConvexPlanner._descend``: the plan it ends at (``Nominal``, None if
    its start could not be evaluated), the trust region, the counts of accepted, rejected
    and inaccurately solved subproblems, the subproblems solved and the last solver status."""

    current: Nominal | None
    radius: float
    counts: dict
    solved: int
    solver_status: str


class ConvexProblem:
    """What the convexified planner builds once per (scenario, options): the ``spec``,
    the exact cost's ``lin`` (``Linearisation``), the subproblem's ``layout`` and its
    ``backend``."""

    def __init__(self, scenario, options: ConvexOptions):
        start = time.perf_counter()
        self.spec = options.spec(scenario)
        self.form = options.resolved_subproblem(scenario.n_platforms)
        self.lin = Linearisation(self.spec, CostModel(scenario), options.model, self.form)
        if self.form == "lifted":
            self.layout = LiftedLayout(self.spec, self.lin.linearise.gap_pattern, self.lin.linearise.unit_m)
        else:
            self.layout = Layout(self.spec, options.model)
        self.backend, self.compile_s = make_backend(self.layout, options)
        # CasADi Functions and the backend's model; compile_s of it: CVXPY's one compilation,
        # or the clarabel backend's fixed pattern
        self.build_s = time.perf_counter() - start - self.compile_s

    def step(self, request: PlanRequest) -> StepModel:
        """The exact model of one planning step at ``request``."""
        return StepModel(self.lin, self.layout, self.spec, request)


class ConvexPlanner(HorizonPlanner):
    """Receding horizon by sequential convex programming: the NLP planner's problem
    (the predicted covariance of the shared cost model summed over the next H
    steps, the turn rate, the clearance ``|p_j - F^j x| >= d_min``, threats),
    convexified about a nominal plan and solved as a conic program, then the first
    heading flown.

    The nominal plan is the previous plan shifted by one step, turn-clamped (on the
    first step, the base's ``first_guess``).  About it, each subproblem has the positions
    linear in the heading increments, the turn-rate bounds (linear in the
    headings), a box trust region on the increments, each clearance circle as the
    half-plane tangent to it at the nominal point (an inner approximation of its
    outside), tightened by a bound on what the linearised kinematics leave out so
    that the exact positions keep it too, with an L1 slack (``slack_used`` in the
    diagnostics when the plan ends inside), and hard threats the same way.  The
    objective:

    * ``model="qp"``: the gradient and the exact Hessian (CasADi; on the
      stage-structured problem from ``convex_model.STAGE_CURVATURE_FROM`` steps on) of
      the cost in the headings, its negative eigenvalues clipped to zero; with
      ``curvature="first"`` (the default) the Hessian of the step's first subproblem
      serves its later ones, each with the gradient at its own nominal plan (a
      quasi-Newton model: the same fixed points, cheaper iterations);
    * ``model="sdp"``: the information about ``x_{k+1}`` accumulated over the
      horizon, ``Y_j = P_{k+1|k}^-1 + sum_{i<=j} F^(i-1)' E' M_i E F^(i-1)``, with
      the position information ``M_i`` of each stage affine in the increments
      (linearised), and each stage's MSE ``tr(E F^j Y_j^-1 F^j' E')`` bounded by
      ``tr T_j`` through the Schur complement ``[[T_j, E F^j], [(E F^j)', Y_j]] >= 0``.
      Without process noise in the filter (a stationary target: paper-a, paper-b)
      this is the exact cost in the information, so only the information's
      dependence on the headings is linearised; with process noise (paper-c, -d)
      it leaves out the Q added after the first step, an approximation.  With
      ``objective="logdet"`` each stage's ``log det`` of the position block is
      ``-log det`` of the Schur complement of the velocity block of ``Y_j`` in the
      stage's own coordinates, concave in it: the model maximises ``sum log det
      Z_j`` with ``Z_j`` below that complement (one PSD cone) by the standard
      log-det cone (one PSD and two exponential cones).  The soft threat term
      enters as in ``qp``.

    A step is accepted only if the exact cost (with the exact penalty of the
    clearance violation) decreases, the headings propagated through the exact
    kinematics; otherwise the trust region shrinks.  ``iterations=1`` is the
    real-time iteration (one subproblem per step); the trust region is carried
    from step to step.  ``objective`` and ``stage`` choose the exact cost as in
    ``nlp``, in either model.
    The subproblem is solved by Clarabel on data built here on a pattern fixed once
    per (scenario, options), one solver re-used through its ``update`` (``backend=
    "clarabel"``, the default), or by CVXPY, compiled once and re-solved with new
    parameter values (``backend="cvxpy"``, any installed conic solver); the two
    agree to the solver's tolerance.  When the first subproblem
    of a step fails the planner flies the nominal plan (the shifted previous plan,
    or the first guess) and says ``fallback``.
    """

    name = "convex"
    threat_models = (PENALTY, KEEP_OUT)  # keep-out as linearised half-planes with an L1 slack
    description = "receding-horizon SCP (Clarabel, or CVXPY): QP or SDP subproblems about the shifted plan"
    Options = ConvexOptions
    cache = ProblemCache(ConvexProblem)

    def reset(self, scenario, seed: int = 0) -> None:
        super().reset(scenario, seed)  # self._previous: headings (H, N) of the last plan
        self._radius = self.options.trust_region_rad

    @property
    def setup_times(self) -> dict:
        """Seconds spent once per (scenario, options): ``build_s`` (CasADi Functions and
        the model) and ``compile_s`` (CVXPY's compilation for the solver, or the
        ``clarabel`` backend's fixed pattern)."""
        return {"build_s": self.problem.build_s, "compile_s": self.problem.compile_s}

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        o, model = self.options, self.problem.step(request)
        times = {"linearise_s": 0.0, "modelling_s": 0.0, "solver_s": 0.0}
        psi0, source = self.nominal(request)
        descent = self._descend(model, psi0, min(o.trust_region_rad, 2.0 * self._radius), times)
        restarted = False
        if o.restart and source == SHIFTED_PLAN and descent.solved and self._relaxes(descent.current):
            # the shifted plan can lead the descent into a local minimum of the exact penalty
            # (a plan that keeps a circle entered); the first guess may lead elsewhere
            guess, guess_source = self.first_guess(request)
            other = self._descend(model, guess, o.trust_region_rad, times)
            restarted = True
            if other.solved and other.current.merit < descent.current.merit:
                descent, source = other, guess_source
        self._radius = max(descent.radius, MIN_RADIUS_RAD)
        if descent.solved == 0:
            return self._fallback(psi0, source, start, descent.solver_status, times)
        current = descent.current
        self._previous = current.psi
        # a later subproblem that failed ends the iterations; the plan so far stands (its
        # status says how accurately its subproblems were solved, ``solver_status`` says why)
        status = INACCURATE if descent.counts["inaccurate"] else OK
        return Plan(wrap_angle(current.psi[0]), status, current.merit, current.positions, descent.solved,
                    time.perf_counter() - start,
                    {"slack_used": self._relaxes(current), "solver_status": descent.solver_status,
                     **descent.counts, "radius_rad": descent.radius, "first_guess": source, "restarted": restarted,
                     **times})

    def _relaxes(self, current: Nominal) -> bool:
        """Whether a plan relaxes a clearance or keep-out row: enters a circle by more than
        the spec's ``slack_used``."""
        return bool(current.violation > self.spec.slack_used)

    def _descend(self, model: StepModel, psi0, radius: float, times: dict) -> Descent:
        """Up to ``iterations`` trust-region steps from the plan ``psi0`` (H, N), each a
        subproblem about the current plan, its times added to ``times``."""
        o = self.options
        try:
            current = model.evaluate(psi0)
        except RuntimeError:  # CasADi raises on NaN/Inf in evaluation
            current = None
        counts = {"accepted": 0, "rejected": 0, "inaccurate": 0}
        solved, solver_status, curvature = 0, "", None
        for _ in range(o.iterations if current is not None else 0):
            tic = time.perf_counter()
            try:
                values, model0 = model.linearise(current, radius, curvature)
                if o.curvature == "first" and o.model == "qp":
                    curvature = values["R"], values["hess"]
            except (RuntimeError, np.linalg.LinAlgError):
                solver_status = "error: linearisation"
                break
            times["linearise_s"] += time.perf_counter() - tic
            result = self.problem.backend.solve(values)
            solver_status = result.detail
            times["modelling_s"] += result.modelling_s
            times["solver_s"] += result.solver_s
            d = result.d
            if result.status not in (OK, INACCURATE) or d is None or not np.all(np.isfinite(d)):
                break
            solved += 1
            counts["inaccurate"] += result.status == INACCURATE
            predicted = model0 - result.value
            if predicted < CONVERGED:  # converged: the nominal plan is optimal in its trust region
                break
            current, radius, step_accepted = self._step(model, current, d, predicted, radius)
            counts["accepted" if step_accepted else "rejected"] += 1
            if radius < MIN_RADIUS_RAD:
                break
        return Descent(current, radius, counts, solved, solver_status)

    def nominal(self, request: PlanRequest):
        """The plan the step's first subproblem is built about: the shifted previous plan,
        turn-clamped, else the base's ``first_guess``: ``(psi (H, N), source)``."""
        if self._previous is not None:
            return clamp_plan(shift_plan(self._previous), request.headings_rad, self.spec.turn_limit_rad), SHIFTED_PLAN
        return self.first_guess(request)

    # ------------------------------------------------------------ pieces

    def _step(self, model: StepModel, current: Nominal, d, predicted: float, radius: float):
        """One trust-region step ``d`` from ``current``: ``(current, radius, accepted)``,
        the candidate accepted only if the exact cost decreases; the radius doubled (up to
        ``trust_region_rad``) after a good step to its edge, halved after a poor or
        rejected one."""
        try:
            psi = clamp_plan(current.psi + d.reshape(current.psi.shape), model.request.headings_rad,
                             self.spec.turn_limit_rad)
            candidate = model.evaluate(psi)
            actual = current.merit - candidate.merit
        except RuntimeError:
            actual = -np.inf
        if actual > 0.0:  # accepted only if the exact cost decreases
            if actual > 0.75 * predicted and np.abs(d).max() > 0.9 * radius:
                radius = min(2.0 * radius, self.options.trust_region_rad)
            elif actual < 0.25 * predicted:
                radius *= 0.5
            return candidate, radius, True
        return current, radius * 0.5, False

    def _fallback(self, psi0, source, start, solver_status, times) -> Plan:
        """The nominal plan's first heading (it becomes the previous plan)."""
        self._previous = psi0
        return self.fallback_plan(wrap_angle(psi0[0]), source, start, solver_status=solver_status, **times)
