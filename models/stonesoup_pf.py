"""Stone Soup's particle filter behind our estimator interface (``stonesoup-pf``): its
predictor, updater, effective-sample-size resampler and move step on our model
(``models.stonesoup``), with a progressive update, every random number drawn from the
run's own stream (``estimator_stream(seed)``): a systematic resampler and a move step
that take their generator, never NumPy's global one.  Needs the ``stonesoup`` extra;
``models.estimators`` names it with the Kalman filters (``models.stonesoup_kalman``)."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import multivariate_normal
from stonesoup.base import Property
from stonesoup.functions import cholesky_eps
from stonesoup.predictor.particle import ParticlePredictor
from stonesoup.regulariser.base import Regulariser
from stonesoup.regulariser.particle import MCMCRegulariser
from stonesoup.resampler import Resampler
from stonesoup.resampler.particle import ESSResampler
from stonesoup.types.array import StateVector, StateVectors
from stonesoup.types.detection import Detection
from stonesoup.types.hypothesis import SingleHypothesis
from stonesoup.types.prediction import ParticleStatePrediction
from stonesoup.types.state import ParticleState
from stonesoup.updater.particle import ParticleUpdater

from .errors import InputError
from .options import option
from .stonesoup import (StoneSoupEstimator, bearings_log_likelihood, bearings_model, detection, estimator_stream,
                        initial_mean, timestamp)

MOVES = ("all-bearings", "stonesoup", "none")  # the move steps after a resampling (``move``)


class SeededSystematicResampler(Resampler):
    """Stone Soup's ``SystematicResampler`` drawing its one uniform from ``random_state``
    instead of NumPy's global generator (the same algorithm, line for line)."""

    random_state: np.random.RandomState = Property(doc="the run's generator")

    def resample(self, particles, nparts=None):
        if not isinstance(particles, ParticleState):
            particles = ParticleState(None, particle_list=particles)
        if nparts is None:
            nparts = len(particles)
        log_weights = particles.log_weight
        weight_order = np.argsort(log_weights, kind='stable')
        max_log_value = log_weights[weight_order[-1]]
        with np.errstate(divide='ignore'):
            cdf = np.log(np.cumsum(np.exp(log_weights[weight_order] - max_log_value)))
        cdf += max_log_value
        u_i = self.random_state.uniform(0, 1 / nparts)
        u_j = u_i + (1 / nparts) * np.arange(nparts)
        index = weight_order[np.searchsorted(cdf, np.log(u_j))]
        new_particles = particles[index]
        new_particles.log_weight = np.full((nparts, ), np.log(1 / nparts))
        return new_particles


class SeededMCMCRegulariser(MCMCRegulariser):
    """Stone Soup's ``MCMCRegulariser`` (a Metropolis-Hastings move with a Gaussian kernel
    of the optimal bandwidth after each resampling), drawing from ``random_state``
    instead of NumPy's global generator (the same algorithm and draws, in order)."""

    random_state: np.random.RandomState = Property(default=None, doc="the run's generator")

    def regularise(self, prior, posterior, **kwargs):
        if not isinstance(posterior, ParticleState) or not isinstance(prior, ParticleState):
            raise TypeError('Only ParticleState type is supported!')
        hypotheses = posterior.hypothesis if isinstance(posterior.hypothesis, Sequence) \
            else [posterior.hypothesis]
        detections = {hypothesis.measurement for hypothesis in hypotheses if hypothesis}
        if not detections:
            return posterior
        ndim = prior.state_vector.shape[0]
        nparticles = len(posterior)
        measurement_model = next(iter(detections)).measurement_model
        hopt = (4 / (ndim + 2)) ** (1 / (ndim + 4)) * nparticles ** (-1 / (ndim + 4))
        covar_est = posterior.covar
        moved = copy.copy(posterior)
        moved.state_vector = moved.state_vector + \
            hopt * cholesky_eps(covar_est) @ self.random_state.randn(ndim, nparticles)
        transitioned_prior = self._transition_prior(prior, posterior, **kwargs)
        kernel = multivariate_normal(cov=covar_est, allow_singular=True)  # Stone Soup's refuses a singular one
        move_likelihood = kernel.logpdf((moved.state_vector - transitioned_prior.state_vector).T)
        post_likelihood = kernel.logpdf((posterior.state_vector - transitioned_prior.state_vector).T)
        move_meas = [measurement_model.logpdf(d, moved) for d in detections]
        post_meas = [measurement_model.logpdf(d, posterior) for d in detections]
        best = np.argmax(np.sum(move_meas, axis=1))
        with np.errstate(invalid='ignore', over='ignore'):
            alpha = np.exp((move_meas[best] + move_likelihood) - (post_meas[best] + post_likelihood))
        index = alpha > self.random_state.uniform(size=nparticles)
        posterior = copy.copy(posterior)
        posterior.state_vector = copy.copy(posterior.state_vector)
        posterior.state_vector[:, index] = moved.state_vector[:, index]
        return posterior


@dataclass(frozen=True, eq=False)
class BearingHistory:
    """Everything a run's particles have been weighed with, as arrays: the prior
    (eq. 12: its mean and the inverse of its covariance's Cholesky factor, at step
    0); for each step 0..k so far, the bearings, the platforms' positions and the
    power of that step's likelihood weighed so far (1 once its update is done; less
    between the stages of a progressive update); and for each finished step, the
    cloud's mean and covariance after it.  ``then`` adds a stage, ``settled`` a
    finished step's cloud."""

    mean0: np.ndarray  # (4,)
    whiten0: np.ndarray  # (4, 4): L^-1 with L L' the prior covariance
    bearings_rad: np.ndarray  # (K, N)
    positions_m: np.ndarray  # (K, N, 2)
    powers: np.ndarray  # (K,)
    means: np.ndarray  # (K', 4), K' the finished steps
    covs: np.ndarray  # (K', 4, 4)

    @classmethod
    def prior(cls, mean0, cov0, platforms: int) -> BearingHistory:
        return cls(np.asarray(mean0, dtype=float), np.linalg.inv(np.linalg.cholesky(cov0)), np.zeros((0, platforms)),
                   np.zeros((0, platforms, 2)), np.zeros(0), np.zeros((0, 4)), np.zeros((0, 4, 4)))

    def then(self, step: int, bearings_rad, positions_m, power: float) -> BearingHistory:
        """The history with ``power`` more of step ``step``'s likelihood: a new row for a
        new step, else more power on the last one."""
        if step == len(self.powers) - 1:
            return dataclasses.replace(self, powers=np.append(self.powers[:-1], self.powers[-1] + power))
        if step != len(self.powers):
            raise ValueError(f"step {step} after {len(self.powers)} steps of history")
        return dataclasses.replace(self, bearings_rad=np.vstack([self.bearings_rad, [bearings_rad]]),
                                   positions_m=np.concatenate([self.positions_m, [positions_m]]),
                                   powers=np.append(self.powers, power))

    def settled(self, mean, cov) -> BearingHistory:
        """The history with the cloud's mean (4,) and covariance (4, 4) after the last step."""
        return dataclasses.replace(self, means=np.vstack([self.means, [mean]]),
                                   covs=np.concatenate([self.covs, [cov]]))


def all_bearings_log_target(x, history: BearingHistory, transition_matrix, sigma_rad: float, gamma: float,
                            window: int = 0, process_noise=None, chunk: int = 32) -> np.ndarray:
    """The log of the posterior of the states ``x`` (4, M) at the history's last step k,
    up to a constant, for a target moving by ``transition_matrix`` F: each state's
    step-j state is F^(j-k) x (F invertible, eq. 2), and each step's likelihood
    (eqs. 6-7, R at the state's own range) is taken to the power weighed so far.

    With ``window`` 0 (or k < ``window``), given the prior (eq. 12) at F^-k x and
    every bearing so far: the exact posterior without process noise.  Else given
    the last ``window`` steps' bearings and, for all before them, the cloud's
    Gaussian fit after step k - ``window`` carried on to k with ``process_noise``
    Q (eq. 3): N(x; F^w m, F^w C F^w' + sum_i F^i Q F^i').  Steps are taken
    ``chunk`` at a time to bound memory."""
    x = np.asarray(x, dtype=float)
    steps = len(history.powers)
    first = steps - window if window and steps > window else 0
    back, f_inv = np.empty((max(steps - first, 1), 4, 4)), np.linalg.inv(transition_matrix)
    back[-1] = np.eye(4)  # back[i] = F^(first + i - k)
    for j in range(len(back) - 2, -1, -1):
        back[j] = f_inv @ back[j + 1]
    log_target = np.zeros(x.shape[1])
    for lo in range(0, steps - first, chunk):
        hi = min(lo + chunk, steps - first)
        xy = np.einsum("jab,bm->jma", back[lo:hi][:, [0, 2]], x)  # (J, M, 2): the positions at those steps
        like = bearings_log_likelihood(xy, history.bearings_rad[first + lo:first + hi, None, :],
                                       history.positions_m[first + lo:first + hi, None], sigma_rad, gamma)  # (J, M)
        log_target += history.powers[first + lo:first + hi] @ like
    if first == 0:
        whiten, mean = history.whiten0 @ back[0], history.whiten0 @ history.mean0
    else:
        mean, cov = history.means[first - 1], history.covs[first - 1]
        for _ in range(window):  # eq. 3, w times
            mean, cov = transition_matrix @ mean, transition_matrix @ cov @ transition_matrix.T + process_noise
        whiten = np.linalg.inv(cholesky_eps(0.5 * (cov + cov.T), lower=True))
        mean = whiten @ mean
    white = np.einsum("ab,bm->am", whiten, x) - mean[:, None]
    return log_target - 0.5 * np.sum(white * white, axis=0)


class AllBearingsMove(Regulariser):
    """A resample-move step (Gilks and Berzuini 2001) whose target is the posterior
    given every bearing so far (``all_bearings_log_target``): ``steps`` random-walk
    Metropolis-Hastings moves of every particle at once, each proposing x + s L e
    (L the Cholesky factor of the cloud's covariance, s = 2.38 / 2, e standard normal)
    and accepting with the ratio of the targets, all drawn from ``random_state``.
    Exact without process noise; with it, the target leaves the process noise out (the
    posterior of a target that moves by F alone), or with a ``window`` only the
    window's.  Stone Soup's ``ParticleUpdater`` calls it after each resampling."""

    random_state: np.random.RandomState = Property(doc="the run's generator")
    history: BearingHistory = Property(doc="every bearing weighed so far, this stage's included")
    transition_matrix: np.ndarray = Property(doc="F of the filter's motion model")
    sigma_rad: float = Property(doc="bearing standard deviation at unit range (eq. 7)")
    noise_exponent: float = Property(doc="gamma of eq. 7")
    steps: int = Property(default=1, doc="Metropolis-Hastings moves per particle")
    window: int = Property(default=0, doc="steps of bearings weighed (0: all)")
    process_noise: np.ndarray = Property(default=None, doc="Q of the filter's motion model (with a window)")

    def log_target(self, x) -> np.ndarray:
        return all_bearings_log_target(x, self.history, self.transition_matrix, self.sigma_rad, self.noise_exponent,
                                       self.window, self.process_noise)

    def regularise(self, prior, posterior, **kwargs):
        x = np.array(posterior.state_vector, dtype=float)
        scale = 2.38 / math.sqrt(x.shape[0]) * cholesky_eps(np.asarray(posterior.covar, dtype=float), lower=True)
        log_target = self.log_target(x)
        for _ in range(self.steps):
            proposal = x + scale @ self.random_state.randn(*x.shape)
            proposed = self.log_target(proposal)
            with np.errstate(invalid="ignore"):
                accept = np.log(self.random_state.uniform(size=x.shape[1])) < proposed - log_target
            x[:, accept], log_target[accept] = proposal[:, accept], proposed[accept]
        moved = copy.copy(posterior)
        moved.state_vector = StateVectors(x)
        return moved


@dataclass(frozen=True, eq=False)
class ParticleRun:
    """One run's particle filter: its particles (a Stone Soup ``ParticleState``), its
    resampler (which holds its generator), its generator, its step and every bearing
    it has weighed."""

    particles: ParticleState
    resampler: ESSResampler
    random_state: np.random.RandomState
    step: int
    history: BearingHistory

    @property
    def state_vector(self):
        return self.particles.mean

    @property
    def covar(self):
        return self.particles.covar


class StoneSoupParticle(StoneSoupEstimator):
    """Stone Soup's particle filter: ``particles`` drawn from the prior (eq. 12),
    moved by its ``ParticlePredictor`` (our model, process noise drawn per particle),
    weighed by its ``ParticleUpdater`` with eq. 7's noise at each particle's own range,
    resampled systematically when the effective sample size falls below
    ``resample_below`` of the count, and then moved: by default (``move =
    "all-bearings"``) by ``move_steps`` Metropolis-Hastings moves whose target is the
    posterior given every bearing so far (``AllBearingsMove``; exact without process
    noise), with ``"stonesoup"`` by Stone Soup's own move step (``MCMCRegulariser``,
    which weighs the current bearings only), with ``"none"`` not at all.  Where one
    step's likelihood would leave fewer effective particles than that, the update is
    progressive (Oudjane and Musso 2000): in up to ``max_stages`` stages of powers of
    the likelihood, each the largest that keeps the effective size, each resampled
    and moved.  The prior's particles are given themselves one step back as parents,
    so that Stone Soup's move step works from the first bearings.  The belief out is
    the particles' weighted mean and covariance."""

    name = "stonesoup-pf"
    description = "Stone Soup's particle filter, systematic resampling and a move step (the stonesoup extra)"
    option_choices = {"move": MOVES}

    @dataclass(frozen=True)
    class Options:
        particles: int = option(5000, "particles", at_least=10, at_most=100_000)
        resample_below: float = option(0.5, "resample when the effective sample size falls below this share",
                                       above=0.0, at_most=1.0)
        move: str = option("all-bearings", "the move after resampling: all-bearings (ours, every bearing so far), "
                                           "stonesoup (its MCMCRegulariser, the current bearings) or none")
        move_steps: int = option(2, "Metropolis-Hastings moves per resampling with move = all-bearings",
                                 at_least=1, at_most=100)
        move_window: int = option(0, "steps of bearings the all-bearings move weighs, 0 (all: exact without "
                                     "process noise) or more (the cloud's Gaussian before them)", at_least=0,
                                  at_most=100_000)
        max_stages: int = option(20, "stages of a progressive update (1: the plain update)", at_least=1,
                                 at_most=1000)

    def __init__(self, scenario, options=None):
        super().__init__(scenario, options)
        o = self.options
        m = o.particles
        if isinstance(m, bool) or not isinstance(m, int) or not 10 <= m <= 100_000:
            raise InputError(f"estimator {self.name}: particles must be a whole number in 10..100000, got {m!r}")
        if not 0 < o.resample_below <= 1:
            raise InputError(f"estimator {self.name}: resample_below must lie in (0, 1], got {o.resample_below!r}")
        if o.move not in MOVES:
            raise InputError(f"estimator {self.name}: move must be one of {', '.join(MOVES)}, got {o.move!r}")
        for name, bottom, top in (("move_steps", 1, 100), ("move_window", 0, 100_000), ("max_stages", 1, 1000)):
            n = getattr(o, name)
            if isinstance(n, bool) or not isinstance(n, int) or not bottom <= n <= top:
                raise InputError(f"estimator {self.name}: {name} must be a whole number in {bottom}..{top}, "
                                 f"got {n!r}")
        self.predictor = ParticlePredictor(self.transition)
        self.F = np.asarray(self.transition.matrix(), dtype=float)
        self.Q = np.asarray(self.transition.covar(), dtype=float)

    def _updater(self, run: ParticleRun, history: BearingHistory) -> ParticleUpdater:
        """A stage's particle updater: the run's resampler and a move step drawing from
        the run's generator (the all-bearings move weighing ``history``)."""
        if self.options.move == "all-bearings":
            move = AllBearingsMove(random_state=run.random_state, history=history, transition_matrix=self.F,
                                   sigma_rad=self.scenario.bearing_sigma_rad,
                                   noise_exponent=self.scenario.noise_exponent, steps=self.options.move_steps,
                                   window=self.options.move_window, process_noise=self.Q)
        elif self.options.move == "stonesoup":
            move = SeededMCMCRegulariser(transition_model=self.transition, random_state=run.random_state)
        else:
            move = None
        return ParticleUpdater(measurement_model=None, resampler=run.resampler, regulariser=move)

    def start(self, seeds, means=None) -> tuple:
        out, m = [], self.options.particles
        for i, seed in enumerate(seeds):
            rng = estimator_stream(seed)
            mean0 = initial_mean(self.initial, means, i)
            x = rng.multivariate_normal(mean0, self.initial.P, size=m).T
            log_w, t0 = np.full(m, -math.log(m)), timestamp(self.scenario, 0)
            # Stone Soup's move step weighs a move against where the particle came from:
            # the prior's particles come from themselves one step back (F is invertible)
            parent = ParticleState(StateVectors(np.linalg.solve(self.F, x)), log_weight=log_w,
                                   timestamp=t0 - self.dt)
            particles = ParticleStatePrediction(StateVectors(x), log_weight=log_w, timestamp=t0, parent=parent)
            resampler = ESSResampler(threshold=self.options.resample_below * m,
                                     resampler=SeededSystematicResampler(random_state=rng))
            history = BearingHistory.prior(mean0, self.initial.P, self.scenario.n_platforms)
            out.append(ParticleRun(particles, resampler, rng, 0, history))
        return tuple(out)

    def update(self, state, bearings_rad, positions_m) -> tuple:
        out = []
        for run, z, p in zip(state, np.asarray(bearings_rad, dtype=float), np.asarray(positions_m, dtype=float)):
            particles, history, left, stages = run.particles, run.history, 1.0, 0
            while left > 0:
                mean = np.asarray(particles.mean, dtype=float).ravel()
                power = self._stage(particles, z, p, mean, left, stages)
                history = history.then(run.step, z, p, power)
                model = bearings_model(self.scenario, p, mean[[0, 2]], own_range_noise=True, likelihood_power=power)
                post = self._updater(run, history).update(
                    SingleHypothesis(particles, detection(self.scenario, z, p, run.step, model)))
                particles = ParticleStatePrediction(
                    StateVectors(np.asarray(post.state_vector, dtype=float)),
                    log_weight=np.asarray(post.log_weight, dtype=float), timestamp=post.timestamp,
                    parent=post.parent)  # the history dropped; the move step's prior kept (resampled with it)
                left, stages = left - power, stages + 1
            history = history.settled(np.asarray(particles.mean, dtype=float).ravel(),
                                      np.asarray(particles.covar, dtype=float))
            out.append(dataclasses.replace(run, history=history, particles=ParticleState(
                particles.state_vector, log_weight=particles.log_weight, timestamp=particles.timestamp)))
        return tuple(out)

    def _stage(self, particles, z, p, mean, left: float, stages: int) -> float:
        """The power of the next stage of a progressive update (Oudjane and Musso 2000):
        the largest share of the ``left`` likelihood that keeps the effective sample
        size at ``resample_below`` of the count, found by bisection; all that is left
        at the last allowed stage."""
        if stages + 1 >= self.options.max_stages:
            return left
        full = bearings_model(self.scenario, p, mean[[0, 2]], own_range_noise=True)
        log_like = full.logpdf(Detection(StateVector(z)), particles)
        target = self.options.resample_below * len(log_like)

        def ess(power):
            lw = particles.log_weight + power * log_like
            w = np.exp(lw - lw.max())
            return w.sum() ** 2 / (w * w).sum()

        if ess(left) >= target:
            return left
        lo, hi = 0.0, left
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ess(mid) >= target else (lo, mid)
        return max(lo, 1e-6 * left)

    def predict(self, state) -> tuple:
        return tuple(dataclasses.replace(run, step=run.step + 1, particles=self.predictor.predict(
            run.particles, timestamp=run.particles.timestamp + self.dt, random_state=run.random_state))
            for run in state)
