"""The convexified planner's ``clarabel`` backend: Clarabel's ``P, q, A, b`` and cones
built here from the linearisation's values, on a sparsity pattern fixed once per
(scenario, options), and one Clarabel solver re-used through ``update()``."""

from __future__ import annotations

import time

import numpy as np

from .conic import CLARABEL_SETTINGS, Layout, Result, objective_scale

# Clarabel's statuses -> CVXPY's names (the vocabulary of ``conic.Result``); any other
# status (NumericalError, InsufficientProgress, ...) is an error.
STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
}
SQRT2 = np.sqrt(2.0)


class _Pattern:
    """A sparse matrix assembled from blocks of entries on a fixed pattern: ``add(rows,
    cols, values)`` (``values`` an array, or a function of the subproblem's values giving
    one), ``freeze()`` once, then ``data(values)`` is the CSC ``data`` vector, in the
    order of ``indices`` and ``indptr``, each entry stored (a zero too)."""

    def __init__(self, shape):
        self.shape, self.rows, self.cols, self.parts = shape, [], [], []

    def add(self, rows, cols, values) -> None:
        rows, cols = np.broadcast_arrays(np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64))
        self.rows.append(rows.ravel())
        self.cols.append(cols.ravel())
        self.parts.append(values if callable(values) else np.broadcast_to(values, rows.shape).ravel().astype(float))

    def freeze(self) -> None:
        import scipy.sparse as sp

        rows, cols = np.concatenate(self.rows or [[]]), np.concatenate(self.cols or [[]])
        order = sp.coo_array((np.arange(1.0, rows.size + 1.0), (rows, cols)), shape=self.shape).tocsc()
        order.sort_indices()
        if order.nnz != rows.size:
            raise ValueError("two blocks of the conic data write the same entry")
        self.permutation = order.data.astype(np.int64) - 1
        self.indices, self.indptr = order.indices.astype(np.int64), order.indptr.astype(np.int64)

    def data(self, values: dict) -> np.ndarray:
        parts = [part(values) if callable(part) else part for part in self.parts]
        return np.concatenate(parts or [np.zeros(0)])[self.permutation]

    def matrix(self, data: np.ndarray):
        import scipy.sparse as sp

        return sp.csc_array((data, self.indices, self.indptr), shape=self.shape)


class ConicData:
    """Clarabel's data of the subproblem (``conic.Subproblem`` written as ``A x + s = b``,
    ``s`` in the cones, objective ``x' P x / 2 + q' x``), on the variables of ``Layout``.

    Rows: nonnegative (turn rate above and below, trust region above and below, slacks
    >= 0, the tightened clearance half-planes, then the threat ones), one second-order
    cone ``(u_i + 1, 2 d_i, u_i - 1)`` per increment, and for the ``sdp`` model one PSD
    cone per objective stage, ``[[T_j, S_j], [S_j', C_j + B_j d]]`` by its upper
    triangle column by column (off-diagonal entries times sqrt 2, as Clarabel's
    ``PSDTriangleConeT``); with ``objective="logdet"`` two PSD cones per stage and then
    all the exponential cones instead (``_logdet_entries``).  The pattern (every entry
    any request can fill) is fixed here once; ``data(values, scale)`` fills it.
    """

    def __init__(self, layout: Layout):
        import clarabel

        L = self.layout = layout
        n, col = L.n, L.columns
        d, slack, u = (np.arange(L.n_x)[col[name]] for name in ("d", "slack", "u"))
        threat_slack = np.arange(L.n_x)[col["threat_slack"]]
        self._b, row = [], 0

        def rows_of(count):
            nonlocal row
            row += count
            return np.arange(row - count, row)

        # --- nonnegative rows: b - A x >= 0
        entries = self._nonnegative_entries(rows_of, d, slack, u, threat_slack)
        cones = [clarabel.NonnegativeConeT(row)]

        # --- second-order cones (u_i + 1, 2 d_i, u_i - 1)
        r = rows_of(3 * n).reshape(n, 3)
        entries += [(r[:, 0], u, -1.0), (r[:, 1], d, -2.0), (r[:, 2], u, -1.0)]
        self._b.append(np.tile([1.0, 0.0, -1.0], n))
        cones += [clarabel.SecondOrderConeT(3)] * n

        # --- PSD cones of the sdp model, one per objective stage (logdet: two, and two
        # exponential cones)
        if L.logdet:
            entries += self._logdet_entries(rows_of, d, *(np.arange(L.n_x)[col[name]] for name in ("Z", "L", "t")))
            cones += [clarabel.PSDTriangleConeT(4)] * (2 * len(L.stages))
            cones += [clarabel.ExponentialConeT()] * (2 * len(L.stages))
        elif L.model == "sdp":
            entries += self._psd_entries(rows_of, d, np.arange(L.n_x)[col["T"]])
            cones += [clarabel.PSDTriangleConeT(6)] * len(L.stages)

        self.m = row
        self.A = _Pattern((row, L.n_x))
        for rows, cols, values in entries:
            self.A.add(rows, cols, values)
        self.A.freeze()
        self.cones = cones

        self._objective_pattern(d)

    def _nonnegative_entries(self, rows_of, d, slack, u, threat_slack) -> list:
        """The entries ``(rows, cols, values)`` of A of the nonnegative rows (turn rate,
        trust region, slacks >= 0, the clearance and threat half-planes), added once the
        row count is known, and their parts of b."""
        L = self.layout
        n, K = L.n, L.K
        entries = []
        turn_r, turn_c = np.nonzero(L.turn_of)
        for sign in (1.0, -1.0):  # sign * (turn0 + turn_of d) <= phi
            r = rows_of(n)
            entries.append((r[turn_r], d[turn_c], sign * L.turn_of[turn_r, turn_c]))
            self._b.append(lambda v, s=sign: L.phi - s * v["turn0"])
        for sign in (1.0, -1.0):  # sign * d <= radius
            r = rows_of(n)
            entries.append((r, d, sign))
            self._b.append(lambda v: np.full(n, float(v["radius"])))
        for columns in (slack, threat_slack):  # -slack <= 0
            r = rows_of(columns.size)
            entries.append((r, columns, -1.0))
            self._b.append(np.zeros(columns.size))
        # -A_clear d - slack + bend u <= b_clear - 1
        rc, cc = L.sparsity["A_clear"]
        r = rows_of(n)
        entries += [(r[rc], d[cc], lambda v: -v["A_clear"][rc, cc]), (r, slack, -1.0)]
        bend_r, bend_c = np.nonzero(L.cumulative)
        entries.append((r[bend_r], u[bend_c], L.bend_clear()[bend_r, bend_c]))
        self._b.append(lambda v: v["b_clear"] - 1.0)
        if K:
            rt, ct = L.sparsity["A_threat"]
            r = rows_of(n * K)
            entries += [(r[rt], d[ct], lambda v: -v["A_threat"][rt, ct]), (r, threat_slack, -1.0),
                        (r[rt], u[ct], L.bend_threat()[rt, ct])]
            self._b.append(lambda v: v["b_threat"] - 1.0)
        return entries

    def _objective_pattern(self, d) -> None:
        """The objective ``x' P x / 2 + q' x``'s fixed part: the pattern of P (the clipped
        Hessian's upper triangle on ``d``) and the columns that q weighs."""
        L = self.layout
        n, col = L.n, L.columns
        self.P = _Pattern((L.n_x, L.n_x))
        if L.quadratic:  # the upper triangle of the clipped Hessian on d
            upper_r, upper_c = np.triu_indices(n)
            flat = upper_r * n + upper_c
            self.P.add(d[upper_r], d[upper_c], lambda v: np.take(v["hess"], flat))
        self.P.freeze()
        self.weighted = {"slack_weight": np.concatenate([np.arange(L.n_x)[col[name]] for name in ("slack", "threat_slack")])}
        if L.logdet:
            self.weighted["trace_weight"] = np.arange(L.n_x)[col["t"]]  # -sum t, weighted below
        elif L.model == "sdp":
            self.weighted["trace_weight"] = np.arange(L.n_x)[col["T"]].reshape(-1, 3)[:, [0, 2]].ravel()  # tr T_j

    def _psd_entries(self, rows_of, d, T):
        """The entries of A of each stage's PSD cone, and its part of b."""
        svec = [(r, c) for c in range(6) for r in range(c + 1)]  # upper triangle, column-major
        scale = np.array([1.0 if r == c else SQRT2 for r, c in svec])
        L, entries = self.layout, []
        B_rows, B_cols = L.sparsity["B"]
        for j in range(len(L.stages)):
            r = rows_of(len(svec))
            for k, (a, c) in enumerate(svec):
                if c < 2:  # T_j: t11, t12, t22
                    entries.append(([r[k]], [T[3 * j + a + c]], -scale[k]))
                elif a >= 2:  # Y_j = C_j + B_j d: row 16 j + 4 a' + c' of B
                    chosen = B_rows == 16 * j + 4 * (a - 2) + (c - 2)
                    rows, cols = B_rows[chosen], B_cols[chosen]
                    entries.append((np.full(rows.size, r[k]), d[cols],
                                    lambda v, rows=rows, cols=cols, s=scale[k]: -s * v["B"][rows, cols]))

            def b_psd(v, j=j):
                M = np.zeros((6, 6))
                M[:2, 2:] = v["S"][2 * j:2 * j + 2]
                M[2:, 2:] = v["C"][4 * j:4 * j + 4]
                return np.array([M[a, c] for a, c in svec]) * scale
            self._b.append(b_psd)
        return entries

    def _logdet_entries(self, rows_of, d, Z, Lv, t):
        """The entries of A of each stage's two PSD cones, ``Y_j - [[Z_j, 0], [0, 0]]`` and
        ``[[Z_j, L_j], [L_j', diag L_j]]`` (by the upper triangle, column by column, off
        the diagonal times sqrt 2), then of all the exponential cones ``(t_i, 1, (L_j)_ii)``
        (Clarabel's order: ``y exp(x / y) <= z``), and their parts of b."""
        svec = [(r, c) for c in range(4) for r in range(c + 1)]
        scale = np.array([1.0 if r == c else SQRT2 for r, c in svec])
        # [[Z, L], [L', diag L]]'s upper triangle right of Z: entry -> index into (l11, l21, l22); absent: 0
        of_L = {(0, 2): 0, (1, 2): 1, (1, 3): 2, (2, 2): 0, (3, 3): 2}
        L, entries = self.layout, []
        B_rows, B_cols = L.sparsity["B"]
        for j in range(len(L.stages)):
            r = rows_of(len(svec))  # Y_j - [[Z_j, 0], [0, 0]]
            for k, (a, c) in enumerate(svec):
                chosen = B_rows == 16 * j + 4 * a + c
                rows, cols = B_rows[chosen], B_cols[chosen]
                entries.append((np.full(rows.size, r[k]), d[cols],
                                lambda v, rows=rows, cols=cols, s=scale[k]: -s * v["B"][rows, cols]))
                if c < 2:
                    entries.append(([r[k]], [Z[3 * j + a + c]], scale[k]))
            self._b.append(lambda v, j=j: np.array([v["C"][4 * j + a, c] for a, c in svec]) * scale)
            r = rows_of(len(svec))  # [[Z_j, L_j], [L_j', diag L_j]]
            for k, (a, c) in enumerate(svec):
                if c < 2:
                    entries.append(([r[k]], [Z[3 * j + a + c]], -scale[k]))
                elif (a, c) in of_L:
                    entries.append(([r[k]], [Lv[3 * j + of_L[a, c]]], -scale[k]))
            self._b.append(np.zeros(len(svec)))
        for j in range(len(L.stages)):
            for i, l_ii in enumerate((Lv[3 * j], Lv[3 * j + 2])):
                r = rows_of(3)
                entries += [([r[0]], [t[2 * j + i]], -1.0), ([r[2]], [l_ii], -1.0)]
                self._b.append(np.array([0.0, 1.0, 0.0]))
        return entries

    def data(self, values: dict, scale: float = 1.0):
        """``(P data, q, A data, b)`` for the subproblem's ``values`` (P, A on the fixed
        pattern), the objective times ``scale`` (``conic.scale_objective``'s factor:
        ``data(values, c)`` is ``data(scale_objective(layout, values)[0])``, bit for bit)."""
        q = np.zeros(self.layout.n_x)
        q[self.weighted["slack_weight"]] = scale * self.layout.slack_weight
        if self.layout.logdet:
            q[self.weighted["trace_weight"]] = -scale * values["stage_weight"]
        elif "trace_weight" in self.weighted:
            q[self.weighted["trace_weight"]] = scale
        P = self.P.data(values)
        if self.layout.quadratic:
            q[self.layout.columns["d"]] = scale * values["grad"]
            P *= scale
        b = np.concatenate([part(values) if callable(part) else part for part in self._b])
        return P, q, self.A.data(values), b

    def objective(self, values: dict, q, x, scale: float = 1.0) -> float:
        """``x' P x / 2 + q' x`` at ``x`` (``P``: the clipped Hessian ``values["hess"]`` on
        ``d``, times ``scale``)."""
        value = float(q @ x)
        if self.layout.quadratic:
            d = x[self.layout.columns["d"]]
            value += 0.5 * scale * float(d @ (values["hess"] @ d))
        return value


class ClarabelSolve:
    """Clarabel on the data built here (``ConicData``), one solver kept and re-used.

    The first solve builds a ``clarabel.DefaultSolver``; later ones hand it the new data
    through ``update()`` (it keeps the data's sparsity pattern, the KKT pattern, the
    ordering and the symbolic factorisation).  With ``conic.CLARABEL_SETTINGS`` an
    updated solver gives the bits of a fresh one on the same data, so a plan depends on
    its own request only.  Should an update be refused, or a solve fail, the next solve
    builds a fresh solver.
    """

    def __init__(self, layout: Layout):
        start = time.perf_counter()
        self.form = ConicData(layout)
        self.compile_s = time.perf_counter() - start  # the pattern, built once
        self.solver = None

    def settings(self):
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in CLARABEL_SETTINGS.items():
            setattr(settings, key, value)
        return settings

    def fresh(self, P_data, q, A_data, b):
        """A new Clarabel solver on this data."""
        import clarabel

        form = self.form
        return clarabel.DefaultSolver(form.P.matrix(P_data), q, form.A.matrix(A_data), b, form.cones,
                                      self.settings())

    def solve(self, values: dict) -> Result:
        """Solve the subproblem with ``values`` as its parameters."""
        start = time.perf_counter()
        c = objective_scale(self.form.layout, values)
        P, q, A, b = self.form.data(values, c)
        if not np.isfinite(P.sum() + q.sum() + A.sum() + b.sum()):  # a NaN or an infinity anywhere
            return Result("error: non-finite subproblem data", None, float("nan"), time.perf_counter() - start, 0.0)
        tic = start
        try:
            if self.solver is not None:
                try:  # as lists: the wrapper reads a list many times faster than an array
                    self.solver.update(P=P.tolist(), q=q.tolist(), A=A.tolist(), b=b.tolist())
                except Exception:  # refused: a fresh solver on the same data gives the same answer
                    self.solver = None
            if self.solver is None:
                self.solver = self.fresh(P, q, A, b)
            tic = time.perf_counter()
            solution = self.solver.solve()
        except (ArithmeticError, ValueError, RuntimeError) as exc:
            self.solver = None
            return Result(f"error: {' '.join(str(exc).split())}", None, float("nan"), tic - start,
                          time.perf_counter() - tic)
        solver_s = time.perf_counter() - tic
        status = STATUS.get(str(solution.status))
        if status is None:
            self.solver = None
            return Result(f"error: Clarabel {solution.status}", None, float("nan"),
                          time.perf_counter() - start - solver_s, solver_s)
        d, value = None, float("nan")
        if status in ("optimal", "optimal_inaccurate"):
            x = np.asarray(solution.x)
            d, value = x[self.form.layout.columns["d"]].copy(), self.form.objective(values, q, x, c) / c
        return Result(status, d, value, time.perf_counter() - start - solver_s, solver_s)
