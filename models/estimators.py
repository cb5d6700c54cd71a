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

``Estimator`` is this interface as a protocol; an estimator declares its options in an
``Options`` dataclass with ``models.options.option`` and ``make_estimator`` checks
what a user gives with ``models.options.make_options`` (``aoa-compare estimators``
lists them).

Every estimator assumes the paper's model: nearly constant velocity with the
scenario's ``ekf_accel_var`` (eqs. 1-4) and bearings with the range-dependent
noise of eq. 7, its variance evaluated at the estimator's own mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from .bearings import bearings as bearing_model
from .bearings import wrap_angle
from .ekf import EKF, Belief
from .errors import InputError
from .options import make_options, option


class Estimator(Protocol):
    """What the closed loop asks of an estimator (batched over S runs in lockstep)."""

    name: ClassVar[str]
    description: ClassVar[str]

    def start(self, seeds) -> Any:
        """The state of ``len(seeds)`` runs before the first bearings (eq. 12)."""

    def update(self, state, bearings_rad, positions_m) -> Any:
        """The posterior state after ``bearings_rad`` (S, N) taken at ``positions_m`` (S, N, 2)."""

    def predict(self, state) -> Any:
        """The state one step ahead."""

    def belief(self, state) -> Belief:
        """The Gaussian belief ``(x (S, 4), P (S, 4, 4))`` the planners and the metrics see."""


class EKFEstimator(EKF):
    """The paper's extended Kalman filter (eqs. 8a-8f, 12); its state is its belief."""

    name = "ekf"
    description = "the paper's extended Kalman filter (eqs. 8a-8f, 12)"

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
    description = "unscented Kalman filter, scaled sigma points (van der Merwe 2004)"

    @dataclass(frozen=True)
    class Options:
        # beyond these bounds the weights overflow or the covariances stop being positive
        # definite (a kappa too low is refused below, by alpha^2 (4 + kappa) > 0)
        alpha: float = option(1.0, "spread of the sigma points", at_least=1e-3, at_most=10.0)
        beta: float = option(2.0, "prior knowledge of the distribution; 2 is optimal for a Gaussian", at_least=0.0,
                             at_most=100.0)
        kappa: float = option(0.0, "secondary scaling; alpha^2 (4 + kappa) must be positive", at_most=100.0)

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

    start = EKFEstimator.start
    belief = EKFEstimator.belief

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
    description = "range-parametrised bank of EKFs (Peach 1995), started from the scenario's prior"

    @dataclass(frozen=True)
    class Options:
        components: int = option(8, "filters in the bank", at_least=2, at_most=64)
        spread_sd: float = option(3.0, "the range interval, in prior standard deviations either side",
                                  at_least=0.01, at_most=100.0)

    def __init__(self, scenario, options=None):
        super().__init__(scenario)
        self.options = options or self.Options()  # bounds checked by make_estimator (make_options)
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


ESTIMATORS = {cls.name: cls for cls in (EKFEstimator, UKF, RangeBank)}
DEFAULT_ESTIMATOR = EKFEstimator.name


STONESOUP_PREFIX = "stonesoup-"  # Stone Soup's filters (models.stonesoup_*, the stonesoup extra)


def _stonesoup_estimators() -> dict:
    """Stone Soup's estimators by name (``models.stonesoup_kalman``, ``models.stonesoup_pf``),
    imported only now; ``ImportError`` where the extra is missing."""
    from .stonesoup_kalman import StoneSoupKalman, StoneSoupUnscented
    from .stonesoup_pf import StoneSoupParticle

    return {cls.name: cls for cls in (StoneSoupKalman, StoneSoupUnscented, StoneSoupParticle)}


def stonesoup_estimator_names() -> list[str]:
    """The Stone Soup estimators' names where the ``stonesoup`` extra is installed, else none."""
    try:
        return sorted(_stonesoup_estimators())
    except ImportError:
        return []


def _stonesoup_class(name: str):
    """The class of the Stone Soup estimator ``name``, imported only now; a one-line
    ``InputError`` where the extra is missing."""
    try:
        estimators = _stonesoup_estimators()
    except ImportError:
        raise InputError(f"estimator {name!r} needs Stone Soup: pip install -e '.[stonesoup]'") from None
    return estimators.get(name)


def make_estimator(name: str, scenario, **options):
    """The estimator registered as ``name``, for ``scenario``; a one-line ``InputError``
    for an unknown name or option."""
    problem = estimator_problem(name, options)
    if problem:
        raise InputError(problem)
    cls = estimator_class(name)
    return cls(scenario, make_options(f"estimator {name}", cls.Options, options))


def estimator_class(name):
    """The class registered as ``name`` (a Stone Soup one imported only now), or None; a
    one-line ``InputError`` for a ``stonesoup-*`` name where the extra is missing."""
    cls = ESTIMATORS.get(name) if isinstance(name, str) else None
    if cls is None and isinstance(name, str) and name.startswith(STONESOUP_PREFIX):
        cls = _stonesoup_class(name)
    return cls


def estimator_problem(name, options) -> str | None:
    """What is wrong with estimator ``name`` and its ``options`` (a dict), or None: an
    unknown name or option, a value of the wrong kind (``models.options.make_options``),
    or one outside its bounds (all three ``models.options.make_options``), or a choice
    outside the estimator's ``option_choices``.  Checked
    without a scenario, so a store's suite.json can be too."""
    try:
        cls = estimator_class(name)
    except InputError as exc:
        return str(exc)
    if cls is None:
        return (f"unknown estimator {name!r:.80} (one of: {', '.join(ESTIMATORS)}, "
                f"or {STONESOUP_PREFIX}ekf, -ukf, -pf with the stonesoup extra)")
    if not isinstance(options, dict):
        return f"estimator {name}: options must be a table, got {options!r:.80}"
    try:
        make_options(f"estimator {name}", cls.Options, options)
    except InputError as exc:
        return str(exc)
    choices = getattr(cls, "option_choices", {})
    for key, value in options.items():
        if key in choices and value not in choices[key]:
            return f"estimator {name}: {key} must be one of {', '.join(choices[key])}, got {value!r:.80}"
    return None
