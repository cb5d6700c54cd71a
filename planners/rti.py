"""The NLP planner's real-time iteration: SQP steps with the exact Hessian, convexified
block by block, one QP each (qpOASES, HPIPM, OSQP, ...), and a line search on the exact
L1 merit function."""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .casadi_util import InPlace, quiet_stdout
from .rti_hpipm import HpipmQPs
from .rti_stages import EIGEN_FLOOR, StageRiccati, block_sparsity


class RealTimeIteration:
    """``max_iter`` SQP steps from the warm start (one: a real-time iteration).  Each step:

    1. the objective, its gradient, the constraints, their Jacobian and the exact Hessian of
       the Lagrangian at the warm start (its diagonal blocks ``blocks``, index sets of the
       variables: the heading block in single shooting, one block a stage in multiple
       shooting; the slacks enter linearly);
    2. in single shooting, each block made positive definite by reflecting its eigenvalues
       (``|lambda|``, floored at ``EIGEN_FLOOR``; the objective is scaled to about 1),
       skipped when a Cholesky test finds every eigenvalue above the floor; in multiple
       shooting, the stage-structured convexification of the reduced Hessian
       (``StageRiccati``);
    3. the QP in the step (``qp_solver``: qpOASES by default, through CasADi's conic
       interface; HPIPM on the stages of a multiple-shooting problem, called directly or
       through CasADi (``hpipm_interface``, ``planners.rti_hpipm.HpipmQPs``), first
       without the clearance and keep-out rows and their slacks where that step meets
       them: ``ScreenedQP``), then a line search over
       ``STEP_LENGTHS`` on the exact L1 merit function of the headings: the objective at
       ``nlp.complete(headings)``, the variables that follow the trial headings (the
       states rolled out, the least slacks their constraints need: the slack part of the
       problem is separable and linear, so this minimises over it exactly).  The accepted
       iterate is that completion, so the dynamics of a lifted problem hold exactly.

    Built on a ``HorizonNLP`` ``nlp`` and called like the IPOPT problem's ``solve``: its
    stacked input (``nlp.input_vector``) in, its stacked output (``nlp.output_vector``)
    out, ``stats()`` after.  It stands in for CasADi's
    sqpmethod, which convexifies either by a Gershgorin shift of the whole Hessian
    (``regularize``: steps so short that one iteration a step hardly moves the plan, and
    the closed loop's MSE is about twice IPOPT's; docs/deviations.md, item 13) or by an
    eigen-decomposition of its own (``eigen-reflect``: right steps, but many times the
    cost of this one a step, and a null return status when its iteration cap is hit).
    """

    EIGEN_FLOOR = EIGEN_FLOOR
    STEP_LENGTHS = (1.0, 0.5, 0.25, 0.125)  # tried in this order; if none lowers the merit, no step
    QP_OPTIONS = {"qpoases": {"printLevel": "none"}, "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-9,
                                                                        "eps_rel": 1e-9, "max_iter": 20000}},
                  # HPIPM, called directly (planners.rti_hpipm): a one-sided row's or bound's open
                  # side at +-1e4 (1e8 stalls its interior point at the iteration cap), far
                  # beyond any step of a plan.  Its "speed_abs" mode with tolerances of 1e-6 takes
                  # about half the iterations of "speed" to 1e-8; it stops short of the QP's
                  # optimum in the flat directions of the headings (the objective 5e-4 above
                  # it), and the closed loop is no worse for it (docs/performance.md); where it
                  # fails (some of the Riccati-convexified QPs of ``StageRiccati`` in closed
                  # loop), the same QP again in ``QP_RETRY``'s "balance" mode; each iteration is
                  # one Riccati pass over the stages
                  "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
                  "hpipm": {"mode": "speed_abs", "inf": 1e4, "iter_max": 100, "tol_stat": 1e-6, "tol_eq": 1e-6,
                            "tol_ineq": 1e-6, "tol_comp": 1e-6},
                  "proxqp": {"proxqp": {"eps_abs": 1e-9}}}
    QP_RETRY = {"hpipm": {"mode": "balance"}}  # options changed for a second try of a failed QP

    def __init__(self, nlp, max_iter: int, jit: dict, qp_solver: str = "qpoases", hpipm_interface: str = "direct"):
        import casadi as ca

        self.max_iter, self.nlp = max_iter, nlp
        self.qp_solver = qp_solver
        variables, params, objective, g, blocks = nlp.x, nlp.p, nlp.f, nlp.g, nlp.curvature_blocks()
        n_x, n_g, n_p = nlp.n_x, nlp.n_g, nlp.n_p
        heading_index = nlp.heading_index
        n_psi = heading_index.size
        self.n_x, self.n_g, self.n_psi, self.n_p = n_x, n_g, n_psi, n_p
        self.heading_index = heading_index
        # --- the Hessian's sparsity: its dense diagonal blocks, and a diagonal for the rest
        h_sp, dense, flat = block_sparsity(n_x, blocks)
        # the blocks' nonzero numbers, grouped by size: each group tested in one batched call
        by_size = {}
        for b in blocks:
            by_size.setdefault(len(b), []).append(dense[np.ix_(b, b)])
        self.blocks = [np.stack(group) for group in by_size.values()]
        self.flat_nz = dense[flat, flat]
        self.h_sp = h_sp
        jac = ca.jacobian(g, variables)
        # --- derivatives at (x, p, lam_g), stacked: f, grad f, g, jac g (nonzeros), Hessian of L (nonzeros)
        lam_g = ca.SX.sym("lam_g", n_g)
        exact_hess = ca.hessian(objective + ca.dot(lam_g, g), variables)[0]
        hess = ca.project(exact_hess, h_sp)
        self.stages = (StageRiccati(nlp, h_sp, jac.sparsity(), self.flat_nz, exact_hess.sparsity())
                       if nlp.layout is not None else None)  # multiple shooting's convexification
        self.evaluate = InPlace(ca.Function("rti_derivatives", [ca.vertcat(variables, params, lam_g)], [ca.vertcat(
            objective, ca.gradient(objective, variables), g, ca.vertcat(*jac.nonzeros()),
            ca.vertcat(*hess.nonzeros()))], jit))
        self.n_jac = jac.nnz()
        self.cut = np.cumsum([0, 1, n_x, n_g, self.n_jac])  # f, grad f, g, jac g, Hessian
        # the line search on the exact L1 merit function of the headings (see the class's
        # docstring); the full step and the warm start are tried inside the QP's call
        value = ca.Function("rti_objective", [variables, params], [objective])
        complete = nlp.complete_function
        headings, p_ = ca.MX.sym("headings", n_psi), ca.MX.sym("p", n_p)
        x_trial = complete(headings, p_)
        self._merit = ca.Function("rti_merit", [headings, p_], [ca.vertcat(value(x_trial, p_), x_trial)])
        trial = ca.MX.sym("trial", n_psi + n_p)
        self.merit = InPlace(ca.Function("rti_merit_stacked", [trial], [self._merit(trial[:n_psi], trial[n_psi:])]))
        self.jac_sp = jac.sparsity()
        # HPIPM on the lifted problem (``hpipm_interface``); any other QP solver through CasADi
        self.hpipm = (HpipmQPs(nlp, h_sp, self.jac_sp, flat, self.QP_OPTIONS["hpipm"], self.QP_RETRY["hpipm"],
                               hpipm_interface) if qp_solver == "hpipm" and nlp.layout is not None else None)
        self.qp = self.qp_function() if self.hpipm is None else None
        self.qp_retry = self.qp_function(retry=True) if qp_solver in self.QP_RETRY and self.hpipm is None else None
        self._stats, self.solved_once = {}, False

    def qp_function(self, retry: bool = False) -> InPlace:
        """The QP in the step d through CasADi's conic interface: min 1/2 d'Hd + grad'd,
        lbg - g <= J d <= ubg - g, lbx - x <= d <= ubx - x, in one call: QP data and (x, p)
        in; step, multipliers and the merit after the full step and at the warm start out."""
        import casadi as ca

        n_x, n_g, n_p = self.n_x, self.n_g, self.n_p
        h_sp, jac_sp, in_step = self.h_sp, self.jac_sp, self.heading_index
        n_q, n_a = n_x, n_g  # the QP's variables and rows
        options = {**self.QP_OPTIONS.get(self.qp_solver, {}), "error_on_fail": False}
        if retry:
            inner = self.qp_solver
            options[inner] = {**options.get(inner, {}), **self.QP_RETRY[inner]}
        with quiet_stdout():  # qpOASES's banner
            qp = ca.conic("aoa_rti_qp", self.qp_solver, {"h": h_sp, "a": jac_sp}, options)
            sizes = [h_sp.nnz(), n_q, jac_sp.nnz(), n_a, n_a, n_q, n_q, n_q, n_a, n_x, n_p]
            stacked = ca.MX.sym("qp_data", sum(sizes))
            cut = np.cumsum([0, *sizes])
            h, grad, a, lba, uba, lbx, ubx, lam_x0, lam_a0, x, p = (stacked[cut[i]:cut[i + 1]]
                                                                    for i in range(len(sizes)))
            sol = qp(h=ca.MX(h_sp, h), g=grad, a=ca.MX(jac_sp, a), lba=lba, uba=uba, lbx=lbx,
                     ubx=ubx, x0=ca.MX.zeros(n_q), lam_x0=lam_x0, lam_a0=lam_a0)
            headings = x[self.heading_index.tolist()]
            step = sol["x"][in_step.tolist()]
            merit = self._merit
            return InPlace(ca.Function("rti_qp", [stacked], [ca.vertcat(
                sol["x"], sol["lam_x"], sol["lam_a"], merit(headings + step, p), merit(headings, p))]))

    def stats(self) -> dict:
        return self._stats

    def fork(self) -> "RealTimeIteration":
        """A copy for one planner instance: the same derivative functions (stateless),
        a QP solver of its own.  CasADi's qpOASES hot-starts every solve from the last
        QP it solved, so a shared one would make a run depend on the runs solved before
        it (or beside it, in a lockstep batch): ~1e-13 m, but not the same bits."""
        copy = object.__new__(type(self))
        copy.__dict__.update(self.__dict__)
        copy._stats, copy.solved_once = {}, False
        copy.qp = self.qp_function() if self.qp is not None else None
        copy.qp_retry = self.qp_function(retry=True) if self.qp_retry is not None else None
        copy.hpipm = self.hpipm.fork() if self.hpipm is not None else None
        return copy

    def _solve_qp(self, h, grad, jac, g, x, lam_x, lam_g, p) -> tuple:
        """``(qp, success)``: the QP's step, multipliers and the merits after the full step
        and at the warm start, stacked as ``qp_function``'s output; HPIPM's directly
        (``self.hpipm``), the merits evaluated here.  Counts screened and retried QPs."""
        problem = self.nlp
        lba, uba, lbx, ubx = problem.lbg - g, problem.ubg - g, problem.lbx - x, problem.ubx - x
        if self.hpipm is None:
            data = np.concatenate([h, grad, jac, lba, uba, lbx, ubx, lam_x, lam_g, x, p])
            qp = self.qp(data)
            success = self.qp.stats().get("success", False)
            if not success and self.qp_retry is not None:
                qp, self._stats["qp_retries"] = self.qp_retry(data), self._stats.get("qp_retries", 0) + 1
                success = self.qp_retry.stats().get("success", False)
            self._qp_status = (self.qp_retry if self.qp_retry is not None and not success else self.qp).stats()
            return qp, success
        out = self.hpipm.solve(h, grad, jac, lba, uba, lbx, ubx)
        stats = self._qp_status = self.hpipm.stats()
        for key, counted in (("qp_screened", stats["screened"]), ("qp_retries", stats["retried"]),
                             ("t_wall_solver", stats["t_wall_solver"]), ("qp_iterations", stats.get("iter_count", 0))):
            self._stats[key] = self._stats.get(key, 0) + counted
        if out is None:
            return None, False
        step, qp_lam_x, qp_lam_g = out
        headings = x[self.heading_index]
        merits = [self.merit(np.concatenate([headings + length * step[self.heading_index], p])) for length in (1, 0)]
        return np.concatenate([step, qp_lam_x, qp_lam_g, *merits]), True

    def _convexified(self, nz: np.ndarray) -> np.ndarray:
        """The Hessian's nonzeros with each diagonal block's eigenvalues reflected and
        floored (``|lambda|``, at least ``EIGEN_FLOOR``), the rest floored.  A block whose
        eigenvalues are all above the floor is unchanged by this (up to rounding), so one
        Cholesky test of all the blocks skips the eigen-decompositions when it passes."""
        out = nz.copy()
        for where in self.blocks:
            h = nz[where]  # (blocks, n, n)
            try:  # every eigenvalue above the floor: reflecting changes nothing
                np.linalg.cholesky(h - self.EIGEN_FLOOR * np.eye(h.shape[-1]))
                continue
            except np.linalg.LinAlgError:
                pass
            # LAPACK's dsyevd through SciPy, a block at a time: NumPy's eigh (batched or not) runs
            # on OpenBLAS threads, which stall whenever the other cores are busy (0.8 s for ten
            # 50 x 50 blocks); the raw routine skips scipy.linalg.eigh's checks and dispatch
            pairs = [scipy.linalg.lapack.dsyevd(block, compute_v=1) for block in h]
            if any(pair[2] != 0 for pair in pairs):
                raise np.linalg.LinAlgError("dsyevd did not converge")
            w, V = np.stack([pair[0] for pair in pairs]), np.stack([pair[1] for pair in pairs])
            w = np.maximum(np.abs(w), self.EIGEN_FLOOR)  # eigen-reflect
            out[where] = (V * w[:, None, :]) @ np.swapaxes(V, -1, -2)
        out[self.flat_nz] = np.maximum(out[self.flat_nz], self.EIGEN_FLOOR)  # the slacks: the floor
        return out

    def __call__(self, stacked: np.ndarray):
        n_x, n_g = self.n_x, self.n_g
        problem, hi = self.nlp, self.heading_index
        x, p, lam_x, lam_g = problem.split_input(stacked)
        x = x.copy()
        # wall time in CasADi's derivative evaluations, the convexification and the QP (its
        # data handed over, solved, the merits at its step), for the benchmarks
        self._stats = {"iter_count": 0, "return_status": "Maximum_Iterations_Exceeded", "t_wall_casadi": 0.0,
                       "t_wall_convexify": 0.0, "t_wall_qp": 0.0}
        f = np.nan
        for _ in range(self.max_iter):
            tic = time.perf_counter()
            d = self.evaluate(np.concatenate([x, p, lam_g]))
            self._stats["t_wall_casadi"] += time.perf_counter() - tic
            if not np.all(np.isfinite(d)):
                self._stats["return_status"] = "Invalid_Number_Detected"
                break
            cut = self.cut
            grad, g, jac, hess = d[cut[1]:cut[2]], d[cut[2]:cut[3]], d[cut[3]:cut[4]], d[cut[4]:]
            tic = time.perf_counter()
            try:
                h = self._convexified(hess) if self.stages is None else self.stages.convexified(hess, jac)
            except np.linalg.LinAlgError:  # an eigen-decomposition that did not converge: a failed step
                self._stats["return_status"] = "Convexification_Failed"
                break
            self._stats["t_wall_convexify"] += time.perf_counter() - tic
            tic = time.perf_counter()
            qp, success = self._solve_qp(h, grad, jac, g, x, lam_x, lam_g, p)
            self._stats["t_wall_qp"] += time.perf_counter() - tic
            if not success:
                self._stats["return_status"] = f"QP: {self._qp_status.get('return_status', 'failed')}"
                break
            step, qp_lam_x, qp_lam_g = qp[:n_x][hi], qp[n_x:2 * n_x], qp[2 * n_x:2 * n_x + n_g]
            full, start = qp[2 * n_x + n_g:].reshape(2, 1 + n_x)
            # the longest step that lowers the merit function, else the warm start
            headings = x[hi]
            alpha, trial = 0.0, start
            for length in self.STEP_LENGTHS:
                candidate = full if length == 1.0 else self.merit(np.concatenate([headings + length * step, p]))
                if candidate[0] < start[0]:
                    alpha, trial = length, candidate
                    break
            x = trial[1:].copy()
            lam_x, lam_g = lam_x + alpha * (qp_lam_x - lam_x), lam_g + alpha * (qp_lam_g - lam_g)
            f = trial[0]
            self._stats["iter_count"] += 1
            self._stats["step_length"] = alpha
        return problem.output_vector(x, f, lam_x, lam_g)
