"""The published pack (docs/published.md): each test reproduces one number or closed
form that others published, with our model, to the tolerance docs/published.md states.
The Monte Carlo items run in the ``published`` suite (compare/suite/shipped/published.toml)
and in docs/scripts/gordon_1993.py; docs/published.md quotes their tables."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models import load_scenario
from models.bounds import optimal_crlb_trace, posterior_crlb
from models.covariance import joseph_update, measurement_model, position_information, position_logdet
from models.ops import NUMPY
from models.safety import apply_safety, clamp_turn, step_positions
from models.viability import Clearance, backup_margin, eroded_clearance_m, inflated_clearance_m, loiter_radius_m

# ---------------------------------------------------------------- Doğançay & Hmam (2008)

SIGMA_5DEG = math.radians(5.0)


# ---------------------------------------------------------------- optimal CRLB


@pytest.mark.parametrize("ranges,expected", [
    # Dogancay & Hmam (2008), "Optimal angular sensor separation for AOA localization",
    # sigma = 5 deg, range-independent noise: the five worked examples.
    ((100.0, 100.0, 100.0), 101.5391),
    ((100.0, 90.0, 80.0), 80.2244),
    ((30.0, 90.0, 100.0), 40.9340),
    ((100.0, 90.0, 70.0, 80.0), 52.1794),
    ((100.0,) * 5, 60.9235),
])
def test_optimal_crlb_reference_values(ranges, expected):
    assert optimal_crlb_trace(np.array(ranges), SIGMA_5DEG) == pytest.approx(expected, rel=1e-4)
    assert optimal_crlb_trace(np.array(ranges), SIGMA_5DEG, gamma=0.0) == pytest.approx(expected, rel=1e-4)


def crlb_trace(thetas, ranges, sigma, gamma=0.0):
    """tr of the inverse of the 2x2 FIM sum_i u_i u_i^T / (sigma^2 r_i^(2+gamma)),
    u_i = [-sin th_i, cos th_i]; ``thetas`` may carry leading batch axes."""
    th = np.asarray(thetas, dtype=float)
    w = 1.0 / (sigma**2 * np.asarray(ranges, dtype=float) ** (2.0 + gamma))
    ux, uy = -np.sin(th), np.cos(th)
    a = np.sum(w * ux * ux, axis=-1)
    b = np.sum(w * ux * uy, axis=-1)
    c = np.sum(w * uy * uy, axis=-1)
    det = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(det > 0, (a + c) / det, np.inf)


def test_single_sensor_cannot_localise():
    assert optimal_crlb_trace(np.array([100.0]), SIGMA_5DEG) == math.inf


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("gamma", [0.0, 0.2, 1.0])
def test_optimal_never_above_random_placements(seed, gamma):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    ranges = rng.uniform(20.0, 2000.0, n)
    sigma = math.radians(rng.uniform(0.5, 5.0))
    best = optimal_crlb_trace(ranges, sigma, gamma)
    thetas = rng.uniform(-math.pi, math.pi, (5000, n))
    traces = crlb_trace(thetas, ranges, sigma, gamma)
    assert np.isfinite(best) and best > 0
    assert best <= traces.min() * (1.0 + 1e-12)


def grid_minimum(ranges, sigma, gamma, step_deg=0.25):
    """Brute-force least CRLB trace over placements; the first sensor is fixed at 0
    (rotation does not change the trace) and the others range over [0, 180) deg
    (the FIM depends on the angles modulo 180 deg)."""
    grid = np.radians(np.arange(0.0, 180.0, step_deg))
    n = len(ranges)
    if n == 2:
        thetas = np.stack([np.zeros_like(grid), grid], axis=-1)
    elif n == 3:
        a, b = np.meshgrid(grid, grid, indexing="ij")
        thetas = np.stack([np.zeros_like(a), a, b], axis=-1)
    else:
        raise ValueError(n)
    return float(crlb_trace(thetas, ranges, sigma, gamma).min())


@pytest.mark.parametrize("ranges,gamma", [
    ((100.0, 100.0), 0.0),
    ((100.0, 60.0), 0.0),
    ((500.0, 3000.0), 0.2),
    ((100.0, 90.0, 80.0), 0.0),  # balanced: the vector sum can vanish
    ((30.0, 90.0, 100.0), 0.0),  # one dominant sensor
    ((1000.0, 1500.0, 4000.0), 0.2),
    ((200.0, 300.0, 2000.0), 1.0),
    ((50.0, 400.0, 450.0), 1.0),
])
def test_optimal_equals_grid_minimum(ranges, gamma):
    ranges = np.array(ranges)
    sigma = math.radians(1.0)
    assert optimal_crlb_trace(ranges, sigma, gamma) == pytest.approx(grid_minimum(ranges, sigma, gamma), rel=1e-3)


# ---------------------------------------------------------------- Doğançay (2012), eqs. 48-50
# A UAV flying v T a step and turning at most phi a step (eqs. 13-14, the turn clamp of
# section 4.3) loiters on the circle through its waypoints.  The closed forms, written
# here as the paper gives them (docs/published.md): the loiter radius (eq. 48), the
# clearance a waypoint rule keeps at worst when a UAV reaches the circle heading at its
# centre (eq. 49), and the radius that restores the clearance (eq. 50).


def circumcircle(a, b, c):
    """Centre and radius of the circle through three points (the perpendicular bisectors)."""
    (ax, ay), (bx, by), (cx, cy) = a, b, c
    d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    ux = ((ax**2 + ay**2) * (by - cy) + (bx**2 + by**2) * (cy - ay) + (cx**2 + cy**2) * (ay - by)) / d
    uy = ((ax**2 + ay**2) * (cx - bx) + (bx**2 + by**2) * (ax - cx) + (cx**2 + cy**2) * (bx - ax)) / d
    return np.array([ux, uy]), math.hypot(ax - ux, ay - uy)


def clearance_scenario(d_min_m, turn_deg):
    """dogancay-2012's kinematics (v = 30 m/s, T = 10 s) with the given clearance and turn limit."""
    return load_scenario("dogancay-2012").replace(d_min_m=d_min_m, max_turn_rad=math.radians(turn_deg))


def fly_at_circle(scenario, start_m, heading_rad, steps):
    """Waypoints (steps + 1, 2) of a platform that wants to hold its heading, through our
    safety layer (clearance around the origin, then the turn clamp)."""
    p, h = np.array([start_m], dtype=float), np.array([heading_rad])
    out = [p[0].copy()]
    step_m = scenario.speed_mps * scenario.dt_s
    for _ in range(steps):
        h = apply_safety(p, h, h, np.zeros(2), scenario).headings
        p = step_positions(p, h, step_m, 1.0)
        out.append(p[0].copy())
    return np.array(out)


def least_distance_of_legs(waypoints):
    """The least distance from the origin of the straight legs between waypoints."""
    a, b = waypoints[:-1], waypoints[1:]
    d = b - a
    t = np.clip(-np.einsum("ij,ij->i", a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.hypot(*(a + t[:, None] * d).T).min())


@pytest.mark.parametrize("step_m,turn_deg", [(300.0, 30.0), (300.0, 40.0), (60.0, 40.0), (120.0, 7.5)])
def test_loiter_radius_eq48(step_m, turn_deg):
    """A platform that wants to turn harder than the limit, clamped every step, flies a
    regular polygon whose waypoints all lie on the circle of eq. 48 (and closes after
    360/phi steps where that is a whole number)."""
    turn = math.radians(turn_deg)
    n = round(360.0 / turn_deg)
    p, h = np.zeros((1, 2)), np.zeros(1)
    waypoints = [p[0].copy()]
    for _ in range(n):
        h, clamped = clamp_turn(h, h + math.pi / 2, turn)
        assert clamped.all()
        p = step_positions(p, h, step_m, 1.0)
        waypoints.append(p[0].copy())
    waypoints = np.array(waypoints)
    centre, radius = circumcircle(*waypoints[:3])
    assert radius == pytest.approx(loiter_radius_m(step_m, turn), rel=1e-9)
    np.testing.assert_allclose(np.hypot(*(waypoints - centre).T), radius, rtol=1e-9)
    np.testing.assert_allclose(waypoints[-1], waypoints[0], atol=1e-9 * radius)


def test_eroded_clearance_eq49_published_value():
    """The paper's example: phi = 30 deg, kappa = 1 km (v T = 300 m) erodes to 699.5 m."""
    assert eroded_clearance_m(1000.0, 300.0, math.radians(30.0)) == pytest.approx(699.5, abs=0.05)


@pytest.mark.parametrize("kappa_m,turn_deg", [(1000.0, 30.0), (1000.0, 40.0), (500.0, 20.0)])
def test_eroded_clearance_eq49_against_our_safety_layer(kappa_m, turn_deg):
    """Our safety layer (the paper's rule: rotate for clearance, then clamp) at the
    kappa circle, heading at its centre: the platform turns away at the limit, its first
    waypoints lie on a loiter circle of eq. 48's radius, and that circle comes within
    eq. 49's distance of the centre; the straight legs it flies stay outside eq. 49's
    distance and within the sagitta R (1 - cos(phi/2)) of it (a brute force over the
    start headings and distances)."""
    s = clearance_scenario(kappa_m, turn_deg)
    step_m, turn = s.speed_mps * s.dt_s, s.max_turn_rad
    worst = fly_at_circle(s, (kappa_m, 0.0), math.pi, 3)
    centre, radius = circumcircle(*worst[:3])
    assert radius == pytest.approx(loiter_radius_m(step_m, turn), rel=1e-9)
    assert np.hypot(*centre) - radius == pytest.approx(eroded_clearance_m(kappa_m, step_m, turn), rel=1e-9)
    least = min(least_distance_of_legs(fly_at_circle(s, (d, 0.0), math.pi + off, 8))
                for d in np.linspace(kappa_m, kappa_m + step_m, 7)
                for off in np.radians(np.linspace(-60.0, 60.0, 25)))
    kappa_hat = eroded_clearance_m(kappa_m, step_m, turn)
    assert kappa_hat <= least <= kappa_hat + loiter_radius_m(step_m, turn) * (1.0 - math.cos(turn / 2.0))


@pytest.mark.parametrize("kappa_m,turn_deg", [(1000.0, 30.0), (500.0, 40.0)])
def test_inflated_clearance_eq50_restores_it(kappa_m, turn_deg):
    """With the clearance circle inflated to eq. 50's radius, the worst loiter circle of
    our safety layer comes to kappa exactly, and no leg flown from any start heading or
    distance enters the kappa circle."""
    turn = math.radians(turn_deg)
    inflated = inflated_clearance_m(kappa_m, 300.0, turn)
    assert eroded_clearance_m(inflated, 300.0, turn) == pytest.approx(kappa_m, rel=1e-12)
    s = clearance_scenario(inflated, turn_deg)
    worst = fly_at_circle(s, (inflated, 0.0), math.pi, 3)
    centre, radius = circumcircle(*worst[:3])
    assert np.hypot(*centre) - radius == pytest.approx(kappa_m, rel=1e-9)
    least = min(least_distance_of_legs(fly_at_circle(s, (d, 0.0), math.pi + off, 8))
                for d in np.linspace(inflated, inflated + 300.0, 5)
                for off in np.radians(np.linspace(-60.0, 60.0, 13)))
    assert least >= kappa_m




# the viable rule (the safety layer's backup manoeuvre) against eqs. 48-50, on
# emitter-approach's kinematics: L = v T = 300 m, phi = 30 deg, kappa = d_min = 1 km about the estimate
VIABLE = load_scenario("emitter-approach").replace(safety_rule="viable", clearance_model="estimate")
L = VIABLE.speed_mps * VIABLE.dt_s
PHI, D = VIABLE.max_turn_rad, VIABLE.d_min_m


def full_rate_turn(distance, steps=12):
    """Waypoints of a platform at ``distance`` east of the target, heading straight at it,
    that turns by phi at every step (``models.kinematics``)."""
    p, psi, out = np.array([distance, 0.0]), math.pi, [np.array([distance, 0.0])]
    for _ in range(steps):
        psi += PHI
        p = step_positions(p, psi, VIABLE.speed_mps, VIABLE.dt_s)
        out.append(p)
    return np.array(out)


def test_dogancay_2012_loiter_radius_and_eroded_clearance():
    """Eq. 48 is the circle a full-rate turn's waypoints lie on; eq. 49 its nearest point to
    the target for a platform arriving at kappa head-on, 699.5 m as published for
    phi = 30 deg, kappa = 1 km (L = vT = 300 m)."""
    points = full_rate_turn(D)
    centre, radius = circumcircle(*points[:3])
    assert radius == pytest.approx(loiter_radius_m(L, PHI), rel=1e-12)
    assert np.allclose(np.hypot(*(points - centre).T), radius, rtol=1e-12)  # every waypoint on it
    assert np.hypot(*centre) - radius == pytest.approx(eroded_clearance_m(D, L, PHI), rel=1e-12)
    assert eroded_clearance_m(D, L, PHI) == pytest.approx(699.5, abs=0.05)
    assert np.hypot(*points.T).min() >= eroded_clearance_m(D, L, PHI)  # no waypoint comes closer


def test_dogancay_2012_inflation_restores_the_clearance():
    """Eq. 50: arriving head-on at the inflated radius, the loiter keeps kappa; the viable
    rule's backup from there is clear, and from kappa itself it is not."""
    kappa = inflated_clearance_m(D, L, PHI)
    centre, radius = circumcircle(*full_rate_turn(kappa)[:3])
    assert np.hypot(*centre) - radius == pytest.approx(D, rel=1e-12)
    margin, ok, _ = backup_margin(np.array([kappa, 0.0]), math.pi, np.zeros(2), np.zeros(2), Clearance(D), VIABLE)
    assert ok and margin >= 0.0
    _, ok, _ = backup_margin(np.array([D, 0.0]), math.pi, np.zeros(2), np.zeros(2), Clearance(D), VIABLE)
    assert not ok


def test_a_platform_flying_at_the_target_turns_off_before_the_inflated_radius():
    """The rule in closed form: flying straight at a stationary target, the platform is
    turned off (averted) once a straight leg would end nearer than the inflated radius's
    discrete counterpart, never nearer than kappa after."""
    s = VIABLE.replace(max_turn_rad=PHI)
    p, h, first_averted, closest = np.array([[5000.0, 0.0]]), np.array([math.pi]), None, math.inf
    for _ in range(80):
        result = apply_safety(p, h, np.array([math.atan2(-p[0, 1], -p[0, 0])]), np.zeros(2), s)
        if result.averted[0] and first_averted is None:
            first_averted = math.hypot(*p[0])
        p, h = step_positions(p, result.headings, L, 1.0), result.headings
        closest = min(closest, math.hypot(*p[0]))
    assert closest >= D * (1 - 1e-9)
    assert inflated_clearance_m(D, L, PHI) - L <= first_averted <= inflated_clearance_m(D, L, PHI) + L


# ---------------------------------------------------------------- Bishop et al. (2010)


def fim_determinant(thetas, ranges_m, sigma_rad, gamma):
    """det of our position information (eqs. 7, 9) of bearing sensors at angles ``thetas``
    (..., N) around a target at the origin, at ``ranges_m``."""
    thetas = np.asarray(thetas, dtype=float)
    px, py = ranges_m * np.cos(thetas), ranges_m * np.sin(thetas)
    mxx, mxy, myy = position_information(NUMPY, 0.0, 0.0, px, py, sigma_rad, gamma)
    return mxx * myy - mxy**2


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_d_optimal_equal_range_geometry(n):
    """N bearing sensors at one range r: the largest det of the FIM is N^2 / (4 sigma^4
    r^(4 + 2 gamma)), reached at an angular spacing of pi/N (60 and 120 deg for three)
    and by no random placement exceeded."""
    sigma, r, gamma = math.radians(2.0), 3000.0, 0.8
    best = n**2 / (4.0 * sigma**4 * r ** (4.0 + 2.0 * gamma))
    spaced = np.arange(n) * math.pi / n
    assert fim_determinant(spaced, r, sigma, gamma) == pytest.approx(best, rel=1e-9)
    if n > 2:  # 2 pi/N too, where that is not one line (two sensors at 0 and 180 deg)
        assert fim_determinant(2.0 * spaced, r, sigma, gamma) == pytest.approx(best, rel=1e-9)
    random = np.random.default_rng(n).uniform(-math.pi, math.pi, (20000, n))
    assert fim_determinant(random, r, sigma, gamma).max() <= best * (1.0 + 1e-12)


# ---------------------------------------------------------------- one AOA sensor and a Gaussian prior (2022)


def one_bearing_posterior(prior_position_cov, thetas, r_m, sigma_rad, gamma):
    """Our bound's update (the posterior CRLB of ``posterior_crlb`` and the EKF's Joseph
    form) after one bearing from a sensor at range ``r_m`` and angle ``thetas`` (M,) around
    a target at the origin whose prior position covariance is ``prior_position_cov``:
    the trace (``posterior_crlb`` itself) and the log-determinant of the position block."""
    s = load_scenario("dogancay-2012")
    P0 = np.diag([1.0, 1e-4, 1.0, 1e-4])
    P0[np.ix_([0, 2], [0, 2])] = prior_position_cov
    s = s.replace(ekf_cov0=P0, bearing_sigma_rad=sigma_rad, noise_exponent=gamma)
    thetas = np.asarray(thetas, dtype=float)
    truth = np.zeros((len(thetas), 1, 4))
    sensor = r_m * np.stack([np.cos(thetas), np.sin(thetas)], axis=-1)[:, None, None, :]  # (M, 1, 1, 2)
    trace = posterior_crlb(s, truth, sensor)[:, 0]
    H, r_var = measurement_model(NUMPY, (np.zeros((len(thetas), 1)),) * 2, sensor[:, 0, :, 0], sensor[:, 0, :, 1],
                                 sigma_rad, gamma)
    P, _ = joseph_update(NUMPY, np.broadcast_to(P0, (len(thetas), 4, 4)), H, r_var)
    return trace, position_logdet(NUMPY, P)


@pytest.mark.parametrize("seed,gamma", [(0, 0.0), (1, 0.8), (2, 1.6), (3, 0.2)])
def test_single_sensor_with_a_gaussian_prior_sits_on_the_minor_axis(seed, gamma):
    """Sensors 22(24):9802 (2022), AOA localisation with a Gaussian prior: for one sensor,
    "optimal sensor placement is shown to align with the minor axis of the prior covariance
    error ellipse for both optimality criteria" (D and A, on the approximate Bayesian FIM,
    the prior's information plus the bearing's at the prior mean, which is what our
    posterior CRLB is with the truth at the prior mean).  Over sensor angles at one range
    (a 0.05 deg grid), our bound's trace and log-determinant are least on the minor axis,
    and there equal the closed forms of the matrix determinant lemma: with the prior's
    eigenvalues l1 >= l2 and the bearing's information w = 1/(sigma^2 r^(2+gamma)),
    tr = l1/(1 + w l1) + l2 and det = l1 l2/(1 + w l1)."""
    rng = np.random.default_rng(seed)
    l1 = rng.uniform(1e5, 4e6)
    l2 = l1 / rng.uniform(1.5, 10.0)
    tilt = rng.uniform(0.0, math.pi)
    major, minor = np.array([math.cos(tilt), math.sin(tilt)]), np.array([-math.sin(tilt), math.cos(tilt)])
    prior = l1 * np.outer(major, major) + l2 * np.outer(minor, minor)
    r_m, sigma = rng.uniform(2e3, 2e4), math.radians(rng.uniform(0.05, 3.0)) / 1e3 ** (gamma / 2.0)
    w = 1.0 / (sigma**2 * r_m ** (2.0 + gamma))
    grid = np.radians(np.arange(0.0, 360.0, 0.05))
    trace, logdet = one_bearing_posterior(prior, grid, r_m, sigma, gamma)
    axis = math.atan2(minor[1], minor[0])
    for best in (grid[np.argmin(trace)], grid[np.argmin(logdet)]):
        off = abs((best - axis + math.pi / 2.0) % math.pi - math.pi / 2.0)  # the axis either way
        assert off <= math.radians(0.05)
    on_axis_trace, on_axis_logdet = one_bearing_posterior(prior, [axis, axis + math.pi], r_m, sigma, gamma)
    np.testing.assert_allclose(on_axis_trace, l1 / (1.0 + w * l1) + l2, rtol=1e-9)
    np.testing.assert_allclose(on_axis_logdet, math.log(l1 * l2 / (1.0 + w * l1)), rtol=1e-9)
    assert trace.min() >= on_axis_trace.min() * (1.0 - 1e-12) and logdet.min() >= on_axis_logdet.min() - 1e-12


# ---------------------------------------------------------------- Gordon, Salmond & Smith (1993)


def gordon_runs(estimator, seeds):
    from compare.simulate import simulate_batch
    from planners import make_planner

    s = load_scenario("gordon-1993")
    return simulate_batch(s, [make_planner("straight") for _ in seeds], seeds, estimator=estimator)


def test_bootstrap_filter_consistent_where_the_ekf_is_not():
    """The paper's bearings-only example: the bootstrap filter (Stone Soup's, ``stonesoup-pf``)
    "greatly superior" to the EKF.  Its RMSE is the Monte Carlo item (docs/published.md,
    docs/scripts/gordon_1993.py: over seeds 0:100, 937 m against 2,699 m at the 24th
    bearing, made by the EKF's diverged runs; four seeds are too few for it).  Here, on seeds
    not used to measure it, what holds run by run: the particle filter's position NEES at
    the last bearing is consistent (below 6 on average; 2.15 over 0:100), the EKF's is not
    (above 50; 7,960 over 0:100)."""
    pytest.importorskip("stonesoup")
    seeds = list(range(1000, 1004))
    nees = {}
    for name in ("ekf", "stonesoup-pf"):
        runs = gordon_runs(name, seeds)
        e = np.array([(r.estimate[-1] - r.truth[-1])[[0, 2]] for r in runs])
        P = np.array([r.covariance[-1][np.ix_([0, 2], [0, 2])] for r in runs])
        nees[name] = float(np.mean(np.einsum("si,si->s", e, np.linalg.solve(P, e[..., None])[..., 0])))
    assert nees["stonesoup-pf"] < 6.0 < 50.0 < nees["ekf"], nees


# ---------------------------------------------------------------- the bound said as published


def test_the_crlb_is_said_not_to_bound_a_fixed_prior_means_mse():
    """simulate's mse.png (and the report's figures) label the posterior CRLB as no bound on
    the Monte Carlo MSE when the prior mean is fixed, and only then; reproduce's summary
    says so too."""
    import matplotlib.pyplot as plt

    from compare import simulate
    from compare.report.plots import draw_monte_carlo_mse
    from compare.report.reproduce import CRLB_CAVEAT
    from planners import make_planner

    for prior_mean, said in (("fixed", True), ("drawn", False)):
        s = load_scenario("paper-a").replace(prior_mean=prior_mean)
        fig, ax = plt.subplots()
        draw_monte_carlo_mse(ax, [simulate(s, make_planner("straight"), seed=0, steps=2)])
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        plt.close(fig)
        assert any(label.startswith("posterior CRLB") for label in labels)
        assert any("the MSE can sit below it" in label for label in labels) == said
    assert "can sit below it" in CRLB_CAVEAT
