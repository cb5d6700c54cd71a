"""Receding-horizon NLP planner (CasADi): the next H headings of every platform at once,
with the turn-rate and clearance constraints inside the problem."""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from models import InputError
from models.bearings import wrap_angle
from models.ops import casadi_ops
from models.safety import rollout_positions

from .base import FALLBACK, INACCURATE, OK, Plan, Planner, PlanRequest
from .greedy import GreedyPlanner

# Solver return statuses -> the toolkit's vocabulary (anything else is a failure).
SOLVER_STATUS = {
    "Solve_Succeeded": OK,
    "Solved_To_Acceptable_Level": INACCURATE,
    "Feasible_Point_Found": INACCURATE,
}
RTI_STATUS = {"Maximum_Iterations_Exceeded": OK}  # a real-time iteration stops there by design
# The problem's turn and clearance limits sit this far (relative) inside the shared
# safety layer's, so that a solution to the solver's tolerance never needs its help.
CONSTRAINT_MARGIN = 1e-6
# A real-time iteration meets the clearance only to first order (one linearisation per step):
# its clearance radius sits this much further out, so the second-order error stays outside d_min.
RTI_CLEARANCE_MARGIN = 1e-3
SLACK_USED = 1e-6  # a clearance slack above this (relative to d_min^2) counts as used


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level writes to stdout (qpOASES prints a licence banner on its first use)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _single_threaded_casadi_blas() -> None:
    """One thread for the OpenBLAS that ships inside CasADi (MUMPS and qpOASES use it; NumPy
    and SciPy have their own copies, untouched).  Its threads never pay on systems of a few
    hundred rows, and they stall when the other cores are busy: N = 3, H = 10 at load 1.7,
    sqp p95 2.8-3.3 ms against 5.7-9.4 with the default, IPOPT median 5.4-5.6 against 6.7-7.3.
    A no-op where the library or its symbol is missing."""
    import ctypes
    import glob

    import casadi

    for path in glob.glob(os.path.join(os.path.dirname(casadi.__file__), "libcasadi-tp-openblas.so*")):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(path).openblas_set_num_threads(1)
            return


class _InPlace:
    """A CasADi Function of one vector to one vector, evaluated on NumPy arrays in place
    (``Function.buffer``).  A plain call converts every array it is handed or returns,
    some 0.1-0.2 ms for a thousand entries: a tenth of a real-time iteration."""

    def __init__(self, function):
        self.function = function
        self.solved_once = False
        self.arg, self.res = np.zeros(function.nnz_in(0)), np.zeros(function.nnz_out(0))
        self._buffer, self._evaluate = function.buffer()
        self._buffer.set_arg(0, memoryview(self.arg))
        self._buffer.set_res(0, memoryview(self.res))

    def __call__(self, arg: np.ndarray) -> np.ndarray:
        self.arg[:] = arg
        self._evaluate()
        if self._buffer.ret():
            raise RuntimeError(f"{self.function.name()}: evaluation failed")
        return self.res.copy()

    def stats(self) -> dict:
        return self._buffer.stats()


def inflated_clearance(d_min_m: float, step_m: float) -> float:
    """Radius whose waypoints keep the straight legs between them outside ``d_min_m``.

    Two consecutive waypoints on a circle of radius ``d`` joined by a leg of
    length ``L`` bring the leg's midpoint to ``sqrt(d^2 - L^2/4)`` from the
    centre; ``d = sqrt(d_min^2 + L^2/4)`` keeps it at ``d_min``.  (Our own
    chord-sagitta derivation, standing in for Dogancay 2012, eqs. 48-50.)
    """
    return float(np.sqrt(d_min_m**2 + step_m**2 / 4.0))


@dataclass(frozen=True)
class NLPOptions:
    horizon: int = 5  # headings planned ahead, H
    objective: str = "mse"  # "mse" (trace of the position block, eq. 15) or "logdet" (D-optimal)
    stage: str = "sum"  # "sum" over the horizon or "terminal" (last step only)
    solver: str = "ipopt"  # "ipopt", or "sqp" (real-time iterations: exact Hessian, convexified, qpOASES)
    max_iter: int | None = None  # default 100 for ipopt, 1 (one real-time iteration) for sqp
    jit: bool = False  # compile the problem's functions to C (needs a C compiler; tens of seconds at H = 10)
    max_time_s: float | None = None  # IPOPT's wall-time cap of one solve (ipopt only); off by default:
    # a time cap makes a run depend on the machine's load, and a seed must fix a run exactly
    inflate_clearance: bool = False  # keep the legs between waypoints outside d_min too
    hard_threats: bool = False  # threats as keep-out circles of radius sqrt(kappa) instead of eq. 26
    slack_weight: float = 100.0  # exact (L1) penalty on the clearance slack, scaled objective units

    def __post_init__(self):
        checks = [
            (isinstance(self.horizon, int) and self.horizon >= 1, f"horizon must be an integer >= 1, got {self.horizon!r}"),
            (self.objective in ("mse", "logdet"), f"objective must be 'mse' or 'logdet', got {self.objective!r}"),
            (self.stage in ("sum", "terminal"), f"stage must be 'sum' or 'terminal', got {self.stage!r}"),
            (self.solver in ("ipopt", "sqp"), f"solver must be 'ipopt' or 'sqp', got {self.solver!r}"),
            (self.max_iter is None or (isinstance(self.max_iter, int) and self.max_iter >= 1),
             f"max_iter must be an integer >= 1, got {self.max_iter!r}"),
            (self.max_time_s is None or self.max_time_s > 0, f"max_time_s must be positive, got {self.max_time_s!r}"),
            (self.slack_weight > 0, f"slack_weight must be positive, got {self.slack_weight!r}"),
            (isinstance(self.jit, bool), f"jit must be true or false, got {self.jit!r}"),
        ]
        for ok, message in checks:
            if not ok:
                raise InputError(f"planner nlp: {message}")


def _jit_options(options: NLPOptions) -> dict:
    """CasADi's just-in-time compilation through the system's C compiler, at -O1 (the exact
    Hessian at N = 3, H = 10: -O1 compiles in ~35 s and runs 2.7x faster than CasADi's
    virtual machine; -O0 compiles in ~12 s and gains 15%; -O2 takes ~190 s)."""
    if not options.jit:
        return {}
    return {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}}


class _Problem:
    """The NLP for one (scenario, options), built once and re-solved with new parameters.

    Parameters: platform positions p_k (2N), last headings (N), x_{k|k} (4),
    P_{k|k} (16), objective scale, threat scale.  Variables: headings psi
    (H x N, row j = step k+j, unwrapped), then the clearance slacks (H x N),
    then the threat slacks (H x N x K, when threats are hard).
    """

    def __init__(self, scenario, cost, options: NLPOptions):
        import casadi as ca

        _single_threaded_casadi_blas()

        ops = casadi_ops()
        H, N = options.horizon, scenario.n_platforms
        K = len(scenario.threats) if options.hard_threats else 0
        step_m = scenario.speed_mps * scenario.dt_s
        self.H, self.N, self.K = H, N, K

        # --- decision variables
        psi = ca.SX.sym("psi", H * N)
        slack = ca.SX.sym("slack", H * N)
        threat_slack = ca.SX.sym("threat_slack", H * N * K)
        # --- parameters
        p0 = ca.SX.sym("p0", 2 * N)
        psi_prev = ca.SX.sym("psi_prev", N)
        x_post = ca.SX.sym("x_post", 4)
        P_post = ca.SX.sym("P_post", 4, 4)
        scale = ca.SX.sym("scale")
        threat_scale = ca.SX.sym("threat_scale")
        params = ca.vertcat(p0, psi_prev, x_post, ca.vec(P_post), scale, threat_scale)

        # --- dynamics: p_{j+1} = p_j + v T [cos psi_j, sin psi_j] (eq. 13, speed exact)
        px, py = p0[0::2], p0[1::2]
        steps = []
        for j in range(H):
            heading = psi[j * N:(j + 1) * N]
            px, py = px + step_m * ca.cos(heading), py + step_m * ca.sin(heading)
            steps.append((px, py))

        # --- objective: the shared cost model rolled over the horizon
        stages = cost.horizon_stages(ops, P_post, x_post, steps, options.objective)
        tracking = ca.sum1(ca.vertcat(*stages)) if options.stage == "sum" else stages[-1]
        objective = tracking / scale
        if scenario.threats and not options.hard_threats:
            objective += cost.plan_threat_excess(ops, steps) / threat_scale
        objective += options.slack_weight * (ca.sum1(slack) + ca.sum1(threat_slack))

        # --- constraints: turn rate (linear), clearance and hard threats (with slack)
        previous = ca.vertcat(psi_prev, psi[:-N]) if H > 1 else psi_prev
        turn = psi - previous
        d_min = inflated_clearance(scenario.d_min_m, step_m) if options.inflate_clearance else scenario.d_min_m
        margin = RTI_CLEARANCE_MARGIN if options.solver == "sqp" else CONSTRAINT_MARGIN
        d_min *= 1.0 + margin
        # a slack above this (relative to the radius squared) enters the true circle
        self.slack_used = (1.0 + margin) ** 2 - 1.0 + SLACK_USED if options.solver == "sqp" else SLACK_USED
        clearance, keep_out = [], []
        x = x_post
        for j, (sx, sy) in enumerate(steps):
            x = ca.mtimes(cost.F, x)  # predicted target at step k+j+1
            d2 = (sx - x[0]) ** 2 + (sy - x[2]) ** 2
            clearance.append(d2 / d_min**2 - 1.0 + slack[j * N:(j + 1) * N])
            for t, threat in enumerate(scenario.threats if K else ()):
                c = threat.center_m
                t2 = ((sx - c[0]) ** 2 + (sy - c[1]) ** 2) / (threat.kappa_m2 * (1.0 + margin) ** 2)
                base = (j * K + t) * N
                keep_out.append(t2 - 1.0 + threat_slack[base:base + N])
        g = ca.vertcat(turn, *clearance, *keep_out)
        phi = scenario.max_turn_rad * (1.0 - CONSTRAINT_MARGIN)
        self.lbg = np.concatenate([np.full(H * N, -phi), np.zeros(H * N * (1 + K))])
        self.ubg = np.concatenate([np.full(H * N, phi), np.full(H * N * (1 + K), np.inf)])
        n_slack = H * N * (1 + K)
        self.lbx = np.concatenate([np.full(H * N, -np.inf), np.zeros(n_slack)])
        self.ubx = np.full(H * N + n_slack, np.inf)
        self.n_x, self.n_g = H * N + n_slack, g.shape[0]

        # --- solver
        variables = ca.vertcat(psi, slack, threat_slack)
        self.objective = ca.Function("objective", [variables, params], [objective])
        self.tracking = ca.Function("tracking", [psi, params], [tracking])
        if options.solver == "sqp":
            self.solve = _RealTimeIteration(variables, psi, params, objective, g, self, options.max_iter or 1,
                                            _jit_options(options))
            return
        nlp = {"x": variables, "p": params, "f": objective, "g": g}
        with _quiet_stdout():
            self.solver = ca.nlpsol("aoa_nlp", "ipopt", nlp, self._solver_options(options))

        # --- one call per solve: the inputs stacked in one vector, the outputs in another, the
        # bounds inside (each array that crosses from NumPy into CasADi costs some 30 us; the
        # eight of a plain solver call were a fifth of a real-time iteration)
        n_p = params.shape[0]
        stacked = ca.MX.sym("stacked", 2 * self.n_x + n_p + self.n_g)
        cut = np.cumsum([0, self.n_x, n_p, self.n_x, self.n_g])
        x0_, p_, lam_x0_, lam_g0_ = (stacked[cut[i]:cut[i + 1]] for i in range(4))
        sol = self.solver(x0=x0_, p=p_, lam_x0=lam_x0_, lam_g0=lam_g0_, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg,
                          ubg=self.ubg)
        self.solve = _InPlace(ca.Function("solve", [stacked], [ca.vertcat(sol["x"], sol["f"], sol["lam_x"],
                                                                           sol["lam_g"])]))

    @staticmethod
    def _solver_options(options: NLPOptions) -> dict:
        cap = {} if options.max_time_s is None else {"max_wall_time": options.max_time_s}
        return {**_jit_options(options), "print_time": False, "error_on_fail": False, "calc_lam_p": False, "ipopt": {
            **cap, "print_level": 0, "sb": "yes", "max_iter": options.max_iter or 100,
            "tol": 1e-6, "acceptable_tol": 1e-4,
            "mu_strategy": "adaptive", "mu_init": 1e-4,
            # a warm start from the shifted plan, primal and dual (the slack bounds' multipliers
            # too: about slack_weight when a slack is zero), pushed little; the bound multipliers
            # 1e-5 into the interior (N = 3, H = 10: 3.4 iterations a solve on average against
            # 4.8 without the slacks' multipliers; a push of 1e-9 took 4.7 and some bad steps)
            "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
            "warm_start_mult_bound_push": 1e-5, "warm_start_slack_bound_push": 1e-9,
            # a KKT system of some 100 rows: MUMPS's scaling and ordering analyses cost more than
            # they save (N = 3, H = 10: median 6.1 ms against 6.8; the same iterates and objectives)
            "mumps_permuting_scaling": 0, "mumps_scaling": 0, "mumps_pivot_order": 0,
        }}


class _RealTimeIteration:
    """``max_iter`` SQP steps from the warm start (one: a real-time iteration).  Each step:

    1. the objective, its gradient, the constraints, their Jacobian and the exact Hessian of
       the Lagrangian (heading block; the slacks enter linearly) at the warm start;
    2. that Hessian made positive definite by reflecting its eigenvalues (``|lambda|``,
       floored at ``EIGEN_FLOOR``; the objective is scaled to about 1), skipped when a
       Cholesky test finds every eigenvalue above the floor (two steps in three here);
    3. the QP in the step (qpOASES), then a line search over ``STEP_LENGTHS`` on the exact
       L1 merit function: the objective with the slacks the least their constraints need at
       the trial headings (the slack part of the problem is separable and linear, so this
       minimises over it exactly).

    Called like the IPOPT problem's ``solve``: one stacked vector ``[x0, p, lam_x0, lam_g0]``
    in, ``[x, f, lam_x, lam_g]`` out, ``stats()`` after.  It stands in for CasADi's
    sqpmethod, which convexifies either by a Gershgorin shift of the whole Hessian
    (``regularize``: steps so short that one iteration a step hardly moves the plan;
    paper-a, H = 5, 20 seeds, MSE at k = 200: 23.5 m^2 against IPOPT's 11.6) or by an
    eigen-decomposition of its own (``eigen-reflect``: right steps, but ~50 ms a step at
    N = 3, H = 10, and a null return status when its iteration cap is hit).
    """

    EIGEN_FLOOR = 1e-6
    STEP_LENGTHS = (1.0, 0.5, 0.25, 0.125)  # tried in this order; if none lowers the merit, no step
    QP_SOLVER, QP_OPTIONS = "qpoases", {"printLevel": "none"}

    def __init__(self, variables, psi, params, objective, g, problem, max_iter: int, jit: dict):
        import casadi as ca

        self.max_iter, self.problem = max_iter, problem
        n_x, n_g, n_psi, n_p = problem.n_x, problem.n_g, psi.shape[0], params.shape[0]
        self.n_x, self.n_g, self.n_psi, self.n_p = n_x, n_g, n_psi, n_p
        # --- derivatives at (x, p, lam_g), stacked: f, grad f, g, jac g (nonzeros), Hessian of L (heading block)
        lam_g = ca.SX.sym("lam_g", n_g)
        jac = ca.jacobian(g, variables)
        hess = ca.hessian(objective + ca.dot(lam_g, g), psi)[0]  # the slacks enter linearly
        self.evaluate = _InPlace(ca.Function("rti_derivatives", [ca.vertcat(variables, params, lam_g)], [ca.vertcat(
            objective, ca.gradient(objective, variables), g, ca.vertcat(*jac.nonzeros()),
            ca.vec(ca.densify(hess)))], jit))
        value = ca.Function("rti_objective", [variables, params], [objective])
        self.n_jac = jac.nnz()
        self.cut = np.cumsum([0, 1, n_x, n_g, self.n_jac])  # f, grad f, g, jac g, Hessian
        self.floor_eye = self.EIGEN_FLOOR * np.eye(n_psi)
        n_slack = n_x - n_psi
        # the line search on the exact L1 merit function: the objective at trial headings with
        # the slacks the least their constraints need there (the slack part of the problem is
        # separable and linear, so this minimises over it exactly); the full step and the warm
        # start are tried inside the QP's call (the full step is taken 98 steps in 100 here)
        constraints = ca.Function("rti_constraints", [variables, params], [g[n_psi:]])
        headings, p_ = ca.MX.sym("headings", n_psi), ca.MX.sym("p", n_p)
        slacks = ca.fmax(0, -constraints(ca.vertcat(headings, ca.MX.zeros(n_slack)), p_))
        self._merit = ca.Function("rti_merit", [headings, p_],
                                  [ca.vertcat(value(ca.vertcat(headings, slacks), p_), slacks)])
        trial = ca.MX.sym("trial", n_psi + n_p)
        self.merit = _InPlace(ca.Function("rti_merit_stacked", [trial], [self._merit(trial[:n_psi], trial[n_psi:])]))
        self._jac_sparsity = jac.sparsity()
        self.qp = self._qp_function()
        self.n_slack = n_slack
        self.slack_curvature = np.full(n_slack, self.EIGEN_FLOOR)
        self._stats, self.solved_once = {}, False

    def _qp_function(self) -> _InPlace:
        """The QP in the step d (qpOASES): min 1/2 d'Hd + grad'd, lbg - g <= J d <= ubg - g,
        lbx - x <= d <= ubx - x, in one call: QP data and (x, p) in; step, multipliers
        and the merit after the full step and at the warm start out."""
        import casadi as ca

        n_x, n_g, n_psi, n_p = self.n_x, self.n_g, self.n_psi, self.n_p
        h_sp = ca.diagcat(ca.Sparsity.dense(n_psi, n_psi), ca.Sparsity.diag(n_x - n_psi))
        with _quiet_stdout():  # qpOASES's banner
            qp = ca.conic("aoa_rti_qp", self.QP_SOLVER, {"h": h_sp, "a": self._jac_sparsity},
                          {**self.QP_OPTIONS, "error_on_fail": False})
            sizes = [h_sp.nnz(), n_x, self.n_jac, n_g, n_g, n_x, n_x, n_x, n_g, n_x, n_p]
            stacked = ca.MX.sym("qp_data", sum(sizes))
            cut = np.cumsum([0, *sizes])
            h, grad, a, lba, uba, lbx, ubx, lam_x0, lam_a0, x, p = (stacked[cut[i]:cut[i + 1]]
                                                                    for i in range(len(sizes)))
            sol = qp(h=ca.MX(h_sp, h), g=grad, a=ca.MX(self._jac_sparsity, a), lba=lba, uba=uba, lbx=lbx,
                     ubx=ubx, x0=ca.MX.zeros(n_x), lam_x0=lam_x0, lam_a0=lam_a0)
            merit = self._merit
            return _InPlace(ca.Function("rti_qp", [stacked], [ca.vertcat(
                sol["x"], sol["lam_x"], sol["lam_a"], merit(x[:n_psi] + sol["x"][:n_psi], p),
                merit(x[:n_psi], p))]))

    def stats(self) -> dict:
        return self._stats

    def fork(self) -> "_RealTimeIteration":
        """A copy for one planner instance: the same derivative functions (stateless),
        a QP solver of its own.  CasADi's qpOASES hot-starts every solve from the last
        QP it solved, so a shared one would make a run depend on the runs solved before
        it (or beside it, in a lockstep batch): ~1e-13 m, but not the same bits."""
        copy = object.__new__(type(self))
        copy.__dict__.update(self.__dict__)
        copy.qp, copy._stats, copy.solved_once = self._qp_function(), {}, False
        return copy

    def __call__(self, stacked: np.ndarray):
        n_x, n_g, n_psi, n_p = self.n_x, self.n_g, self.n_psi, self.n_p
        problem = self.problem
        x, p = stacked[:n_x].copy(), stacked[n_x:n_x + n_p]
        lam_x, lam_g = stacked[n_x + n_p:2 * n_x + n_p], stacked[2 * n_x + n_p:]
        self._stats = {"iter_count": 0, "return_status": "Maximum_Iterations_Exceeded"}
        f = np.nan
        for _ in range(self.max_iter):
            d = self.evaluate(np.concatenate([x, p, lam_g]))
            if not np.all(np.isfinite(d)):
                self._stats["return_status"] = "Invalid_Number_Detected"
                break
            cut = self.cut
            grad, g, jac, hess = d[cut[1]:cut[2]], d[cut[2]:cut[3]], d[cut[3]:cut[4]], d[cut[4]:]
            h = hess.reshape(n_psi, n_psi)
            try:  # every eigenvalue above the floor (about two steps in three): reflecting changes nothing
                np.linalg.cholesky(h - self.floor_eye)
            except np.linalg.LinAlgError:
                # SciPy's LAPACK: NumPy's eigh (OpenBLAS threads) stalled for ~16 ms at the 95th
                # percentile whenever the other core was busy (30 x 30; SciPy's: 0.2 ms)
                w, V = scipy.linalg.eigh(h, driver="evd", check_finite=False)
                w = np.maximum(np.abs(w), self.EIGEN_FLOOR)  # eigen-reflect
                h = (V * w) @ V.T
            qp = self.qp(np.concatenate([h.ravel(order="F"), self.slack_curvature, grad, jac, problem.lbg - g,
                                         problem.ubg - g, problem.lbx - x, problem.ubx - x, lam_x, lam_g, x, p]))
            qp_stats = self.qp.stats()
            if not qp_stats.get("success", False):
                self._stats["return_status"] = f"QP: {qp_stats.get('return_status', 'failed')}"
                break
            step, qp_lam_x, qp_lam_g = qp[:n_psi], qp[n_x:2 * n_x], qp[2 * n_x:2 * n_x + n_g]
            full, start = qp[2 * n_x + n_g:].reshape(2, 1 + self.n_slack)
            # the longest step that lowers the merit function, else the warm start
            alpha, trial = 0.0, start
            for length in self.STEP_LENGTHS:
                candidate = full if length == 1.0 else self.merit(np.concatenate([x[:n_psi] + length * step, p]))
                if candidate[0] < start[0]:
                    alpha, trial = length, candidate
                    break
            x = np.concatenate([x[:n_psi] + alpha * step, trial[1:]])
            lam_x, lam_g = lam_x + alpha * (qp_lam_x - lam_x), lam_g + alpha * (qp_lam_g - lam_g)
            f = trial[0]
            self._stats["iter_count"] += 1
            self._stats["step_length"] = alpha
        return np.concatenate([x, [f], lam_x, lam_g])


class NLPPlanner(Planner):
    """Receding horizon: minimise the predicted covariance rolled over the next H
    steps (the shared cost model in CasADi symbols) over the headings, with
    ``|psi_j - psi_{j-1}| <= phi`` and ``|p_j - F^j x| >= d_min`` (with an L1
    slack) inside the problem, then fly the first heading.

    The problem is built once per (scenario, options) and re-solved each step,
    warm-started from the previous plan and multipliers shifted by one step:
    by IPOPT to convergence (``solver="ipopt"``), or by ``max_iter`` real-time SQP
    iterations (``solver="sqp"``, one by default; its clearance circle sits
    ``RTI_CLEARANCE_MARGIN`` further out, as it meets the constraint to first order
    only).  ``jit=True`` compiles the problem's functions to C first.  When the solver
    fails the planner flies the shifted previous plan, or the greedy heading if
    there is none, and says ``fallback``.  ``horizon=1`` is the exact one-step
    optimum that the greedy step approximates.
    """

    name = "nlp"
    description = "receding-horizon NLP (CasADi; IPOPT or real-time SQP) with turn-rate and clearance constraints"
    Options = NLPOptions
    _local = threading.local()  # a problem evaluates in place, on buffers of its own: one per thread

    def reset(self, scenario, seed: int = 0) -> None:
        from models import CostModel

        key = (_scenario_key(scenario), self.options)
        cache = self._local.__dict__.setdefault("problems", {})
        if key not in cache:
            cache.clear()  # one problem at a time is enough for a sweep
            cache[key] = _Problem(scenario, CostModel(scenario), self.options)
        self._problem = cache[key]
        # the IPOPT solve keeps nothing between calls; a real-time iteration's QP solver does
        solve = self._problem.solve
        self._solve = solve.fork() if isinstance(solve, _RealTimeIteration) else solve
        self._previous = None  # (psi (H, N), lam_x, lam_g) of the last successful solve
        self._greedy = GreedyPlanner()
        self._greedy.reset(scenario, seed)

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        problem = self._problem
        params = self._parameters(request)
        x0, lam_x, lam_g = self._initial_guess(request)
        solve = self._solve
        quiet = _quiet_stdout() if not solve.solved_once else contextlib.nullcontext()  # qpOASES's banner
        try:
            with quiet:
                out = solve(np.concatenate([x0, params, lam_x, lam_g]))
            solve.solved_once = True
            stats = solve.stats()
            x, f = out[:problem.n_x], out[problem.n_x]
            status = self._status(stats, x)
        except RuntimeError as exc:  # CasADi raises on NaN/Inf in evaluation
            stats, x, status = {"return_status": f"error: {exc}"}, None, FALLBACK
        iterations = int(stats.get("iter_count", 0))
        if status == FALLBACK:
            return self._fallback(request, start, stats, iterations)
        H, N = problem.H, problem.N
        psi = x[:H * N].reshape(H, N)
        self._previous = (psi, out[problem.n_x + 1:2 * problem.n_x + 1], out[2 * problem.n_x + 1:])
        slack = x[H * N:]
        s = request.scenario  # p_{k+1..k+H} (H, N, 2): the dynamics of the problem, eq. 13
        positions = rollout_positions(request.positions_m, psi, s.speed_mps, s.dt_s)
        return Plan(wrap_angle(psi[0]), status, float(f), positions, iterations, time.perf_counter() - start,
                    {"slack_used": bool(slack.size and slack.max() > problem.slack_used),
                     "solver_status": stats.get("return_status", "")})

    # ------------------------------------------------------------ pieces

    def _parameters(self, request: PlanRequest) -> np.ndarray:
        """Parameters of the NLP; the scales make the objective about 1 whatever the MSE."""
        mse_scale = request.cost.predicted_mse(request.posterior)
        stages = self.options.horizon if self.options.stage == "sum" else 1
        scale = stages * (mse_scale if self.options.objective == "mse" else 1.0)
        return np.concatenate([request.positions_m.ravel(), request.headings_rad, request.posterior.x,
                               request.posterior.P.ravel(order="F"), [scale, mse_scale]])

    def _initial_guess(self, request: PlanRequest):
        problem = self._problem
        H, N = problem.H, problem.N
        lam_x = np.zeros(problem.n_x)
        lam_g = np.zeros(problem.n_g)
        if self._previous is not None:
            psi, prev_lam_x, prev_lam_g = self._previous
            psi = np.vstack([psi[1:], psi[-1:]])  # shift by one step
            lam_x[:] = _shift_blocks(prev_lam_x, H, N)  # headings, then each block of slacks
            lam_g[:] = _shift_blocks(prev_lam_g, H, N)
        else:
            heading = self._greedy.plan(request).headings_rad
            change = np.clip(wrap_angle(heading - request.headings_rad), -request.scenario.max_turn_rad,
                             request.scenario.max_turn_rad)
            psi = np.tile(request.headings_rad + change, (H, 1))
        psi = _anchor(psi, request.headings_rad)
        x0 = np.concatenate([psi.ravel(), np.zeros(problem.n_x - H * N)])
        return x0, lam_x, lam_g

    def _status(self, stats: dict, x: np.ndarray) -> str:
        if not np.all(np.isfinite(x)):
            return FALLBACK
        table = {**SOLVER_STATUS, **(RTI_STATUS if self.options.solver == "sqp" else {})}
        return table.get(stats.get("return_status", ""), FALLBACK)

    def _fallback(self, request: PlanRequest, start: float, stats: dict, iterations: int) -> Plan:
        if self._previous is not None:
            psi = self._previous[0]
            heading = wrap_angle(psi[1] if len(psi) > 1 else psi[0])
            self._previous = (np.vstack([psi[1:], psi[-1:]]), *self._previous[1:])
            source = "shifted previous plan"
        else:
            heading = self._greedy.plan(request).headings_rad
            source = "greedy heading"
        return Plan(heading, FALLBACK, float("nan"), None, iterations, time.perf_counter() - start,
                    {"fallback": source, "solver_status": stats.get("return_status", "")})


def _anchor(psi: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Unwrap a heading plan (H, N) so it starts within pi of ``last`` and moves
    by wrapped increments (the turn bounds are linear in these values)."""
    steps = wrap_angle(np.diff(np.vstack([last, psi]), axis=0))
    return last + np.cumsum(steps, axis=0)


def _shift(values: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([values[n:], values[-n:]])


def _shift_blocks(lam_g: np.ndarray, H: int, N: int) -> np.ndarray:
    """Shift each (H x N)-block of constraint multipliers by one step."""
    blocks = lam_g.reshape(-1, H * N)
    return np.concatenate([_shift(b, N) for b in blocks])


def _scenario_key(scenario) -> tuple:
    """What the problem depends on, as a hashable value."""
    arrays = (scenario.ekf_accel_var, *(t.center_m for t in scenario.threats))
    numbers = (scenario.n_platforms, scenario.dt_s, scenario.speed_mps, scenario.max_turn_rad, scenario.d_min_m,
               scenario.bearing_sigma_rad, scenario.noise_exponent, scenario.threat_weight_m2,
               *(t.kappa_m2 for t in scenario.threats))
    return numbers + tuple(a.tobytes() for a in arrays)
