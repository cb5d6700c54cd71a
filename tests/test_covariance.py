"""The one-step covariance map, its closed information form, the cost model and its gradient.

Reference values come from a direct evaluation of the paper's eqs. 7, 8b, 8d
(standard form ``P - K S K^T``), 8f, 9, 15 and 26 written in this file.
"""

from __future__ import annotations

import math
from fractions import Fraction as Fr

import numpy as np
import pytest

from models import EKF, Belief, CostModel, Threat, load_scenario
from models.covariance import (joseph_update, measurement_model, one_step_covariance, position_information,
                               predict_covariance, predicted_position_mse)
from models.ops import NUMPY
from planners import make_planner, plan_request

# ---------------------------------------------------------------- the paper, written here


def paper_F(dt):
    """Eq. 2."""
    F = np.eye(4)
    F[0, 1] = F[2, 3] = dt
    return F


def paper_Q(dt, qx, qy):
    """Eqs. 3-4."""
    B = np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
    return np.block([[qx * B, np.zeros((2, 2))], [np.zeros((2, 2)), qy * B]])


# The reference is evaluated in a wider number type than the library's float64:
# the standard form P - K S K^T cancels badly when the bearings carry much more
# information than the prior, so a float64 evaluation of it is only good to
# ~1e-8.  x86 long double (64-bit mantissa) is enough; elsewhere, exact rationals.
if np.finfo(np.longdouble).eps < 1e-18:
    def _num(a):
        return np.asarray(a, dtype=np.longdouble)
else:  # pragma: no cover - platforms whose long double is a plain double
    def _num(a):
        return np.vectorize(lambda v: Fr(float(v)), otypes=[object])(np.asarray(a, dtype=float))


def _solve(S, B):
    """S^-1 B by Gauss-Jordan elimination with partial pivoting, in S's number type."""
    A = np.concatenate([S, B], axis=1)
    n = len(S)
    for c in range(n):
        p = c + int(np.argmax(np.abs(A[c:, c].astype(float))))
        A[[c, p]] = A[[p, c]]
        A[c] = A[c] / A[c, c]
        for r in range(n):
            if r != c:
                A[r] = A[r] - A[r, c] * A[c]
    return A[:, n:]


def direct_next_covariance(P, target_xy, positions, F, Q, sigma, gamma):
    """P_{k|k-1} -> P_{k+1|k}: eq. 9 H, eq. 7 R, eq. 8f K, eq. 8d as P - K S K^T, eq. 8b."""
    P, F, Q = _num(P), _num(F), _num(Q)
    tx, ty = _num(target_xy)
    positions = np.asarray(positions, dtype=float)
    rows, rvar = [], []
    for (px, py), (pxw, pyw) in zip(positions, _num(positions)):
        dx, dy = tx - pxw, ty - pyw
        r2 = dx * dx + dy * dy
        rows.append([-dy / r2, 0 * r2, dx / r2, 0 * r2])  # eq. 9
        rng_m = math.hypot(float(tx) - px, float(ty) - py)
        rvar.append(_num(sigma) ** 2 * _num(rng_m**gamma))  # eq. 7 (range^gamma rounded once)
    H = np.array(rows, dtype=P.dtype)
    R = np.diag(np.array(rvar, dtype=P.dtype))
    S = H @ P @ H.T + R
    K = _solve(S, H @ P).T  # eq. 8f: K^T = S^-1 H P (S and P symmetric)
    P_post = P - K @ S @ K.T  # eq. 8d, standard form
    Pn = F @ P_post @ F.T + Q  # eq. 8b
    return Pn.astype(float)


def direct_mse(P, target_xy, positions, F, Q, sigma, gamma):
    """Eq. 15."""
    Pn = direct_next_covariance(P, target_xy, positions, F, Q, sigma, gamma)
    return Pn[0, 0] + Pn[2, 2]


def threat_penalty(positions, threats, weight):
    """Eq. 26's soft-constraint sum over threats and platforms, times the weight in m^2."""
    total = 0.0
    for c, kappa in threats:
        for p in positions:
            d2 = (p[0] - c[0]) ** 2 + (p[1] - c[1]) ** 2
            total += 1.0 / (1.0 - math.exp(-d2 / kappa))
    return weight * total


def random_prior(rng):
    """A positive definite 4x4 prior in state units [m, m/s, m, m/s], mildly correlated."""
    scale = np.array([10 ** rng.uniform(1, 3.5), 10 ** rng.uniform(-1, 1.5),
                      10 ** rng.uniform(1, 3.5), 10 ** rng.uniform(-1, 1.5)])
    A = rng.standard_normal((4, 4))
    C = A @ A.T + 0.5 * np.eye(4)
    d = np.sqrt(np.diag(C))
    C = C / np.outer(d, d)  # a correlation matrix
    return C * np.outer(scale, scale)


def random_positions(rng, target_xy, batch, n):
    """(batch, n, 2) platform positions 200 m .. 8 km from the target."""
    r = rng.uniform(200.0, 8000.0, (batch, n))
    th = rng.uniform(-math.pi, math.pi, (batch, n))
    return np.asarray(target_xy) + np.stack([r * np.cos(th), r * np.sin(th)], axis=-1)


# ---------------------------------------------------------------- covariance map


CASES = [(seed, n, gamma) for seed in range(6) for n in (1, 3, 10) for gamma in (0.0, 0.2, 1.0)]


@pytest.mark.parametrize("seed,n,gamma", CASES)
def test_information_form_equals_joseph_and_direct(seed, n, gamma):
    rng = np.random.default_rng(1000 * seed + 10 * n + int(10 * gamma))
    P = random_prior(rng)
    dt = rng.uniform(0.5, 5.0)
    F = paper_F(dt)
    Q = paper_Q(dt, *(10 ** rng.uniform(-4, 0, 2)))
    sigma = math.radians(rng.uniform(0.2, 5.0))
    target = rng.uniform(-5000.0, 5000.0, 2)
    positions = random_positions(rng, target, 7, n)  # a batch of 7 candidates

    info = position_information(NUMPY, target[0], target[1], positions[..., 0], positions[..., 1], sigma, gamma)
    assert all(m.shape == (7,) for m in info)
    closed = predicted_position_mse(P, F, Q, *info)
    assert closed.shape == (7,)

    for b in range(len(positions)):
        px, py = positions[b, :, 0], positions[b, :, 1]
        Pi = one_step_covariance(NUMPY, P, target, px, py, F, Q, sigma, gamma)  # information form
        H, r_var = measurement_model(NUMPY, target, px, py, sigma, gamma)
        Pj = predict_covariance(NUMPY, joseph_update(NUMPY, P, H, r_var)[0], F, Q)  # the EKF's Joseph form
        direct = direct_mse(P, target, positions[b], F, Q, sigma, gamma)
        assert closed[b] == pytest.approx(Pi[0, 0] + Pi[2, 2], rel=1e-10)
        assert Pi[0, 0] + Pi[2, 2] == pytest.approx(direct, rel=1e-10)
        assert Pj[0, 0] + Pj[2, 2] == pytest.approx(direct, rel=1e-10)
        # the full matrices too, not only their traces
        Pd = direct_next_covariance(P, target, positions[b], F, Q, sigma, gamma)
        for got in (Pi, Pj):
            np.testing.assert_allclose(got, Pd, rtol=1e-9, atol=1e-9 * np.abs(Pd).max())


def test_position_information_closed_form():
    """M = 1/2 [[W - Re Z, -Im Z], [-Im Z, W + Re Z]] with W = sum w_i,
    Z = sum w_i exp(2j theta_i), w_i = 1/(sigma^2 r_i^(2+gamma)) (the CRLB's form)."""
    rng = np.random.default_rng(7)
    target = np.array([1234.0, -567.0])
    positions = random_positions(rng, target, 1, 4)[0]
    sigma, gamma = math.radians(2.0), 0.2
    mxx, mxy, myy = position_information(NUMPY, *target, positions[:, 0], positions[:, 1], sigma, gamma)
    d = target - positions
    r = np.hypot(d[:, 0], d[:, 1])
    th = np.arctan2(d[:, 1], d[:, 0])
    w = 1.0 / (sigma**2 * r ** (2 + gamma))
    W, Z = w.sum(), np.sum(w * np.exp(2j * th))
    assert mxx == pytest.approx(0.5 * (W - Z.real), rel=1e-12)
    assert mxy == pytest.approx(-0.5 * Z.imag, rel=1e-12)
    assert myy == pytest.approx(0.5 * (W + Z.real), rel=1e-12)


def test_unbatched_information_form():
    """A single candidate (N, 2), no batch axis, works and agrees."""
    rng = np.random.default_rng(3)
    P = random_prior(rng)
    F, Q = paper_F(2.0), paper_Q(2.0, 1e-3, 1e-3)
    target = np.array([3000.0, 0.0])
    positions = random_positions(rng, target, 1, 3)[0]
    info = position_information(NUMPY, *target, positions[:, 0], positions[:, 1], 0.01, 0.2)
    got = float(predicted_position_mse(P, F, Q, *info))
    assert got == pytest.approx(direct_mse(P, target, positions, F, Q, 0.01, 0.2), rel=1e-10)


# ---------------------------------------------------------------- cost model


@pytest.fixture(scope="module")
def paper_a():
    return load_scenario("paper-a")


def test_greedy_costs_batched_equals_loop_and_by_hand(paper_a):
    rng = np.random.default_rng(11)
    cost = CostModel(paper_a)
    prior = EKF(paper_a).initial
    batch = random_positions(rng, prior.position, 25, paper_a.n_platforms)
    batched = cost.greedy_costs(prior, batch)
    assert batched.shape == (25,)
    F, Q = paper_F(2.0), paper_Q(2.0, 0.0, 0.0)
    threats = [((3000.0, -1500.0), 8e4)]  # paper: c_1 = [3, -1.5] km, kappa_1 = 0.08 km^2
    for b in range(len(batch)):
        one = float(cost.greedy_costs(prior, batch[b]))
        assert one == pytest.approx(batched[b], rel=1e-12)
        expected = (direct_mse(prior.P, prior.position, batch[b], F, Q, math.radians(1.0), 0.2)
                    + threat_penalty(batch[b], threats, 1e6))
        assert batched[b] == pytest.approx(expected, rel=1e-9)


def test_threat_part_is_eq26_times_weight(paper_a):
    rng = np.random.default_rng(12)
    threats = (Threat([3000.0, -1500.0], 8e4), Threat([-500.0, 2500.0], 3e5))
    with_t = paper_a.replace(threats=threats, threat_weight_m2=2.5e6)
    without = paper_a.replace(threats=())
    prior = EKF(paper_a).initial
    # some platforms near the threats (50..400 m), so the penalty is well above its floor
    batch = random_positions(rng, [3000.0, -1500.0], 16, 3)
    batch[:8, 0] = [3000.0, -1500.0] + rng.uniform(50.0, 400.0, (8, 1)) * [[0.6, 0.8]]
    batch[8:, 1] = [-500.0, 2500.0] + rng.uniform(50.0, 400.0, (8, 1)) * [[-0.8, 0.6]]
    threat_part = CostModel(with_t).greedy_costs(prior, batch) - CostModel(without).greedy_costs(prior, batch)
    for b in range(len(batch)):
        expected = threat_penalty(batch[b], [(t.center_m, t.kappa_m2) for t in threats], 2.5e6)
        assert expected > 2.5e6 * 6.1  # each of the 6 terms is >= 1, the near one well above
        assert threat_part[b] == pytest.approx(expected, rel=1e-9)


# ---------------------------------------------------------------- gradient


def later_priors(scenario, steps=(5, 15, 30)):
    """Priors x_{k|k-1}, P_{k|k-1} and positions pi_k along a greedy closed-loop run."""
    from compare import simulate

    run = simulate(scenario, make_planner("greedy"), seed=0, steps=max(steps))
    ekf = EKF(scenario)
    out = []
    for k in steps:
        prior = ekf.predict(Belief(run.estimate[k - 1], run.covariance[k - 1]))
        np.testing.assert_allclose(prior.x, run.prior_mean[k], rtol=1e-12, atol=1e-9)
        out.append((prior, run.positions[k], run.headings[k], Belief(run.estimate[k], run.covariance[k])))
    return out


@pytest.fixture(scope="module")
def beliefs(paper_a):
    ekf = EKF(paper_a)
    first = (ekf.initial, np.array(paper_a.platform_positions0), np.array(paper_a.platform_headings0), None)
    return [first] + later_priors(paper_a)


def fd_gradient(cost, prior, positions, h, central=True):
    n = len(positions)
    g = np.zeros((n, 2))
    J0 = float(cost.greedy_costs(prior, positions))
    for i in range(n):
        for j in range(2):
            e = np.zeros((n, 2))
            e[i, j] = h
            if central:
                g[i, j] = (float(cost.greedy_costs(prior, positions + e))
                           - float(cost.greedy_costs(prior, positions - e))) / (2 * h)
            else:
                g[i, j] = (float(cost.greedy_costs(prior, positions + e)) - J0) / h
    return g


def angle_between(a, b):
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


@pytest.mark.parametrize("which", range(4))
def test_exact_gradient_matches_central_difference(paper_a, beliefs, which):
    prior, positions, _, _ = beliefs[which]
    cost = CostModel(paper_a)
    exact = cost.greedy_gradient(prior, positions)
    assert exact.shape == (paper_a.n_platforms, 2)
    central = fd_gradient(cost, prior, positions, 1e-3)
    for i in range(len(positions)):
        assert np.linalg.norm(central[i]) > 0
        assert np.linalg.norm(exact[i] - central[i]) <= 1e-5 * np.linalg.norm(central[i]), f"platform {i}"


@pytest.mark.parametrize("which", range(4))
def test_paper_forward_difference_points_like_exact_gradient(paper_a, beliefs, which):
    prior, positions, _, _ = beliefs[which]
    cost = CostModel(paper_a)
    exact = cost.greedy_gradient(prior, positions)
    forward = fd_gradient(cost, prior, positions, paper_a.fd_step_m, central=False)
    assert paper_a.fd_step_m == 1.0  # the paper's delta
    for i in range(len(positions)):
        assert angle_between(forward[i], exact[i]) < 1.0, f"platform {i}"


def test_exact_gradient_without_threats_at_initial_belief(paper_a):
    """The MSE part alone (no threats) against central differences of the direct formula."""
    s = paper_a.replace(threats=())
    cost = CostModel(s)
    prior = EKF(s).initial
    positions = np.array(s.platform_positions0)
    exact = cost.greedy_gradient(prior, positions)
    F, Q = paper_F(2.0), paper_Q(2.0, 0.0, 0.0)
    h = 1e-3
    for i in range(3):
        for j in range(2):
            e = np.zeros((3, 2))
            e[i, j] = h
            d = (direct_mse(prior.P, prior.position, positions + e, F, Q, math.radians(1.0), 0.2)
                 - direct_mse(prior.P, prior.position, positions - e, F, Q, math.radians(1.0), 0.2)) / (2 * h)
            assert exact[i, j] == pytest.approx(d, rel=1e-5, abs=1e-7 * np.abs(exact).max())


# ---------------------------------------------------------------- planners


@pytest.mark.parametrize("which", range(4))
def test_greedy_fd_and_exact_headings_agree(paper_a, beliefs, which):
    prior, positions, headings, posterior = beliefs[which]
    if posterior is None:
        posterior = EKF(paper_a).update(prior, np.zeros(3), positions)
    request = plan_request(which, prior, posterior, EKF(paper_a).predict(posterior), positions, headings, paper_a,
                           CostModel(paper_a))
    fd = make_planner("greedy")
    exact = make_planner("greedy", gradient="exact")
    fd.reset(paper_a)
    exact.reset(paper_a)
    a = fd.plan(request).headings_rad
    b = exact.plan(request).headings_rad
    assert a.shape == b.shape == (3,)
    diff = np.degrees(np.abs((a - b + math.pi) % (2 * math.pi) - math.pi))
    assert np.all(diff < 1.0), diff
    # and the heading is the steepest descent direction of the cost
    g = CostModel(paper_a).greedy_gradient(prior, positions)
    down = np.arctan2(-g[:, 1], -g[:, 0])
    np.testing.assert_allclose(np.abs((b - down + math.pi) % (2 * math.pi) - math.pi), 0.0, atol=1e-12)
