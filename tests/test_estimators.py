"""The estimators against independent implementations: the unscented filter against
FilterPy's, step by step; the range-parametrised bank against per-component EKFs and
SciPy's Gaussian likelihood."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy import stats

from models import InputError, load_scenario
from models.bearings import bearings, wrap_angle
from models.ekf import EKF, Belief
from models.estimators import ESTIMATORS, make_estimator
from models.motion import process_noise, transition_matrix

SCENARIO = load_scenario("paper-c")


def platform_track(rng, steps, n=3):
    """Platforms flying random headings at 30 m/s from the scenario's starts."""
    p = np.array(SCENARIO.platform_positions0, dtype=float)
    out = [p]
    for _ in range(steps):
        psi = rng.uniform(-np.pi, np.pi, n)
        p = p + 60.0 * np.column_stack([np.cos(psi), np.sin(psi)])
        out.append(p)
    return out


def test_ukf_matches_filterpy_step_by_step():
    """FilterPy's UKF with the same sigma points, weights, angle mean and residual; its
    sigma points are drawn again from the predicted belief before each update, as ours are."""
    rng = np.random.default_rng(11)
    steps = 25
    ukf = make_estimator("ukf", SCENARIO)
    F, Q = transition_matrix(SCENARIO.dt_s), process_noise(SCENARIO.dt_s, SCENARIO.ekf_accel_var)
    truth = np.array(SCENARIO.target_state0, dtype=float)
    track = platform_track(rng, steps)
    points = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=0.0)

    def z_mean(sigmas, Wm):
        ref = sigmas[0]
        return ref + np.einsum("i,in->n", Wm, wrap_angle(sigmas - ref))

    ref = UnscentedKalmanFilter(dim_x=4, dim_z=3, dt=SCENARIO.dt_s, fx=lambda x, dt: F @ x,
                                hx=None, points=points, z_mean_fn=z_mean,
                                residual_z=lambda a, b: wrap_angle(a - b))
    ref.x, ref.P, ref.Q = SCENARIO.ekf_state0.copy(), SCENARIO.ekf_cov0.copy(), Q
    state = ukf.start([0])
    for k in range(steps):
        p = track[k]
        z = bearings(truth[[0, 2]], p) + np.radians(1.0) * rng.standard_normal(3)
        _, r_var = EKF(SCENARIO).measurement(ref.x[[0, 2]], p)
        ref.sigmas_f = points.sigma_points(ref.x, ref.P)
        ref.update(z, R=np.diag(r_var), hx=lambda x, p=p: bearings(x[[0, 2]], p))
        state = ukf.update(state, z[None], p[None])
        b = ukf.belief(state)
        np.testing.assert_allclose(b.x[0], ref.x, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(b.P[0], ref.P, rtol=1e-7, atol=1e-6 * np.abs(ref.P).max())
        ref.predict()
        state = ukf.predict(state)
        truth = F @ truth


def test_bank_components_are_ekfs_and_weights_follow_the_likelihood():
    rng = np.random.default_rng(5)
    bank = make_estimator("rp-ekf", SCENARIO, components=5)
    ekf = EKF(SCENARIO)
    state = bank.start([0, 1])
    p = np.stack(platform_track(rng, 1)[1:] * 2)  # (2, 3, 2)
    z = np.stack([bearings(np.array([4000.0, -1000.0]), p[i]) + 0.01 * rng.standard_normal(3) for i in range(2)])
    after = bank.update(state, z, p)
    for s in range(2):
        logs = []
        for j in range(5):
            prior = Belief(state.x[s, j], state.P[s, j])
            alone = ekf.update(prior, z[s], p[s])
            np.testing.assert_allclose(after.x[s, j], alone.x, rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(after.P[s, j], alone.P, rtol=1e-10, atol=1e-9)
            H, r_var = ekf.measurement(prior.position, p[s])
            S = H @ prior.P @ H.T + np.diag(r_var)
            innovation = wrap_angle(z[s] - bearings(prior.position, p[s]))
            logs.append(np.log(np.exp(state.log_w[s, j])) + stats.multivariate_normal(np.zeros(3), S).logpdf(innovation))
        w = np.exp(np.array(logs) - np.max(logs))
        np.testing.assert_allclose(np.exp(after.log_w[s]), w / w.sum(), rtol=1e-9, atol=1e-15)
    # the belief out is the mixture's mean and covariance
    b = bank.belief(after)
    w = np.exp(after.log_w[0])
    mean = (w[:, None] * after.x[0]).sum(0)
    cov = sum(wj * (Pj + np.outer(xj - mean, xj - mean)) for wj, xj, Pj in zip(w, after.x[0], after.P[0]))
    np.testing.assert_allclose(b.x[0], mean, rtol=1e-12)
    np.testing.assert_allclose(b.P[0], cov, rtol=1e-9)


def test_bank_starts_as_the_prior_along_the_line_of_sight():
    """Every component on the line from the platforms' centroid through the prior mean;
    the mixture's range mean is that of the prior's range distribution cut to the bank's
    interval [max(r0 - 3 sd, d_min), r0 + 3 sd] (a truncated normal, SciPy's)."""
    bank = make_estimator("rp-ekf", SCENARIO)
    state = bank.start([0])
    centre = SCENARIO.platform_positions0.mean(axis=0)
    direction = SCENARIO.ekf_state0[[0, 2]] - centre
    for x in state.x[0]:
        d = x[[0, 2]] - centre
        assert abs(d[0] * direction[1] - d[1] * direction[0]) < 1e-6 * np.hypot(*d) * np.hypot(*direction)
    r0 = np.hypot(*direction)
    u = direction / r0
    sd = np.sqrt(u @ SCENARIO.ekf_cov0[np.ix_([0, 2], [0, 2])] @ u)
    lo, hi = max(r0 - 3 * sd, SCENARIO.d_min_m), r0 + 3 * sd
    expected = stats.truncnorm((lo - r0) / sd, (hi - r0) / sd, loc=r0, scale=sd).mean()
    b = bank.belief(state)
    assert np.hypot(*(b.x[0, [0, 2]] - centre)) == pytest.approx(expected, rel=0.05)


def test_ekf_estimator_is_the_paper_filter():
    rng = np.random.default_rng(3)
    est, ekf = make_estimator("ekf", SCENARIO), EKF(SCENARIO)
    state, prior = est.start([0]), ekf.initial
    for p in platform_track(rng, 5):
        z = bearings(np.array([4000.0, -1000.0]), p) + 0.01 * rng.standard_normal(3)
        state, prior = est.update(state, z[None], p[None]), ekf.update(prior, z, p)
        assert np.array_equal(est.belief(state).x[0], prior.x)
        state, prior = est.predict(state), ekf.predict(prior)


@pytest.mark.parametrize("name, options, message", [
    ("kalman", {}, "unknown estimator 'kalman'"),
    ("ukf", {"gamma": 1.0}, "unknown option 'gamma'"),
    ("rp-ekf", {"components": 1}, "option components must be in \\[2, 64\\]"),
    ("ukf", {"alpha": 0.1, "kappa": -4.5}, "must be positive"),
])
def test_bad_estimators_are_one_line(name, options, message):
    with pytest.raises(InputError, match=message) as err:
        make_estimator(name, SCENARIO, **options)
    assert "\n" not in str(err.value)


def test_every_estimator_is_registered_by_its_name():
    assert set(ESTIMATORS) == {"ekf", "ukf", "rp-ekf"}


@pytest.mark.parametrize("name", ["ukf", "rp-ekf"])
def test_runs_in_lockstep_equal_runs_alone(name):
    """Each run of a batch is the run alone, to the bit."""
    from compare.simulate import simulate, simulate_batch
    from planners import make_planner

    options = {}
    scenario = load_scenario("paper-b")
    seeds = [3, 4, 3]
    batch = simulate_batch(scenario, [make_planner("greedy") for _ in seeds], seeds, steps=15,
                           estimator=name, estimator_options=options)
    for run, seed in zip(batch, seeds):
        alone = simulate(scenario, make_planner("greedy"), seed=seed, steps=15, estimator=name,
                         estimator_options=options)
        assert np.array_equal(run.estimate, alone.estimate) and np.array_equal(run.positions, alone.positions)
    assert not np.array_equal(batch[0].estimate, batch[1].estimate)


def test_simulate_command_runs_the_chosen_estimator(tmp_path, capsys):
    import pandas as pd

    from compare import simulate
    from compare.cli import main
    from planners import make_planner

    out = tmp_path / "sim"
    assert main(["simulate", "paper-b", "--seeds", "2:3", "--steps", "20", "--estimator", "rp-ekf",
                 "--estimator-option", "components=6", "--out", str(out)]) == 0
    rows = pd.read_csv(out / "runs.csv")
    run = simulate(load_scenario("paper-b"), make_planner("greedy"), seed=2, steps=20, estimator="rp-ekf",
                   estimator_options={"components": 6})
    np.testing.assert_array_equal(rows["sq_err"].to_numpy(float), run.sq_err)
    assert main(["simulate", "paper-b", "--estimator", "ukf", "--estimator-option", "beta=x",
                 "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
