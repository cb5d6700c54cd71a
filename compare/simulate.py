"""The closed loop of DESIGN.md: truth, bearings, EKF, planner, safety layer, motion."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from models import EKF, CostModel
from models.bearings import bearings
from models.bounds import geometry_bound, posterior_crlb
from models.covariance import measurement_model
from models.motion import sample_process_noise, transition_matrix
from models.ops import NUMPY
from models.safety import apply_safety, step_positions
from planners import FAILED, PlanRequest


@dataclass(eq=False)
class Run:
    """One closed-loop run of K steps (K+1 measurement times, k = 0..K).

    ``positions[k]`` took the bearings at time k; ``headings[k]`` is the
    heading flown into them (``headings[0]`` the scenario's initial heading).
    ``estimate[k], covariance[k]`` are ``x_{k|k}, P_{k|k}``; ``prior_mean[k]``
    is ``x_{k|k-1}``, the centre the safety layer kept ``positions[k]`` clear of.
    Per-step arrays of length K describe the plan made at step k.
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
    violated: np.ndarray  # (K, N) next position inside d_min of x_{k+1|k} after the clamp
    crlb: np.ndarray = field(default=None)  # (K+1,) posterior CRLB trace, m^2
    bound: np.ndarray = field(default=None)  # (K+1,) geometry bound, m^2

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


def _noise_streams(seed: int):
    """Separate streams for the truth and the bearings: every planner sees the
    same target truth and the same standard normals for a seed."""
    truth_seq, meas_seq = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(truth_seq), np.random.default_rng(meas_seq)


def _measure(rng, scenario, target_xy, positions, noise_scale):
    """Eq. 5: bearings with the range-dependent noise of eq. 7 at the true range."""
    _, r_var = measurement_model(NUMPY, target_xy, positions[:, 0], positions[:, 1],
                                 scenario.bearing_sigma_rad, scenario.noise_exponent)
    noise = rng.standard_normal(len(positions)) * np.sqrt(r_var)
    return bearings(target_xy, positions) + noise_scale * noise


def _checked_headings(plan, previous):
    """The plan's headings, or the previous ones (and FAILED) if they are unusable."""
    h = np.asarray(plan.headings_rad, dtype=float)
    if h.shape != previous.shape or not np.all(np.isfinite(h)):
        return previous, FAILED
    return h, plan.status


def simulate(scenario, planner, seed: int = 0, steps: int | None = None,
             noise_scale: float = 1.0) -> Run:
    """Run ``planner`` in closed loop on ``scenario`` for ``steps`` (default
    ``scenario.steps``) steps; a seed fixes the run exactly.

    ``noise_scale`` multiplies the bearing noise (0 gives noise-free bearings);
    the truth's process noise is that of the scenario.
    """
    K = scenario.steps if steps is None else int(steps)
    n = scenario.n_platforms
    truth_rng, meas_rng = _noise_streams(seed)
    ekf, cost = EKF(scenario), CostModel(scenario)
    F_true = transition_matrix(scenario.dt_s)
    planner.reset(scenario, seed=seed)

    out = {name: np.zeros(shape) for name, shape in [
        ("positions", (K + 1, n, 2)), ("headings", (K + 1, n)), ("truth", (K + 1, 4)),
        ("estimate", (K + 1, 4)), ("covariance", (K + 1, 4, 4)), ("prior_mean", (K + 1, 4)),
        ("plan_time_s", (K,)), ("objective", (K,)),
    ]}
    flags = {name: np.zeros((K, n), dtype=bool) for name in ("rotated", "clamped", "recovered", "violated")}
    statuses, diagnostics = [], []

    x = np.array(scenario.target_state0, dtype=float)
    positions = np.array(scenario.platform_positions0, dtype=float)
    headings = np.array(scenario.platform_headings0, dtype=float)
    prior = ekf.initial
    for k in range(K + 1):
        out["truth"][k], out["positions"][k], out["headings"][k] = x, positions, headings
        out["prior_mean"][k] = prior.x
        z = _measure(meas_rng, scenario, (x[0], x[2]), positions, noise_scale)
        posterior = ekf.update(prior, z, positions)
        out["estimate"][k], out["covariance"][k] = posterior.x, posterior.P
        if k == K:
            break
        predicted = ekf.predict(posterior)
        request = PlanRequest(k, prior, posterior, positions, headings, scenario, cost)
        start = time.perf_counter()
        plan = planner.plan(request)
        out["plan_time_s"][k] = time.perf_counter() - start
        wanted, status = _checked_headings(plan, headings)
        statuses.append(status)
        diagnostics.append(plan.diagnostics)
        out["objective"][k] = plan.objective
        safety = apply_safety(positions, headings, wanted, predicted.position, scenario)
        for name in flags:
            flags[name][k] = getattr(safety, name)
        positions = step_positions(positions, safety.headings, scenario.speed_mps, scenario.dt_s)
        headings = safety.headings
        x = F_true @ x + sample_process_noise(truth_rng, scenario.dt_s, scenario.target_accel_var)
        prior = predicted

    run = Run(scenario.name, getattr(planner, "name", type(planner).__name__), seed,
              statuses=statuses, diagnostics=diagnostics, **out, **flags)
    run.crlb = posterior_crlb(scenario, run.truth, run.positions)
    run.bound = geometry_bound(scenario, run.truth)
    return run
