"""Stone Soup's particle filter behind our estimator interface (``stonesoup-pf``): its
predictor, updater, effective-sample-size resampler and move step on our model
(``models.stonesoup``), with a progressive update, every random number drawn from the
run's own stream (``estimator_stream(seed)``): a systematic resampler and a move step
that take their generator, never NumPy's global one.  Needs the ``stonesoup`` extra;
``models.stonesoup.ESTIMATORS`` names it with the Kalman filters."""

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
from .stonesoup import StoneSoupEstimator, bearings_model, detection, estimator_stream, initial_mean, timestamp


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
class ParticleRun:
    """One run's particle filter: its particles (a Stone Soup ``ParticleState``), its
    own updater (whose resampler and regulariser hold its generator) and generator."""

    particles: ParticleState
    updater: ParticleUpdater
    random_state: np.random.RandomState
    step: int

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
    ``resample_below`` of the count, and then, with ``regularise``, moved by Stone
    Soup's Metropolis-Hastings move step.  Where one step's likelihood would leave
    fewer effective particles than that, the update is progressive (Oudjane and
    Musso 2000): in up to ``max_stages`` stages of powers of the likelihood, each
    the largest that keeps the effective size, each resampled and moved.  The prior's
    particles are given themselves one step back as parents, so that the move step
    works from the first bearings.  The belief out is the particles' weighted mean
    and covariance."""

    name = "stonesoup-pf"
    description = "Stone Soup's particle filter, systematic resampling and a move step (the stonesoup extra)"

    @dataclass(frozen=True)
    class Options:
        particles: int = option(5000, "particles, 10..100000")
        resample_below: float = option(0.5, "resample when the effective sample size falls below this share")
        regularise: bool = option(True, "Stone Soup's Metropolis-Hastings move step after resampling")
        max_stages: int = option(20, "stages of a progressive update (1: the plain update)")

    def __init__(self, scenario, options=None):
        super().__init__(scenario, options)
        m = self.options.particles
        if isinstance(m, bool) or not isinstance(m, int) or not 10 <= m <= 100_000:
            raise InputError(f"estimator {self.name}: particles must be a whole number in 10..100000, got {m!r}")
        if not 0 < self.options.resample_below <= 1:
            raise InputError(f"estimator {self.name}: resample_below must lie in (0, 1], "
                             f"got {self.options.resample_below!r}")
        stages = self.options.max_stages
        if isinstance(stages, bool) or not isinstance(stages, int) or not 1 <= stages <= 1000:
            raise InputError(f"estimator {self.name}: max_stages must be a whole number in 1..1000, got {stages!r}")
        self.predictor = ParticlePredictor(self.transition)

    def _updater(self, rng, regularise: bool) -> ParticleUpdater:
        """A run's particle updater: its resampler and move step draw from ``rng``."""
        resampler = ESSResampler(threshold=self.options.resample_below * self.options.particles,
                                 resampler=SeededSystematicResampler(random_state=rng))
        regulariser = SeededMCMCRegulariser(transition_model=self.transition, random_state=rng) \
            if regularise else None
        return ParticleUpdater(measurement_model=None, resampler=resampler, regulariser=regulariser)

    def start(self, seeds, means=None) -> tuple:
        out, m = [], self.options.particles
        for i, seed in enumerate(seeds):
            rng = estimator_stream(seed)
            x = rng.multivariate_normal(initial_mean(self.initial, means, i), self.initial.P, size=m).T
            log_w, t0 = np.full(m, -math.log(m)), timestamp(self.scenario, 0)
            # the move step weighs a move against where the particle came from: the prior's
            # particles come from themselves one step back (F is invertible)
            parent = ParticleState(StateVectors(np.linalg.solve(self.transition.matrix(), x)), log_weight=log_w,
                                   timestamp=t0 - self.dt)
            particles = ParticleStatePrediction(StateVectors(x), log_weight=log_w, timestamp=t0, parent=parent)
            out.append(ParticleRun(particles, self._updater(rng, self.options.regularise), rng, 0))
        return tuple(out)

    def update(self, state, bearings_rad, positions_m) -> tuple:
        out = []
        for run, z, p in zip(state, np.asarray(bearings_rad, dtype=float), np.asarray(positions_m, dtype=float)):
            particles, left, stages = run.particles, 1.0, 0
            while left > 0:
                mean = np.asarray(particles.mean, dtype=float).ravel()
                power = self._stage(particles, z, p, mean, left, stages)
                model = bearings_model(self.scenario, p, mean[[0, 2]], own_range_noise=True, likelihood_power=power)
                post = run.updater.update(SingleHypothesis(particles, detection(self.scenario, z, p, run.step, model)))
                particles = ParticleStatePrediction(
                    StateVectors(np.asarray(post.state_vector, dtype=float)),
                    log_weight=np.asarray(post.log_weight, dtype=float), timestamp=post.timestamp,
                    parent=post.parent)  # the history dropped; the move step's prior kept (resampled with it)
                left, stages = left - power, stages + 1
            out.append(dataclasses.replace(run, particles=ParticleState(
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
