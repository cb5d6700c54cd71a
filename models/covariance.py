"""The one-step covariance map every estimator, bound and planner uses.

Written once over an array namespace (``models.ops``): the EKF calls it with
NumPy, the posterior CRLB calls it with the true target position, the greedy
planner calls it on a batch of perturbed positions, and an optimiser calls it
on CasADi symbols.  Nothing else in the toolkit writes the covariance algebra.
"""

from __future__ import annotations

import numpy as np

from .bearings import bearing_jacobian, bearing_variance


def predict_covariance(ops, P, F, Q):
    """Eq. 8b: ``F P F^T + Q``."""
    return ops.matmul(ops.matmul(F, P), ops.transpose(F)) + Q


def kalman_gain(ops, P, H, r_var):
    """Eq. 8f: ``K = P H^T (H P H^T + R)^-1`` with ``R = diag(r_var)``."""
    HP = ops.matmul(H, P)
    S = ops.matmul(HP, ops.transpose(H)) + ops.diag(r_var)
    return ops.transpose(ops.solve(S, HP))  # S and P are symmetric


def joseph_update(ops, P, H, r_var):
    """Eq. 8d in Joseph form: ``(I-KH) P (I-KH)^T + K R K^T``; returns (P, K)."""
    K = kalman_gain(ops, P, H, r_var)
    I_KH = ops.eye(4) - ops.matmul(K, H)
    KRK = ops.matmul(ops.matmul(K, ops.diag(r_var)), ops.transpose(K))
    P_post = ops.matmul(ops.matmul(I_KH, P), ops.transpose(I_KH)) + KRK
    return P_post, K


def position_mse(ops, P):
    """Eq. 15: ``P(1,1) + P(3,3)``, the trace of the position block."""
    return ops.entry(P, 0, 0) + ops.entry(P, 2, 2)


def measurement_model(ops, target_xy, px, py, sigma_rad, gamma):
    """H (eq. 9) and the diagonal of R (eq. 7) at a target position and platforms."""
    tx, ty = target_xy
    H = bearing_jacobian(ops, tx, ty, px, py)
    r_var = bearing_variance(ops, tx, ty, px, py, sigma_rad, gamma)
    return H, r_var


def one_step_covariance(ops, P_prior, target_xy, px, py, F, Q, sigma_rad, gamma):
    """``P_{k|k-1} -> P_{k+1|k}`` (eqs. 8b, 8d, 8f) for bearings taken from ``px, py``.

    H and R are evaluated at ``target_xy`` (the filter's prior mean in the
    planners, the true position in the CRLB).
    """
    H, r_var = measurement_model(ops, target_xy, px, py, sigma_rad, gamma)
    P_post, _ = joseph_update(ops, P_prior, H, r_var)
    return predict_covariance(ops, P_post, F, Q)


# ------------------------------------------------------------------ information form
#
# The planners' cost needs only the trace of the position block of P_{k+1|k},
# for many candidate platform positions and one prior.  Bearings inform only
# the position, so the update is fixed by the 2x2 position information
# M = H^T R^-1 H (eqs. 7 and 9, position rows and columns).
# ``predicted_position_mse`` evaluates eq. 15 from M in closed form, a handful
# of array operations for a whole batch; tests pin it to ``one_step_covariance``
# (the Joseph form), which is what CasADi differentiates.


def bearing_information(target_xy, positions_m, sigma_rad: float, gamma: float):
    """The position information ``M = sum_i h_i h_i^T / R_ii`` of the bearings from
    ``positions_m`` (..., N, 2) to ``target_xy`` (2,), in the form ``(W, Z)``:
    ``M = 1/2 [[W - Re Z, -Im Z], [-Im Z, W + Re Z]]``, 1/m^2, both of shape (...).

    With ``w_i = 1 / (sigma^2 r_i^(2+gamma))`` (eqs. 7, 9) and ``theta_i`` the
    bearing, ``W = sum_i w_i`` and ``Z = sum_i w_i exp(2j theta_i)``.
    """
    d = np.asarray(target_xy, dtype=float) - positions_m  # eq. 10
    z2 = np.ascontiguousarray(d).view(complex)[..., 0] ** 2  # r^2 exp(2j theta)
    r2 = np.abs(z2)
    w_r2 = r2 ** -(2.0 + gamma / 2.0) * (1.0 / sigma_rad**2)  # w_i / r_i^2
    return (w_r2 * r2).sum(axis=-1), (w_r2 * z2).sum(axis=-1)


def predicted_position_mse(P, F, Q, W, Z) -> np.ndarray:
    """Eq. 15, ``tr_pos P_{k+1|k}``, from a prior ``P`` (4x4) and the bearing
    information ``(W, Z)`` of ``bearing_information`` (any batch shape).

    With ``C = P_pos = L L^T``, ``U = P E^T``, ``A = E F U`` and ``M~ = L^T M L``:
    ``P_{k|k} = P - U M (I + C M)^-1 U^T`` (eq. 8d by the push-through identity), so
    ``tr_pos P_{k+1|k} = J_inf + tr(S (I + M~)^-1)`` with ``S = L^-1 A^T A L^-T`` and
    ``J_inf = tr_pos(F P F^T + Q) - tr S`` (the MSE if the position were known).
    ``I + M~ = [[p, q], [q, r]]`` and ``tr(S adj(I + M~))`` are affine in ``(W, Z)``.
    """
    (c00, _, c02, _), _, (_, _, c22, _), _ = P.tolist()
    l00 = c00**0.5  # Cholesky factor of the position block C
    l10 = c02 / l00
    l11 = (c22 - l10 * l10) ** 0.5
    FP = F @ P
    (a00, _, a01, _), _, (a10, _, a11, _), _ = FP.tolist()
    b00, b01 = a00 / l00, a10 / l00  # L^-1 A^T by forward substitution
    b10, b11 = (a01 - l10 * b00) / l11, (a11 - l10 * b01) / l11
    s00, s01, s11 = b00 * b00 + b01 * b01, b00 * b10 + b01 * b11, b10 * b10 + b11 * b11
    pred = FP @ F.T + Q  # eq. 8b without the update
    j_inf = pred[0, 0] + pred[2, 2] - s00 - s11
    # M~ entries as linear forms in (Mxx, Mxy, Myy) ...
    m00 = (l00 * l00, 2.0 * l00 * l10, l10 * l10)
    m01 = (0.0, l11 * l00, l11 * l10)
    m11 = (0.0, 0.0, l11 * l11)
    num = tuple(s11 * u - 2.0 * s01 * v + s00 * w for u, v, w in zip(m00, m01, m11))
    # ... and in (W, Re Z, Im Z), with Mxx = (W - Re Z)/2, Mxy = -Im Z/2, Myy = (W + Re Z)/2
    coef = np.array([[0.5 * (c[0] + c[2]), 0.5 * (c[2] - c[0]), -0.5 * c[1]] for c in (m00, m01, m11, num)])
    pqrn = W[..., None] * coef[:, 0] + np.asarray(Z)[..., None].view(float) @ coef[:, 1:].T
    p = 1.0 + pqrn[..., 0]
    q = pqrn[..., 1]
    r = 1.0 + pqrn[..., 2]
    return j_inf + (s00 + s11 + pqrn[..., 3]) / (p * r - q * q)
