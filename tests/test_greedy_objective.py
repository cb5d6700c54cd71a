"""The greedy planner's D-optimal objective (``objective = "logdet"``, Doğançay 2012's
myopic criterion): the cost against an independent evaluation, the gradient step
against CasADi's exact gradient, and its options."""

from __future__ import annotations

import math

import numpy as np
import pytest

from compare import simulate
from models import EKF, Belief, CostModel, InputError, load_scenario
from models.covariance import joseph_update, measurement_model, predict_covariance
from models.ops import NUMPY
from planners import make_planner


@pytest.fixture(scope="module")
def dogancay():
    return load_scenario("dogancay-2012")


def logdet_by_joseph(scenario, prior, positions_m):
    """log det of the position block of P_{k+1|k}: the EKF's Joseph-form update (eq. 8d)
    at the prior mean from ``positions_m`` (N, 2), then eq. 8b, in plain NumPy."""
    ekf = EKF(scenario)
    H, r_var = measurement_model(NUMPY, tuple(prior.position), positions_m[:, 0], positions_m[:, 1],
                                 scenario.bearing_sigma_rad, scenario.noise_exponent)
    P, _ = joseph_update(NUMPY, prior.P, H, r_var)
    P = predict_covariance(NUMPY, P, ekf.F, ekf.Q)
    block = P[np.ix_([0, 2], [0, 2])]
    return math.log(np.linalg.det(block))


def test_logdet_cost_equals_the_joseph_form(dogancay):
    """The planners' information-form map and the filter's Joseph form agree on the
    log-determinant, for a batch of candidate positions."""
    s = dogancay.replace(threats=())
    cost, prior = CostModel(s), EKF(s).initial
    rng = np.random.default_rng(3)
    batch = np.array(s.platform_positions0) + rng.normal(0.0, 500.0, (12, s.n_platforms, 2))
    got = cost.greedy_costs(prior, batch, "logdet")
    assert got.shape == (12,)
    for b in range(12):
        assert got[b] == pytest.approx(logdet_by_joseph(s, prior, batch[b]), rel=1e-9)


def test_logdet_threat_term_is_divided_by_the_scale(dogancay):
    """With threats, the logdet cost is the log-determinant plus eq. 26 over ``threat_scale``."""
    cost, bare = CostModel(dogancay), CostModel(dogancay.replace(threats=()))
    prior = EKF(dogancay).initial
    positions = np.array([[4000.0, 2600.0], [7500.0, 0.0], [1000.0, -1000.0]])  # two near the threats
    penalty = cost.greedy_costs(prior, positions) - bare.greedy_costs(prior, positions)
    got = cost.greedy_costs(prior, positions, "logdet", 2.5e5)
    assert got == pytest.approx(bare.greedy_costs(prior, positions, "logdet") + penalty / 2.5e5, rel=1e-12)


def test_fd_logdet_step_points_like_the_exact_gradient(dogancay):
    """The paper's forward difference (delta = 1 m) on the log-determinant heads within a
    degree of CasADi's exact gradient, at states along a closed-loop run."""
    run = simulate(dogancay, make_planner("greedy", objective="logdet"), seed=1, steps=12)
    ekf = EKF(dogancay)
    for k in (1, 6, 12):
        prior = ekf.predict(Belief(run.estimate[k - 1], run.covariance[k - 1]))
        predicted = ekf.predict(Belief(run.estimate[k], run.covariance[k]))
        scale = CostModel.predicted_mse(predicted)
        cost = CostModel(dogancay)
        exact = cost.greedy_gradient(prior, run.positions[k], "logdet", scale)
        j0 = cost.greedy_costs(prior, run.positions[k], "logdet", scale)
        n = dogancay.n_platforms
        for i in range(n):
            steps = np.eye(2 * n)[2 * i:2 * i + 2].reshape(2, n, 2)  # platform i moved 1 m along x, then y
            forward = np.array([cost.greedy_costs(prior, run.positions[k] + e, "logdet", scale) - j0 for e in steps])
            c = forward @ exact[i] / (np.linalg.norm(forward) * np.linalg.norm(exact[i]))
            assert math.degrees(math.acos(min(1.0, c))) < 1.0, (k, i)


def test_logdet_greedy_differs_from_mse_greedy_and_both_gradients_agree(dogancay):
    """The option changes the plan (a different criterion), and ``gradient = "exact"``
    flies the same paths as the finite differences to within a metre over ten steps."""
    mse = simulate(dogancay, make_planner("greedy"), seed=0, steps=10)
    fd = simulate(dogancay, make_planner("greedy", objective="logdet"), seed=0, steps=10)
    exact = simulate(dogancay, make_planner("greedy", objective="logdet", gradient="exact"), seed=0, steps=10)
    assert np.abs(fd.positions - mse.positions).max() > 10.0
    assert np.abs(fd.positions - exact.positions).max() < 1.0


def test_objective_option_is_checked():
    with pytest.raises(InputError, match="objective must be one of mse, logdet"):
        make_planner("greedy", objective="trace")
