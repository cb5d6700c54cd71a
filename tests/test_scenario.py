"""Scenario loading and validation through the Python API."""

from __future__ import annotations

import dataclasses
import math
import re
from importlib import resources

import numpy as np
import pytest

from models import Scenario, ScenarioError, load_scenario, shipped_scenarios

PAPER_A_TEXT = (resources.files("models") / "scenarios" / "paper-a.toml").read_text()


# ---------------------------------------------------------------- shipped scenarios


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


def test_four_shipped_scenarios():
    assert {"paper-a", "paper-b", "paper-c", "paper-d"} <= set(shipped_scenarios())
    for name in ("paper-a", "paper-b", "paper-c", "paper-d"):
        s = load_scenario(name)
        assert isinstance(s, Scenario)
        assert s.name == name


@pytest.mark.parametrize("name", ["paper-a", "paper-b", "paper-c", "paper-d"])
def test_common_paper_numbers_in_si(name):
    """Paper section 5: T = 2 s, v = 30 m/s, phi = 40 deg, delta = 1 m, d_min = 0.5 km,
    sigma_b = 1 deg, gamma = 0.2, x_{0|-1} = [3, 0, 0, 0] km, P_{0|-1} = 5 I (km units)."""
    s = load_scenario(name)
    assert s.dt_s == 2.0
    assert s.speed_mps == 30.0
    assert s.max_turn_rad == pytest.approx(math.radians(40.0), rel=1e-15)
    assert s.d_min_m == pytest.approx(500.0, rel=1e-15)
    assert s.fd_step_m == 1.0
    assert s.bearing_sigma_rad == pytest.approx(math.radians(1.0), rel=1e-15)
    assert s.noise_exponent == 0.2
    np.testing.assert_allclose(s.ekf_state0, [3000.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(s.ekf_cov0, 5e6 * np.eye(4))
    assert s.threat_weight_m2 == pytest.approx(1e6, rel=1e-15)  # 1 km^2
    # initial headings point at the initial estimate's position
    for p, psi in zip(s.platform_positions0, s.platform_headings0):
        expected = math.atan2(0.0 - p[1], 3000.0 - p[0])
        assert math.cos(psi - expected) == pytest.approx(1.0, abs=1e-12)


def test_paper_a_numbers():
    s = load_scenario("paper-a")
    assert s.n_platforms == 3
    np.testing.assert_allclose(s.platform_positions0, [[1000.0, 2000.0], [500.0, 0.0], [1000.0, -2000.0]])
    np.testing.assert_allclose(s.target_state0, [5000.0, 0.0, 1000.0, 0.0])  # [5, 1] km, stationary
    np.testing.assert_array_equal(s.target_accel_var, [0.0, 0.0])
    np.testing.assert_array_equal(s.ekf_accel_var, [0.0, 0.0])
    assert len(s.threats) == 1
    np.testing.assert_allclose(s.threats[0].center_m, [3000.0, -1500.0])  # [3, -1.5] km
    assert s.threats[0].kappa_m2 == pytest.approx(8e4, rel=1e-12)  # 0.08 km^2
    # headings explicitly: platform 2 at [0.5, 0] km looks due east at [3, 0] km
    assert s.platform_headings0[1] == pytest.approx(0.0, abs=1e-15)
    assert s.platform_headings0[0] == pytest.approx(math.atan2(-2000.0, 2000.0), rel=1e-12)


def test_paper_b_numbers():
    s = load_scenario("paper-b")
    assert s.n_platforms == 1
    np.testing.assert_allclose(s.platform_positions0, [[1000.0, 2000.0]])
    np.testing.assert_allclose(s.target_state0, [5000.0, 0.0, 1000.0, 0.0])


@pytest.mark.parametrize("name,n", [("paper-c", 3), ("paper-d", 1)])
def test_tracking_numbers(name, n):
    s = load_scenario(name)
    assert s.n_platforms == n
    # x0 = [4, 0.01, -1, 0.004] in km and km/s
    np.testing.assert_allclose(s.target_state0, [4000.0, 10.0, -1000.0, 4.0])
    # q = (2e-8, 1e-7) km^2/s^4 (the sign typo of q^y read as +), EKF q = 1e-9 km^2/s^4
    np.testing.assert_allclose(s.target_accel_var, [2e-8 * 1e6, 1e-7 * 1e6], rtol=1e-12)
    np.testing.assert_allclose(s.ekf_accel_var, [1e-9 * 1e6] * 2, rtol=1e-12)


def test_scenario_arrays_are_read_only():
    s = load_scenario("paper-a")
    with pytest.raises(ValueError):
        s.platform_positions0[0, 0] = 0.0


# ---------------------------------------------------------------- bad files


def write_variant(tmp_path, pattern, replacement, name="bad.toml"):
    """paper-a's text with the one line matching ``pattern`` replaced."""
    lines = PAPER_A_TEXT.splitlines()
    hits = [i for i, line in enumerate(lines) if re.match(pattern, line)]
    assert len(hits) == 1, (pattern, hits)
    lines[hits[0]] = replacement
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_unmodified_copy_loads(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(PAPER_A_TEXT)
    s = load_scenario(path)
    assert s.d_min_m == 500.0
    s = load_scenario(str(path))
    assert s.d_min_m == 500.0


BAD = [
    # (line to replace, replacement, a field name the message must contain)
    (r"target_accel_var =", "target_accel_var = [-1, 0]", "target_accel_var"),
    (r"ekf_accel_var =", "ekf_accel_var = [0.0, -1e-3]", "ekf_accel_var"),
    (r"target_accel_var =", "target_accel_var = [nan, 0.0]", "target_accel_var"),
    (r"speed_mps =", "speed_mps = nan", "speed"),
    (r"bearing_sigma_deg =", "bearing_sigma_deg = nan", "bearing_sigma"),
    (r"d_min_km =", "d_min_km = nan", "d_min"),
    (r"ekf_state0 =", "ekf_state0 = [nan, 0.0, 0.0, 0.0]", "ekf_state0"),
    (r"speed_mps =", "speed_mps = 0.0", "speed"),
    (r"speed_mps =", "speed_mps = -30.0", "speed"),
    (r"dt_s =", "dt_s = 0.0", "dt"),
    (r"dt_s =", "dt_s = -2.0", "dt"),
    (r"d_min_km =", "d_min_km = 0.0", "d_min"),
    (r"d_min_km =", "d_min_km = -0.5", "d_min"),
    (r"max_turn_deg =", "max_turn_deg = 0.0", "max_turn"),
    (r"max_turn_deg =", "max_turn_deg = 200.0", "max_turn"),
    (r"max_turn_deg =", "max_turn_deg = -10.0", "max_turn"),
    (r"ekf_state0 =", "ekf_state0 = [3000.0, 0.0, 0.0]", "ekf_state0"),
    (r"target_state0 =", "target_state0 = [5000.0, 0.0, 1000.0, 0.0, 0.0]", "target_state0"),
    (r"ekf_cov0 =", "ekf_cov0 = [[5e6, 0.0], [0.0, 5e6]]", "ekf_cov0"),
    (r"platform_positions0_km =", "platform_positions0_km = [[1.0, 2.0, 3.0], [0.5, 0.0, 1.0]]",
     "platform_positions0"),
    (r"platform_positions0_km =", "platform_positions0_km = [[5.0, 1.0], [0.5, 0.0], [1.0, -2.0]]",
     "platform_positions0"),  # platform 0 on the target
    (r"platform_positions0_km =", "platform_positions0_km = [[1.0, 2.0], [3.0, 0.0], [1.0, -2.0]]",
     "platform_positions0"),  # platform 1 on the initial estimate
    (r"fd_step_m =", "fd_step_m = 1.0\nwind_speed_mps = 3.0", "wind_speed_mps"),  # unknown key
    (r"d_min_km =", "d_min_ft = 1640.0", "d_min_ft"),  # unknown unit suffix
    (r"steps =", "steps = 0", "steps"),
    (r"speed_mps =", "speed_mps = true", "speed"),
    (r"noise_exponent =", "noise_exponent = -0.2", "noise_exponent"),
    (r"kappa_km2 =", "kappa_km2 = -0.08", "kappa"),
    (r"kappa_km2 =", "kappa_km2 = nan", "kappa"),
    (r"kappa_km2 =", "kappa_km2 = 0.08\nradius_km = 1.0", "radius_km"),  # unknown key in a threat
    (r"fd_step_m =", "fd_step_m = 1.0\nplatform_headings0_deg = [0.0, 0.0]", "platform_headings0"),
    (r"ekf_cov0 =", "ekf_cov0 = [[5e6, 1.0, 0.0, 0.0], [0.0, 5e6, 0.0, 0.0], [0.0, 0.0, 5e6, 0.0], "
     "[0.0, 0.0, 0.0, 5e6]]", "ekf_cov0"),  # not symmetric
    (r"ekf_cov0 =", "ekf_cov0 = [[5e6, 0.0, 0.0, 0.0], [0.0, -5e6, 0.0, 0.0], [0.0, 0.0, 5e6, 0.0], "
     "[0.0, 0.0, 0.0, 5e6]]", "ekf_cov0"),  # negative variance
    (r"d_min_km =", "d_min_km = 0.5\nd_min_m = 500.0", "d_min"),  # given twice
    (r"dt_s =", "dt_s = 2.0 s", "toml"),  # TOML syntax error
    (r"steps =", "steps = [200", "toml"),  # TOML syntax error
]


@pytest.mark.parametrize("pattern,replacement,field", BAD, ids=[b[1].split("\n")[-1] for b in BAD])
def test_bad_file_is_rejected_with_path_and_field(tmp_path, pattern, replacement, field):
    path = write_variant(tmp_path, pattern, replacement)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert field in message
    # also a ValueError, caught as one
    with pytest.raises(ValueError):
        load_scenario(str(path))


@pytest.mark.parametrize("pattern,replacement,field,value", [
    (r"max_turn_deg =", "max_turn_deg = 180.0", "max_turn_rad", math.pi),  # (0, pi] includes pi
    (r"max_turn_deg =", "max_turn_rad = 0.5", "max_turn_rad", 0.5),
    (r"speed_mps =", "speed_kmh = 108.0", "speed_mps", 30.0),
    (r"speed_mps =", "speed_mps = 30", "speed_mps", 30.0),  # a TOML integer is a number
    (r"dt_s =", "dt_ms = 2000", "dt_s", 2.0),
    (r"d_min_km =", "d_min_m = 750.0", "d_min_m", 750.0),
])
def test_unit_suffixes_and_edges_accepted(tmp_path, pattern, replacement, field, value):
    s = load_scenario(write_variant(tmp_path, pattern, replacement))
    assert getattr(s, field) == pytest.approx(value, rel=1e-15)


def test_unknown_unit_suffix_lists_the_known_ones(tmp_path):
    path = write_variant(tmp_path, r"d_min_km =", "d_min_ft = 1640.0")
    with pytest.raises(ScenarioError, match="ft") as info:
        load_scenario(path)
    assert "km" in str(info.value)


def test_missing_required_field(tmp_path):
    path = write_variant(tmp_path, r"speed_mps =", "")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "speed" in str(info.value)


def test_unknown_name_is_scenario_error():
    with pytest.raises(ScenarioError) as info:
        load_scenario("no-such-scenario")
    assert "no-such-scenario" in str(info.value)


# ---------------------------------------------------------------- replace


@pytest.mark.parametrize("changes,field", [
    ({"speed_mps": -1.0}, "speed_mps"),
    ({"speed_mps": 0.0}, "speed_mps"),
    ({"dt_s": 0.0}, "dt_s"),
    ({"d_min_m": -5.0}, "d_min_m"),
    ({"max_turn_rad": 0.0}, "max_turn_rad"),
    ({"max_turn_rad": 4.0}, "max_turn_rad"),
    ({"target_accel_var": [-1.0, 0.0]}, "target_accel_var"),
    ({"speed_mps": float("nan")}, "speed_mps"),
    ({"ekf_state0": [1.0, 2.0, 3.0]}, "ekf_state0"),
])
def test_replace_validates(changes, field):
    s = load_scenario("paper-a")
    with pytest.raises(ScenarioError) as info:
        dataclasses.replace(s, **changes)
    assert field in str(info.value)
    with pytest.raises(ScenarioError):
        s.replace(**changes)


def test_replace_valid_change():
    s = load_scenario("paper-a").replace(max_turn_rad=math.pi)
    assert s.max_turn_rad == math.pi
    assert s.d_min_m == 500.0
