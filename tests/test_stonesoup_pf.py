"""The particle filter's all-bearings move (the ``stonesoup`` extra; skipped without
it): its target is the posterior given every bearing so far, checked against Stone
Soup's own model and transition, and its moves leave that posterior where it is, in
a case with no bearings (a Gaussian) and in one with bearings (on a grid)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stonesoup")

from scipy.stats import multivariate_normal  # noqa: E402
from stonesoup.types.array import StateVector, StateVectors  # noqa: E402
from stonesoup.types.detection import Detection  # noqa: E402
from stonesoup.types.state import ParticleState  # noqa: E402

from models import load_scenario  # noqa: E402
from models.motion import transition_matrix  # noqa: E402
from models.stonesoup import bearings_model, timestamp, transition_model  # noqa: E402
from models.stonesoup_pf import AllBearingsMove, BearingHistory, all_bearings_log_target  # noqa: E402

F1 = transition_matrix(1.0)  # dt = 1 s


def _history(mean0, cov0, bearings, positions, powers) -> BearingHistory:
    history = BearingHistory.prior(mean0, cov0, positions.shape[1])
    for k, (z, p, a) in enumerate(zip(bearings, positions, powers)):
        history = history.then(k, z, p, a)
    return history


def _move(history, sigma_rad, rng, steps=1):
    return AllBearingsMove(random_state=rng, history=history, transition_matrix=F1, sigma_rad=sigma_rad,
                           noise_exponent=0.2, steps=steps)


def _particles(x):
    return ParticleState(StateVectors(x), log_weight=np.full(x.shape[1], -np.log(x.shape[1])))


def test_target_is_the_prior_times_every_bearing_likelihood():
    """Against Stone Soup's own pieces: its transition model run back from step k, its
    bearing model's own-range likelihood at each step, SciPy's Gaussian for the prior;
    equal up to one constant over the states, a half-weighed last step included."""
    scenario = load_scenario("paper-a")
    rng = np.random.default_rng(0)
    steps, mean0, cov0 = 6, np.array([3000.0, 1.0, 50.0, -2.0]), np.diag([4e4, 4.0, 4e4, 4.0])
    positions = rng.uniform(-2000, 2000, size=(steps, 3, 2))
    bearings = rng.uniform(-np.pi, np.pi, size=(steps, 3))
    powers = np.r_[np.ones(steps - 1), 0.5]
    history = _history(mean0, cov0, bearings, positions, powers)
    x = rng.multivariate_normal(mean0, cov0, size=40).T + np.array([[30.0], [2.0], [-20.0], [1.0]]) * steps
    F = np.asarray(transition_model(scenario).matrix(), dtype=float)
    ours = all_bearings_log_target(x, history, F, scenario.bearing_sigma_rad, scenario.noise_exponent, chunk=4)
    theirs = np.zeros(x.shape[1])
    back = x.copy()
    for k in range(steps - 1, -1, -1):
        model = bearings_model(scenario, positions[k], [0.0, 0.0], own_range_noise=True, likelihood_power=powers[k])
        theirs += model.logpdf(Detection(StateVector(bearings[k])), ParticleState(StateVectors(back)))
        if k:
            back = np.linalg.solve(F, back)
    theirs += multivariate_normal(mean0, cov0).logpdf(back.T)
    np.testing.assert_allclose(ours - ours[0], theirs - theirs[0], rtol=0, atol=1e-8 * np.abs(theirs).max())


def test_move_leaves_the_prior_in_place_without_bearings():
    """With no bearings weighed (five steps of history at power 0) the target is the
    prior carried five steps on, N(F^5 m, F^5 P F^5'): drawn from it exactly, the
    particles move, and their mean and covariance stay its own."""
    mean0, cov0 = np.array([100.0, 2.0, -50.0, 1.0]), np.diag([400.0, 4.0, 900.0, 1.0])
    positions, bearings = np.zeros((5, 2, 2)) + [[0.0, 0.0], [1.0, 0.0]], np.zeros((5, 2))
    history = _history(mean0, cov0, bearings, positions, np.zeros(5))
    F5 = np.linalg.matrix_power(F1, 4)  # step 4 is the fifth
    mean, cov = F5 @ mean0, F5 @ cov0 @ F5.T
    rng = np.random.default_rng(1)
    n = 4000
    x = rng.multivariate_normal(mean, cov, size=n).T
    move = _move(history, 0.01, np.random.RandomState(2), steps=10)
    moved = np.asarray(move.regularise(None, _particles(x)).state_vector, dtype=float)
    assert np.mean(np.any(moved != x, axis=0)) > 0.9  # nearly every particle has moved
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(moved.mean(axis=1) - mean) < 5 * sd / np.sqrt(n))
    assert np.all(np.abs(np.cov(moved) - cov) < 0.15 * np.outer(sd, sd))


def test_move_finds_the_posterior_of_a_grid():
    """Particles drawn from a broad prior and moved many times settle on the posterior
    of one step's bearings from two platforms, which on a grid of positions is the
    prior times the likelihood (the velocities do not enter it): mean and
    covariance of the positions within Monte Carlo error."""
    mean0, cov0 = np.zeros(4), np.diag([150.0**2, 1.0, 150.0**2, 1.0])
    positions = np.array([[[-500.0, -300.0], [400.0, -500.0]]])
    sigma = 0.05
    truth = np.array([20.0, 30.0])
    bearings = np.arctan2(truth[1] - positions[0, :, 1], truth[0] - positions[0, :, 0])[None] + [[0.03, -0.02]]
    history = _history(mean0, cov0, bearings, positions, [1.0])
    g = np.linspace(-599.0, 601.0, 601)  # off the platforms
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    xg = np.zeros((4, len(grid)))
    xg[[0, 2]] = grid.T
    log_post = all_bearings_log_target(xg, history, F1, sigma, 0.2)
    w = np.exp(log_post - log_post.max())
    w /= w.sum()
    mean_g = w @ grid
    cov_g = (grid - mean_g).T @ ((grid - mean_g) * w[:, None])
    rng = np.random.RandomState(3)
    n = 3000
    x = rng.multivariate_normal(mean0, cov0, size=n).T
    for _ in range(40):  # each call scales its proposal to the cloud's covariance
        x = np.asarray(_move(history, sigma, rng, steps=3).regularise(None, _particles(x)).state_vector, float)
    xy = x[[0, 2]].T
    sd = np.sqrt(np.diag(cov_g))
    assert np.all(np.abs(xy.mean(axis=0) - mean_g) < 0.1 * sd)
    assert np.all(np.abs(np.cov(xy.T) - cov_g) < 0.15 * np.outer(sd, sd))
    assert np.all(np.abs(np.cov(x[[1, 3]]) - np.eye(2)) < 0.15)  # the prior's velocities


def test_move_is_fixed_by_its_generator():
    mean0, cov0 = np.zeros(4), np.eye(4) * 100.0
    history = _history(mean0, cov0, [[0.3, 1.0]], np.array([[[-50.0, 0.0], [0.0, -60.0]]]), [1.0])
    x = np.random.default_rng(4).multivariate_normal(mean0, cov0, size=300).T
    a, b, c = (np.asarray(_move(history, 0.05, np.random.RandomState(s), steps=2).regularise(
        None, _particles(x)).state_vector) for s in (5, 5, 6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_windowed_target_is_the_clouds_gaussian_times_the_windows_bearings():
    """With a window of w steps the target is the Gaussian fit of the cloud after step
    k - w, carried on with F and Q by Stone Soup's own Kalman predictor, times the
    last w steps' likelihoods; a window longer than the history is the full target."""
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.types.state import GaussianState

    scenario = load_scenario("paper-d")
    rng = np.random.default_rng(7)
    steps, window, mean0, cov0 = 7, 3, np.array([3000.0, 1.0, 50.0, -2.0]), np.diag([4e4, 4.0, 4e4, 4.0])
    positions = rng.uniform(-2000, 2000, size=(steps, 1, 2))
    bearings = rng.uniform(-np.pi, np.pi, size=(steps, 1))
    history = BearingHistory.prior(mean0, cov0, 1)
    clouds = []
    for k in range(steps):
        history = history.then(k, bearings[k], positions[k], 1.0)
        if k < steps - 1:
            a = rng.standard_normal((4, 4))
            clouds.append((rng.standard_normal(4) * 100, a @ a.T * 50 + np.eye(4)))
            history = history.settled(*clouds[-1])
    transition = transition_model(scenario)
    F, Q = np.asarray(transition.matrix(), float), np.asarray(transition.covar(), float)
    x = rng.multivariate_normal([300.0, 1.0, -200.0, 0.5], cov0, size=30).T
    ours = all_bearings_log_target(x, history, F, scenario.bearing_sigma_rad, scenario.noise_exponent,
                                   window=window, process_noise=Q)
    start = steps - window - 1  # the cloud after this step stands for everything up to it
    gauss = GaussianState(StateVector(clouds[start][0]), clouds[start][1], timestamp=timestamp(scenario, start))
    for k in range(start + 1, steps):
        gauss = KalmanPredictor(transition).predict(gauss, timestamp=timestamp(scenario, k))
    theirs = multivariate_normal(np.ravel(gauss.state_vector).astype(float), np.asarray(gauss.covar, float)).logpdf(x.T)
    back = x.copy()
    for k in range(steps - 1, start, -1):
        model = bearings_model(scenario, positions[k], [0.0, 0.0], own_range_noise=True)
        theirs += model.logpdf(Detection(StateVector(bearings[k])), ParticleState(StateVectors(back)))
        back = np.linalg.solve(F, back)
    np.testing.assert_allclose(ours - ours[0], theirs - theirs[0], rtol=0, atol=1e-7 * np.abs(theirs).max())
    full = all_bearings_log_target(x, history, F, scenario.bearing_sigma_rad, scenario.noise_exponent)
    assert np.array_equal(full, all_bearings_log_target(x, history, F, scenario.bearing_sigma_rad,
                                                        scenario.noise_exponent, window=steps, process_noise=Q))
