"""The convexified planner's ``cvxpy`` backend: the conic subproblem of ``planners.conic``
written in CVXPY (DPP: compiled once, re-solved with new parameter values), solved by any
installed conic solver."""

from __future__ import annotations

import contextlib
import time
import warnings

import numpy as np

from models import InputError

from .base import FAILED, INACCURATE, OK
from .conic import CLARABEL_SETTINGS, Layout, Result, scale_objective

# CVXPY's solution statuses -> the toolkit's words (``conic.Result``); any other status
# (infeasible, unbounded, user_limit, ...) and a SolverError are a failed subproblem.
STATUS = {"optimal": OK, "optimal_inaccurate": INACCURATE}


@contextlib.contextmanager
def quiet_cvxpy():
    """Silence what CVXPY says about things this planner handles: an inaccurate solution
    (counted as ``inaccurate``) and its own reads of the sparse parameters' values."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
        warnings.filterwarnings("ignore", message="Reading from a sparse CVXPY expression", category=RuntimeWarning)
        yield


class Subproblem:
    """The convex subproblem about a nominal plan, in CVXPY Parameters (DPP), on the
    variables of ``Layout``, its objective scaled (``scale_objective``): a parameter for
    each of the layout's values (``Layout.value_shapes``; the Hessian itself enters
    through its factor ``R``, the ``stage_weight`` through the scaled ``trace_weight``),
    and the scaled ``slack_weight``.

    The turn-rate bounds are linear in the headings, the trust region is a box on
    ``d``, each clearance (threat) circle of radius ``rho`` around ``c`` is replaced by
    its tangent half-plane at the radial projection ``a`` of the nominal point, with the
    positions linear in ``d``, tightened by the bound on what that linearisation leaves
    out, so that the exact positions keep it too:
    ``(a' (p0 + Jp d - c) - (v T / 2) sum_{i<=j} u_i) / rho >= 1 - s`` with
    ``u_i >= d_i^2`` as the cone ``|(2 d_i, u_i - 1)| <= u_i + 1``.
    """

    def __init__(self, layout: Layout):
        import cvxpy as cp

        L = self.layout = layout
        n, K = L.n, L.K
        self.model = L.model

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
        T = Z = Lv = t = None
        if L.logdet:
            model, lmis, (Z, Lv, t) = self._logdet_model(d)
        elif L.model == "sdp":
            model, lmis, T = self._sdp_model(d)
        else:
            model, lmis = 0, []
        if L.quadratic:  # qp: the cost's gradient and clipped Hessian; sdp: the soft threat term's
            p["grad"] = cp.Parameter(n, name="grad")
            p["R"] = cp.Parameter((n, n), name="R")  # R' R = clipped Hessian
            model = model + p["grad"] @ d + 0.5 * cp.sum_squares(p["R"] @ d)
        penalty = cp.sum(slack) + (cp.sum(threat_slack) if K else 0)
        objective = model + p["slack_weight"] * penalty

        # --- constraints: turn rate (linear in the headings), trust region, half-planes
        turn = p["turn0"] + L.turn_of @ d
        if L.chance:  # each row's tightening over its own radius, a value
            p["bend_clear"] = cp.Parameter(n, nonneg=True, name="bend_clear")
            bend_u = cp.multiply(p["bend_clear"], L.cumulative @ u)
        else:
            bend_u = L.bend_clear() @ u
        constraints = [turn <= L.phi, turn >= -L.phi, d <= p["radius"], d >= -p["radius"], slack >= 0,
                       p["A_clear"] @ d + p["b_clear"] + slack - bend_u >= 1.0,
                       cp.SOC(u + 1.0, cp.vstack([2.0 * d, u - 1.0])), *lmis]
        if K:
            constraints += [threat_slack >= 0,
                            p["A_threat"] @ d + p["b_threat"] + threat_slack - L.bend_threat() @ u >= 1.0]
        self.variables = {"d": d, "slack": slack, "threat_slack": threat_slack, "u": u, "T": T, "Z": Z, "L": Lv,
                          "t": t}
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        expected = set(L.value_shapes()) - {"hess", "stage_weight"} | {"slack_weight"}
        expected |= {"trace_weight"} if L.model == "sdp" else set()
        if set(p) != expected:  # the parameters are the layout's values
            raise ValueError(f"the CVXPY subproblem's parameters {sorted(p)} are not the layout's {sorted(expected)}")

    def _logdet_model(self, d):
        """Maximise ``sum log det Z_j``, ``Z_j`` below the Schur complement of ``Y_j``'s
        velocity block: the model, its cones, and the variables ``(Z, L, t)``."""
        import cvxpy as cp

        L, p = self.layout, self.params
        m = len(L.stages)
        Z, Lv, t = cp.Variable(3 * m, name="Z"), cp.Variable(3 * m, name="L"), cp.Variable(2 * m, name="t")
        # Y_j = C_j + B_j d: the information in coordinates where E Y_j^-1 E' is the stage's
        # position covariance up to a fixed linear map, I at the nominal plan
        # (convex_sdp.position_coordinates), (position, velocity) order
        p["C"] = cp.Parameter((4 * m, 4), name="C")
        p["B"] = cp.Parameter((16 * m, L.n), sparsity=L.sparsity["B"], name="B")
        p["trace_weight"] = cp.Parameter(nonneg=True, name="trace_weight")
        Bd, zero, lmis, model = p["B"] @ d, np.zeros((2, 2)), [], 0
        for j in range(m):
            Z_j = cp.reshape(Z[[3 * j, 3 * j + 1, 3 * j + 1, 3 * j + 2]], (2, 2), order="C")
            L_j = cp.reshape(cp.hstack([Lv[3 * j], 0.0, Lv[3 * j + 1], Lv[3 * j + 2]]), (2, 2), order="C")
            diag_j = cp.reshape(cp.hstack([Lv[3 * j], 0.0, 0.0, Lv[3 * j + 2]]), (2, 2), order="C")
            Y = p["C"][4 * j:4 * j + 4] + cp.reshape(Bd[16 * j:16 * (j + 1)], (4, 4), order="C")
            lmis += [Y - cp.bmat([[Z_j, zero], [zero, zero]]) >> 0,  # Z_j <= Y_pp - Y_pv Y_vv^-1 Y_vp
                     cp.bmat([[Z_j, L_j], [L_j.T, diag_j]]) >> 0,  # log det Z_j >= sum_i log (L_j)_ii
                     cp.ExpCone(t[2 * j:2 * j + 2], np.ones(2), Lv[[3 * j, 3 * j + 2]])]  # t_i <= log l_ii
            model = model - p["trace_weight"] * cp.sum(t[2 * j:2 * j + 2])
        return model, lmis, (Z, Lv, t)

    def _sdp_model(self, d):
        """Minimise ``sum tr T_j`` with ``[[T_j, S_j], [S_j', Y_j]] >= 0``: the model, its
        cones, and the variable ``T``."""
        import cvxpy as cp

        L, p = self.layout, self.params
        m = len(L.stages)
        T = cp.Variable(3 * m, name="T")
        # stacked over the objective's stages: S_j, C_j are rows 2j.., 4j.. and B_j rows 16j..
        p["S"] = cp.Parameter((2 * m, 4), name="S")
        p["C"] = cp.Parameter((4 * m, 4), name="C")
        p["B"] = cp.Parameter((16 * m, L.n), sparsity=L.sparsity["B"], name="B")
        p["trace_weight"] = cp.Parameter(nonneg=True, name="trace_weight")
        Bd, lmis, model = p["B"] @ d, [], 0
        for j in range(m):
            T_j = cp.reshape(T[[3 * j, 3 * j + 1, 3 * j + 1, 3 * j + 2]], (2, 2), order="C")
            S = p["S"][2 * j:2 * j + 2]
            Y = p["C"][4 * j:4 * j + 4] + cp.reshape(Bd[16 * j:16 * (j + 1)], (4, 4), order="C")
            lmis.append(cp.bmat([[T_j, S], [S.T, Y]]) >> 0)
            model = model + p["trace_weight"] * (T[3 * j] + T[3 * j + 2])
        return model, lmis, T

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


class LiftedSubproblem(Subproblem):
    """The lifted subproblem (``conic.LiftedLayout``) in CVXPY Parameters (DPP), on its
    variables but ``y`` (CVXPY makes its own of ``sum_squares``): the gaps
    ``z = G [d; z]`` (``G`` the stages' ``[A_j B_j]`` on one sparse parameter), the sums
    ``e_j - e_{j-1} = u_j``, the half-planes ``a . z_pos + b + slack - bend e >= 1`` on
    each row's position increments, the turn rate, the trust region and the cones as
    ``Subproblem``'s; the objective ``grad' [d; z] + 1/2 |R [d; z]|^2`` (``R`` the stages'
    factors on one sparse parameter) plus the slacks' weight, scaled
    (``scale_objective``)."""

    def __init__(self, layout):
        import cvxpy as cp

        L = self.layout = layout
        n, K, H, c, N = L.n, L.K, L.H, L.n_curved, L.N
        self.model = L.model
        self.d = d = cp.Variable(n, name="d")
        z, slack, u, e = (cp.Variable(size, name=name) for name, size in
                          (("z", H * c), ("slack", n), ("u", n), ("e", n)))
        threat_slack = cp.Variable(n * K, name="threat_slack") if K else None
        self._maps = self._big_patterns()
        p = self.params = {
            "turn0": cp.Parameter(n, name="turn0"), "radius": cp.Parameter(nonneg=True, name="radius"),
            "a_clear": cp.Parameter((n, 2), name="a_clear"), "b_clear": cp.Parameter(n, name="b_clear"),
            "slack_weight": cp.Parameter(nonneg=True, name="slack_weight"),
            "grad": cp.Parameter(n + H * c, name="grad"),
            **{name: cp.Parameter(shape, sparsity=(rows, cols), name=name)
               for name, (shape, rows, cols, _) in self._maps.items()}}
        dz = cp.hstack([d, z])
        positions = L.position_columns() - n  # into z
        turn = p["turn0"] + L.turn_of @ d
        constraints = [turn <= L.phi, turn >= -L.phi, d <= p["radius"], d >= -p["radius"], slack >= 0,
                       z == p["gap"] @ dz, (np.eye(n) - np.eye(n, k=-N)) @ e == u,
                       cp.SOC(u + 1.0, cp.vstack([2.0 * d, u - 1.0]))]
        if L.chance:  # each row's tightening over its own radius, a value
            p["bend_clear"] = cp.Parameter(n, nonneg=True, name="bend_clear")
        bend_clear = p["bend_clear"] if L.chance else L.bend_clear()
        rows = [("clear", slack, 1, bend_clear)] + ([("threat", threat_slack, K, L.bend_threat())] if K else [])
        for name, slacks, per, bend in rows:
            if name == "threat":
                p["a_threat"], p["b_threat"] = cp.Parameter((n * K, 2), name="a_threat"), cp.Parameter(n * K,
                                                                                                    name="b_threat")
                constraints.append(threat_slack >= 0)
            reads = np.repeat(positions, per, axis=0)
            a = p[f"a_{name}"]
            constraints.append(cp.multiply(a[:, 0], z[reads[:, 0]]) + cp.multiply(a[:, 1], z[reads[:, 1]])
                               + p[f"b_{name}"] + slacks - cp.multiply(bend, _repeated(e, per)) >= 1.0)
        penalty = cp.sum(slack) + (cp.sum(threat_slack) if K else 0)
        objective = p["grad"] @ dz + 0.5 * cp.sum_squares(p["R"] @ dz) + p["slack_weight"] * penalty
        self.variables = {"d": d, "z": z, "slack": slack, "threat_slack": threat_slack, "u": u, "e": e}
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        expected = set(L.value_shapes()) - {"hess"} | {"slack_weight"}
        if set(p) != expected:  # the parameters are the layout's values
            raise ValueError(f"the CVXPY subproblem's parameters {sorted(p)} are not the layout's {sorted(expected)}")

    def _big_patterns(self) -> dict:
        """``gap`` and ``R`` as matrices on ``[d; z]``: ``name -> (shape, rows, cols, flat)``,
        the entries of the pattern and where each comes from in the value (flattened)."""
        L = self.layout
        H, c, N, m = L.H, L.n_curved, L.N, L.block
        width = L.n + H * c
        gap_r, gap_c = L.sparsity["gap"]
        out = {}
        for name, rows_per, pattern in (("gap", c, (gap_r, gap_c)),
                                        ("R", N, tuple(np.indices((N, m)).reshape(2, -1)))):
            rows, cols, flat = [], [], []
            for j in range(H):
                columns = L.stage_columns(j)
                kept = columns[pattern[1]] >= 0
                r, k = pattern[0][kept], pattern[1][kept]
                rows.append(j * rows_per + r), cols.append(columns[k])
                flat.append(np.ravel_multi_index((np.full(r.size, j), r, k), (H, rows_per, m)))
            out[name] = ((H * rows_per, width), *(np.concatenate(x) for x in (rows, cols, flat)))
        return out

    def set(self, values: dict) -> None:
        """Assign parameter values; ``gap`` and ``R`` onto their matrices' patterns."""
        import scipy.sparse

        for name, parameter in self.params.items():
            if name in self._maps:
                shape, rows, cols, flat = self._maps[name]
                parameter.value_sparse = scipy.sparse.coo_array((values[name].ravel()[flat], (rows, cols)),
                                                                shape=shape)
            else:
                parameter.value = values[name]


def _repeated(x, times: int):
    """``x`` with each entry repeated ``times`` times in place (a CVXPY expression)."""
    return x if times == 1 else x[np.repeat(np.arange(x.shape[0]), times)]


class CvxpySolve:
    """The ``cvxpy`` backend (``conic.Backend``): ``problem.solve`` in its three documented
    steps, timed apart: CVXPY applies the parameter values to its cached compilation
    (``get_problem_data``), the solver runs (``solve_via_data``, a fresh solver each time:
    ``warm_start=False``, so a solve depends on its own data only; Clarabel with
    ``CLARABEL_SETTINGS``), CVXPY unpacks the result."""

    def __init__(self, layout: Layout, options):
        self.sub = (LiftedSubproblem if layout.form == "lifted" else Subproblem)(layout)
        self.solver = options.solver.upper()
        self.options = dict(CLARABEL_SETTINGS) if self.solver == "CLARABEL" else {}

    def compile(self) -> float:
        """CVXPY's compilation of the subproblem for the solver, once: the seconds it took."""
        return self.sub.compile(self.solver)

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
            return Result(FAILED, f"error: {' '.join(str(exc).split())}", None, float("nan"),
                          time.perf_counter() - start - solver_s, solver_s)
        status = STATUS.get(problem.status, FAILED)
        d, value = None, float("nan")
        if status != FAILED:
            d, value = self.sub.d.value, problem.value / c
        return Result(status, str(problem.status), d, value, time.perf_counter() - start - solver_s, solver_s)
