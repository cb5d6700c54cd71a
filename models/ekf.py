"""The extended Kalman filter of paper eqs. 8a-8f and 12, for bearings only."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bearings import bearings as bearing_model
from .bearings import wrap_angle
from .covariance import joseph_update, measurement_model, predict_covariance
from .motion import POSITION_INDEX, process_noise, propagate, transition_matrix
from .ops import NUMPY


def read_only(value) -> np.ndarray:
    """A read-only float copy of ``value`` (nobody else holds a way to write it)."""
    arr = np.array(value, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Belief:
    """A Gaussian belief: mean ``x`` (4,) as ``[x, xdot, y, ydot]`` and covariance ``P`` (4, 4).

    A batch of beliefs (the closed loop runs seeds in lockstep) has leading
    axes: ``x`` (..., 4), ``P`` (..., 4, 4); the filter's methods take either.
    """

    x: np.ndarray
    P: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "x", read_only(self.x))
        object.__setattr__(self, "P", read_only(self.P))

    @property
    def position(self) -> np.ndarray:
        """The mean position ``[x, y]`` in metres (a read-only view)."""
        return self.x[..., POSITION_INDEX[0]::2]

    @property
    def velocity(self) -> np.ndarray:
        """The mean velocity ``[xdot, ydot]`` in m/s (a read-only view)."""
        return self.x[..., POSITION_INDEX[0] + 1::2]

    @property
    def position_covariance(self) -> np.ndarray:
        """The position block of P, ``[[P_xx, P_xy], [P_xy, P_yy]]`` (..., 2, 2), m^2."""
        return self.P[..., POSITION_INDEX[0]::2, POSITION_INDEX[0]::2]

    @property
    def position_mse(self) -> float:
        """Trace of the position block of P (the eq. 15 functional), m^2."""
        return float(self.P[0, 0] + self.P[2, 2])


class EKF:
    """The filter a scenario prescribes: F and Q from ``dt_s`` and ``ekf_accel_var``,
    bearing noise from ``bearing_sigma_rad`` and ``noise_exponent``.

    Methods are pure: they return a new ``Belief`` and keep no state.
    """

    def __init__(self, scenario):
        self.F = transition_matrix(scenario.dt_s)
        self.Q = process_noise(scenario.dt_s, scenario.ekf_accel_var)
        self.sigma_rad = scenario.bearing_sigma_rad
        self.gamma = scenario.noise_exponent
        self.initial = Belief(scenario.ekf_state0, scenario.ekf_cov0)  # eq. 12

    def predict(self, belief: Belief) -> Belief:
        """Eqs. 8a-8b: ``x_{k+1|k}, P_{k+1|k}``."""
        return Belief(propagate(self.F, belief.x), predict_covariance(NUMPY, belief.P, self.F, self.Q))

    def update(self, belief: Belief, bearings_rad, positions_m) -> Belief:
        """Eqs. 8c-8f with the Joseph form; the innovation is wrapped to [-pi, pi).

        H and R are evaluated at the prior mean (eqs. 9-10) and ``positions_m``
        (..., N, 2), the platforms that took ``bearings_rad`` (..., N).
        """
        positions_m = np.asarray(positions_m, dtype=float)
        H, r_var = self.measurement(belief.position, positions_m)
        innovation = wrap_angle(np.asarray(bearings_rad) - bearing_model(belief.position, positions_m))  # eq. 8e
        P, K = joseph_update(NUMPY, belief.P, H, r_var)  # eqs. 8d, 8f
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        return Belief(belief.x + np.matmul(K, innovation[..., None])[..., 0], P)  # eq. 8c

    def measurement(self, target_xy, positions_m):
        """H (eq. 9) and diag R (eq. 7) at ``target_xy`` (..., 2) for platforms at
        ``positions_m`` (..., N, 2)."""
        target_xy = np.asarray(target_xy, dtype=float)
        return measurement_model(NUMPY, (target_xy[..., :1], target_xy[..., 1:]),
                                 positions_m[..., 0], positions_m[..., 1], self.sigma_rad, self.gamma)
