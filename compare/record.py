"""One closed-loop run as the loop records it (``Run``): the paths, the beliefs, what
each plan said and cost, what the safety layer did, and the measures of the flown
paths that runs.csv carries (clearance, threat exposure)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models import CostModel
from models.ops import NUMPY


@dataclass(eq=False)
class Run:
    """One closed-loop run of K steps (K+1 measurement times, k = 0..K).

    ``positions[k]`` took the bearings at time k; ``headings[k]`` is the
    heading flown into them (``headings[0]`` the scenario's initial heading).
    ``estimate[k], covariance[k]`` are ``x_{k|k}, P_{k|k}``; ``prior_mean[k]``
    is ``x_{k|k-1}``, the centre the safety layer kept ``positions[k]`` clear of.
    Per-step arrays of length K describe the plan made at step k.  ``scenario`` is
    the scenario flown: its threats give the exposure of ``positions[k]``
    (``threats_inside``, ``min_threat_distance_m``, ``threat_penalty_m2``).
    """

    scenario_name: str
    planner_name: str
    seed: int
    positions: np.ndarray  # (K+1, N, 2) m
    headings: np.ndarray  # (K+1, N) rad
    truth: np.ndarray  # (K+1, 4)
    estimate: np.ndarray  # (K+1, 4)
    covariance: np.ndarray  # (K+1, 4, 4)
    prior_mean: np.ndarray  # (K+1, 4)
    plan_time_s: np.ndarray  # (K,) wall time of planner.plan
    statuses: list  # (K,) Plan.status
    diagnostics: list  # (K,) Plan.diagnostics (e.g. whether a clearance slack was used)
    objective: np.ndarray  # (K,)
    rotated: np.ndarray  # (K, N) clearance rotation by the safety layer
    clamped: np.ndarray  # (K, N) turn-rate clamp by the safety layer
    recovered: np.ndarray  # (K, N) clearance recovered within the turn limit by the safety layer
    averted: np.ndarray  # (K, N) a heading without a clear backup manoeuvre replaced ("viable" rule)
    violated: np.ndarray  # (K, N) next position inside the clearance radius about x_{k+1|k}, as flown
    scenario: object = field(default=None, repr=False)  # the Scenario flown (its threats, eq. 26)
    crlb: np.ndarray = field(default=None)  # (K+1,) posterior CRLB trace, m^2
    bound: np.ndarray = field(default=None)  # (K+1,) geometry bound, m^2
    plan_cpu_s: np.ndarray = field(default=None)  # (K,) CPU time of planner.plan on its own thread

    def slack_used(self) -> np.ndarray:
        """Whether each step's plan relaxed a clearance or keep-out row, as its diagnostics
        say (``slack_used``; False for a planner with no slack) (K,) bool."""
        return np.array([bool(d.get("slack_used", False)) if isinstance(d, dict) else False
                         for d in self.diagnostics], dtype=bool)

    @property
    def steps(self) -> int:
        return len(self.plan_time_s)

    @property
    def sq_err(self) -> np.ndarray:
        """Squared position error ``|x^_{k|k} - x_k|^2`` (K+1,), m^2."""
        d = self.estimate[:, [0, 2]] - self.truth[:, [0, 2]]
        return np.einsum("ki,ki->k", d, d)

    @property
    def mse_filter(self) -> np.ndarray:
        """The filter's own position MSE, ``tr_pos P_{k|k}`` (K+1,), m^2."""
        return self.covariance[:, 0, 0] + self.covariance[:, 2, 2]

    def clearance_true_m(self) -> np.ndarray:
        """Distance of each platform from the true target (K+1, N)."""
        return np.linalg.norm(self.positions - self.truth[:, None, [0, 2]], axis=-1)

    def clearance_est_m(self) -> np.ndarray:
        """Distance of each platform from ``x_{k|k-1}``, the centre it was kept clear of (K+1, N)."""
        return np.linalg.norm(self.positions - self.prior_mean[:, None, [0, 2]], axis=-1)

    def _threat_sq_distance_m2(self) -> np.ndarray:
        """``|p_j - c_i|^2`` of each platform j from each threat centre i (K+1, N, T), m^2."""
        centers_m = np.array([t.center_m for t in self.scenario.threats], dtype=float).reshape(-1, 2)
        d = self.positions[:, :, None, :] - centers_m[None, None]
        return np.einsum("knti,knti->knt", d, d)

    def threats_inside(self) -> np.ndarray:
        """How many platforms are strictly inside some threat's keep-out radius sqrt(kappa)
        at each time, ``|p_j - c_i|^2 < kappa_i`` for some i (K+1,) int; a platform inside
        several threats counts once; 0 without threats."""
        kappa_m2 = np.array([t.kappa_m2 for t in self.scenario.threats], dtype=float)
        inside = (self._threat_sq_distance_m2() < kappa_m2).any(axis=-1)  # (K+1, N)
        return inside.sum(axis=-1)

    def min_threat_distance_m(self) -> np.ndarray:
        """The least distance from any platform to any threat centre at each time (K+1,), m;
        NaN without threats (no distance to speak of)."""
        if not self.scenario.threats:
            return np.full(len(self.positions), np.nan)
        return np.sqrt(self._threat_sq_distance_m2().min(axis=(1, 2)))

    def threat_penalty_m2(self) -> np.ndarray:
        """The eq. 26 threat penalty of the positions flown at each time, summed over
        platforms and threats and times the scenario's weight, as the shared cost model
        computes it (``CostModel.threat_term``) (K+1,), m^2; 0 without threats."""
        px, py = self.positions[..., 0], self.positions[..., 1]
        penalty = CostModel(self.scenario).threat_term(NUMPY, px, py)  # a scalar 0 without threats
        return np.broadcast_to(np.asarray(penalty, dtype=float), (len(self.positions),)).copy()
