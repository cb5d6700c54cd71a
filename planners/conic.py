"""The convexified planner's conic subproblem, written twice from one description: in
CVXPY (DPP: compiled once, re-solved with new parameter values; the ``cvxpy`` backend,
any installed conic solver) and as Clarabel's own data (``planners.clarabel_direct``,
the ``clarabel`` backend).  Both have the same variables, the same cones and the same
rows (a test holds the two to each other); this module holds what they share: the
layout, the solver settings, the answer's shape, and the CVXPY model."""

from __future__ import annotations

import contextlib
import time
import warnings
from typing import NamedTuple

import numpy as np

from models import InputError

from .horizon import CONSTRAINT_MARGIN

BACKENDS = ("clarabel", "cvxpy")

# Clarabel's settings, for both backends.  With presolve, equilibration and chordal
# decomposition off, a solver re-used through ``update()`` gives the bits of a fresh
# solver on the same data (``update`` keeps the first data's equilibration, and refuses
# presolved or decomposed problems).  The objective is scaled instead on each
# subproblem's own data (``scale_objective``), the same for both backends.
CLARABEL_SETTINGS = {"presolve_enable": False, "equilibrate_enable": False, "chordal_decomposition_enable": False}
SCALE_RANGE = (1e-4, 1e4)  # Clarabel's own bounds on a scaling factor (equilibrate_min/max_scaling)


@contextlib.contextmanager
def quiet_cvxpy():
    """Silence what CVXPY says about things this planner handles: an inaccurate solution
    (counted as ``inaccurate``) and its own reads of the sparse parameters' values."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
        warnings.filterwarnings("ignore", message="Reading from a sparse CVXPY expression", category=RuntimeWarning)
        yield


class Result(NamedTuple):
    """One subproblem's answer: ``status`` in CVXPY's names (or "error: ..."), the heading
    increments ``d`` and the model's optimal ``value`` (None and NaN without a solution),
    and the seconds spent in the modelling layer and in the solver: for the ``clarabel``
    backend the solver's ``solve`` call alone (building or updating the solver counts as
    modelling), for the ``cvxpy`` backend CVXPY's ``solve_via_data`` (the solver's setup
    included)."""

    status: str
    d: np.ndarray | None
    value: float
    modelling_s: float
    solver_s: float


def objective_scale(layout, values: dict) -> float:
    """Clarabel's cost scaling computed on this subproblem's own values: ``c = 1 /
    max(mean column norm of P, |q|_inf)``, clipped to ``SCALE_RANGE``.  Without it the
    subproblems, whose slack weight dwarfs the model's terms, end "almost solved" far
    more often; Clarabel's own equilibration would do this (and more), but ``update()``
    keeps the first data's."""
    q_inf, column_norms = max(layout.slack_weight, 1.0 if layout.model == "sdp" else 0.0), 0.0
    if layout.quadratic:  # the ufuncs' reductions called directly (ndarray.max and .sum wrap them in Python)
        q_inf = max(q_inf, float(np.maximum.reduce(np.abs(values["grad"]), axis=None)))
        column_norms = float(np.add.reduce(np.maximum.reduce(np.abs(values["hess"]), axis=0))) / layout.n_x
    low, high = SCALE_RANGE
    return min(max(1.0 / max(q_inf, column_norms, 1e-300), low), high)  # a NaN stays NaN


def scale_objective(layout, values: dict):
    """The subproblem's values with its objective times ``c = objective_scale(...)``, and
    ``c``: ``grad``, ``hess`` times c, ``R`` times sqrt c, and the weights of the slacks
    (``slack_weight``) and of the traces, or for ``logdet`` of the ``-t`` (``trace_weight``:
    c, or c times ``values["stage_weight"]``, the tracking term's ``1 / scale``)."""
    c = objective_scale(layout, values)
    scaled = {**values, "slack_weight": c * layout.slack_weight, "trace_weight": c * values.get("stage_weight", 1.0)}
    if layout.quadratic:
        scaled.update(grad=c * values["grad"], hess=c * values["hess"], R=np.sqrt(c) * values["R"])
    return scaled, c


class Layout:
    """What the subproblem of one (scenario, options) is made of, for both writings.

    Variables, in this order: the heading increments ``d`` (H*N, row-major (step,
    platform)), the clearance slacks (H*N), the hard-threat slacks (H*N*K), ``u`` (H*N)
    with ``u_i >= d_i^2``, and for the ``sdp`` model with ``objective="mse"`` the entries
    ``(t11, t12, t22)`` of each ``T_j`` of the objective's stages, with ``"logdet"``
    (``logdet`` true) for each such stage the entries ``(z11, z12, z22)`` of ``Z_j``,
    ``(l11, l21, l22)`` of the lower triangular ``L_j`` and the two ``t`` with
    ``t_i <= log (L_j)_ii``.  ``stages``: the stages in the objective (all H for
    ``stage="sum"``, the last for ``"terminal"``).
    """

    def __init__(self, scenario, options):
        H, N = options.horizon, scenario.n_platforms
        self.H, self.N = H, N
        self.K = len(scenario.threats) if options.keep_out(scenario) else 0
        self.n = n = H * N
        self.model = options.model
        self.stages = list(range(H)) if getattr(options, "stage", "sum") == "sum" else [H - 1]
        self.soft_threats = bool(scenario.threats) and not options.keep_out(scenario)
        self.quadratic = options.model == "qp" or self.soft_threats  # a P in the objective
        self.logdet = options.model == "sdp" and getattr(options, "objective", "mse") == "logdet"
        m = len(self.stages) if options.model == "sdp" else 0
        sizes = {"d": n, "slack": n, "threat_slack": n * self.K, "u": n,
                 "T": 0 if self.logdet else 3 * m,
                 "Z": 3 * m if self.logdet else 0, "L": 3 * m if self.logdet else 0,
                 "t": 2 * m if self.logdet else 0}
        ends = np.cumsum(list(sizes.values()))
        self.columns = {name: slice(end - size, end) for (name, size), end in zip(sizes.items(), ends)}
        self.n_x = int(ends[-1])
        self.slack_weight = options.slack_weight
        # position j of platform n depends on its headings i <= j only
        self.cumulative = np.kron(np.tril(np.ones((H, H))), np.eye(N))  # (j, n) <- (i <= j, n)
        self.turn_of = np.eye(n) - np.eye(n, k=-N)  # (turn_of @ d)_j = d_j - d_{j-1}
        self.phi = scenario.max_turn_rad * (1.0 - CONSTRAINT_MARGIN)
        # |p_j(psi0 + d) - (p_j0 + Jp d)| <= (v T / 2) sum_{i<=j} d_i^2: the half-plane
        # tightened by that bound keeps the exact positions outside the circle too
        self.half_step_m = 0.5 * scenario.speed_mps * scenario.dt_s
        self.d_min = scenario.d_min_m * (1.0 + CONSTRAINT_MARGIN)
        self.rho = np.array([np.sqrt(t.kappa_m2) * (1.0 + CONSTRAINT_MARGIN) for t in scenario.threats])[:self.K]
        # rows ordered (step, platform, threat)
        self.threat_rows = np.repeat(self.cumulative, self.K, axis=0)
        self.sparsity = {"A_clear": np.nonzero(self.cumulative), "A_threat": np.nonzero(self.threat_rows)}
        if options.model == "sdp":  # stage j's information depends on the headings of steps i <= j only
            rows = np.kron(np.tril(np.ones((H, H))), np.ones((16, N)))
            self.sparsity["B"] = np.nonzero(rows.reshape(H, 16, n)[self.stages].reshape(-1, n))

    def bend_clear(self) -> np.ndarray:
        """The coefficients of ``u`` in the clearance rows: ``(v T / 2) / d_min`` cumulative."""
        return self.cumulative * (self.half_step_m / self.d_min)

    def bend_threat(self) -> np.ndarray:
        """The coefficients of ``u`` in the hard-threat rows: ``(v T / 2) / rho`` cumulative."""
        return self.threat_rows * np.tile(self.half_step_m / self.rho, self.n)[:, None]


class Subproblem:
    """The convex subproblem about a nominal plan, in CVXPY Parameters (DPP), on the
    variables of ``Layout``, its objective scaled (``scale_objective``).

    The turn-rate bounds are linear in the headings, the trust region is a box on
    ``d``, each clearance (threat) circle of radius ``rho`` around ``c`` is replaced by
    its tangent half-plane at the radial projection ``a`` of the nominal point, with the
    positions linear in ``d``, tightened by the bound on what that linearisation leaves
    out, so that the exact positions keep it too:
    ``(a' (p0 + Jp d - c) - (v T / 2) sum_{i<=j} u_i) / rho >= 1 - s`` with
    ``u_i >= d_i^2`` as the cone ``|(2 d_i, u_i - 1)| <= u_i + 1``.
    """

    def __init__(self, scenario, options):
        import cvxpy as cp

        L = self.layout = Layout(scenario, options)
        n, K = L.n, L.K
        self.model = options.model

        # --- decision variables (the order of Layout.columns)
        self.d = d = cp.Variable(n, name="d")
        slack = cp.Variable(n, name="slack")
        threat_slack = cp.Variable(n * K, name="threat_slack") if K else None
        u = cp.Variable(n, name="u")

        p = self.params = {
            "turn0": cp.Parameter(n, name="turn0"),  # turn of the nominal plan, psi0_j - psi0_{j-1}
            "radius": cp.Parameter(nonneg=True, name="radius"),
            "A_clear": cp.Parameter((n, n), sparsity=L.sparsity["A_clear"], name="A_clear"),
            "b_clear": cp.Parameter(n, name="b_clear"),
            "slack_weight": cp.Parameter(nonneg=True, name="slack_weight"),  # scaled (scale_objective)
        }
        if K:
            p["A_threat"] = cp.Parameter((n * K, n), sparsity=L.sparsity["A_threat"], name="A_threat")
            p["b_threat"] = cp.Parameter(n * K, name="b_threat")

        # --- objective: the convex model of the cost about the nominal plan
        lmis, model = [], 0
        T = Z = Lv = t = None
        if L.logdet:  # maximise sum log det Z_j, Z_j <= the Schur complement of Y_j's velocity block
            m = len(L.stages)
            Z, Lv, t = cp.Variable(3 * m, name="Z"), cp.Variable(3 * m, name="L"), cp.Variable(2 * m, name="t")
            # Y_j = C_j + B_j d: the information in coordinates where E Y_j^-1 E' is the stage's
            # position covariance up to a fixed linear map, I at the nominal plan
            # (convex_model.position_coordinates), (position, velocity) order
            p["C"] = cp.Parameter((4 * m, 4), name="C")
            p["B"] = cp.Parameter((16 * m, n), sparsity=L.sparsity["B"], name="B")
            p["trace_weight"] = cp.Parameter(nonneg=True, name="trace_weight")
            Bd, zero = p["B"] @ d, np.zeros((2, 2))
            for j in range(m):
                Z_j = cp.reshape(Z[[3 * j, 3 * j + 1, 3 * j + 1, 3 * j + 2]], (2, 2), order="C")
                L_j = cp.reshape(cp.hstack([Lv[3 * j], 0.0, Lv[3 * j + 1], Lv[3 * j + 2]]), (2, 2), order="C")
                diag_j = cp.reshape(cp.hstack([Lv[3 * j], 0.0, 0.0, Lv[3 * j + 2]]), (2, 2), order="C")
                Y = p["C"][4 * j:4 * j + 4] + cp.reshape(Bd[16 * j:16 * (j + 1)], (4, 4), order="C")
                lmis += [Y - cp.bmat([[Z_j, zero], [zero, zero]]) >> 0,  # Z_j <= Y_pp - Y_pv Y_vv^-1 Y_vp
                         cp.bmat([[Z_j, L_j], [L_j.T, diag_j]]) >> 0,  # log det Z_j >= sum_i log (L_j)_ii
                         cp.ExpCone(t[2 * j:2 * j + 2], np.ones(2), Lv[[3 * j, 3 * j + 2]])]  # t_i <= log l_ii
                model = model - p["trace_weight"] * cp.sum(t[2 * j:2 * j + 2])
        elif options.model == "sdp":
            m = len(L.stages)
            T = cp.Variable(3 * m, name="T")
            # stacked over the objective's stages: S_j, C_j are rows 2j.., 4j.. and B_j rows 16j..
            p["S"] = cp.Parameter((2 * m, 4), name="S")
            p["C"] = cp.Parameter((4 * m, 4), name="C")
            p["B"] = cp.Parameter((16 * m, n), sparsity=L.sparsity["B"], name="B")
            p["trace_weight"] = cp.Parameter(nonneg=True, name="trace_weight")
            Bd = p["B"] @ d
            for j in range(m):
                T_j = cp.reshape(T[[3 * j, 3 * j + 1, 3 * j + 1, 3 * j + 2]], (2, 2), order="C")
                S = p["S"][2 * j:2 * j + 2]
                Y = p["C"][4 * j:4 * j + 4] + cp.reshape(Bd[16 * j:16 * (j + 1)], (4, 4), order="C")
                lmis.append(cp.bmat([[T_j, S], [S.T, Y]]) >> 0)
                model = model + p["trace_weight"] * (T[3 * j] + T[3 * j + 2])
        if L.quadratic:  # qp: the cost's gradient and clipped Hessian; sdp: the soft threat term's
            p["grad"] = cp.Parameter(n, name="grad")
            p["R"] = cp.Parameter((n, n), name="R")  # R' R = clipped Hessian
            model = model + p["grad"] @ d + 0.5 * cp.sum_squares(p["R"] @ d)
        penalty = cp.sum(slack) + (cp.sum(threat_slack) if K else 0)
        objective = model + p["slack_weight"] * penalty

        # --- constraints: turn rate (linear in the headings), trust region, half-planes
        turn = p["turn0"] + L.turn_of @ d
        constraints = [turn <= L.phi, turn >= -L.phi, d <= p["radius"], d >= -p["radius"], slack >= 0,
                       p["A_clear"] @ d + p["b_clear"] + slack - L.bend_clear() @ u >= 1.0,
                       cp.SOC(u + 1.0, cp.vstack([2.0 * d, u - 1.0])), *lmis]
        if K:
            constraints += [threat_slack >= 0,
                            p["A_threat"] @ d + p["b_threat"] + threat_slack - L.bend_threat() @ u >= 1.0]
        self.variables = {"d": d, "slack": slack, "threat_slack": threat_slack, "u": u, "T": T, "Z": Z, "L": Lv,
                          "t": t}
        self.problem = cp.Problem(cp.Minimize(objective), constraints)

    def set(self, values: dict) -> None:
        """Assign parameter values (``name -> dense array``; sparse ones at their pattern)."""
        import scipy.sparse

        for name, parameter in self.params.items():
            value = values[name]
            if name in self.layout.sparsity:  # the entries of the pattern only
                rows, cols = self.layout.sparsity[name]
                parameter.value_sparse = scipy.sparse.coo_array((value[rows, cols], (rows, cols)), shape=value.shape)
            else:
                parameter.value = value

    def compile(self, solver: str):
        """Compile the problem for ``solver`` once (CVXPY keeps the map from parameters to
        the solver's data, so each solve only applies new values): the seconds it took."""
        import cvxpy as cp

        self.set({name: np.zeros(parameter.shape) for name, parameter in self.params.items()})
        start = time.perf_counter()
        try:
            with quiet_cvxpy():
                self.problem.get_problem_data(solver, enforce_dpp=True, solver_opts={})
        except (cp.error.SolverError, cp.error.DCPError, cp.error.DPPError) as exc:
            raise InputError(f"planner convex: solver {solver!r} cannot solve the {self.model!r} "
                             f"subproblem: {' '.join(str(exc).split())}") from None
        return time.perf_counter() - start


class CvxpySolve:
    """``problem.solve`` in its three documented steps, timed apart: CVXPY applies the
    parameter values to its cached compilation (``get_problem_data``), the solver runs
    (``solve_via_data``, a fresh solver each time: ``warm_start=False``, so a solve
    depends on its own data only; Clarabel with ``CLARABEL_SETTINGS``), CVXPY unpacks
    the result."""

    def __init__(self, sub: Subproblem, solver: str):
        self.sub, self.solver = sub, solver
        self.options = dict(CLARABEL_SETTINGS) if solver == "CLARABEL" else {}
        self.compile_s = sub.compile(solver)

    def solve(self, values: dict) -> Result:
        """Solve the subproblem with ``values`` as its parameters."""
        import cvxpy as cp

        start = time.perf_counter()
        solver_s, problem = 0.0, self.sub.problem
        scaled, c = scale_objective(self.sub.layout, values)
        try:
            with quiet_cvxpy():
                self.sub.set(scaled)
                data, chain, inverse = problem.get_problem_data(self.solver, enforce_dpp=True, solver_opts={})
                tic = time.perf_counter()
                solution = chain.solve_via_data(problem, data, warm_start=False, solver_opts=self.options)
                solver_s = time.perf_counter() - tic
                problem.unpack_results(solution, chain, inverse)
        except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
            return Result(f"error: {' '.join(str(exc).split())}", None, float("nan"),
                          time.perf_counter() - start - solver_s, solver_s)
        value = problem.value / c if problem.value is not None else float("nan")
        return Result(problem.status, self.sub.d.value, value, time.perf_counter() - start - solver_s, solver_s)


def make_backend(scenario, options):
    """The solving backend of ``options.backend`` (``BACKENDS``) for ``scenario``, built."""
    if options.backend == "clarabel":
        from .clarabel_direct import ClarabelSolve

        return ClarabelSolve(Layout(scenario, options))
    return CvxpySolve(Subproblem(scenario, options), options.solver.upper())
