"""Property tests of the shared safety layer (paper sections 4.1 and 4.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from models import load_scenario
from models.safety import apply_safety, rotate_for_clearance, step_positions

SCENARIO = load_scenario("paper-a")
V, T, D_MIN = 30.0, 2.0, 500.0
L = V * T  # 60 m per step
TURN_TOL = 1e-12


def wrap(a):
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def next_position(p, psi):
    """Eq. 13 with |u| = v T, written here."""
    return np.asarray(p, dtype=float) + L * np.array([math.cos(psi), math.sin(psi)])


def dist(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1])


def test_scenario_constants():
    assert SCENARIO.speed_mps == V and SCENARIO.dt_s == T and SCENARIO.d_min_m == D_MIN
    assert SCENARIO.max_turn_rad == pytest.approx(math.radians(40.0), rel=1e-15)


# ---------------------------------------------------------------- strategies

angles = st.floats(-math.pi, math.pi, allow_nan=False)
wide_angles = st.floats(-20.0, 20.0, allow_nan=False)  # headings need not come wrapped
turn_limits = st.sampled_from([None, math.radians(1.0), math.radians(10.0), math.radians(90.0), math.pi])


@st.composite
def platforms(draw, max_n=4):
    """Platforms placed by distance from the centre (concentrated around the d_min circle)."""
    n = draw(st.integers(1, max_n))
    center = np.array([draw(st.floats(-5000, 5000)), draw(st.floats(-5000, 5000))])
    r = [draw(st.one_of(st.floats(0.0, 3000.0), st.floats(D_MIN - 2 * L, D_MIN + 2 * L)))
         for _ in range(n)]
    phi = [draw(angles) for _ in range(n)]
    pos = center + np.column_stack([np.multiply(r, np.cos(phi)), np.multiply(r, np.sin(phi))])
    previous = np.array([draw(wide_angles) for _ in range(n)])
    proposal = np.array([draw(wide_angles) for _ in range(n)])
    return pos, previous, proposal, center


def scenario_for(turn):
    return SCENARIO if turn is None else SCENARIO.replace(max_turn_rad=turn)


SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------- properties


@SETTINGS
@given(st.lists(st.tuples(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5), wide_angles), min_size=1, max_size=5),
       st.floats(0.1, 100.0), st.floats(0.1, 10.0))
def test_step_length_is_v_times_T(rows, v, dt):
    p = np.array([[x, y] for x, y, _ in rows])
    psi = np.array([a for _, _, a in rows])
    nxt = step_positions(p, psi, v, dt)
    assert nxt.shape == p.shape
    step = np.hypot(*(nxt - p).T)
    np.testing.assert_allclose(step, v * dt, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(p).max()))
    # the direction is the heading
    np.testing.assert_allclose(wrap(np.arctan2((nxt - p)[:, 1], (nxt - p)[:, 0]) - psi), 0.0,
                               atol=1e-6)


@SETTINGS
@given(platforms(), turn_limits)
def test_safety_properties(case, turn):
    pos, previous, proposal, center = case
    s = scenario_for(turn)
    phi = s.max_turn_rad
    res = apply_safety(pos, previous, proposal, center, s)
    n = len(pos)
    for a in ("headings", "rotated", "clamped", "violated", "clearance_m"):
        assert np.shape(getattr(res, a)) == (n,)
    assert np.all(np.isfinite(res.headings))

    for i in range(n):
        psi = float(res.headings[i])
        nxt = next_position(pos[i], psi)
        clearance = dist(nxt, center)

        # turn rate (eq. 14, section 4.3)
        assert abs(float(wrap(psi - previous[i]))) <= phi + TURN_TOL

        # the recorded clearance and violation flag describe the flown step
        assert res.clearance_m[i] == pytest.approx(clearance, rel=1e-9, abs=1e-6)
        if clearance < D_MIN - 1e-6:
            assert res.violated[i]
        if res.violated[i]:
            assert clearance < D_MIN

        landing = dist(next_position(pos[i], proposal[i]), center)
        r0 = dist(pos[i], center)
        if landing > D_MIN + 1e-6:
            # a proposal that already clears the circle is not rotated (eq. 25)
            assert not res.rotated[i]
        if not res.rotated[i] and not res.clamped[i]:
            assert abs(float(wrap(psi - proposal[i]))) < 1e-9
        if not res.rotated[i]:
            assert landing >= D_MIN * (1 - 1e-8)

        if res.rotated[i] and not res.clamped[i]:
            if r0 + L < D_MIN:
                # nothing reachable is outside: head straight away from the centre
                away = math.atan2(pos[i][1] - center[1], pos[i][0] - center[0])
                assert abs(float(wrap(psi - away))) < 1e-9
            else:
                # onto the circle (section 4.1)
                assert clearance == pytest.approx(D_MIN, abs=1e-6)
                assert not res.violated[i]


@st.composite
def near_circle(draw):
    """One platform within a step of the circle, proposing a heading roughly inwards."""
    center = np.array([draw(st.floats(-5000, 5000)), draw(st.floats(-5000, 5000))])
    r0 = draw(st.floats(D_MIN - L + 1e-3, D_MIN + L - 1e-3))
    phi = draw(angles)
    pos = center + r0 * np.array([[math.cos(phi), math.sin(phi)]])
    proposal = np.array([phi + math.pi + draw(st.floats(-1.5, 1.5))])
    return pos, proposal, center


@SETTINGS
@given(near_circle())
def test_rotation_is_the_least_one(case):
    """No heading nearer to the proposal than the rotated one lands outside the circle."""
    pos, proposal, center = case
    headings, rotated = rotate_for_clearance(pos, proposal, center, D_MIN, L)
    assume(rotated[0])
    turn = abs(float(wrap(headings[0] - proposal[0])))
    assert turn > 0
    assert dist(next_position(pos[0], headings[0]), center) == pytest.approx(D_MIN, abs=1e-6)
    # every heading turned less than that (either way) lands inside
    for frac in np.linspace(0.0, 1.0, 201)[:-1]:
        for sign in (1.0, -1.0):
            psi = proposal[0] + sign * frac * turn * (1.0 - 1e-9)
            assert dist(next_position(pos[0], psi), center) < D_MIN + 1e-6
    # and with no turn limit the safety layer flies exactly that heading
    res = apply_safety(pos, np.array([proposal[0]]), proposal, center, SCENARIO.replace(max_turn_rad=math.pi))
    assert not res.clamped[0]
    assert abs(float(wrap(res.headings[0] - headings[0]))) < 1e-12


@SETTINGS
@given(platforms(), turn_limits)
def test_unchanged_when_landing_outside(case, turn):
    pos, previous, proposal, center = case
    outside = np.array([dist(next_position(p, h), center) > D_MIN + 1e-6 for p, h in zip(pos, proposal)])
    assume(outside.any())
    headings, rotated = rotate_for_clearance(pos, proposal, center, D_MIN, L)
    assert not rotated[outside].any()
    np.testing.assert_array_equal(headings[outside], proposal[outside])


@st.composite
def near_circle_with_history(draw):
    """Platforms within two steps of the circle, any previous heading and proposal."""
    n = draw(st.integers(1, 3))
    center = np.array([draw(st.floats(-5000, 5000)), draw(st.floats(-5000, 5000))])
    r = [draw(st.floats(D_MIN - 2 * L, D_MIN + 2 * L)) for _ in range(n)]
    phi = [draw(angles) for _ in range(n)]
    pos = center + np.column_stack([np.multiply(r, np.cos(phi)), np.multiply(r, np.sin(phi))])
    previous = np.array([draw(wide_angles) for _ in range(n)])
    proposal = np.array([draw(wide_angles) for _ in range(n)])
    return pos, previous, proposal, center


@SETTINGS
@given(st.one_of(platforms(), near_circle_with_history()), turn_limits)
def test_clearance_kept_wherever_the_turn_limit_allows(case, turn):
    """DESIGN.md: clearance is kept after the safety layer wherever the turn limit
    allows it; a step that breaks it is one where no turn-feasible heading clears."""
    pos, previous, proposal, center = case
    s = scenario_for(turn)
    phi = s.max_turn_rad
    res = apply_safety(pos, previous, proposal, center, s)
    grid = np.linspace(-1.0, 1.0, 2001)
    for i in range(len(pos)):
        feasible = previous[i] + phi * grid
        nxt = pos[i] + L * np.column_stack([np.cos(feasible), np.sin(feasible)])
        best = np.hypot(*(nxt - center).T).max()
        if best > D_MIN + 1e-6:
            assert not res.violated[i], (i, best)
            assert res.clearance_m[i] >= D_MIN * (1 - 1e-8)
        if res.violated[i]:
            assert best < D_MIN + 1e-6


def test_recovery_when_least_rotation_is_beyond_the_turn_limit():
    """Just outside the circle, flying north (tangent, clear), asked to turn towards the
    centre: the least rotation is onto the south edge of the clear arc, beyond 40 deg;
    the north edge of the arc is within 40 deg of the previous heading and clears."""
    center = np.zeros(2)
    pos = np.array([[D_MIN + 10.0, 0.0]])
    previous = np.array([math.pi / 2])
    res = apply_safety(pos, previous, np.array([math.pi + 0.3]), center, SCENARIO)
    r0 = D_MIN + 10.0
    half = math.acos((D_MIN**2 - r0**2 - L**2) / (2 * L * r0))  # law of cosines
    assert abs(half - math.pi / 2) < math.radians(40.0)  # the north edge is turn-feasible
    assert not res.violated[0]
    assert float(wrap(res.headings[0] - half)) == pytest.approx(0.0, abs=1e-9)
    assert res.clearance_m[0] == pytest.approx(D_MIN, abs=1e-6)


# ---------------------------------------------------------------- worked cases


def test_forced_violation_is_reported():
    """Just outside the circle, flying straight at the centre, 1 deg of turn allowed:
    the clamp wins (section 4.3) and the step ends inside d_min, which is recorded."""
    s = SCENARIO.replace(max_turn_rad=math.radians(1.0))
    center = np.array([0.0, 0.0])
    pos = np.array([[D_MIN + 10.0, 0.0]])
    res = apply_safety(pos, np.array([math.pi]), np.array([math.pi]), center, s)
    assert res.rotated[0] and res.clamped[0] and res.violated[0]
    assert abs(float(wrap(res.headings[0] - math.pi))) == pytest.approx(math.radians(1.0), rel=1e-12)
    assert res.clearance_m[0] < D_MIN
    # closed form: next position p + L [cos, sin] of the clamped heading
    psi = res.headings[0]
    expected = math.hypot(D_MIN + 10.0 + L * math.cos(psi), L * math.sin(psi))
    assert res.clearance_m[0] == pytest.approx(expected, rel=1e-12)


def test_tangent_rotation_closed_form():
    """From distance r0 the headings landing on the circle are away +- acos(rho),
    rho = (d_min^2 - r0^2 - L^2) / (2 L r0) (law of cosines)."""
    center = np.array([100.0, -200.0])
    r0 = D_MIN + 30.0
    pos = center + np.array([[r0, 0.0]])
    rho = (D_MIN**2 - r0**2 - L**2) / (2 * L * r0)
    half = math.acos(rho)
    for proposal, expected in ((math.pi - 0.01, half), (-math.pi + 0.01, -half)):
        res = apply_safety(pos, np.array([proposal]), np.array([proposal]), center,
                           SCENARIO.replace(max_turn_rad=math.pi))
        assert res.rotated[0] and not res.clamped[0] and not res.violated[0]
        assert float(wrap(res.headings[0] - expected)) == pytest.approx(0.0, abs=1e-12)
        assert res.clearance_m[0] == pytest.approx(D_MIN, abs=1e-6)


def test_deep_inside_heads_away():
    center = np.array([0.0, 0.0])
    pos = np.array([[100.0, 100.0]])  # 141 m from the centre: even +60 m stays inside
    res = apply_safety(pos, np.array([0.0]), np.array([-3.0]), center, SCENARIO.replace(max_turn_rad=math.pi))
    assert res.rotated[0] and res.violated[0]
    assert float(wrap(res.headings[0] - math.pi / 4)) == pytest.approx(0.0, abs=1e-12)
