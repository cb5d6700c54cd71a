"""The real-time iteration's pieces for a multiple-shooting problem (``planners.rti``):
the stage-structured convexification of the Lagrangian's Hessian (``StageRiccati``) and
the QP screened of its clearance and keep-out rows (``ScreenedQP``), both on the
problem's stage layout (``planners.stages``); HPIPM solves them (``planners.rti_hpipm``)."""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

EIGEN_FLOOR = 1e-6  # the least curvature a convexified block keeps (``RealTimeIteration``)


class ScreenedQP:
    """The multiple-shooting QP without its clearance and keep-out rows and their slacks
    (HPIPM's stages then have nu = N instead of N (2 + K) controls, and its Riccati passes
    cost about a third less): which variables and rows it keeps (``keep``, ``rows``), and
    ``complete``, the full QP's solution from its own.  Where the reduced step meets the
    dropped rows with every slack at its bound (zero), it is the full QP's solution:
    dropping rows can only lower the optimum, and the slacks, in no other row and curved
    only on the diagonal with a positive cost, are then best at their bound.  Otherwise the
    full QP is solved (``planners.rti_hpipm.HpipmQPs``)."""

    def __init__(self, nlp, h_sp, jac_sp, flat: np.ndarray):
        n_x, n_g = h_sp.size1(), jac_sp.size1()
        slack = np.sort(nlp.slack_index)
        assert np.isin(slack, flat).all()  # the slacks: curved on the diagonal only
        dropped = np.sort(np.concatenate([nlp.rows["clearance"], nlp.rows["keep_out"]]))
        r, c = (np.array(v) for v in jac_sp.get_triplet())  # in nonzero order
        in_dropped = np.isin(r, dropped)
        assert not np.isin(c[~in_dropped], slack).any()  # the slacks enter their own rows only
        self.dropped_row, self.dropped_col = np.searchsorted(dropped, r[in_dropped]), c[in_dropped]
        self.dropped_nz = np.flatnonzero(in_dropped)
        diagonal = nonzero_map(h_sp)[slack, slack]
        assert np.all(diagonal >= 0)
        self.slack_diagonal = diagonal
        self.keep, self.rows = np.setdiff1d(np.arange(n_x), slack), np.setdiff1d(np.arange(n_g), dropped)
        self.dropped, self.slack = dropped, slack

    def complete(self, step, lam_x, lam_g, h, grad, jac, lba, lbx) -> tuple | None:
        """The full QP's ``(step, lam_x, lam_g)`` from the reduced QP's (full indexing, the
        slacks' and the dropped rows' entries zero), or None where that step breaks a
        dropped row with every slack at zero (``lbx`` and ``lba`` the QP's bounds in the
        step, ``h``, ``grad`` and ``jac`` its data)."""
        step, lam_x = step.copy(), lam_x.copy()
        step[self.slack] = lbx[self.slack]  # every slack to zero
        reach = np.bincount(self.dropped_row, jac[self.dropped_nz] * step[self.dropped_col],
                            minlength=self.dropped.size)
        if np.any(reach < lba[self.dropped]):
            return None
        # the slacks' bound multipliers from stationarity (the dropped rows' are zero)
        lam_x[self.slack] = -(grad[self.slack] + h[self.slack_diagonal] * step[self.slack])
        return step, lam_x, lam_g


def nonzero_map(sparsity) -> np.ndarray:
    """The dense matrix of a CasADi sparsity's nonzero numbers, -1 at its structural zeros."""
    import casadi as ca

    where = ca.DM(sparsity, np.arange(1, sparsity.nnz() + 1, dtype=float))
    return np.array(ca.densify(where)).astype(int) - 1


def block_sparsity(n_x: int, blocks: list) -> tuple:
    """``(sparsity, where, flat)``: a CasADi sparsity of an ``n_x`` square matrix dense on
    each diagonal block (index sets ``blocks``) and diagonal elsewhere, the dense matrix
    of its nonzero numbers (``nonzero_map``), and the indices outside every block."""
    import casadi as ca

    curved = np.zeros(n_x, dtype=bool)
    rows, cols = [], []
    for block in blocks:
        curved[block] = True
        r, c = np.meshgrid(block, block, indexing="ij")
        rows.append(r.ravel()), cols.append(c.ravel())
    flat = np.flatnonzero(~curved)
    rows.append(flat), cols.append(flat)
    sparsity = ca.Sparsity.triplet(n_x, n_x, np.concatenate(rows).tolist(), np.concatenate(cols).tolist())
    return sparsity, nonzero_map(sparsity), flat


def symmetric_part(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def reflected(m: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M', V, w)``: the symmetric ``m`` with its eigenvalues reflected and floored
    (``|lambda|``, at least ``floor``; those above it unchanged) by LAPACK's dsyevd, and its
    eigenvectors and new eigenvalues (``M' = V diag(w) V'``)."""
    w, V, info = scipy.linalg.lapack.dsyevd(m, compute_v=1)
    if info != 0:
        raise np.linalg.LinAlgError("dsyevd did not converge")
    w = np.maximum(np.abs(w), floor)
    return (V * w) @ V.T, V, w


class StageRiccati:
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
    Reflecting each stage block's eigenvalues instead (``rti.RealTimeIteration._convexified``)
    changes those large indefinite state curvatures, and so Z' W Z, by orders of magnitude.

    The recursion runs on the ``curved`` state entries only: those the exact Hessian or the
    gaps' dependence on the previous state touch (not the last headings, which only the
    linear turn rows read, and which the gaps copy from the controls).  The rest of every
    P_j is exactly zero before its reflection and ``floor`` times the identity after it
    (zero in P_H, which is not reflected), so it is carried as that number: the same
    recursion at the cost of the curved part's decompositions.  Each stage's products are
    taken at once on ``[A B]`` (one block ``[A B]' P [A B]``), its blocks gathered and
    written for all stages in one indexing each."""

    def __init__(self, nlp, h_sp, jac_sp, flat_nz: np.ndarray, exact_h_sp=None):
        layout = nlp.layout
        H, n_s, n_u = layout.horizon, layout.n_state, layout.n_platforms
        hmap, jmap = nonzero_map(h_sp), nonzero_map(jac_sp)
        gap = nlp.rows["gap"].reshape(H, n_s) if H else np.zeros((0, n_s), dtype=int)
        index = np.arange(layout.size)
        # the state entries the recursion carries: curved in the exact Hessian, or read by a gap
        exact = (nonzero_map(exact_h_sp) if exact_h_sp is not None else hmap) >= 0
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
        floor = EIGEN_FLOOR if floor is None else floor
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
            Rt, V, w = reflected(symmetric_part(M[n_c:, n_c:]), floor)
            K = symmetric_part(Sb.T @ ((V / w) @ (V.T @ Sb)))
            P, tail = reflected(symmetric_part(M[:n_c, :n_c] - K), floor)[0], floor  # the cost-to-go, convexified too
            # stage j's block shifted by [A B]' P_{j+1} [A B] - P_j: [[Sb' Rt^-1 Sb, Sb'], [Sb, Rt]]
            W[j, :n_c, :n_c], W[j, n_c:, :n_c], W[j, :n_c, n_c:], W[j, n_c:, n_c:] = K, Sb, Sb.T, Rt
        # s_H's block shifted by -P_H: nothing left; the uncurved entries zero, the rest written
        out[self.cleared] = 0.0
        out[self.blocks] = W
        return out
