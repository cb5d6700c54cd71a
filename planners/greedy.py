"""The paper's greedy steering: normalised finite-difference gradient descent (eqs. 16-24)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from models import InputError
from models.cost import MSE, OBJECTIVES, CostModel
from models.scenario import keep_out_threats

from .base import OK, Plan, Planner, PlanRequest, option


# What a greedy plan's diagnostics say under a keep-out scenario: the circles were not kept.
KEEP_OUT_NOT_HONOURED = "eq. 26 penalty (keep-out not honoured)"


class GreedyPlanner(Planner):
    """Each platform heads down the gradient of ``J_c`` (eq. 26 with eq. 15) at its
    current position, with J evaluated from the filter's prior ``(x_{k|k-1},
    P_{k|k-1})``, H and R at the perturbed positions.

    ``gradient="fd"`` (default) is the paper's forward difference with step
    ``fd_step_m`` (eqs. 20-21); ``"exact"`` is CasADi's automatic derivative of
    the same cost.  Where a platform's gradient is zero its heading is kept.
    The safety layer is applied by the simulator, as for every planner.

    ``objective="mse"`` (default) is the paper's eq. 15.  ``"logdet"`` steps down
    the gradient of the log-determinant of the same predicted position covariance
    instead, the myopic D-optimal criterion of Dogancay (2012), with the threat
    penalty divided by the predicted MSE ``tr_pos P_{k+1|k}`` of the request (the
    same gradient step, the same safety layer; docs/deviations.md).

    Threats are always eq. 26's soft penalty: a gradient step has no way to keep a
    constraint, so under a scenario's ``threat_model = "keep-out"`` the greedy
    planner still flies the penalty and says so in every plan's diagnostics
    (``threats``: ``KEEP_OUT_NOT_HONOURED``); its exposure is counted as any
    planner's (docs/deviations.md).
    """

    name = "greedy"
    description = ("paper's normalised finite-difference gradient steering (eqs. 16-24); threats as eq. 26's "
                   "penalty only (it cannot keep a keep-out scenario's circles)")

    @dataclass(frozen=True)
    class Options:
        gradient: str = option("fd", '"fd" (the paper\'s finite differences, eqs. 20-22) or "exact" (CasADi AD)')
        objective: str = option(MSE, '"mse" (eq. 15, the paper\'s) or "logdet" (the predicted position '
                                     'covariance\'s log-determinant: D-optimal, Dogancay 2012)')

        def __post_init__(self):
            if self.gradient not in ("fd", "exact"):
                raise InputError(f"planner greedy: gradient must be 'fd' or 'exact', got {self.gradient!r}")
            if self.objective not in OBJECTIVES:
                raise InputError(f"planner greedy: objective must be one of {', '.join(OBJECTIVES)}, "
                                 f"got {self.objective!r}")

    def reset(self, scenario, seed: int = 0) -> None:
        n = scenario.n_platforms
        # the scenario asks for keep-out circles this planner cannot keep: said in every plan
        self._diagnostics = {"threats": KEEP_OUT_NOT_HONOURED} if keep_out_threats(scenario) else {}
        # row 0: pi_k; row i: pi_k + delta_i (eq. 21), coordinates ordered x_1, y_1, x_2, ...
        offsets = np.zeros((2 * n + 1, 2 * n))
        offsets[1:] = scenario.fd_step_m * np.eye(2 * n)
        # kept as (x or y, candidate, platform) so each coordinate is one contiguous array
        self._offsets = np.ascontiguousarray(offsets.reshape(2 * n + 1, n, 2).transpose(2, 0, 1))

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        cost, kind = request.cost, self.options.objective
        scale = 1.0 if kind == MSE else CostModel.predicted_mse(request.predicted)  # the threat term's, m^2
        if self.options.gradient == "fd":
            px, py = request.positions_m.T[:, None, :] + self._offsets
            J = cost.greedy_costs_xy(request.prior, px, py, kind, scale)
            descent = (J[0] - J[1:]).reshape(-1, 2)  # -alpha of eq. 22; 1/delta is absorbed (eq. 24)
            objective = J[0]
        else:
            descent = -cost.greedy_gradient(request.prior, request.positions_m, kind, scale)
            objective = float(cost.greedy_costs(request.prior, request.positions_m, kind, scale))
        # u_i = -v T alpha_i / |alpha_i| (eqs. 16-17, 23-24): only the direction matters
        headings = np.arctan2(descent[:, 1], descent[:, 0])
        if not descent.any(axis=1).all():  # a zero gradient keeps the previous heading
            headings = np.where(descent.any(axis=1), headings, request.headings_rad)
        return Plan(headings, OK, float(objective), iterations=1,
                    solve_time_s=time.perf_counter() - start, diagnostics=dict(self._diagnostics))
