"""The shared cost model: the predicted MSE of eq. 15 plus the threat penalty of eq. 26.

Each term is written once over an array namespace (``models.ops``), so the
greedy planner evaluates it on a NumPy batch of candidate positions and an
optimiser evaluates the very same code on CasADi symbols.
"""

from __future__ import annotations

import numpy as np

from .covariance import (one_step_covariance, position_information, position_logdet, position_mse,
                         predict_covariance, predicted_position_mse)
from .ekf import read_only
from .motion import process_noise, transition_matrix
from .ops import NUMPY, casadi_ops

# What the one-step cost measures of P_{k+1|k}: eq. 15's trace of the position block
# (the paper's), or the log-determinant of that block (D-optimality, -log det of the
# position information: Dogancay 2012's criterion).
MSE, LOGDET = "mse", "logdet"
OBJECTIVES = (MSE, LOGDET)


class CostModel:
    """``J_c(pi_k) = J(pi_k) + w * sum_ij 1 / (1 - exp(-|p_j - c_i|^2 / kappa_i))``.

    ``J`` is eq. 15 computed with the filter's model (F, Q from the EKF's
    acceleration variances); ``w = threat_weight_m2`` turns the dimensionless
    penalty of eq. 26 into m^2 (the paper works in km, so its weight is 1 km^2).
    """

    def __init__(self, scenario):
        self.n_platforms = scenario.n_platforms
        self.F = read_only(transition_matrix(scenario.dt_s))  # read-only: a planner cannot change them
        self.Q = read_only(process_noise(scenario.dt_s, scenario.ekf_accel_var))
        self.sigma_rad = scenario.bearing_sigma_rad
        self.gamma = scenario.noise_exponent
        self.threat_weight_m2 = scenario.threat_weight_m2
        self.threats = tuple((t.center_m[0], t.center_m[1], t.kappa_m2) for t in scenario.threats)
        self._casadi_greedy = {}  # objective -> CasADi Function, built on first use

    # ------------------------------------------------------------ terms

    def next_covariance(self, ops, P_prior, target_xy, px, py):
        """``P_{k+1|k}`` from ``P_{k|k-1}`` with bearings taken at ``px, py`` (eqs. 8b-8f)."""
        return one_step_covariance(ops, P_prior, target_xy, px, py, self.F, self.Q,
                                   self.sigma_rad, self.gamma)

    def threat_term(self, ops, px, py):
        """Eq. 26 penalty times ``threat_weight_m2``, summed over threats and platforms."""
        total = 0.0
        for cx, cy, kappa in self.threats:
            d2 = (px - cx) ** 2 + (py - cy) ** 2
            # 1 / (1 - exp(-d2/kappa)) = -1 / expm1(-d2/kappa), accurate near the threat
            total = total + ops.sum_last(-1.0 / ops.expm1(d2 * (-1.0 / kappa)))
        return self.threat_weight_m2 * total

    def tracking_term(self, ops, P_prior, target_xy, px, py, objective: str = MSE):
        """The one-step cost of ``P_{k+1|k}`` (``next_covariance``): eq. 15 for ``"mse"``
        (m^2), the position block's log-determinant for ``"logdet"`` (log m^4)."""
        P = self.next_covariance(ops, P_prior, target_xy, px, py)
        return position_mse(ops, P) if objective == MSE else position_logdet(ops, P)

    def greedy_cost(self, ops, P_prior, target_xy, px, py, objective: str = MSE, threat_scale=1.0):
        """The paper's ``J_c`` at platform coordinates ``px, py`` (eq. 26 with eq. 15), or
        with ``objective = "logdet"`` the log-determinant in place of eq. 15 and the
        threat term divided by ``threat_scale`` (m^2: the current MSE, so that the penalty
        weighs against a relative change of the information as eq. 26's weighs against
        ``J``; docs/deviations.md)."""
        return (self.tracking_term(ops, P_prior, target_xy, px, py, objective)
                + self.threat_term(ops, px, py) / threat_scale)

    def horizon_stages(self, ops, posterior_P, posterior_x, steps, objective: str = "mse"):
        """Stage values of a plan: for each planned step j = 1..H with platform
        coordinates ``steps[j-1] = (px, py)``, the predicted covariance after the
        bearings taken there, ``P_{k+j+1|k+j}``, rolled forward from ``P_{k|k}``
        with H and R at the predicted target positions ``F^j x_{k|k}``.

        ``objective="mse"`` gives ``tr_pos`` (eq. 15, m^2) of each; ``"logdet"``
        gives the log-determinant of its position block (D-optimality).
        """
        x = posterior_x
        P = predict_covariance(ops, posterior_P, self.F, self.Q)  # P_{k+1|k}
        values = []
        for px, py in steps:
            x = ops.matmul(self.F, x)  # x_{k+j|k}
            P = self.next_covariance(ops, P, (x[0], x[2]), px, py)  # P_{k+j+1|k+j}
            values.append(position_mse(ops, P) if objective == MSE else position_logdet(ops, P))
        return values

    def plan_threat_excess(self, ops, steps):
        """Eq. 26 (times the weight) summed over a plan's steps ``(px, py)``, less its
        far-field value of 1 per threat, platform and step: the same gradient, and
        near 0 away from the threats, so that a scaled objective stays near 1."""
        floor = self.threat_weight_m2 * len(self.threats) * self.n_platforms * len(steps)
        return sum(self.threat_term(ops, px, py) for px, py in steps) - floor

    @staticmethod
    def predicted_mse(predicted) -> float:
        """``tr_pos P_{k+1|k}`` (m^2) of the predicted belief (``PlanRequest.predicted``): the
        planners' objective scale, never below 1e-12."""
        return max(float(predicted.P[0, 0] + predicted.P[2, 2]), 1e-12)

    # ------------------------------------------------------------ numpy entry points

    def greedy_costs(self, prior, positions_m, objective: str = MSE, threat_scale=1.0) -> np.ndarray:
        """``J_c`` (``greedy_cost``) for each candidate in ``positions_m`` (..., N, 2), from
        the prior belief.

        One array computation for the whole batch (eq. 15 in the closed information
        form of ``predicted_position_mse``); returns shape (...).
        """
        positions_m = np.asarray(positions_m, dtype=float)
        px, py = np.ascontiguousarray(positions_m[..., 0]), np.ascontiguousarray(positions_m[..., 1])
        return self.greedy_costs_xy(prior, px, py, objective, threat_scale)

    def greedy_costs_xy(self, prior, px, py, objective: str = MSE, threat_scale=1.0) -> np.ndarray:
        """``greedy_costs`` with the candidates' coordinates given apart, (..., N) each."""
        cost = self.tracking_costs_xy(prior, px, py, objective)
        if self.threats:
            cost = cost + self.threat_term(NUMPY, px, py) / threat_scale
        return cost

    def tracking_costs_xy(self, prior, px, py, objective: str = MSE) -> np.ndarray:
        """``tracking_term`` alone (eq. 15, ``J`` without the threat penalty, or the
        log-determinant) for candidates (..., N) each."""
        if objective != MSE:
            return self.tracking_term(NUMPY, prior.P, tuple(prior.position.tolist()), px, py, objective)
        tx, ty = prior.position.tolist()
        information = position_information(NUMPY, tx, ty, px, py, self.sigma_rad, self.gamma)
        return predicted_position_mse(prior.P, self.F, self.Q, *information)  # eq. 15

    def keep_out_margin(self, px, py) -> np.ndarray:
        """The least ``|p - c_i|^2 / kappa_i`` over the threats at each platform position
        (..., N): below 1 inside a keep-out circle, the smaller the deeper; inf without threats."""
        margin = np.full(np.shape(px), np.inf)
        for cx, cy, kappa in self.threats:
            margin = np.minimum(margin, ((px - cx) ** 2 + (py - cy) ** 2) / kappa)
        return margin

    def inside_keep_out(self, px, py) -> np.ndarray:
        """Whether some platform of each candidate (..., N) is strictly inside some threat's
        keep-out circle (``keep_out_margin`` below 1), (...,) bool; all False without threats."""
        return (self.keep_out_margin(px, py) < 1.0).any(axis=-1)

    def keep_out_costs(self, prior, positions_m) -> np.ndarray:
        """``J`` (eq. 15) for each candidate in ``positions_m`` (..., N, 2), with the
        threats as keep-out circles instead of eq. 26: ``inf`` where a platform is inside
        one (``inside_keep_out``); shape (...)."""
        positions_m = np.asarray(positions_m, dtype=float)
        px, py = np.ascontiguousarray(positions_m[..., 0]), np.ascontiguousarray(positions_m[..., 1])
        return np.where(self.inside_keep_out(px, py), np.inf, self.tracking_costs_xy(prior, px, py))

    # ------------------------------------------------------------ casadi entry points

    def casadi_greedy(self, objective: str = MSE):
        """A CasADi Function ``(p[2N], x[4], P[4x4], scale) -> (J_c, dJ_c/dp)`` of
        ``greedy_cost`` (``scale`` its ``threat_scale``), built once per objective.

        ``p`` stacks the platforms as ``[x_1, y_1, x_2, y_2, ...]``, the order of eq. 19.
        """
        if objective not in self._casadi_greedy:
            import casadi as ca

            ops = casadi_ops()
            n = self.n_platforms
            p = ca.SX.sym("p", 2 * n)
            x = ca.SX.sym("x", 4)
            P = ca.SX.sym("P", 4, 4)
            scale = ca.SX.sym("scale")
            px, py = p[0::2], p[1::2]
            J = self.greedy_cost(ops, P, (x[0], x[2]), px, py, objective, scale)
            self._casadi_greedy[objective] = ca.Function("greedy_cost", [p, x, P, scale], [J, ca.gradient(J, p)],
                                                         ["p", "x", "P", "scale"], ["J", "grad"])
        return self._casadi_greedy[objective]

    def greedy_gradient(self, prior, positions_m, objective: str = MSE, threat_scale=1.0) -> np.ndarray:
        """The exact gradient ``dJ_c/dp`` (N, 2) by CasADi's automatic differentiation."""
        f = self.casadi_greedy(objective)
        _, grad = f(np.asarray(positions_m, dtype=float).reshape(-1), prior.x, prior.P, threat_scale)
        return np.asarray(grad).reshape(-1, 2)
