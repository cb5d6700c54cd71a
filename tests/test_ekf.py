"""models.EKF against FilterPy's ExtendedKalmanFilter, and the +-pi bearing seam.

Everything FilterPy is given (F, Q, H, h, R, the angle residual) is written
here from the paper's equations (2-4, 6, 7, 9), independently of models/.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from models import EKF, Belief, load_scenario

DT = 2.0
SPEED = 30.0
STEPS = 30


# ---------------------------------------------------------------- the paper, written here


def paper_F(dt):
    """Eq. 2."""
    return np.array([
        [1.0, dt, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, dt],
        [0.0, 0.0, 0.0, 1.0],
    ])


def paper_Q(dt, qx, qy):
    """Eqs. 3-4."""
    B = np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
    Q = np.zeros((4, 4))
    Q[:2, :2] = qx * B
    Q[2:, 2:] = qy * B
    return Q


def wrap(a):
    """To [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def h_bearings(x, positions):
    """Eq. 6, as a column (N, 1) for FilterPy."""
    x = np.ravel(x)
    dx = x[0] - positions[:, 0]
    dy = x[2] - positions[:, 1]
    return np.arctan2(dy, dx).reshape(-1, 1)


def H_jacobian(x, positions):
    """Eq. 9 (with eq. 10): N x 4."""
    x = np.ravel(x)
    H = np.zeros((len(positions), 4))
    for i, (px, py) in enumerate(positions):
        dx, dy = x[0] - px, x[2] - py
        r2 = dx * dx + dy * dy
        H[i, 0] = -dy / r2
        H[i, 2] = dx / r2
    return H


def R_matrix(x, positions, sigma, gamma):
    """Eq. 7: sigma^2 * range^gamma on the diagonal, range in metres."""
    x = np.ravel(x)
    r = np.hypot(x[0] - positions[:, 0], x[2] - positions[:, 1])
    return np.diag(sigma**2 * r**gamma)


def angle_residual(a, b):
    return wrap(np.asarray(a) - np.asarray(b))


def rel_err(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b)


# ---------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-c")


def simulated_bearings(scenario, steps=STEPS, seed=12345):
    """A truth moving by F (plus eq. 1 noise), platforms flying straight at 30 m/s,
    bearings with the eq. 7 noise at the true range."""
    rng = np.random.default_rng(seed)
    F = paper_F(DT)
    qx, qy = scenario.target_accel_var
    x = np.array([4000.0, 10.0, -1000.0, 4.0])
    p = np.array([[1000.0, 2000.0], [500.0, 0.0], [1000.0, -2000.0]])
    psi = np.array(scenario.platform_headings0, dtype=float)
    u = SPEED * DT * np.column_stack([np.cos(psi), np.sin(psi)])
    sigma, gamma = math.radians(1.0), 0.2
    out = []
    for _ in range(steps):
        r = np.hypot(x[0] - p[:, 0], x[2] - p[:, 1])
        z = np.arctan2(x[2] - p[:, 1], x[0] - p[:, 0]) + rng.standard_normal(3) * sigma * r ** (gamma / 2)
        out.append((wrap(z), p.copy()))
        a = rng.standard_normal(2) * np.sqrt([qx, qy])
        x = F @ x + np.array([DT**2 / 2 * a[0], DT * a[0], DT**2 / 2 * a[1], DT * a[1]])
        p = p + u
    return out


def test_scenario_is_what_the_comparison_assumes(scenario):
    # The comparison below writes the paper's numbers for paper-c by hand.
    assert scenario.dt_s == DT
    assert scenario.speed_mps == SPEED
    assert scenario.n_platforms == 3
    assert scenario.bearing_sigma_rad == pytest.approx(math.radians(1.0), rel=1e-15)
    assert scenario.noise_exponent == 0.2
    assert np.all(np.asarray(scenario.ekf_accel_var) > 0)


def test_ekf_matches_filterpy(scenario):
    ours = EKF(scenario)
    sigma, gamma = math.radians(1.0), 0.2
    qx, qy = 1e-9 * 1e6, 1e-9 * 1e6  # the paper's EKF: q = 1e-9 km^2/s^4, in m^2/s^4
    assert np.allclose(scenario.ekf_accel_var, [qx, qy], rtol=1e-12)

    fp = ExtendedKalmanFilter(dim_x=4, dim_z=3)
    fp.x = np.array([[3000.0], [0.0], [0.0], [0.0]])  # eq. 12 from the paper: [3, 0, 0, 0] km
    fp.P = 5e6 * np.eye(4)  # 5 I in km units
    fp.F = paper_F(DT)
    fp.Q = paper_Q(DT, qx, qy)

    belief = ours.initial
    assert rel_err(belief.x, fp.x.ravel()) < 1e-15
    assert rel_err(belief.P, fp.P) < 1e-15

    for k, (z, positions) in enumerate(simulated_bearings(scenario)):
        R = R_matrix(fp.x, positions, sigma, gamma)  # at the prior estimate
        fp.update(z.reshape(-1, 1), H_jacobian, h_bearings, R=R, args=(positions,),
                  hx_args=(positions,), residual=angle_residual)
        belief = ours.update(belief, z, positions)
        assert isinstance(belief, Belief)
        assert rel_err(belief.x, fp.x.ravel()) < 1e-9, f"posterior mean, step {k}"
        assert rel_err(belief.P, fp.P) < 1e-9, f"posterior covariance, step {k}"

        fp.predict()
        belief = ours.predict(belief)
        assert rel_err(belief.x, fp.x.ravel()) < 1e-9, f"predicted mean, step {k}"
        assert rel_err(belief.P, fp.P) < 1e-9, f"predicted covariance, step {k}"

    # the run did something: the filter has learnt a lot about the position
    assert belief.P[0, 0] + belief.P[2, 2] < 1e-2 * 1e7


def test_update_is_pure(scenario):
    ekf = EKF(scenario)
    prior = ekf.initial
    x0, P0 = prior.x.copy(), prior.P.copy()
    positions = np.array([[1000.0, 2000.0], [500.0, 0.0], [1000.0, -2000.0]])
    z = np.array([-0.3, 0.1, 0.6])
    a = ekf.update(prior, z, positions)
    b = ekf.update(prior, z, positions)
    np.testing.assert_array_equal(prior.x, x0)
    np.testing.assert_array_equal(prior.P, P0)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


# ---------------------------------------------------------------- the +-pi seam


def seam_case():
    """A platform at the origin, the target almost due west (bearing just below +pi),
    the prior just south of west (bearing just above -pi)."""
    positions = np.array([[0.0, 0.0]])
    true_xy = np.array([-10_000.0, 1.0])
    prior_xy = np.array([-10_000.0, -50.0])
    prior = Belief([prior_xy[0], 0.0, prior_xy[1], 0.0], np.diag([1e4, 1.0, 1e4, 1.0]))
    z = math.atan2(true_xy[1], true_xy[0])  # just below +pi
    return positions, true_xy, prior, z


def test_seam_bearings_are_on_both_sides():
    positions, true_xy, prior, z = seam_case()
    h = math.atan2(prior.x[2], prior.x[0])
    assert z > math.pi - 1e-3 and h < -math.pi + 1e-2  # an unwrapped difference would be ~2 pi


@pytest.mark.parametrize("shift", [0.0, -2.0 * math.pi, 2.0 * math.pi])
def test_seam_innovation_is_wrapped(scenario, shift):
    positions, true_xy, prior, z = seam_case()
    ekf = EKF(scenario)
    post = ekf.update(prior, np.array([z + shift]), positions)
    move = post.x - prior.x

    # independent update with the wrapped innovation
    H = H_jacobian(prior.x, positions)
    R = R_matrix(prior.x, positions, scenario.bearing_sigma_rad, scenario.noise_exponent)
    S = H @ prior.P @ H.T + R
    K = prior.P @ H.T @ np.linalg.inv(S)
    innov = wrap(z - math.atan2(prior.x[2], prior.x[0]))
    assert abs(innov) < 1e-2
    expected = K @ np.array([innov])

    assert np.linalg.norm(move) < 100.0  # a 2 pi jump would move it by kilometres
    assert move[2] > 0.0  # towards the true bearing (north of the prior)
    np.testing.assert_allclose(move, expected, rtol=1e-9, atol=1e-12)


def test_seam_two_platforms(scenario):
    """One platform at the seam, one not: the seam must not disturb the other."""
    ekf = EKF(scenario)
    positions = np.array([[0.0, 0.0], [-10_000.0, -8_000.0]])
    true_xy = np.array([-10_000.0, 1.0])
    prior = Belief([-10_000.0, 0.0, -50.0, 0.0], np.diag([1e4, 1.0, 1e4, 1.0]))
    z = np.arctan2(true_xy[1] - positions[:, 1], true_xy[0] - positions[:, 0])
    a = ekf.update(prior, z, positions)
    b = ekf.update(prior, z + np.array([-2.0 * math.pi, 0.0]), positions)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12)
    assert np.linalg.norm(a.x - prior.x) < 100.0
    # and it moves towards the truth
    assert np.linalg.norm(a.position - true_xy) < np.linalg.norm(prior.position - true_xy)
