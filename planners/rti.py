"""The NLP planner's real-time iteration: SQP steps with the exact Hessian, convexified
block by block, one QP each (qpOASES, HPIPM, OSQP, ...), and a line search on the exact
L1 merit function."""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .casadi_util import InPlace, quiet_stdout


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
       (``_StageRiccati``);
    3. the QP in the step (``qp_solver``: qpOASES by default; HPIPM on the stages of a
       multiple-shooting problem, given their ``structure``, first without the clearance
       and keep-out rows and their slacks where that step meets them: ``_ScreenedQP``),
       then a line search over
       ``STEP_LENGTHS`` on the exact L1 merit function of the headings: the objective at
       ``problem.complete(headings)``, the variables that follow the trial headings (the
       states rolled out, the least slacks their constraints need: the slack part of the
       problem is separable and linear, so this minimises over it exactly).  The accepted
       iterate is that completion, so the dynamics of a lifted problem hold exactly.

    Called like the IPOPT problem's ``solve``: one stacked vector ``[x0, p, lam_x0, lam_g0]``
    in, ``[x, f, lam_x, lam_g]`` out, ``stats()`` after.  It stands in for CasADi's
    sqpmethod, which convexifies either by a Gershgorin shift of the whole Hessian
    (``regularize``: steps so short that one iteration a step hardly moves the plan, and
    the closed loop's MSE is about twice IPOPT's; docs/deviations.md, item 13) or by an
    eigen-decomposition of its own (``eigen-reflect``: right steps, but many times the
    cost of this one a step, and a null return status when its iteration cap is hit).
    """

    EIGEN_FLOOR = 1e-6
    STEP_LENGTHS = (1.0, 0.5, 0.25, 0.125)  # tried in this order; if none lowers the merit, no step
    QP_OPTIONS = {"qpoases": {"printLevel": "none"}, "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-9,
                                                                        "eps_rel": 1e-9, "max_iter": 20000}},
                  # HPIPM boxes every variable: an unbounded step's box at +-1e4 (its default 1e8 stalls
                  # its interior point at the iteration cap), far beyond any step of a plan.  Its
                  # "speed_abs" mode with residuals of 1e-6 takes about half the iterations of
                  # "robust" (to 1e-8); where it fails (some of the Riccati-convexified QPs of
                  # ``_StageRiccati`` in closed loop), the same QP again in ``QP_RETRY``'s
                  # "balance" mode (docs/performance.md); each iteration is one Riccati pass
                  # over the stages
                  "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
                  "hpipm": {"inf": 1e4, "hpipm": {"mode": "speed_abs", "iter_max": 100, "res_g_max": 1e-6,
                                                  "res_b_max": 1e-6, "res_d_max": 1e-6, "res_m_max": 1e-6}},
                  "proxqp": {"proxqp": {"eps_abs": 1e-9}}}
    QP_RETRY = {"hpipm": {"mode": "balance"}}  # options changed for a second try of a failed QP

    def __init__(self, variables, params, objective, g, problem, max_iter: int, jit: dict, blocks: list,
                 qp_solver: str = "qpoases", structure: dict | None = None):
        import casadi as ca

        self.max_iter, self.problem = max_iter, problem
        self.qp_solver, self.structure = qp_solver, dict(structure or {})
        n_x, n_g, n_p = problem.n_x, problem.n_g, params.shape[0]
        heading_index = problem.heading_index
        n_psi = heading_index.size
        self.n_x, self.n_g, self.n_psi, self.n_p = n_x, n_g, n_psi, n_p
        self.heading_index = heading_index
        # --- the Hessian's sparsity: its dense diagonal blocks, and a diagonal for the rest
        curved = np.zeros(n_x, dtype=bool)
        rows, cols = [], []
        for block in blocks:
            curved[block] = True
            r, c = np.meshgrid(block, block, indexing="ij")
            rows.append(r.ravel()), cols.append(c.ravel())
        flat = np.flatnonzero(~curved)
        rows.append(flat), cols.append(flat)
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        h_sp = ca.Sparsity.triplet(n_x, n_x, rows.tolist(), cols.tolist())
        where = ca.DM(h_sp, np.arange(h_sp.nnz(), dtype=float))  # nonzero number of each entry
        dense = np.array(ca.densify(where))
        # the blocks' nonzero numbers, grouped by size: each group tested in one batched call
        by_size = {}
        for b in blocks:
            by_size.setdefault(len(b), []).append(dense[np.ix_(b, b)].astype(int))
        self.blocks = [np.stack(group) for group in by_size.values()]
        self.flat_nz = dense[flat, flat].astype(int)
        self.h_sp = h_sp
        jac = ca.jacobian(g, variables)
        # --- derivatives at (x, p, lam_g), stacked: f, grad f, g, jac g (nonzeros), Hessian of L (nonzeros)
        lam_g = ca.SX.sym("lam_g", n_g)
        exact_hess = ca.hessian(objective + ca.dot(lam_g, g), variables)[0]
        hess = ca.project(exact_hess, h_sp)
        self.stages = (_StageRiccati(problem.stage, h_sp, jac.sparsity(), self.flat_nz, exact_hess.sparsity())
                       if problem.stage is not None else None)  # multiple shooting's convexification
        self.evaluate = InPlace(ca.Function("rti_derivatives", [ca.vertcat(variables, params, lam_g)], [ca.vertcat(
            objective, ca.gradient(objective, variables), g, ca.vertcat(*jac.nonzeros()),
            ca.vertcat(*hess.nonzeros()))], jit))
        self.n_jac = jac.nnz()
        self.cut = np.cumsum([0, 1, n_x, n_g, self.n_jac])  # f, grad f, g, jac g, Hessian
        # the line search on the exact L1 merit function of the headings (see the class's
        # docstring); the full step and the warm start are tried inside the QP's call
        value = ca.Function("rti_objective", [variables, params], [objective])
        complete = problem.complete_function()
        headings, p_ = ca.MX.sym("headings", n_psi), ca.MX.sym("p", n_p)
        x_trial = complete(headings, p_)
        self._merit = ca.Function("rti_merit", [headings, p_], [ca.vertcat(value(x_trial, p_), x_trial)])
        trial = ca.MX.sym("trial", n_psi + n_p)
        self.merit = InPlace(ca.Function("rti_merit_stacked", [trial], [self._merit(trial[:n_psi], trial[n_psi:])]))
        self._jac_sparsity = jac.sparsity()
        self.qp = self._qp_function()
        self.qp_retry = self._qp_function(retry=True) if qp_solver in self.QP_RETRY else None
        # HPIPM on the lifted problem: first the QP without the clearance and keep-out rows
        self.screen = (_ScreenedQP(problem, h_sp, self._jac_sparsity, flat)
                       if qp_solver == "hpipm" and problem.stage is not None else None)
        self.qp_screened = self._qp_function(screen=self.screen) if self.screen is not None else None
        self._stats, self.solved_once = {}, False

    def _qp_function(self, retry: bool = False, screen: "_ScreenedQP | None" = None) -> InPlace:
        """The QP in the step d: min 1/2 d'Hd + grad'd, lbg - g <= J d <= ubg - g,
        lbx - x <= d <= ubx - x, in one call: QP data and (x, p) in; step, multipliers
        and the merit after the full step and at the warm start out.  With ``screen``,
        its QP without the dropped rows and variables (the data and the step theirs)."""
        import casadi as ca

        n_x, n_g, n_p = self.n_x, self.n_g, self.n_p
        h_sp, jac_sp, structure, in_step = self.h_sp, self._jac_sparsity, self.structure, self.heading_index
        n_q, n_a = n_x, n_g  # the QP's variables and rows
        if screen is not None:
            h_sp, jac_sp, structure, in_step = screen.h_sp, screen.jac_sp, screen.structure, screen.heading_index
            n_q, n_a = screen.keep.size, screen.rows.size
        options = {**self.QP_OPTIONS.get(self.qp_solver, {}), "error_on_fail": False}
        if retry:
            inner = self.qp_solver
            options[inner] = {**options.get(inner, {}), **self.QP_RETRY[inner]}
        if self.qp_solver == "hpipm":
            options.update(structure)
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
        copy.qp, copy._stats, copy.solved_once = self._qp_function(), {}, False
        copy.qp_retry = self._qp_function(retry=True) if self.qp_retry is not None else None
        copy.qp_screened = self._qp_function(screen=self.screen) if self.screen is not None else None
        return copy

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
        n_x, n_g, n_p = self.n_x, self.n_g, self.n_p
        problem, hi = self.problem, self.heading_index
        x, p = stacked[:n_x].copy(), stacked[n_x:n_x + n_p]
        lam_x, lam_g = stacked[n_x + n_p:2 * n_x + n_p], stacked[2 * n_x + n_p:]
        # wall time in CasADi's derivative evaluations and in the QP, for the benchmarks
        self._stats = {"iter_count": 0, "return_status": "Maximum_Iterations_Exceeded", "t_wall_casadi": 0.0,
                       "t_wall_qp": 0.0}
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
            try:
                h = self._convexified(hess) if self.stages is None else self.stages.convexified(hess, jac)
            except np.linalg.LinAlgError:  # an eigen-decomposition that did not converge: a failed step
                self._stats["return_status"] = "Convexification_Failed"
                break
            tic = time.perf_counter()
            data = np.concatenate([h, grad, jac, problem.lbg - g, problem.ubg - g, problem.lbx - x,
                                   problem.ubx - x, lam_x, lam_g, x, p])
            qp = self.screen.solve(self.qp_screened, data, h, grad, jac) if self.screen is not None else None
            if qp is not None:
                qp_stats = {"success": True}
                self._stats["qp_screened"] = self._stats.get("qp_screened", 0) + 1
            else:
                qp, qp_stats = self.qp(data), self.qp.stats()
            if not qp_stats.get("success", False) and self.qp_retry is not None:
                qp, qp_stats = self.qp_retry(data), self.qp_retry.stats()
                self._stats["qp_retries"] = self._stats.get("qp_retries", 0) + 1
            self._stats["t_wall_qp"] += time.perf_counter() - tic
            if not qp_stats.get("success", False):
                self._stats["return_status"] = f"QP: {qp_stats.get('return_status', 'failed')}"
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
        return np.concatenate([x, [f], lam_x, lam_g])


class _ScreenedQP:
    """The multiple-shooting QP without its clearance and keep-out rows and their slacks
    (HPIPM's stages then have nu = N instead of N (2 + K) controls, and its Riccati passes
    cost about a third less).  Where the reduced step meets the dropped rows with every
    slack at its bound (zero), it is the full QP's solution: dropping rows can only lower
    the optimum, and the slacks, in no other row and curved only on the diagonal with a
    positive cost, are then best at their bound.  Otherwise the full QP is solved."""

    def __init__(self, problem, h_sp, jac_sp, flat: np.ndarray):
        import casadi as ca

        stage, layout = problem.stage, problem.stage.layout
        n_x, n_g = h_sp.size1(), jac_sp.size1()
        slack = np.sort(problem.slack_index)
        assert np.isin(slack, flat).all()  # the slacks: curved on the diagonal only
        keep = np.setdiff1d(np.arange(n_x), slack)
        dropped = np.sort(np.concatenate([stage.rows["clearance"], stage.rows["keep_out"]]))
        rows = np.setdiff1d(np.arange(n_g), dropped)
        numbered = lambda sp: ca.DM(sp, np.arange(sp.nnz(), dtype=float))  # noqa: E731
        h_sub, jac_sub = numbered(h_sp)[keep.tolist(), keep.tolist()], numbered(jac_sp)[rows.tolist(), keep.tolist()]
        self.h_sp, self.jac_sp = h_sub.sparsity(), jac_sub.sparsity()
        self.h_nz = np.array(h_sub.nonzeros(), dtype=int)  # the full QP's nonzeros the reduced one takes
        self.jac_nz = np.array(jac_sub.nonzeros(), dtype=int)
        r, c = (np.array(v) for v in jac_sp.get_triplet())  # in nonzero order
        in_dropped = np.isin(r, dropped)
        assert not np.isin(c[~in_dropped], slack).any()  # the slacks enter their own rows only
        self.dropped_row, self.dropped_col = np.searchsorted(dropped, r[in_dropped]), c[in_dropped]
        self.dropped_nz = np.flatnonzero(in_dropped)
        diagonal = _nonzero_map(h_sp)[slack, slack]
        assert np.all(diagonal >= 0)
        self.slack_diagonal = diagonal
        N, H = layout.n_platforms, layout.horizon
        per_stage = N * (1 + layout.n_threat_slacks)  # the clearance and keep-out rows of a stage
        self.structure = {"N": H, "nx": layout.stage_sizes()[0], "nu": [N] * H + [0],
                          "ng": [n - per_stage for n in stage.ng[:H]] + [0]}
        self.heading_index = np.searchsorted(keep, problem.heading_index)
        self.keep, self.rows, self.dropped, self.slack, self.n_x, self.n_g = keep, rows, dropped, slack, n_x, n_g

    def solve(self, qp, data: np.ndarray, h: np.ndarray, grad: np.ndarray, jac: np.ndarray) -> np.ndarray | None:
        """The full QP's output (step, multipliers, merits) from the reduced QP ``qp`` on
        the full QP's ``data``, or None where it fails or its step breaks a dropped row."""
        n_x, n_g, keep, rows = self.n_x, self.n_g, self.keep, self.rows
        cut = np.cumsum([0, h.size, n_x, jac.size, n_g, n_g, n_x, n_x, n_x, n_g])
        lba, lbx, ubx = data[cut[3]:cut[4]], data[cut[5]:cut[6]], data[cut[6]:cut[7]]
        lam_x0, lam_a0 = data[cut[7]:cut[8]], data[cut[8]:cut[9]]
        reduced = np.concatenate([h[self.h_nz], grad[keep], jac[self.jac_nz], lba[rows], data[cut[4]:cut[5]][rows],
                                  lbx[keep], ubx[keep], lam_x0[keep], lam_a0[rows], data[cut[9]:]])
        out = qp(reduced)
        if not qp.stats().get("success", False):
            return None
        n_q, n_a = keep.size, rows.size
        step = np.empty(n_x)
        step[keep], step[self.slack] = out[:n_q], lbx[self.slack]  # every slack to zero
        reach = np.bincount(self.dropped_row, jac[self.dropped_nz] * step[self.dropped_col],
                            minlength=self.dropped.size)
        if np.any(reach < lba[self.dropped]):
            return None
        lam_x, lam_a = np.zeros(n_x), np.zeros(n_g)
        lam_x[keep], lam_a[rows] = out[n_q:2 * n_q], out[2 * n_q:2 * n_q + n_a]
        # the slacks' bound multipliers from stationarity (the dropped rows' are zero)
        lam_x[self.slack] = -(grad[self.slack] + h[self.slack_diagonal] * step[self.slack])
        return np.concatenate([step, lam_x, lam_a, out[2 * n_q + n_a:]])


def _nonzero_map(sparsity) -> np.ndarray:
    """The dense matrix of a CasADi sparsity's nonzero numbers, -1 at its structural zeros."""
    import casadi as ca

    where = ca.DM(sparsity, np.arange(1, sparsity.nnz() + 1, dtype=float))
    return np.array(ca.densify(where)).astype(int) - 1


def _symmetric_part(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def _reflected(m: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M', V, w)``: the symmetric ``m`` with its eigenvalues reflected and floored
    (``|lambda|``, at least ``floor``; those above it unchanged) by LAPACK's dsyevd, and its
    eigenvectors and new eigenvalues (``M' = V diag(w) V'``)."""
    w, V, info = scipy.linalg.lapack.dsyevd(m, compute_v=1)
    if info != 0:
        raise np.linalg.LinAlgError("dsyevd did not converge")
    w = np.maximum(np.abs(w), floor)
    return (V * w) @ V.T, V, w


class _StageRiccati:
    """The convexification of a multiple-shooting Lagrangian's Hessian W that keeps its
    stage structure and convexifies the reduced Hessian ``Z' W Z`` (the Hessian in the
    headings, the states following them through the linearised gaps), leaving it unchanged
    where the backward recursion below meets nothing indefinite.

    The Riccati recursion of dynamic programming on the linearised gaps
    ``ds_{j+1} = A_j ds_j + B_j du_j`` (u_j the headings; the slacks enter neither the gaps
    nor the curvature): ``P_H = Q_H`` and, for j = H-1 .. 0, ``Rb = R_j + B'PB``,
    ``Sb = S_j + B'PA``, ``Qb = Q_j + A'PA``; ``Rb``'s eigenvalues reflected and floored
    (``Rt``), ``P_j = Qb - Sb' Rt^{-1} Sb`` likewise.  The QP with s_0 fixed is then strictly
    convex.  The Hessian handed to the QP solver is the convexified W shifted by the cost-to-go,
    ``s_{j+1}' P_{j+1} s_{j+1} - (A s_j + B u_j)' P_{j+1} (A s_j + B u_j)`` (zero on the
    gaps, so the same QP): stage j's block ``[[Sb' Rt^{-1} Sb, Sb'], [Sb, Rt]]`` (positive
    semidefinite), s_H's zero.  The exact blocks hold curvatures from about 1e-8 (positions,
    m) to 1e7 (covariance entries) that cancel to about 1e-5 in the headings; the shifted
    blocks hold the result, so the solver's own Riccati pass cancels nothing.
    Reflecting each stage block's eigenvalues instead (``RealTimeIteration._convexified``)
    changes those large indefinite state curvatures, and so Z' W Z, by orders of magnitude.

    The recursion runs on the ``curved`` state entries only: those the exact Hessian or the
    gaps' dependence on the previous state touch (not the last headings, which only the
    linear turn rows read, and which the gaps copy from the controls).  The rest of every
    P_j is exactly zero before its reflection and ``floor`` times the identity after it
    (zero in P_H, which is not reflected), so it is carried as that number: the same
    recursion at the cost of the curved part's decompositions.  Each stage's products are
    taken at once on ``[A B]`` (one block ``[A B]' P [A B]``), its blocks gathered and
    written for all stages in one indexing each."""

    def __init__(self, stage, h_sp, jac_sp, flat_nz: np.ndarray, exact_h_sp=None):
        layout = stage.layout
        H, n_s, n_u = layout.horizon, layout.n_state, layout.n_platforms
        hmap, jmap = _nonzero_map(h_sp), _nonzero_map(jac_sp)
        gap = stage.rows["gap"].reshape(H, n_s) if H else np.zeros((0, n_s), dtype=int)
        index = np.arange(layout.size)
        # the state entries the recursion carries: curved in the exact Hessian, or read by a gap
        exact = (_nonzero_map(exact_h_sp) if exact_h_sp is not None else hmap) >= 0
        curved = np.zeros(n_s, dtype=bool)
        for j in range(H + 1):
            curved |= exact[index[layout.state(j)]].any(axis=1)
        for j in range(H):
            curved |= (jmap[np.ix_(gap[j], index[layout.state(j)])] >= 0).any(axis=0)
        c, rest = np.flatnonzero(curved), np.flatnonzero(~curved)
        n_jac = jac_sp.nnz()
        # per stage, the nonzero numbers of W's block in (curved state entries, headings), of
        # the gaps' [A B] (its rows: the curved entries of s_{j+1}, then the rest), and of s_H's
        # block; a structural zero of the Jacobian reads the zero appended after its nonzeros
        stage_blocks, gaps = [], []
        for j in range(H):
            cu = np.concatenate([index[layout.state(j)][c], index[layout.headings(j)]])
            stage_blocks.append(hmap[np.ix_(cu, cu)])
            gaps.append(jmap[np.ix_(gap[j], cu[:c.size].tolist() + cu[c.size:].tolist())])
        s_H = index[layout.state(H)]
        self.last = hmap[np.ix_(s_H[c], s_H[c])]
        assert all(np.all(m >= 0) for m in stage_blocks + [self.last])  # nlp's curvature blocks are dense
        self.blocks = np.stack(stage_blocks) if H else np.zeros((0, c.size + n_u, c.size + n_u), dtype=int)
        gaps = np.stack(gaps) if H else np.zeros((0, n_s, c.size + n_u), dtype=int)
        gaps = np.where(gaps >= 0, gaps, n_jac)
        self.gaps, self.gaps_rest = gaps[:, c, :], gaps[:, rest, :]
        # what a stage's convexified blocks overwrite: W's whole state and heading-state blocks
        whole = [hmap[np.ix_(index[layout.state(j)], index[layout.state(j)])] for j in range(H + 1)]
        whole += [hmap[np.ix_(index[layout.headings(j)], index[layout.state(j)])] for j in range(H)]
        self.cleared = np.concatenate([m.ravel() for m in whole])
        self.H, self.n_c, self.flat_nz = H, c.size, flat_nz

    def convexified(self, nz: np.ndarray, jac_nz: np.ndarray, floor: float | None = None) -> np.ndarray:
        """W's nonzeros ``nz`` convexified as the class says; ``jac_nz`` the constraints'
        Jacobian's nonzeros (the gaps' rows give A_j = -d gap/d s_j, B_j = -d gap/d u_j)."""
        floor = RealTimeIteration.EIGEN_FLOOR if floor is None else floor
        H, n_c = self.H, self.n_c
        out = nz.copy()
        out[self.flat_nz] = np.maximum(out[self.flat_nz], floor)  # the slacks (and diagonals off the blocks)
        jac = -np.append(jac_nz, 0.0)
        W, AB, AB_rest = out[self.blocks], jac[self.gaps], jac[self.gaps_rest]
        # the uncurved part of P_{j+1} (floor I for j < H - 1) seen through the gaps, all stages at once
        rest = np.swapaxes(AB_rest, 1, 2) @ AB_rest
        P, tail = out[self.last], 0.0
        for j in range(H - 1, -1, -1):
            M = AB[j].T @ (P @ AB[j])  # [[A'PA, A'PB], [B'PA, B'PB]]
            M += W[j] + tail * rest[j]  # [[Qb, Sb'], [Sb, Rb]]
            Sb = M[n_c:, :n_c]
            Rt, V, w = _reflected(_symmetric_part(M[n_c:, n_c:]), floor)
            K = _symmetric_part(Sb.T @ ((V / w) @ (V.T @ Sb)))
            P, tail = _reflected(_symmetric_part(M[:n_c, :n_c] - K), floor)[0], floor  # the cost-to-go, convexified too
            # stage j's block shifted by [A B]' P_{j+1} [A B] - P_j: [[Sb' Rt^-1 Sb, Sb'], [Sb, Rt]]
            W[j, :n_c, :n_c], W[j, n_c:, :n_c], W[j, :n_c, n_c:], W[j, n_c:, n_c:] = K, Sb, Sb.T, Rt
        # s_H's block shifted by -P_H: nothing left; the uncurved entries zero, the rest written
        out[self.cleared] = 0.0
        out[self.blocks] = W
        return out
