"""Estimators behind one interface: the paper's EKF, an unscented filter and a
range-parametrised bank of EKFs, chosen by name.

An estimator is a pure object built from a scenario.  Its state is whatever it
needs between steps (the EKF's is its ``Belief``; the bank's, its components and
weights), for a batch of runs in lockstep (leading axis S):

* ``start(seeds, means=None)``: the state of S runs (one seed each) before the
  first bearings (the scenario's prior, eq. 12, centred on ``means`` (S, 4) when
  given: the per-run initial means of ``prior_mean = "drawn"``, else on
  ``ekf_state0``); an estimator that draws random numbers must draw them from a
  stream of its own run's seed, so that a run is the same whatever else is in
  its batch;
* ``update(state, bearings_rad (S, N), positions_m (S, N, 2))``: the posterior state;
* ``predict(state)``: the state one step ahead;
* ``belief(state)``: the Gaussian belief ``(x (S, 4), P (S, 4, 4))`` the planners and
  the metrics see.

Every estimator assumes the paper's model: nearly constant velocity with the
scenario's ``ekf_accel_var`` (eqs. 1-4) and bearings with the range-dependent
noise of eq. 7, its variance evaluated at the estimator's own mean.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .bearings import bearings as bearing_model
from .bearings import wrap_angle
from .ekf import EKF, Belief
from .errors import InputError


class PaperEKF(EKF):
    """The paper's extended Kalman filter (eqs. 8a-8f, 12); its state is its belief."""

    name = "ekf"

    @dataclass(frozen=True)
    class Options:
        pass

    def __init__(self, scenario, options=None):
        super().__init__(scenario)

    def start(self, seeds, means=None) -> Belief:
        runs = len(seeds)
        x = np.repeat(self.initial.x[None], runs, axis=0) if means is None else np.array(means, dtype=float)
        return Belief(x, np.repeat(self.initial.P[None], runs, axis=0))

    def belief(self, state: Belief) -> Belief:
        return state


class UKF(EKF):
    """An unscented Kalman filter (Julier and Uhlmann 2004) with the scaled sigma points
    of van der Merwe (2004): ``2n + 1`` points, ``lambda = alpha^2 (n + kappa) - n``.

    The prediction is the model's, linear, so it is the EKF's exactly.  The update
    draws sigma points from the predicted belief, takes their bearings, and forms the
    bearings' mean as a reference bearing (the centre point's) plus the weighted mean
    of the wrapped differences, so that a spread across +-pi averages correctly.
    R is evaluated at the prior mean (eq. 7).  Assumes a Gaussian belief whose sigma
    points stay off the platforms.
    """

    name = "ukf"

    @dataclass(frozen=True)
    class Options:
        alpha: float = 1.0  # spread of the sigma points
        beta: float = 2.0  # 2 is optimal for a Gaussian prior
        kappa: float = 0.0

    def __init__(self, scenario, options=None):
        super().__init__(scenario)
        self.options = options or self.Options()
        n, o = 4, self.options
        lam = o.alpha**2 * (n + o.kappa) - n
        if not n + lam > 0:
            raise InputError(f"estimator ukf: alpha^2 (4 + kappa) must be positive, got alpha={o.alpha}, "
                             f"kappa={o.kappa}")
        self.scale = n + lam
        self.wm = np.full(2 * n + 1, 0.5 / self.scale)
        self.wc = self.wm.copy()
        self.wm[0] = lam / self.scale
        self.wc[0] = lam / self.scale + (1.0 - o.alpha**2 + o.beta)

    start = PaperEKF.start
    belief = PaperEKF.belief

    def sigma_points(self, belief: Belief) -> np.ndarray:
        """(S, 9, 4): the mean, then ``mean +- columns of chol((n + lambda) P)``."""
        L = np.linalg.cholesky(self.scale * belief.P)  # (S, 4, 4), lower
        cols = np.swapaxes(L, -1, -2)  # row k is column k of L
        x = belief.x[..., None, :]
        return np.concatenate([x, x + cols, x - cols], axis=-2)

    def update(self, belief: Belief, bearings_rad, positions_m) -> Belief:
        positions_m = np.asarray(positions_m, dtype=float)
        chi = self.sigma_points(belief)  # (S, 9, 4)
        Z = bearing_model(chi[..., [0, 2]], positions_m[..., None, :, :])  # (S, 9, N)
        dz = wrap_angle(Z - Z[..., :1, :])
        z_mean = Z[..., 0, :] + np.einsum("i,...in->...n", self.wm, dz)
        rz = wrap_angle(Z - z_mean[..., None, :])  # (S, 9, N)
        rx = chi - belief.x[..., None, :]
        _, r_var = self.measurement(belief.position, positions_m)
        Pzz = np.einsum("i,...im,...in->...mn", self.wc, rz, rz) + _diag(r_var)
        Pxz = np.einsum("i,...ia,...in->...an", self.wc, rx, rz)
        K = np.swapaxes(np.linalg.solve(Pzz, np.swapaxes(Pxz, -1, -2)), -1, -2)  # Pxz Pzz^-1
        innovation = wrap_angle(np.asarray(bearings_rad, dtype=float) - z_mean)
        x = belief.x + np.einsum("...an,...n->...a", K, innovation)
        P = belief.P - np.einsum("...am,...mn,...bn->...ab", K, Pzz, K)
        return Belief(x, 0.5 * (P + np.swapaxes(P, -1, -2)))


@dataclass(frozen=True, eq=False)
class BankState:
    """The components of a range-parametrised bank for S runs: means (S, M, 4),
    covariances (S, M, 4, 4) and log weights (S, M), normalised."""

    x: np.ndarray
    P: np.ndarray
    log_w: np.ndarray


class RangeBank(EKF):
    """A range-parametrised bank of EKFs, after Peach, "Bearings-only tracking using a
    set of range-parameterised extended Kalman filters", IEE Proc. Control Theory
    Appl. 142(1), 1995.

    ``components`` EKFs cover the prior's range interval seen from the platforms'
    starting centroid, ``[r0 - spread sd, r0 + spread sd]`` (floored at d_min), in
    geometrically growing subintervals: component j has range ``r_j`` and a range
    standard deviation proportional to it (Peach's constant coefficient of
    variation), a cross-range spread that grows with ``r_j`` like a bearing's, and
    the prior's velocity.  The initial weights follow the prior's density along the
    line of sight.  Each component is the paper's EKF; the weights are multiplied
    by each component's measurement likelihood.  Where Peach initialises the bank
    from the first bearing, this bank starts from the scenario's prior, so every
    estimator starts from the same information.  The belief out is the mixture's
    mean and covariance.
    """

    name = "rp-ekf"

    @dataclass(frozen=True)
    class Options:
        components: int = 8  # filters in the bank
        spread_sd: float = 3.0  # the range interval, in prior standard deviations either side

    def __init__(self, scenario, options=None):
        super().__init__(scenario)
        self.options = options or self.Options()
        if isinstance(self.options.components, bool) or not isinstance(self.options.components, int) \
                or not 2 <= self.options.components <= 64:
            raise InputError(f"estimator rp-ekf: components must be a whole number in 2..64, "
                             f"got {self.options.components!r}")
        if not (math.isfinite(self.options.spread_sd) and self.options.spread_sd > 0):
            raise InputError(f"estimator rp-ekf: spread_sd must be positive, got {self.options.spread_sd!r}")
        self._scenario = scenario  # the bank's layout about another mean (start)
        self.components = _bank(scenario, self.initial, self.options)

    def start(self, seeds, means=None) -> BankState:
        runs = len(seeds)
        if means is None:
            x, P, log_w = self.components
            return BankState(np.repeat(x[None], runs, 0), np.repeat(P[None], runs, 0),
                             np.repeat(log_w[None], runs, 0))
        # a bank of its own about each run's initial mean, laid out as about ekf_state0
        banks = [_bank(self._scenario, Belief(np.asarray(m, dtype=float), self.initial.P), self.options)
                 for m in means]
        return BankState(*(np.stack(parts) for parts in zip(*banks)))

    def update(self, state: BankState, bearings_rad, positions_m) -> BankState:
        positions_m = np.asarray(positions_m, dtype=float)[..., None, :, :]  # against every component
        z = np.asarray(bearings_rad, dtype=float)[..., None, :]
        prior = Belief(state.x, state.P)
        H, r_var = self.measurement(prior.position, positions_m)
        innovation = wrap_angle(z - bearing_model(prior.position, positions_m))
        S = np.matmul(np.matmul(H, state.P), np.swapaxes(H, -1, -2)) + _diag(r_var)
        post = EKF.update(self, prior, np.broadcast_to(z, innovation.shape), positions_m)
        log_w = state.log_w + _log_normal(innovation, S)
        return BankState(post.x, post.P, log_w - _log_sum_exp(log_w)[..., None])

    def predict(self, state: BankState) -> BankState:
        ahead = EKF.predict(self, Belief(state.x, state.P))
        return BankState(ahead.x, ahead.P, state.log_w)

    def belief(self, state: BankState) -> Belief:
        w = np.exp(state.log_w)
        mean = np.einsum("...j,...ja->...a", w, state.x)
        d = state.x - mean[..., None, :]
        P = np.einsum("...j,...jab->...ab", w, state.P + d[..., :, None] * d[..., None, :])
        return Belief(mean, 0.5 * (P + np.swapaxes(P, -1, -2)))


def _diag(v):
    return v[..., :, None] * np.eye(v.shape[-1])


def _log_normal(r, S):
    """log N(r; 0, S) for residuals r (..., N) and covariances S (..., N, N)."""
    _, logdet = np.linalg.slogdet(S)
    maha = np.einsum("...n,...n->...", r, np.linalg.solve(S, r[..., None])[..., 0])
    return -0.5 * (maha + logdet + r.shape[-1] * math.log(2.0 * math.pi))


def _log_sum_exp(a):
    top = a.max(axis=-1)
    return top + np.log(np.exp(a - top[..., None]).sum(axis=-1))


def _bank(scenario, prior: Belief, options) -> tuple:
    """Component means (M, 4), covariances (M, 4, 4) and log weights (M,) of the bank."""
    M = options.components
    centre = scenario.platform_positions0.mean(axis=0)
    d = prior.position - centre
    r0 = float(np.hypot(*d))
    u = d / r0 if r0 > 0 else np.array([1.0, 0.0])
    v = np.array([-u[1], u[0]])
    P_pos = prior.P[np.ix_([0, 2], [0, 2])]
    sd_r, var_across = float(np.sqrt(u @ P_pos @ u)), float(v @ P_pos @ v)
    r_min = max(r0 - options.spread_sd * sd_r, scenario.d_min_m, 1.0)
    r_max = max(r0 + options.spread_sd * sd_r, 1.01 * r_min)
    rho = (r_max / r_min) ** (1.0 / M)
    r = r_min * rho ** (np.arange(M) + 0.5)
    cv = 2.0 * (rho - 1.0) / (math.sqrt(12.0) * (rho + 1.0))  # Peach's coefficient of variation
    x = np.repeat(prior.x[None], M, axis=0)
    x[:, [0, 2]] = centre + r[:, None] * u
    P = np.repeat(prior.P[None], M, axis=0)
    P[:, [[0], [2]], [[0, 2]]] = 0.0  # the position block, rebuilt per component
    P[:, 0::2, 1::2] = P[:, 1::2, 0::2] = 0.0  # position and velocity apart
    pos = (cv * r)[:, None, None] ** 2 * np.outer(u, u) + (var_across * (r / r0) ** 2)[:, None, None] * np.outer(v, v)
    P[:, [[0], [2]], [[0, 2]]] = pos
    log_w = -0.5 * ((r - r0) / sd_r) ** 2 + np.log(r)  # the prior's density times the width
    return x, P, log_w - _log_sum_exp(log_w)


ESTIMATORS = {cls.name: cls for cls in (PaperEKF, UKF, RangeBank)}
DEFAULT_ESTIMATOR = PaperEKF.name


def make_estimator(name: str, scenario, **options):
    """The estimator registered as ``name``, for ``scenario``; a one-line ``InputError``
    for an unknown name or option."""
    cls = ESTIMATORS.get(name)
    if cls is None:
        raise InputError(f"unknown estimator {name!r} (one of: {', '.join(ESTIMATORS)})")
    known = {f.name for f in dataclasses.fields(cls.Options)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(f"estimator {name}: unknown option {unknown[0]!r} "
                         f"(options: {', '.join(sorted(known)) or 'none'})")
    for f in dataclasses.fields(cls.Options):
        if f.name in options and not _number_like(options[f.name], f.default):
            raise InputError(f"estimator {name}: option {f.name} must be {type(f.default).__name__}, "
                             f"got {options[f.name]!r}")
    return cls(scenario, cls.Options(**options))


def _number_like(value, default) -> bool:
    """Whether ``value`` may stand for an option whose default is ``default`` (a whole
    number for an int; any finite real for a float)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return isinstance(value, int) if isinstance(default, int) else math.isfinite(value)
