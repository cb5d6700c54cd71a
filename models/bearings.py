"""Bearings (eq. 6), their Jacobian (eq. 9) and the range-dependent noise (eq. 7).

Functions taking ``ops`` first are written once for NumPy and CasADi (see
``models.ops``).  Geometry is passed as the target's ``tx, ty`` and the
platforms' ``px, py`` coordinates in metres; with NumPy these broadcast, so a
batch of candidate platform positions costs one call.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle_rad):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def bearings(target_xy_m, positions_m) -> np.ndarray:
    """h of eq. 6: bearing of the target from each platform, radians.

    ``target_xy_m`` is (..., 2) and ``positions_m`` is (..., N, 2).
    """
    d = np.asarray(target_xy_m)[..., None, :] - np.asarray(positions_m)
    return np.arctan2(d[..., 1], d[..., 0])


def bearing_jacobian(ops, tx, ty, px, py):
    """H of eq. 9: the N x 4 Jacobian of the bearings with respect to the state.

    Rows are ``[-dy/r^2, 0, dx/r^2, 0]`` with ``(dx, dy)`` the target position
    minus the platform position (eq. 10).
    """
    dx = tx - px
    dy = ty - py
    r2 = dx * dx + dy * dy
    zero = ops.zeros_like(dx)
    return ops.columns([-dy / r2, zero, dx / r2, zero])


def bearing_variance(ops, tx, ty, px, py, sigma_rad: float, gamma: float):
    """Diagonal of R in eq. 7: ``sigma_b^2 * range_m^gamma`` per platform (eq. 7b)."""
    dx = tx - px
    dy = ty - py
    r2 = dx * dx + dy * dy
    return sigma_rad**2 * ops.power(r2, gamma / 2.0)
