"""Convexified receding-horizon planner: sequential convex programming, each
subproblem a conic program that CVXPY models (DPP: compiled once, re-solved with
new parameter values) and Clarabel solves.  The convex sibling of ``planners.nlp``:
the same horizon problem on the same cost model."""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass

import numpy as np

from models import InputError
from models.bearings import wrap_angle
from models.covariance import position_information
from models.ekf import Belief
from models.ops import NUMPY, casadi_ops
from models.safety import step_positions

from .base import FALLBACK, INACCURATE, OK, Plan, Planner, PlanRequest
from .greedy import GreedyPlanner
from .nlp import CONSTRAINT_MARGIN, SLACK_USED, _anchor, _scenario_key

# CVXPY's solution statuses -> the toolkit's vocabulary; anything else (and a
# SolverError) is a failed subproblem.  CVXPY maps Clarabel's own statuses onto its
# names: Solved -> "optimal", AlmostSolved -> "optimal_inaccurate" (accepted, counted);
# MaxIterations, MaxTime -> "user_limit"; PrimalInfeasible, DualInfeasible and their
# Almost- forms -> "infeasible"/"unbounded" (_inaccurate); NumericalError,
# InsufficientProgress, Unsolved -> a SolverError.  Other conic solvers map the same way.
SOLVER_STATUS = {
    "optimal": OK,
    "optimal_inaccurate": INACCURATE,
}
MIN_RADIUS_RAD = 1e-4  # a trust region this small ends the iterations of a step
CONVERGED = 1e-7  # a predicted decrease below this (the scaled objective is about 1) ends them too


@contextlib.contextmanager
def _quiet_cvxpy():
    """Silence what CVXPY says about things this planner handles: an inaccurate solution
    (counted as ``inaccurate``) and its own reads of the sparse parameters' values."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
        warnings.filterwarnings("ignore", message="Reading from a sparse CVXPY expression", category=RuntimeWarning)
        yield


@dataclass(frozen=True)
class ConvexOptions:
    horizon: int = 5  # headings planned ahead, H
    model: str = "qp"  # "qp" (gradient + clipped Hessian) or "sdp" (information + Schur complement)
    iterations: int = 3  # subproblems per step at most; 1 is the real-time iteration
    trust_region_rad: float = 0.3  # largest change of a heading from the nominal plan in one subproblem
    solver: str = "CLARABEL"  # any CVXPY conic solver by name (the "sdp" model needs one with PSD cones)
    hard_threats: bool = False  # threats as keep-out circles of radius sqrt(kappa) instead of eq. 26
    slack_weight: float = 100.0  # exact (L1) penalty on the clearance slack, scaled objective units

    def __post_init__(self):
        checks = [
            (isinstance(self.horizon, int) and self.horizon >= 1, f"horizon must be an integer >= 1, got {self.horizon!r}"),
            (self.model in ("qp", "sdp"), f"model must be 'qp' or 'sdp', got {self.model!r}"),
            (isinstance(self.iterations, int) and self.iterations >= 1,
             f"iterations must be an integer >= 1, got {self.iterations!r}"),
            (self.trust_region_rad > MIN_RADIUS_RAD,
             f"trust_region_rad must be above {MIN_RADIUS_RAD}, got {self.trust_region_rad!r}"),
            (isinstance(self.solver, str) and bool(self.solver), f"solver must be a solver name, got {self.solver!r}"),
            (self.slack_weight > 0, f"slack_weight must be positive, got {self.slack_weight!r}"),
        ]
        for ok, message in checks:
            if not ok:
                raise InputError(f"planner convex: {message}")
        if self.solver.upper() != "CLARABEL":
            import cvxpy as cp

            if self.solver.upper() not in cp.installed_solvers():
                raise InputError(f"planner convex: solver {self.solver!r} is not installed "
                                 f"(installed: {', '.join(cp.installed_solvers())})")


class _Linearisation:
    """CasADi Functions of the exact horizon cost, built once per (scenario, options).

    Parameters ``params``: platform positions p_k (2N), x_{k|k} (4), P_{k|k} (16,
    column-major), objective scale, threat scale (those of ``planners.nlp``).
    ``cost(psi, params) -> (J, positions)`` is the exact scaled objective (the
    predicted MSE summed over the horizon, plus eq. 26 when threats are soft) and
    the positions p_{k+1..k+H} as (H, N, 2) flattened; ``linearise`` gives what the
    model needs at a nominal plan: for ``qp`` the gradient and Hessian of J, for
    ``sdp`` the position information of each stage (``position_information``), its
    Jacobian, and the soft threat term's gradient and Hessian; last, for both, the
    Jacobian of the positions.
    """

    def __init__(self, scenario, cost, options: ConvexOptions):
        import casadi as ca

        ops = casadi_ops()
        H, N = options.horizon, scenario.n_platforms
        step_m = scenario.speed_mps * scenario.dt_s
        psi = ca.SX.sym("psi", H * N)
        p0 = ca.SX.sym("p0", 2 * N)
        x_post = ca.SX.sym("x_post", 4)
        P_post = ca.SX.sym("P_post", 4, 4)
        scale = ca.SX.sym("scale")
        threat_scale = ca.SX.sym("threat_scale")
        params = ca.vertcat(p0, x_post, ca.vec(P_post), scale, threat_scale)

        # exact kinematics: p_{j+1} = p_j + v T [cos psi_j, sin psi_j] (eq. 13)
        px, py = p0[0::2], p0[1::2]
        steps = []
        for j in range(H):
            heading = psi[j * N:(j + 1) * N]
            px, py = px + step_m * ca.cos(heading), py + step_m * ca.sin(heading)
            steps.append((px, py))
        positions = ca.vertcat(*[ca.vec(ca.horzcat(sx, sy).T) for sx, sy in steps])

        # the exact cost: the shared cost model rolled over the horizon, scaled as in nlp
        tracking = ca.sum1(ca.vertcat(*cost.horizon_stages(ops, P_post, x_post, steps, "mse")))
        threat = ca.SX(0)
        if scenario.threats and not options.hard_threats:
            threat = cost.plan_threat_excess(ops, steps) / threat_scale
        J = tracking / scale + threat
        self.cost = ca.Function("convex_cost", [psi, params], [J, positions])

        jac_pos = ca.jacobian(positions, psi)
        if options.model == "qp":
            hess, grad = ca.hessian(J, psi)
            outputs = [grad, hess, jac_pos]
        else:
            information, x = [], x_post
            for sx, sy in steps:  # H and R at the predicted target F^j x_{k|k}, as horizon_stages
                x = ca.mtimes(cost.F, x)
                information.extend(position_information(ops, x[0], x[2], sx, sy, cost.sigma_rad, cost.gamma))
            m = ca.vertcat(*information)  # (Mxx, Mxy, Myy) of each stage, 3H
            threat_hess, threat_grad = ca.hessian(threat, psi)
            outputs = [m, ca.jacobian(m, psi), threat_grad, threat_hess, jac_pos]
        self.linearise = ca.Function("convex_linearise", [psi, params], outputs)


class _Subproblem:
    """The convex subproblem about a nominal plan, in CVXPY Parameters (DPP).

    Variables: the heading increments ``d`` (H*N, row-major (step, platform)) and the
    clearance (and hard-threat) slacks.  The turn-rate bounds are linear in the
    headings, the trust region is a box on ``d``, each clearance (threat) circle of
    radius ``rho`` around ``c`` is replaced by its tangent half-plane at the radial
    projection ``a`` of the nominal point, with the positions linear in ``d``, tightened
    by the bound on what that linearisation leaves out, so that the exact positions
    keep it too: ``(a' (p0 + Jp d - c) - (v T / 2) sum_{i<=j} d_i^2) / rho >= 1 - s``.
    """

    def __init__(self, scenario, options: ConvexOptions):
        import cvxpy as cp

        H, N = options.horizon, scenario.n_platforms
        K = len(scenario.threats) if options.hard_threats else 0
        n = H * N
        self.model, self.solver = options.model, options.solver.upper()

        # --- decision variables
        self.d = d = cp.Variable(n, name="d")
        slack = cp.Variable(n, nonneg=True, name="slack")
        threat_slack = cp.Variable(n * K, nonneg=True, name="threat_slack") if K else None

        # --- parameters; position j of platform n depends on its headings i <= j only
        cumulative = np.kron(np.tril(np.ones((H, H))), np.eye(N))  # (j, n) <- (i <= j, n)
        self.sparsity = {"A_clear": np.nonzero(cumulative), "A_threat": np.nonzero(np.repeat(cumulative, K, axis=0))}
        p = self.params = {
            "turn0": cp.Parameter(n, name="turn0"),  # turn of the nominal plan, psi0_j - psi0_{j-1}
            "radius": cp.Parameter(nonneg=True, name="radius"),
            "A_clear": cp.Parameter((n, n), sparsity=self.sparsity["A_clear"], name="A_clear"),
            "b_clear": cp.Parameter(n, name="b_clear"),
        }
        if K:
            p["A_threat"] = cp.Parameter((n * K, n), sparsity=self.sparsity["A_threat"], name="A_threat")
            p["b_threat"] = cp.Parameter(n * K, name="b_threat")

        # --- objective: the convex model of the cost about the nominal plan
        if options.model == "qp":
            p["grad"] = cp.Parameter(n, name="grad")
            p["R"] = cp.Parameter((n, n), name="R")  # R' R = clipped Hessian
            model = p["grad"] @ d + 0.5 * cp.sum_squares(p["R"] @ d)
            lmis = []
        else:
            T = [cp.Variable((2, 2), symmetric=True, name=f"T{j}") for j in range(H)]
            # stacked over the stages: S_j, C_j are rows 2j.., 4j.. and B_j rows 16j..
            p["S"] = cp.Parameter((2 * H, 4), name="S")
            p["C"] = cp.Parameter((4 * H, 4), name="C")
            # stage j's information depends on the headings of steps i <= j only
            self.sparsity["B"] = np.nonzero(np.kron(np.tril(np.ones((H, H))), np.ones((16, N))))
            p["B"] = cp.Parameter((16 * H, n), sparsity=self.sparsity["B"], name="B")
            Bd = p["B"] @ d
            lmis = []
            for j in range(H):
                S = p["S"][2 * j:2 * j + 2]
                Y = p["C"][4 * j:4 * j + 4] + cp.reshape(Bd[16 * j:16 * (j + 1)], (4, 4), order="C")
                lmis.append(cp.bmat([[T[j], S], [S.T, Y]]) >> 0)
            model = sum(cp.trace(T_j) for T_j in T)
            if scenario.threats and not options.hard_threats:
                p["grad"] = cp.Parameter(n, name="threat_grad")
                p["R"] = cp.Parameter((n, n), name="threat_R")
                model = model + p["grad"] @ d + 0.5 * cp.sum_squares(p["R"] @ d)
        penalty = cp.sum(slack) + (cp.sum(threat_slack) if K else 0)
        objective = model + options.slack_weight * penalty

        # --- constraints: turn rate (linear in the headings), trust region, half-planes
        turn_of = np.eye(n) - np.eye(n, k=-N)  # (turn_of @ d)_j = d_j - d_{j-1}
        phi = scenario.max_turn_rad * (1.0 - CONSTRAINT_MARGIN)
        turn = p["turn0"] + turn_of @ d
        # |p_j(psi0 + d) - (p_j0 + Jp d)| <= (v T / 2) sum_{i<=j} d_i^2, so the half-plane
        # tightened by that bound keeps the exact positions outside the circle too
        step_m = scenario.speed_mps * scenario.dt_s
        bend = cumulative @ cp.square(d) * (0.5 * step_m)
        d_min = scenario.d_min_m * (1.0 + CONSTRAINT_MARGIN)
        constraints = [turn <= phi, turn >= -phi, d <= p["radius"], d >= -p["radius"],
                       p["A_clear"] @ d + p["b_clear"] + slack - bend / d_min >= 1.0, *lmis]
        if K:
            rho = np.array([np.sqrt(t.kappa_m2) * (1.0 + CONSTRAINT_MARGIN) for t in scenario.threats])
            bend_threat = np.repeat(cumulative, K, axis=0) * np.tile(0.5 * step_m / rho, n)[:, None]
            constraints.append(p["A_threat"] @ d + p["b_threat"] + threat_slack
                               - bend_threat @ cp.square(d) >= 1.0)
        self.problem = cp.Problem(cp.Minimize(objective), constraints)

    def compile(self) -> float:
        """Compile the problem once (CVXPY caches the map from parameters to the solver's
        data, so each solve only applies new values); returns the seconds it took."""
        import cvxpy as cp

        self.set({name: np.zeros(parameter.shape) for name, parameter in self.params.items()})
        start = time.perf_counter()
        try:
            with _quiet_cvxpy():
                self.problem.get_problem_data(self.solver, enforce_dpp=True, solver_opts={})
        except (cp.error.SolverError, cp.error.DCPError, cp.error.DPPError) as exc:
            raise InputError(f"planner convex: solver {self.solver!r} cannot solve the {self.model!r} "
                             f"subproblem: {' '.join(str(exc).split())}") from None
        return time.perf_counter() - start

    def set(self, values: dict) -> None:
        import scipy.sparse

        for name, value in values.items():
            if name in self.sparsity:  # the entries of the pattern only
                rows, cols = self.sparsity[name]
                self.params[name].value_sparse = scipy.sparse.coo_array(
                    (value[rows, cols], (rows, cols)), shape=value.shape)
            else:
                self.params[name].value = value

    def solve(self):
        """Solve with the current parameter values: ``(status, d, value, cvxpy_s, solver_s)``,
        status being CVXPY's (or "error: ..." when the solver raised).

        ``problem.solve`` in its three documented steps, timed apart: CVXPY applies the
        parameter values to its cached compilation (``get_problem_data``), the solver
        runs (``solve_via_data``, the solver's setup included), CVXPY unpacks the result.
        """
        import cvxpy as cp

        start = time.perf_counter()
        solver_s = 0.0
        try:
            with _quiet_cvxpy():
                data, chain, inverse = self.problem.get_problem_data(self.solver, enforce_dpp=True, solver_opts={})
                tic = time.perf_counter()
                # a fresh solver each time: reusing Clarabel's through update() makes the last
                # digits depend on the previous subproblem, and a seed must fix a run exactly
                solution = chain.solve_via_data(self.problem, data, warm_start=False)
                solver_s = time.perf_counter() - tic
                self.problem.unpack_results(solution, chain, inverse)
        except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
            return f"error: {' '.join(str(exc).split())}", None, float("nan"), \
                time.perf_counter() - start - solver_s, solver_s
        return (self.problem.status, self.d.value, self.problem.value,
                time.perf_counter() - start - solver_s, solver_s)


class _Problem:
    """The linearisation and the subproblem of one (scenario, options), built once."""

    def __init__(self, scenario, cost, options: ConvexOptions):
        start = time.perf_counter()
        self.lin = _Linearisation(scenario, cost, options)
        self.sub = _Subproblem(scenario, options)
        self.build_s = time.perf_counter() - start  # CasADi Functions and the CVXPY model
        self.compile_s = self.sub.compile()  # CVXPY's one compilation


@dataclass
class _Nominal:
    """A plan's exact values: headings (H, N), scaled merit, positions (H, N, 2), and its
    largest clearance (or hard-threat) violation relative to the radius."""

    psi: np.ndarray
    merit: float
    positions: np.ndarray
    violation: float


class ConvexPlanner(Planner):
    """Receding horizon by sequential convex programming: the NLP planner's problem
    (the predicted covariance of the shared cost model summed over the next H
    steps, the turn rate, the clearance ``|p_j - F^j x| >= d_min``, threats),
    convexified about a nominal plan and solved as a conic program, then the first
    heading flown.

    The nominal plan is the previous plan shifted by one step (on the first step, a
    greedy rollout), turn-clamped.  About it, each subproblem has the positions
    linear in the heading increments, the turn-rate bounds (linear in the
    headings), a box trust region on the increments, each clearance circle as the
    half-plane tangent to it at the nominal point (an inner approximation of its
    outside), tightened by a bound on what the linearised kinematics leave out so
    that the exact positions keep it too, with an L1 slack (``slack_used`` in the
    diagnostics when the plan ends inside), and hard threats the same way.  The
    objective:

    * ``model="qp"``: the gradient and the exact Hessian (CasADi) of the cost in
      the headings, its negative eigenvalues clipped to zero;
    * ``model="sdp"``: the information about ``x_{k+1}`` accumulated over the
      horizon, ``Y_j = P_{k+1|k}^-1 + sum_{i<=j} F^(i-1)' E' M_i E F^(i-1)``, with
      the position information ``M_i`` of each stage affine in the increments
      (linearised), and each stage's MSE ``tr(E F^j Y_j^-1 F^j' E')`` bounded by
      ``tr T_j`` through the Schur complement ``[[T_j, E F^j], [(E F^j)', Y_j]] >= 0``.
      Without process noise in the filter (a stationary target: paper-a, paper-b)
      this is the exact cost in the information, so only the information's
      dependence on the headings is linearised; with process noise (paper-c, -d)
      it leaves out the Q added after the first step, an approximation.  The soft
      threat term enters as in ``qp``.

    A step is accepted only if the exact cost (with the exact penalty of the
    clearance violation) decreases, the headings propagated through the exact
    kinematics; otherwise the trust region shrinks.  ``iterations=1`` is the
    real-time iteration (one subproblem per step); the trust region is carried
    from step to step.  The CVXPY problem is compiled once per (scenario,
    options) and re-solved with new parameter values.  When the first subproblem
    of a step fails the planner flies the nominal plan (the shifted previous plan,
    or the greedy heading) and says ``fallback``.
    """

    name = "convex"
    description = "receding-horizon SCP (CVXPY + Clarabel): QP or SDP subproblems about the shifted plan"
    Options = ConvexOptions
    _cache: dict = {}

    def reset(self, scenario, seed: int = 0) -> None:
        from models import CostModel

        o = self.options
        key = (_scenario_key(scenario), o.horizon, o.model, o.hard_threats, o.slack_weight, o.solver.upper())
        if key not in self._cache:
            self._cache.clear()  # one problem at a time is enough for a sweep
            self._cache[key] = _Problem(scenario, CostModel(scenario), o)
        self._problem = self._cache[key]
        self._previous = None  # headings (H, N) of the last plan
        self._radius = o.trust_region_rad
        self._greedy = GreedyPlanner()
        self._greedy.reset(scenario, seed)
        s = scenario
        self._phi = s.max_turn_rad * (1.0 - CONSTRAINT_MARGIN)
        self._d_min = s.d_min_m * (1.0 + CONSTRAINT_MARGIN)
        threats = s.threats if o.hard_threats else ()
        self._threats = [(t.center_m, np.sqrt(t.kappa_m2) * (1.0 + CONSTRAINT_MARGIN)) for t in threats]

    @property
    def setup_times(self) -> dict:
        """Seconds spent once per (scenario, options): ``build_s`` (CasADi Functions and
        the CVXPY model) and ``compile_s`` (CVXPY's compilation for the solver)."""
        return {"build_s": self._problem.build_s, "compile_s": self._problem.compile_s}

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        o, problem = self.options, self._problem
        times = {"linearise_s": 0.0, "cvxpy_s": 0.0, "solver_s": 0.0}
        params = self._parameters(request)
        centers = self._centers(request)
        psi0, source = self._nominal(request)
        try:
            current = self._evaluate(psi0, params, centers, request)
        except RuntimeError:  # CasADi raises on NaN/Inf in evaluation
            current = None
        radius = min(o.trust_region_rad, 2.0 * self._radius)
        accepted = rejected = inaccurate = solved = 0
        solver_status = ""
        for _ in range(o.iterations if current is not None else 0):
            tic = time.perf_counter()
            try:
                values, model0 = self._linearise(current, params, centers, request, radius)
            except (RuntimeError, np.linalg.LinAlgError):
                solver_status = "error: linearisation"
                break
            tac = time.perf_counter()
            problem.sub.set(values)
            toc = time.perf_counter()
            solver_status, d, value, cvxpy_s, solver_s = problem.sub.solve()
            times["linearise_s"] += tac - tic
            times["cvxpy_s"] += toc - tac + cvxpy_s
            times["solver_s"] += solver_s
            status = SOLVER_STATUS.get(solver_status, FALLBACK)
            if status == FALLBACK or d is None or not np.all(np.isfinite(d)):
                break
            solved += 1
            inaccurate += status == INACCURATE
            predicted = model0 - value
            if predicted < CONVERGED:  # converged: the nominal plan is optimal in its trust region
                break
            try:
                psi = self._clamp(request.headings_rad, current.psi + d.reshape(current.psi.shape))
                candidate = self._evaluate(psi, params, centers, request)
                actual = current.merit - candidate.merit
            except RuntimeError:
                actual = -np.inf
            if actual > 0.0:  # accepted only if the exact cost decreases
                accepted += 1
                current = candidate
                if actual > 0.75 * predicted and np.abs(d).max() > 0.9 * radius:
                    radius = min(2.0 * radius, o.trust_region_rad)
                elif actual < 0.25 * predicted:
                    radius *= 0.5
            else:
                rejected += 1
                radius *= 0.5
            if radius < MIN_RADIUS_RAD:
                break
        self._radius = max(radius, MIN_RADIUS_RAD)
        if solved == 0:
            return self._fallback(request, psi0, source, start, solver_status, times)
        self._previous = current.psi
        status = INACCURATE if inaccurate or SOLVER_STATUS.get(solver_status, FALLBACK) == FALLBACK else OK
        return Plan(wrap_angle(current.psi[0]), status, current.merit, current.positions, solved,
                    time.perf_counter() - start,
                    {"slack_used": bool(current.violation > SLACK_USED), "solver_status": solver_status,
                     "accepted": accepted, "rejected": rejected, "inaccurate": inaccurate,
                     "radius_rad": radius, "nominal": source, **times})

    # ------------------------------------------------------------ pieces

    def _parameters(self, request: PlanRequest) -> np.ndarray:
        """Parameters of the CasADi Functions; the scales make the objective about 1 (as nlp)."""
        mse_scale = request.cost.predicted_mse(request.posterior)
        return np.concatenate([request.positions_m.ravel(), request.posterior.x,
                               request.posterior.P.ravel(order="F"), [self.options.horizon * mse_scale, mse_scale]])

    def _centers(self, request: PlanRequest) -> np.ndarray:
        """The predicted target positions ``F^j x_{k|k}``, j = 1..H (H, 2): the clearance centres."""
        x, out = request.posterior.x, []
        for _ in range(self.options.horizon):
            x = request.cost.F @ x
            out.append(x[[0, 2]])
        return np.array(out)

    def _clamp(self, last: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """Headings (H, N) unwrapped from ``last``, each turn clipped to the limit."""
        psi = _anchor(np.asarray(psi, dtype=float), last)
        out, previous = np.empty_like(psi), last
        for j, heading in enumerate(psi):
            previous = out[j] = previous + np.clip(heading - previous, -self._phi, self._phi)
        return out

    def _nominal(self, request: PlanRequest):
        """The shifted previous plan, or a greedy rollout, turn-clamped: ``(psi (H, N), source)``."""
        if self._previous is not None:
            psi = np.vstack([self._previous[1:], self._previous[-1:]])
            return self._clamp(request.headings_rad, psi), "shifted previous plan"
        return self._greedy_rollout(request), "greedy heading"

    def _greedy_rollout(self, request: PlanRequest) -> np.ndarray:
        """The greedy planner's headings along its own predicted path, each turn-clamped:
        at step j it sees the prior ``x_{k+j|k+j-1}, P_{k+j|k+j-1}`` of the horizon rollout."""
        s, cost = request.scenario, request.cost
        prior, positions, last = request.prior, request.positions_m, request.headings_rad
        x, P = cost.F @ request.posterior.x, cost.F @ request.posterior.P @ cost.F.T + cost.Q
        psi = []
        for j in range(self.options.horizon):
            step = PlanRequest(request.step + j, prior, request.posterior, positions, last, s, cost)
            heading = self._clamp(last, self._greedy.plan(step).headings_rad[None, :])[0]
            if j:  # bearings at p_{k+j} update the rollout's prior (eqs. 8b-8f)
                P = cost.next_covariance(NUMPY, P, (x[0], x[2]), positions[:, 0], positions[:, 1])
                x = cost.F @ x
            prior = Belief(x, P)
            positions = step_positions(positions, heading, s.speed_mps, s.dt_s)
            psi.append(heading)
            last = heading
        return np.array(psi)

    def _evaluate(self, psi, params, centers, request) -> _Nominal:
        """The exact scaled merit of headings ``psi`` (H, N): the cost plus the exact
        penalty on the clearance (and hard-threat) violation, in distance / radius."""
        J, positions = self._problem.lin.cost(psi.ravel(), params)
        positions = np.asarray(positions).reshape(psi.shape[0], psi.shape[1], 2)
        gaps = [1.0 - np.linalg.norm(positions - centers[:, None, :], axis=-1) / self._d_min]
        gaps += [1.0 - np.linalg.norm(positions - c, axis=-1) / rho for c, rho in self._threats]
        violation = float(sum(np.maximum(g, 0.0).sum() for g in gaps))
        merit = float(J) + self.options.slack_weight * violation
        if not np.isfinite(merit):
            raise RuntimeError("non-finite cost")
        return _Nominal(psi, merit, positions, float(max(np.maximum(g, 0.0).max() for g in gaps)))

    def _half_planes(self, positions, jac, center, rho):
        """``A d + b >= 1``: the half-plane tangent to the circle of radius ``rho``
        around ``center`` at the radial projection of each nominal point, with the
        positions linear in the increments (``jac``: (H, N, 2, H*N))."""
        offset = positions - center
        dist = np.linalg.norm(offset, axis=-1)
        a = offset / dist[..., None]
        A = np.einsum("hnc,hncl->hnl", a, jac) / rho
        return A.reshape(-1, jac.shape[-1]), (dist / rho).ravel()

    def _linearise(self, current: _Nominal, params, centers, request, radius):
        """The subproblem's parameter values at the nominal plan, and the model's value
        at ``d = 0`` (for the predicted decrease)."""
        o, N, H = self.options, request.scenario.n_platforms, self.options.horizon
        n = H * N
        out = [np.asarray(v) for v in self._problem.lin.linearise(current.psi.ravel(), params)]
        positions, jac = current.positions, out[-1].reshape(H, N, 2, n)
        turn = np.diff(np.vstack([request.headings_rad, current.psi]), axis=0).ravel()
        A, b = self._half_planes(positions, jac, centers[:, None, :], self._d_min)
        values = {"turn0": turn, "radius": radius, "A_clear": A, "b_clear": b}
        model0 = o.slack_weight * np.maximum(1.0 - b, 0.0).sum()
        if self._threats:
            planes = [self._half_planes(positions, jac, c, rho) for c, rho in self._threats]
            # rows ordered (step, platform, threat), as the subproblem's bend_threat
            planes = [np.stack(x, axis=1).reshape(-1, *x[0].shape[1:]) for x in zip(*planes)]
            values["A_threat"], values["b_threat"] = planes
            model0 += o.slack_weight * np.maximum(1.0 - planes[1], 0.0).sum()
        if o.model == "qp":
            grad, hess = out[:2]
            values["grad"], values["R"] = grad.ravel(), _psd_factor(hess)
        else:
            m, dm, threat_grad, threat_hess = out[:4]
            S, C, B = self._information(request, params, m.reshape(H, 3), dm.reshape(H, 3, n))
            values.update(S=S.reshape(2 * H, 4), C=C.reshape(4 * H, 4), B=B.reshape(16 * H, n))
            model0 += sum(np.trace(s @ np.linalg.solve(c, s.T)) for s, c in zip(S, C))
            if "grad" in self._problem.sub.params:
                values["grad"], values["R"] = threat_grad.ravel(), _psd_factor(threat_hess)
        return values, model0

    def _information(self, request, params, m, dm):
        """The SDP's data in the coordinates ``W`` with ``W W' = P_{k+1|k}`` (so the prior
        information is I): ``S_j = E F^j W / sqrt(scale)``, and ``Y_j = C_j + B_j d`` with
        ``C_j`` the information at the nominal plan and ``B_j`` its linear increments."""
        cost, H = request.cost, self.options.horizon
        P_pred = cost.F @ request.posterior.P @ cost.F.T + cost.Q
        W = np.linalg.cholesky(0.5 * (P_pred + P_pred.T))
        powers = [np.eye(4)]
        for _ in range(H):
            powers.append(cost.F @ powers[-1])
        rows = np.array([F_j[[0, 2]] @ W for F_j in powers])  # E F^j W, j = 0..H: (H+1, 2, 4)
        S = rows[1:] / np.sqrt(params[-2])
        ux, uy = rows[:H, 0], rows[:H, 1]  # stage i's bearings inform E F^(i-1) x_{k+1}
        basis = np.stack([np.einsum("ia,ib->iab", ux, ux),
                          np.einsum("ia,ib->iab", ux, uy) + np.einsum("ia,ib->iab", uy, ux),
                          np.einsum("ia,ib->iab", uy, uy)], axis=1)  # (H, 3, 4, 4) for Mxx, Mxy, Myy
        C = np.eye(4) + np.cumsum(np.einsum("ie,ieab->iab", m, basis), axis=0)
        B = np.cumsum(np.einsum("ieab,iel->iabl", basis, dm), axis=0)
        return S, C, B

    def _fallback(self, request, psi0, source, start, solver_status, times) -> Plan:
        self._previous = psi0
        return Plan(wrap_angle(psi0[0]), FALLBACK, float("nan"), None, 0, time.perf_counter() - start,
                    {"fallback": source, "solver_status": solver_status, **times})


def _psd_factor(hess: np.ndarray) -> np.ndarray:
    """``R`` with ``R' R`` the symmetric ``hess`` with its negative eigenvalues set to zero."""
    import scipy.linalg

    # scipy's LAPACK: numpy's eigh takes milliseconds here when the two cores are busy
    eigenvalues, vectors = scipy.linalg.eigh(0.5 * (hess + hess.T), check_finite=False)
    return np.sqrt(np.maximum(eigenvalues, 0.0))[:, None] * vectors.T
