"""The convexified planner's ``sdp`` model: the information accumulated over the horizon
in the coordinates of the predicted covariance (``information``), each stage's
information in its own state coordinates for the ``logdet`` objective
(``position_coordinates``) and the Schur complement of its velocity block
(``schur_position``); ``convex_model.StepModel`` makes the subproblem's values of them."""

from __future__ import annotations

import numpy as np


def information(request, scale: float, H: int, m, dm):
    """The SDP's data in the coordinates ``W`` with ``W W' = P_{k+1|k}`` (so the prior
    information is I): ``S_j = E F^j W / sqrt(scale)``, and ``Y_j = C_j + B_j d`` with
    ``C_j`` the information at the nominal plan and ``B_j`` its linear increments; and
    ``G_j = F^j W`` (``S_j = E G_j / sqrt(scale)``)."""
    cost = request.cost
    P_pred = request.predicted.P
    W = np.linalg.cholesky(0.5 * (P_pred + P_pred.T))
    powers = [np.eye(4)]
    for _ in range(H):
        powers.append(cost.F @ powers[-1])
    G = np.array([F_j @ W for F_j in powers])  # F^j W, j = 0..H: (H+1, 4, 4)
    rows = G[:, [0, 2]]  # E F^j W
    S = rows[1:] / np.sqrt(scale)
    ux, uy = rows[:H, 0], rows[:H, 1]  # stage i's bearings inform E F^(i-1) x_{k+1}
    basis = np.stack([np.einsum("ia,ib->iab", ux, ux),
                      np.einsum("ia,ib->iab", ux, uy) + np.einsum("ia,ib->iab", uy, ux),
                      np.einsum("ia,ib->iab", uy, uy)], axis=1)  # (H, 3, 4, 4) for Mxx, Mxy, Myy
    C = np.eye(4) + np.cumsum(np.einsum("ie,ieab->iab", m, basis), axis=0)
    B = np.cumsum(np.einsum("ieab,iel->iabl", basis, dm), axis=0)
    return S, C, B, G[1:]


def position_coordinates(G, C, B):
    """``(C~, B~)``: each stage's information ``Y_j = C_j + B_j d`` (``information``'s
    coordinates) in the state coordinates of the stage, ``G_j = F^j W`` (``S_j = E G_j /
    sqrt(scale)``), (position, velocity) order, normalised to I at ``d = 0``: ``Y~_j =
    M_j Y_j M_j'`` with ``M_j = K_j Pi G_j^-T`` (``K_j`` upper triangular).  The position
    block of ``Y~_j^-1`` is ``K_pp^-T (E G_j Y_j^-1 G_j' E') K_pp^-1``, the stage's
    (unscaled) position covariance in other coordinates, so its ``log det`` is the
    stage's up to a constant of the request, and it is ``-log det`` of the Schur
    complement ``schur_position(Y~_j)``.  Affine in ``d``, as ``Y_j`` is (F, W invertible)."""
    order = [0, 2, 1, 3]  # (x, vx, y, vy) -> (x, y, vx, vy)
    M = np.swapaxes(np.linalg.inv(G), 1, 2)[:, order]  # Pi G_j^-T, (stages, 4, 4)
    # then by K_j = U_j^-1, U_j U_j' = M_j C_j M_j' with U_j upper triangular, so that Y~_j = I
    # at the nominal plan (a well-scaled cone: the information in m^-2 is far from 1); an
    # upper block triangular K keeps (Y~^-1)_pp = K_pp^-T (Y^-1)_pp K_pp^-1, so log det
    # moves by a constant (U = J chol(J Y J) J, J the reversal)
    Y0 = np.einsum("jab,jbc,jdc->jad", M, C, M)
    U = np.linalg.cholesky(0.5 * (Y0 + np.swapaxes(Y0, 1, 2))[:, ::-1, ::-1])[:, ::-1, ::-1]
    M = np.linalg.inv(U) @ M
    return (np.einsum("jab,jbc,jdc->jad", M, C, M),
            np.einsum("jab,jbcl,jdc->jadl", M, B, M))


def schur_position(Y: np.ndarray) -> np.ndarray:
    """The Schur complement ``Y_pp - Y_pv Y_vv^-1 Y_vp`` of the velocity block (the last
    two rows and columns) of the 4 x 4 ``Y``: the inverse of ``(Y^-1)_pp``."""
    return Y[:2, :2] - Y[:2, 2:] @ np.linalg.solve(Y[2:, 2:], Y[2:, :2])
