"""Bounds: the posterior CRLB and the geometry bound (the closed-form optimal CRLB is
checked against Doğançay & Hmam (2008) in tests/test_published.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from compare import simulate
from models import load_scenario
from models.bounds import geometry_bound, posterior_crlb
from planners import make_planner

# ---------------------------------------------------------------- along a closed-loop run


@pytest.fixture(scope="module")
def run_a():
    s = load_scenario("paper-a")
    return s, simulate(s, make_planner("greedy"), seed=0, steps=60)


def test_geometry_bound_below_posterior_crlb(run_a):
    s, run = run_a
    bound = geometry_bound(s, run.truth)
    crlb = posterior_crlb(s, run.truth, run.positions)
    assert bound.shape == crlb.shape == (61,)
    assert np.all(np.isfinite(bound)) and np.all(np.isfinite(crlb))
    assert np.all(bound <= crlb * (1 + 1e-12)), np.flatnonzero(bound > crlb)


def test_geometry_bound_positive_non_increasing(run_a):
    s, run = run_a
    bound = geometry_bound(s, run.truth)
    assert np.all(bound > 0)
    assert np.all(np.diff(bound) <= 0)
    # at step 0, before anyone moved: the prior's position information plus the
    # first bearings, from the starting ranges (an independent evaluation)
    r0 = np.hypot(*(np.array(s.platform_positions0) - [5000.0, 1000.0]).T)
    info0 = 2.0 / 5e6 + np.sum(1.0 / (s.bearing_sigma_rad**2 * r0 ** (2.0 + s.noise_exponent)))
    assert bound[0] == pytest.approx(4.0 / info0, rel=1e-12)


def test_posterior_crlb_at_step_zero(run_a):
    """Step 0 of the posterior CRLB: P0^-1 plus the FIM of the first bearings at the truth."""
    s, run = run_a
    crlb = posterior_crlb(s, run.truth, run.positions)
    d = np.array([5000.0, 1000.0]) - np.array(s.platform_positions0)
    r = np.hypot(d[:, 0], d[:, 1])
    w = 1.0 / (s.bearing_sigma_rad**2 * r ** (2.0 + s.noise_exponent))
    th = np.arctan2(d[:, 1], d[:, 0])
    u = np.stack([-np.sin(th), np.cos(th)], axis=-1)
    J = np.eye(2) / 5e6 + np.einsum("i,ij,ik->jk", w, u, u)
    assert crlb[0] == pytest.approx(np.trace(np.linalg.inv(J)), rel=1e-9)


def test_posterior_crlb_recursion_in_information_form():
    """The whole recursion on paper-c (process noise): J_k = (F J_{k-1}^-1 F^T + Q)^-1
    + sum_i u_i u_i^T / (sigma^2 r_i^(2+gamma)) (position rows), J_0^-1 = P_{0|-1}."""
    s = load_scenario("paper-c")
    run = simulate(s, make_planner("greedy"), seed=1, steps=25)
    crlb = posterior_crlb(s, run.truth, run.positions)
    T = s.dt_s
    F = np.kron(np.eye(2), np.array([[1.0, T], [0.0, 1.0]]))
    B = np.array([[T**4 / 4, T**3 / 2], [T**3 / 2, T**2]])
    Q = np.zeros((4, 4))
    Q[:2, :2], Q[2:, 2:] = 0.02 * B, 0.1 * B  # the truth's q = (2e-8, 1e-7) km^2/s^4
    cov = 5e6 * np.eye(4)
    for k in range(len(run.truth)):
        x, p = run.truth[k], run.positions[k]
        d = np.array([x[0], x[2]]) - p
        r = np.hypot(d[:, 0], d[:, 1])
        th = np.arctan2(d[:, 1], d[:, 0])
        w = 1.0 / (s.bearing_sigma_rad**2 * r ** (2.0 + s.noise_exponent))
        J = np.linalg.inv(cov)
        for wi, ti in zip(w, th):
            u = np.array([-math.sin(ti), 0.0, math.cos(ti), 0.0])
            J = J + wi * np.outer(u, u)
        post = np.linalg.inv(J)
        assert crlb[k] == pytest.approx(post[0, 0] + post[2, 2], rel=1e-7), k
        cov = F @ post @ F.T + Q


def test_geometry_bound_below_crlb_when_platforms_start_near_the_target():
    """The geometry bound claims no admissible path beats it.  A platform may come closer
    than d_min to the target (the safety layer keeps clearance from the estimate, not
    from the truth), though no scenario starts one inside d_min; at step 0 nobody has
    moved, so the range is the starting range: 100 m, with d_min = 50 m here."""
    s = load_scenario("paper-a").replace(d_min_m=50.0)
    th = np.radians([90.0, 210.0, 330.0])
    p0 = np.array([5000.0, 1000.0]) + 100.0 * np.column_stack([np.cos(th), np.sin(th)])
    s = s.replace(platform_positions0=p0, platform_headings0=None)
    # step 0 alone: the bearings are taken where the platforms start
    truth0, positions0 = np.array(s.target_state0)[None], p0[None]
    # evenly spaced at equal range is the optimal geometry: equality up to rounding
    assert geometry_bound(s, truth0)[0] <= posterior_crlb(s, truth0, positions0)[0] * (1 + 1e-12)
    # and along a closed-loop run (an admissible path by construction)
    run = simulate(s, make_planner("greedy"), seed=0, steps=10)
    bound = geometry_bound(s, run.truth)
    crlb = posterior_crlb(s, run.truth, run.positions)
    assert np.all(bound <= crlb * (1 + 1e-12)), np.flatnonzero(bound > crlb)
