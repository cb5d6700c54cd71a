"""Stone Soup's Kalman filters behind our estimator interface (``stonesoup-ekf``,
``stonesoup-ukf``): its extended and unscented predictors and updaters on our model
(``models.stonesoup``).  Needs the ``stonesoup`` extra; ``models.estimators`` imports
this module only when a ``stonesoup-*`` name is asked for."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from stonesoup.predictor.kalman import ExtendedKalmanPredictor, UnscentedKalmanPredictor
from stonesoup.types.array import CovarianceMatrix, StateVector
from stonesoup.types.hypothesis import SingleHypothesis
from stonesoup.types.prediction import GaussianStatePrediction
from stonesoup.types.state import GaussianState
from stonesoup.updater.kalman import ExtendedKalmanUpdater, UnscentedKalmanUpdater

from .errors import InputError
from .options import option
from .stonesoup import EPOCH, StoneSoupEstimator, bearings_model, detection, initial_mean, timestamp


class StoneSoupKalman(StoneSoupEstimator):
    """Stone Soup's extended Kalman filter: its ``ExtendedKalmanPredictor`` and its
    ``ExtendedKalmanUpdater`` in Joseph form with a symmetrised covariance, as ours
    (eqs. 8a-8f); H and R at the prior mean."""

    name = "stonesoup-ekf"
    description = "Stone Soup's extended Kalman filter (its predictor and Joseph-form updater; the stonesoup extra)"

    @dataclass(frozen=True)
    class Options:
        pass

    def __init__(self, scenario, options=None):
        super().__init__(scenario, options)
        self.predictor = self.make_predictor()
        self.updater = self.make_updater()

    def make_predictor(self):
        return ExtendedKalmanPredictor(self.transition)

    def make_updater(self):
        return ExtendedKalmanUpdater(measurement_model=None, use_joseph_cov=True, force_symmetric_covariance=True)

    def start(self, seeds, means=None) -> tuple:
        t0 = timestamp(self.scenario, 0)
        return tuple(GaussianStatePrediction(StateVector(initial_mean(self.initial, means, i)),
                                             CovarianceMatrix(self.initial.P), timestamp=t0)
                     for i in range(len(seeds)))

    def update(self, state, bearings_rad, positions_m) -> tuple:
        out = []
        for prior, z, p in zip(state, np.asarray(bearings_rad, dtype=float), np.asarray(positions_m, dtype=float)):
            mean = np.asarray(prior.state_vector, dtype=float).ravel()
            model = bearings_model(self.scenario, p, mean[[0, 2]])
            k = round((prior.timestamp - EPOCH) / self.dt)
            post = self.updater.update(SingleHypothesis(prior, detection(self.scenario, z, p, k, model)))
            out.append(GaussianState(StateVector(np.asarray(post.state_vector, dtype=float)),
                                     CovarianceMatrix(np.asarray(post.covar, dtype=float)),
                                     timestamp=post.timestamp))  # the history dropped
        return tuple(out)

    def predict(self, state) -> tuple:
        return tuple(self.predictor.predict(s, timestamp=s.timestamp + self.dt) for s in state)


class StoneSoupUnscented(StoneSoupKalman):
    """Stone Soup's unscented Kalman filter (its ``UnscentedKalmanPredictor`` and
    ``UnscentedKalmanUpdater``), with the sigma-point parameters of our ``ukf`` by
    default; R at the prior mean."""

    name = "stonesoup-ukf"
    description = "Stone Soup's unscented Kalman filter (the stonesoup extra)"

    @dataclass(frozen=True)
    class Options:  # the bounds of ukf's
        alpha: float = option(1.0, "spread of the sigma points", at_least=1e-3, at_most=10.0)
        beta: float = option(2.0, "prior knowledge of the distribution; 2 is optimal for a Gaussian", at_least=0.0,
                             at_most=100.0)
        kappa: float = option(0.0, "secondary scaling; alpha^2 (4 + kappa) must be positive", at_most=100.0)

    def __init__(self, scenario, options=None):
        o = options or self.Options()
        if not o.alpha**2 * (4 + o.kappa) > 0:
            raise InputError(f"estimator {self.name}: alpha^2 (4 + kappa) must be positive, got alpha={o.alpha}, "
                             f"kappa={o.kappa}")
        super().__init__(scenario, o)

    def make_predictor(self):
        o = self.options
        return UnscentedKalmanPredictor(self.transition, alpha=o.alpha, beta=o.beta, kappa=o.kappa)

    def make_updater(self):
        o = self.options
        return UnscentedKalmanUpdater(measurement_model=None, alpha=o.alpha, beta=o.beta, kappa=o.kappa,
                                      force_symmetric_covariance=True)
