"""Target motion: the nearly-constant-velocity model of paper eqs. 1-4.

State order is the paper's ``[x, xdot, y, ydot]`` in metres and m/s.
"""

from __future__ import annotations

import numpy as np

POSITION_INDEX = (0, 2)  # rows of x and y in the state vector


def transition_matrix(dt_s: float) -> np.ndarray:
    """F of eq. 2 for a time step of ``dt_s`` seconds."""
    block = np.array([[1.0, dt_s], [0.0, 1.0]])
    return np.kron(np.eye(2), block)


def acceleration_gain(dt_s: float) -> np.ndarray:
    """g with B = g g^T (eq. 4): how a piecewise-constant acceleration enters."""
    return np.array([dt_s**2 / 2.0, dt_s])


def process_noise(dt_s: float, accel_var_m2ps4) -> np.ndarray:
    """Q of eqs. 3-4 for acceleration variances ``(q^x, q^y)`` in m^2/s^4."""
    g = acceleration_gain(dt_s)
    b = np.outer(g, g)  # eq. 4
    qx, qy = np.broadcast_to(np.asarray(accel_var_m2ps4, dtype=float), (2,))
    q = np.zeros((4, 4))
    q[:2, :2] = qx * b  # eq. 3
    q[2:, 2:] = qy * b
    return q


def sample_process_noise(rng: np.random.Generator, dt_s: float, accel_var_m2ps4) -> np.ndarray:
    """One draw n_k ~ N(0, Q) of eq. 1, drawn as a random acceleration per axis.

    Q is singular (rank 2), so the draw is ``g * a`` with ``a ~ N(0, q)`` per
    axis, which has covariance exactly Q.  Always consumes two normals.
    """
    g = acceleration_gain(dt_s)
    a = rng.standard_normal(2) * np.sqrt(np.asarray(accel_var_m2ps4, dtype=float))
    return np.array([g[0] * a[0], g[1] * a[0], g[0] * a[1], g[1] * a[1]])
