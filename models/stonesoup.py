"""Our model in Stone Soup's terms, shared by Stone Soup's filters behind our estimator
interface (its Kalman filters in ``models.stonesoup_kalman``, its particle filter in
``models.stonesoup_pf``) and by the bridge the other way (``compare.stonesoup``).
Needs the ``stonesoup`` extra (``pip install -e '.[stonesoup]'``); ``models.estimators``
imports the filters only when a ``stonesoup-*`` name is asked for.

The model, in Stone Soup's terms:

* motion: a ``LinearGaussianTimeInvariantTransitionModel`` with our F and Q
  (eqs. 2-4, the scenario's ``ekf_accel_var``), state ``[x, xdot, y, ydot]``;
* bearings: ``BearingsModel``, all N platforms' bearings (eq. 6) as one
  measurement of ``Bearing``s (so that innovations wrap), with our Jacobian
  (eq. 9) and the range-dependent noise of eq. 7.  The Kalman filters take R at
  the prior mean, as the paper's EKF does; the particle filter weighs each
  particle with R at its own range (the exact likelihood).

Each run of a batch is filtered on its own, by its own Stone Soup objects, so a
run in a batch is the run alone.  The particle filter's random numbers (its
initial particles, process noise, resampling and move steps) all come from the
run's own stream, ``estimator_stream(seed)``, never from NumPy's global generator.
"""

from __future__ import annotations

import datetime
import math

import numpy as np
from scipy.stats import multivariate_normal
from stonesoup.base import Property
from stonesoup.models.measurement.nonlinear import NonLinearGaussianMeasurement
from stonesoup.models.transition.linear import LinearGaussianTimeInvariantTransitionModel
from stonesoup.types.angle import Bearing
from stonesoup.types.array import CovarianceMatrix, StateVector, StateVectors
from stonesoup.types.detection import Detection

from .bearings import bearing_variance
from .bearings import bearings as bearing_model
from .bearings import wrap_angle
from .covariance import measurement_model
from .ekf import EKF, Belief
from .ops import NUMPY
from .streams import ESTIMATOR, stream_seed

EPOCH = datetime.datetime(2000, 1, 1)  # the time of step 0 in Stone Soup's states (its models need times)


def estimator_stream(seed: int) -> np.random.RandomState:
    """The random numbers of an estimator in run ``seed``: the run's seed sequence's
    ``ESTIMATOR`` child (``models.streams``), as a ``RandomState`` because Stone Soup and
    SciPy draw through its methods."""
    return np.random.RandomState(np.random.MT19937(stream_seed(seed, ESTIMATOR)))


class BearingsModel(NonLinearGaussianMeasurement):
    """All N platforms' bearings of the target (eq. 6) as one Stone Soup measurement.

    ``noise_covar`` is R (eq. 7) at one point (``bearings_model`` builds it at the
    prior mean); it is what ``covar()`` returns to the Kalman updaters.  With
    ``own_range_noise``, ``logpdf`` (the particle updater's likelihood) evaluates
    eq. 7 at each state's own position instead.
    """

    platforms_m: np.ndarray = Property(doc="(N, 2) platform positions, m")
    sigma_rad: float = Property(doc="bearing standard deviation at unit range (eq. 7)")
    noise_exponent: float = Property(doc="gamma of eq. 7")
    own_range_noise: bool = Property(default=False, doc="logpdf with R at each state's own range")
    likelihood_power: float = Property(default=1.0, doc="logpdf times this: a stage of a progressive update")

    @property
    def ndim_meas(self) -> int:
        return len(self.platforms_m)

    def _xy(self, state) -> np.ndarray:
        sv = np.asarray(state.state_vector, dtype=float)
        return sv[list(self.mapping), :].T  # (M, 2)

    def function(self, state, noise=False, **kwargs) -> StateVectors:
        """The bearings of eq. 6 (N, M) as ``Bearing``s, plus noise if asked."""
        z = bearing_model(self._xy(state), self.platforms_m).T  # (N, M)
        if isinstance(noise, bool) or noise is None:
            noise = self.rvs(num_samples=z.shape[1], **kwargs) if noise else 0
        typed = np.array([[Bearing(0.0)]] * self.ndim_meas)
        return typed + StateVectors(z + noise)

    def jacobian(self, state, **kwargs) -> np.ndarray:
        """H of eq. 9 at ``state`` (N, 4)."""
        (tx, ty), = self._xy(state)
        H, _ = measurement_model(NUMPY, (tx, ty), self.platforms_m[:, 0], self.platforms_m[:, 1],
                                 self.sigma_rad, self.noise_exponent)
        return H

    def logpdf(self, state1, state2, **kwargs) -> np.ndarray | float:
        """log N(z; h(x), R) with the residual wrapped; R at each state's own range
        with ``own_range_noise``, else ``noise_covar``."""
        xy = self._xy(state2)  # (M, 2)
        z = np.asarray(state1.state_vector, dtype=float).ravel()
        if self.own_range_noise:
            like = bearings_log_likelihood(xy, z, self.platforms_m, self.sigma_rad, self.noise_exponent)
        else:
            r = wrap_angle(z - bearing_model(xy, self.platforms_m))  # (M, N)
            like = np.atleast_1d(multivariate_normal.logpdf(r, cov=self.covar()))
        like = self.likelihood_power * like
        return like[0] if len(like) == 1 else like


def bearings_log_likelihood(xy_m, bearings_rad, platforms_m, sigma_rad: float, gamma: float) -> np.ndarray:
    """log N(z; h(x), R(x)) of bearings ``bearings_rad`` (..., N) taken from ``platforms_m``
    (..., N, 2) of targets at ``xy_m`` (..., 2), the leading axes broadcast: eq. 6's
    bearings with R of eq. 7 at each target's own range, the residual wrapped, summed
    over the platforms (the particle filter's exact likelihood)."""
    xy_m, platforms_m = np.asarray(xy_m, dtype=float), np.asarray(platforms_m, dtype=float)
    r = wrap_angle(bearings_rad - bearing_model(xy_m, platforms_m))  # (..., N)
    r_var = bearing_variance(NUMPY, xy_m[..., :1], xy_m[..., 1:], platforms_m[..., 0], platforms_m[..., 1],
                             sigma_rad, gamma)
    return -0.5 * np.sum(r * r / r_var + np.log(2.0 * math.pi * r_var), axis=-1)


def bearings_model(scenario, positions_m, at_xy_m, own_range_noise: bool = False,
                   likelihood_power: float = 1.0) -> BearingsModel:
    """The ``BearingsModel`` of ``scenario`` for platforms at ``positions_m`` (N, 2), with
    R of eq. 7 at the target position ``at_xy_m``."""
    positions_m = np.asarray(positions_m, dtype=float)
    _, r_var = measurement_model(NUMPY, (at_xy_m[0], at_xy_m[1]), positions_m[:, 0], positions_m[:, 1],
                                 scenario.bearing_sigma_rad, scenario.noise_exponent)
    return BearingsModel(ndim_state=4, mapping=(0, 2), noise_covar=CovarianceMatrix(np.diag(r_var)),
                         platforms_m=positions_m, sigma_rad=scenario.bearing_sigma_rad,
                         noise_exponent=scenario.noise_exponent, own_range_noise=own_range_noise,
                         likelihood_power=likelihood_power)


def transition_model(scenario) -> LinearGaussianTimeInvariantTransitionModel:
    """Our nearly-constant-velocity model (eqs. 2-4) as Stone Soup's, for the filter's
    ``ekf_accel_var``."""
    filt = EKF(scenario)
    return LinearGaussianTimeInvariantTransitionModel(transition_matrix=filt.F,
                                                      covariance_matrix=CovarianceMatrix(filt.Q))


def detection(scenario, bearings_rad, positions_m, k: int, model: BearingsModel) -> Detection:
    """The bearings of one step as a Stone Soup ``Detection`` at time ``k dt``."""
    return Detection(StateVector([Bearing(float(b)) for b in bearings_rad]), timestamp=timestamp(scenario, k),
                     measurement_model=model)


def timestamp(scenario, k: int) -> datetime.datetime:
    """The time of step ``k`` in Stone Soup's states."""
    return EPOCH + datetime.timedelta(seconds=k * scenario.dt_s)


def _belief(states) -> Belief:
    x = np.stack([np.asarray(s.state_vector, dtype=float).ravel() for s in states])
    P = np.stack([np.asarray(s.covar, dtype=float) for s in states])
    return Belief(x, 0.5 * (P + np.swapaxes(P, -1, -2)))


def initial_mean(initial: Belief, means, i: int) -> np.ndarray:
    """Run ``i``'s initial mean: the scenario's (eq. 12), or its own under ``prior_mean = "drawn"``."""
    return np.array(initial.x if means is None else means[i], dtype=float)


class StoneSoupEstimator:
    """What the three have in common: the scenario's model, one Stone Soup state per run."""

    name = ""

    def __init__(self, scenario, options=None):
        self.scenario = scenario
        self.options = options or self.Options()
        self.initial = EKF(scenario).initial  # eq. 12
        self.transition = transition_model(scenario)
        self.dt = datetime.timedelta(seconds=scenario.dt_s)

    def belief(self, state) -> Belief:
        return _belief(state)
