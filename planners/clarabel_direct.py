"""The ``clarabel`` backend's data of the condensed subproblem (``conic.Layout``):
Clarabel's ``P, q, A, b`` and cones built here from the linearisation's values, on a
sparsity pattern fixed once per (scenario, options) (``ConicData``; the lifted form's is
its subclass ``clarabel_lifted.LiftedConicData``).  The backend itself, one Clarabel
solver re-used through ``update()``, is ``clarabel_solve.ClarabelSolve``."""

from __future__ import annotations

import numpy as np

from .conic import Layout
from .conic_pattern import Gather, Pattern, Take

SQRT2 = np.sqrt(2.0)


class ConicData:
    """Clarabel's data of the subproblem (``conic_cvxpy.Subproblem`` written as ``A x + s = b``,
    ``s`` in the cones, objective ``x' P x / 2 + q' x``), on the variables of ``Layout``.

    Rows: nonnegative (turn rate above and below, trust region above and below, slacks
    >= 0, the tightened clearance half-planes, then the threat ones), one second-order
    cone ``(u_i + 1, 2 d_i, u_i - 1)`` per increment, and for the ``sdp`` model one PSD
    cone per objective stage, ``[[T_j, S_j], [S_j', C_j + B_j d]]`` by its upper
    triangle column by column (off-diagonal entries times sqrt 2, as Clarabel's
    ``PSDTriangleConeT``); with ``objective="logdet"`` two PSD cones per stage and then
    all the exponential cones instead (``_logdet_entries``).  The pattern (every entry
    any request can fill) and where each entry comes from are fixed here once;
    ``vector(values, scale)`` fills them all, ``[P data, q, b, A data]`` in one vector
    (``_freeze_gather``), and ``data`` splits it.
    """

    def __init__(self, layout: Layout):
        import clarabel

        L = self.layout = layout
        n, col = L.n, L.columns
        self.shapes = L.value_shapes()  # the subproblem's values read here
        d, slack, u = (np.arange(L.n_x)[col[name]] for name in ("d", "slack", "u"))
        threat_slack = np.arange(L.n_x)[col["threat_slack"]]
        self._b, row = [], 0  # b's parts, in row order

        def rows_of(count):
            nonlocal row
            row += count
            return np.arange(row - count, row)

        # --- equality rows (the lifted form's), then the nonnegative rows: b - A x >= 0
        entries = self._zero_entries(rows_of)
        cones = [clarabel.ZeroConeT(row)] if row else []
        first = row
        entries += self._nonnegative_entries(rows_of, d, slack, u, threat_slack)
        cones.append(clarabel.NonnegativeConeT(row - first))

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
        self.A = Pattern((row, L.n_x))
        for rows, cols, values in entries:
            self.A.add(rows, cols, values)
        self.A.freeze()
        self.cones = cones

        self._objective_pattern(d)
        self._freeze_gather()

    def _take(self, name, rows, cols=None, factor=1.0, offset=0.0) -> Take:
        """Entries ``name[rows]`` or ``name[rows, cols]`` of the subproblem's values."""
        rows = np.asarray(rows, dtype=np.int64)
        index = rows if cols is None else np.ravel_multi_index((rows, np.asarray(cols, dtype=np.int64)),
                                                               self.shapes[name])
        return Take(name, index, float(factor), float(offset))

    def _nonnegative_entries(self, rows_of, d, slack, u, threat_slack) -> list:
        """The entries ``(rows, cols, values)`` of A of the nonnegative rows (turn rate,
        trust region, slacks >= 0, the clearance and threat half-planes), added once the
        row count is known, and their parts of b."""
        L = self.layout
        n = L.n
        entries = []
        turn_r, turn_c = np.nonzero(L.turn_of)
        for sign in (1.0, -1.0):  # sign * (turn0 + turn_of d) <= phi
            r = rows_of(n)
            entries.append((r[turn_r], d[turn_c], sign * L.turn_of[turn_r, turn_c]))
            self._b.append(self._take("turn0", np.arange(n), factor=-sign, offset=L.phi))  # phi - sign * turn0
        for sign in (1.0, -1.0):  # sign * d <= radius
            r = rows_of(n)
            entries.append((r, d, sign))
            self._b.append(self._take("radius", np.zeros(n, dtype=np.int64)))
        for columns in (slack, threat_slack):  # -slack <= 0
            r = rows_of(columns.size)
            entries.append((r, columns, -1.0))
            self._b.append(np.zeros(columns.size))
        return entries + self._half_plane_entries(rows_of, d, slack, u, threat_slack)

    def _zero_entries(self, rows_of) -> list:
        """The entries of A of the equality rows, and their parts of b: none here (the
        lifted form's gaps, ``clarabel_lifted``)."""
        return []

    def _half_plane_entries(self, rows_of, d, slack, u, threat_slack) -> list:
        """The entries of A of the tightened half-planes, clearance then threats, and their
        parts of b: ``-A_clear d - slack + bend u <= b_clear - 1``."""
        L = self.layout
        n, K = L.n, L.K
        rc, cc = L.sparsity["A_clear"]
        r = rows_of(n)
        entries = [(r[rc], d[cc], self._take("A_clear", rc, cc, factor=-1.0)), (r, slack, -1.0)]
        bend_r, bend_c = np.nonzero(L.cumulative)
        bend = self._take("bend_clear", bend_r) if L.chance else L.bend_clear()[bend_r, bend_c]
        entries.append((r[bend_r], u[bend_c], bend))
        self._b.append(self._take("b_clear", np.arange(n), offset=-1.0))
        if K:
            rt, ct = L.sparsity["A_threat"]
            r = rows_of(n * K)
            entries += [(r[rt], d[ct], self._take("A_threat", rt, ct, factor=-1.0)), (r, threat_slack, -1.0),
                        (r[rt], u[ct], L.bend_threat()[rt, ct])]
            self._b.append(self._take("b_threat", np.arange(n * K), offset=-1.0))
        return entries

    def _objective_pattern(self, d) -> None:
        """The objective ``x' P x / 2 + q' x`` on its fixed pattern: P (the clipped
        Hessian's upper triangle on ``d``) and q's parts ``(columns, part)``: the slacks'
        weight, the traces' (``sdp``, 1) or the ``-t``'s (``logdet``, ``-stage_weight``)
        and the gradient on ``d``; all of it times the objective's scale."""
        L = self.layout
        n, col = L.n, L.columns
        self.P = Pattern((L.n_x, L.n_x))
        if L.quadratic:
            self._curvature_pattern(d)
        self.P.freeze()
        slacks = np.concatenate([np.arange(L.n_x)[col[name]] for name in ("slack", "threat_slack")])
        self._q = [(slacks, L.slack_weight)]
        if L.logdet:  # -sum t, weighted by the tracking term's 1 / scale
            t = np.arange(L.n_x)[col["t"]]
            self._q.append((t, self._take("stage_weight", np.zeros(t.size, dtype=np.int64), factor=-1.0)))
        elif L.model == "sdp":  # tr T_j
            self._q.append((np.arange(L.n_x)[col["T"]].reshape(-1, 3)[:, [0, 2]].ravel(), 1.0))
        if L.quadratic:
            self._q.append((self._gradient_columns(d), self._take("grad", np.arange(self.shapes["grad"][0]))))

    def _curvature_pattern(self, d) -> None:
        """P's entries: the upper triangle of the clipped Hessian on d."""
        upper_r, upper_c = np.triu_indices(self.layout.n)
        self.P.add(d[upper_r], d[upper_c], self._take("hess", upper_r, upper_c))

    def _gradient_columns(self, d) -> np.ndarray:
        """The columns the gradient ``grad`` is the linear term of: d."""
        return d

    def _freeze_gather(self) -> None:
        """The map from the subproblem's values to the one vector ``[P data, q, b, A data]``,
        A's entries that depend on the values first (``A_varying``, in A's order), then its
        constants; ``A_order``: where A's data, in its CSC order, is in the vector."""
        L = self.layout
        n_P, n_A = self.P.nnz, self.A.nnz
        self.P_at, self.q_at, self.b_at = (slice(a, b) for a, b in
                                           [(0, n_P), (n_P, n_P + L.n_x), (n_P + L.n_x, n_P + L.n_x + self.m)])
        self.objective_end = self.q_at.stop  # P and q: times the objective's scale
        varying = np.zeros(n_A, dtype=bool)
        for positions, part in self.A.blocks():
            varying[positions] = isinstance(part, Take)
        self.A_varying_slots = np.flatnonzero(varying)  # their positions in A's data
        self.A_varying = slice(self.b_at.stop, self.b_at.stop + self.A_varying_slots.size)
        self.A_order = np.empty(n_A, dtype=np.int64)
        self.A_order[np.concatenate([self.A_varying_slots, np.flatnonzero(~varying)])] = self.b_at.stop + np.arange(n_A)
        self.gather = Gather(self.b_at.stop + n_A, self.shapes)
        for positions, part in self.P.blocks():
            self.gather.put(positions, part)
        for positions, part in self.A.blocks():
            self.gather.put(self.A_order[positions], part)
        for columns, part in self._q:
            self.gather.put(self.q_at.start + columns, part)
        row = self.b_at.start
        for part in self._b:
            size = part.index.size if isinstance(part, Take) else np.size(part)
            self.gather.put(np.arange(row, row + size), part)
            row += size
        if row != self.b_at.stop:
            raise ValueError("b's parts do not cover its rows")
        self.gather.freeze()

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
                    entries.append((np.full(rows.size, r[k]), d[cols], self._take("B", rows, cols, factor=-scale[k])))
            for k, (a, c) in enumerate(svec):  # b: [[0, S_j], [S_j', C_j]], by the same triangle
                if c < 2:
                    self._b.append(np.zeros(1))
                elif a < 2:
                    self._b.append(self._take("S", [2 * j + a], [c - 2], factor=scale[k]))
                else:
                    self._b.append(self._take("C", [4 * j + a - 2], [c - 2], factor=scale[k]))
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
                entries.append((np.full(rows.size, r[k]), d[cols], self._take("B", rows, cols, factor=-scale[k])))
                if c < 2:
                    entries.append(([r[k]], [Z[3 * j + a + c]], scale[k]))
                self._b.append(self._take("C", [4 * j + a], [c], factor=scale[k]))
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

    def vector(self, values: dict, scale: float = 1.0) -> np.ndarray:
        """``[P data, q, b, A data]`` in one vector (``_freeze_gather``; ``data`` splits
        it) for the subproblem's ``values`` (P, A on the fixed pattern), the objective (P
        and q) times ``scale`` (``conic.objective_scale``'s factor, as the cvxpy
        backend's ``scale_objective``)."""
        out = self.gather.fill(values)
        out[:self.objective_end] *= scale
        return out

    def data(self, values: dict, scale: float = 1.0):
        """``(P data, q, A data, b)``: ``vector(values, scale)`` split, P and A in their
        CSC order."""
        return self.split(self.vector(values, scale))

    def split(self, vector: np.ndarray):
        """``(P data, q, A data, b)`` of a ``vector``."""
        return vector[self.P_at], vector[self.q_at], vector[self.A_order], vector[self.b_at]
