"""The ``clarabel`` backend's data of the lifted subproblem (``conic.LiftedLayout``):
Clarabel's ``P, q, A, b`` and cones on the stage-structured variables, the equality rows
of the linearised dynamics first, on the same fixed pattern and gather as the condensed
form's (``clarabel_direct.ConicData``, whose rows it shares but for the half-planes)."""

from __future__ import annotations

import numpy as np

from .clarabel_direct import ConicData


class LiftedConicData(ConicData):
    """``ConicData`` of a ``LiftedLayout``: the same turn-rate, trust-region, slack and
    second-order-cone rows on the increments ``d``; before them the equalities (the gaps
    ``z_{j+1} - A_j z_j - B_j d_j = 0``, the sums ``e_j - e_{j-1} - u_j = 0``, the
    curvature's factor ``y_j - R_j [z_j; d_j] = 0``); the
    half-planes on each stage's position increments,
    ``-a . z_pos - slack + bend e <= b - 1``; P the identity on ``y``, each
    ``y_j = R_j [z_j; d_j]`` an equality, q the gradient on ``[d; z]``."""

    def _zero_entries(self, rows_of) -> list:
        L = self.layout
        H, N, c = L.H, L.N, L.n_curved
        col = L.columns
        z = np.arange(L.n_x)[col["z"]].reshape(H, c)
        e, u = np.arange(L.n_x)[col["e"]].reshape(H, N), np.arange(L.n_x)[col["u"]].reshape(H, N)
        gap_r, gap_c = L.sparsity["gap"]  # entries of [A_j B_j]: rows of z_{j+1}, columns of (z_j, d_j)
        entries = []
        for j in range(H):
            r = rows_of(c)
            entries.append((r, z[j], 1.0))
            columns = L.stage_columns(j)
            kept = columns[gap_c] >= 0  # z_0 = 0: stage 0's A has no columns
            rows, cols = gap_r[kept], gap_c[kept]
            flat = np.ravel_multi_index((np.full(rows.size, j), rows, cols), self.shapes["gap"])
            entries.append((r[rows], columns[cols], self._take("gap", flat, factor=-1.0)))
            self._b.append(np.zeros(c))
        for j in range(H):
            r = rows_of(N)
            entries += [(r, e[j], 1.0), (r, u[j], -1.0)] + ([(r, e[j - 1], -1.0)] if j else [])
            self._b.append(np.zeros(N))
        y = np.arange(L.n_x)[col["y"]].reshape(H, N)
        m = L.block
        for j in range(H):  # y_j - R_j [z_j; d_j] = 0
            r = rows_of(N)
            columns = L.stage_columns(j)
            kept = np.flatnonzero(columns >= 0)
            a, k = np.meshgrid(np.arange(N), kept, indexing="ij")
            flat = np.ravel_multi_index((np.full(a.size, j), a.ravel(), k.ravel()), (H, N, m))
            entries += [(r, y[j], 1.0), (r[a.ravel()], columns[k.ravel()], self._take("R", flat, factor=-1.0))]
            self._b.append(np.zeros(N))
        return entries

    def _half_plane_entries(self, rows_of, d, slack, u, threat_slack) -> list:
        L = self.layout
        n, K = L.n, L.K
        e = np.arange(L.n_x)[L.columns["e"]]
        position = L.position_columns()  # (n, 2)
        entries = []
        bend_clear = self._take("bend_clear", np.arange(n)) if L.chance else L.bend_clear()
        for name, count, slacks, rows_per, bend in (("clear", n, slack, 1, bend_clear),
                                                    ("threat", n * K, threat_slack, K, L.bend_threat())):
            if not count:
                continue
            r = rows_of(count)
            reads = np.repeat(position, rows_per, axis=0)  # (count, 2)
            entries += [(r[:, None], reads, self._take(f"a_{name}", np.arange(2 * count).reshape(count, 2), factor=-1.0)),
                        (r, slacks, -1.0), (r, np.repeat(e, rows_per), bend)]
            self._b.append(self._take(f"b_{name}", np.arange(count), offset=-1.0))
        return entries

    def _curvature_pattern(self, d) -> None:
        y = np.arange(self.layout.n_x)[self.layout.columns["y"]]
        self.P.add(y, y, 1.0)  # 1/2 |y|^2: the objective's scale is in y's rows (``vector``)

    def vector(self, values: dict, scale: float = 1.0) -> np.ndarray:
        """As ``ConicData.vector``, the objective's scale ``c`` taken by q and by the factor
        (``y = sqrt(c) R [z; d]``, P the identity), as CVXPY writes ``c/2 |R x|^2`` with
        the cvxpy backend's scaled ``R`` (``scale_objective``): the same data."""
        out = super().vector({**values, "R": np.sqrt(scale) * values["R"]}, scale)
        out[self.P_at] = 1.0
        return out

    def _gradient_columns(self, d) -> np.ndarray:
        col = self.layout.columns
        return np.arange(self.layout.n_x)[np.r_[col["d"], col["z"]]]
