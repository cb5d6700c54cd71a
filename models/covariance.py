"""The covariance algebra, once, for every estimator, bound and planner.

Written over an array namespace (``models.ops``), so the same code runs on
NumPy arrays and on CasADi symbols.  Two forms of the update of eq. 8d:

* ``joseph_update``: the EKF's and the posterior CRLB's, with the gain of
  eq. 8f (the EKF needs K for the mean) in Joseph form (robust to rounding);
* ``information_update``: the planners', in information form.
  Bearings inform only the position, so the update is fixed by the 2x2
  position information ``M = H^T R^-1 H`` (eqs. 7, 9); this keeps the
  CasADi expressions small (the NLP's exact Hessian is three times cheaper
  than through the Joseph form).  It subtracts nearly equal numbers when an
  update shrinks P by orders of magnitude (about 1e-10 relative for a
  factor 5e5), harmless for an objective, which is why the filter and the
  bound keep the Joseph form.  ``predicted_position_mse`` is its trace in
  closed form for a NumPy batch of candidate positions.

Tests pin the three to each other and to FilterPy.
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


def position_logdet(ops, P):
    """The log-determinant of the position block of ``P``, ``log(P(1,1) P(3,3) - P(1,3)^2)``
    (log m^4): the D-optimality criterion, ``-log det`` of the position information."""
    return ops.log(ops.entry(P, 0, 0) * ops.entry(P, 2, 2) - ops.entry(P, 0, 2) ** 2)


def measurement_model(ops, target_xy, px, py, sigma_rad, gamma):
    """H (eq. 9) and the diagonal of R (eq. 7) at a target position and platforms."""
    tx, ty = target_xy
    H = bearing_jacobian(ops, tx, ty, px, py)
    r_var = bearing_variance(ops, tx, ty, px, py, sigma_rad, gamma)
    return H, r_var


def position_information(ops, tx, ty, px, py, sigma_rad: float, gamma: float):
    """``(Mxx, Mxy, Myy)``: the position block of ``H^T R^-1 H`` (eqs. 7, 9) for the
    bearings from ``px, py`` to ``(tx, ty)``, summed over the platforms (last axis), 1/m^2.

    Row i of H is ``[-dy, 0, dx, 0] / r^2`` and ``R_ii = sigma^2 r^gamma``, so
    ``h h^T / R_ii = a [[dy^2, -dx dy], [-dx dy, dx^2]]`` with ``a = 1/(sigma^2 r^(4+gamma))``.
    """
    dx = tx - px
    dy = ty - py
    r2 = dx * dx + dy * dy
    a = ops.power(r2, -(2.0 + gamma / 2.0)) * (1.0 / sigma_rad**2)
    a_dx = a * dx
    return ops.sum_last(a * dy * dy), -ops.sum_last(a_dx * dy), ops.sum_last(a_dx * dx)


def information_update(ops, P, mxx, mxy, myy):
    """Eq. 8d in information form: ``P - U M (I + C M)^-1 U^T`` with ``U = P E^T``
    and ``C = E P E^T`` the position block (push-through identity on eqs. 8d, 8f)."""
    c00, c02, c22 = ops.entry(P, 0, 0), ops.entry(P, 0, 2), ops.entry(P, 2, 2)
    n00, n01 = 1.0 + c00 * mxx + c02 * mxy, c00 * mxy + c02 * myy  # N = I + C M
    n10, n11 = c02 * mxx + c22 * mxy, 1.0 + c02 * mxy + c22 * myy
    det = n00 * n11 - n01 * n10
    w00 = (mxx * n11 - mxy * n10) / det  # W = M N^-1 (symmetric)
    w01 = (mxy * n00 - mxx * n01) / det
    w11 = (myy * n00 - mxy * n01) / det
    U = ops.position_columns(P)
    return P - ops.matmul(ops.matmul(U, ops.sym2(w00, w01, w11)), ops.transpose(U))


def one_step_covariance(ops, P_prior, target_xy, px, py, F, Q, sigma_rad, gamma):
    """``P_{k|k-1} -> P_{k+1|k}`` (eqs. 8b, 8d, 8f) for bearings taken from ``px, py``.

    H and R are evaluated at ``target_xy`` (in the planners, the predicted
    target position).  Information form: the planners' map.
    """
    tx, ty = target_xy
    information = position_information(ops, tx, ty, px, py, sigma_rad, gamma)
    return predict_covariance(ops, information_update(ops, P_prior, *information), F, Q)


def predicted_position_mse(P, F, Q, mxx, mxy, myy) -> np.ndarray:
    """Eq. 15, ``tr_pos P_{k+1|k}``, from a prior ``P`` (4x4, NumPy) and the position
    information ``(Mxx, Mxy, Myy)`` of ``position_information`` (any batch shape):
    the trace of ``one_step_covariance`` in closed form.

    With ``C = L L^T``, ``A = E F U`` and ``M~ = L^T M L``:
    ``tr_pos P_{k+1|k} = J_inf + tr(S (I + M~)^-1)`` with ``S = L^-1 A^T A L^-T``
    and ``J_inf = tr_pos(F P F^T + Q) - tr S`` (the MSE if the position were
    known).  ``I + M~ = [[p, q], [q, r]]`` and ``tr(S adj(I + M~))`` are affine
    in M, so a batch costs a few array operations.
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
    # M~ entries and tr(S adj(I + M~)) - tr S as linear forms in (Mxx, Mxy, Myy)
    m00 = (l00 * l00, 2.0 * l00 * l10, l10 * l10)
    m01 = (0.0, l11 * l00, l11 * l10)
    m11 = (0.0, 0.0, l11 * l11)
    num = tuple(s11 * u - 2.0 * s01 * v + s00 * w for u, v, w in zip(m00, m01, m11))
    pqrn = np.stack([mxx, mxy, myy], axis=-1) @ np.array([m00, m01, m11, num]).T
    p, q, r = 1.0 + pqrn[..., 0], pqrn[..., 1], 1.0 + pqrn[..., 2]
    return j_inf + (s00 + s11 + pqrn[..., 3]) / (p * r - q * q)
