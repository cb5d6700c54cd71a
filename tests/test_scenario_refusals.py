"""Scenarios no run can mean, refused in one line naming the field: a threat centred on
a platform's start, a platform starting inside d_min or a threat's keep-out radius,
overlapping target turns, and text or true/false inside an array of numbers."""

from __future__ import annotations

import re
from importlib import resources

import numpy as np
import pytest

from compare.cli import main
from models import ScenarioError, load_scenario, shipped_scenarios
from models.family import family_from_dict
from cli_errors import one_error_line

PAPER_A = (resources.files("models") / "scenarios" / "paper-a.toml").read_text()


def edited(tmp_path, pattern: str, replacement: str, name="s.toml"):
    """paper-a's file with the line matching ``pattern`` replaced (or ``replacement``
    appended before the threats when ``pattern`` is empty)."""
    if pattern:
        text, n = re.subn(pattern, replacement, PAPER_A, flags=re.M)
        assert n == 1, pattern
    else:
        text = PAPER_A.replace("[[threats]]", replacement + "\n[[threats]]")
    path = tmp_path / name
    path.write_text(text)
    return path


def refused(path, *words):
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert len(message.splitlines()) == 1
    for word in words:
        assert word in message, message
    return message


# ---------------------------------------------------------------- a threat on a platform's start


@pytest.mark.parametrize("threat_model", ["penalty", "keep-out"])
def test_a_threat_centred_on_a_platform_start_is_refused(tmp_path, capsys, threat_model):
    """paper-a's platform 0 starts at [1, 2] km; a threat centred there would make eq. 26
    divide by zero at step 0."""
    path = edited(tmp_path, r"^center_km = .*$", "center_km = [1.0, 2.0]")
    path.write_text(path.read_text().replace('safety_rule = "paper"',
                                             f'safety_rule = "paper"\nthreat_model = "{threat_model}"'))
    refused(path, "threats[0]", "platform 0")
    out = tmp_path / "o"
    assert main(["simulate", str(path), "--seeds", "0:1", "--steps", "3", "--out", str(out)]) == 2
    one_error_line(capsys, "threats[0]", "platform 0")
    assert not out.exists()


def test_a_platform_starting_inside_a_threat_radius_is_refused(tmp_path):
    """Families redraw such a geometry; a scenario file says so instead.  Threat 0 of
    paper-a has radius sqrt(0.08) km = 283 m; platform 1 starts at [0.5, 0] km."""
    path = edited(tmp_path, r"^center_km = .*$", "center_km = [0.6, 0.1]")  # 141 m from platform 1
    refused(path, "threats[0]", "platform 1", "283")
    clear = edited(tmp_path, r"^center_km = .*$", "center_km = [0.8, 0.0]", name="clear.toml")  # 300 m away
    assert load_scenario(clear).threats[0].center_m.tolist() == [800.0, 0.0]


# ---------------------------------------------------------------- a platform starting inside d_min


@pytest.mark.parametrize("where, centre", [("[4.9, 1.0]", "target_state0"), ("[2.9, 0.0]", "ekf_state0")])
def test_a_platform_starting_inside_d_min_is_refused(tmp_path, capsys, where, centre):
    """100 m from the target (paper-a's truth is [5, 1] km, its prior mean [3, 0] km):
    the clearance is broken before any planner acts, so no run could count it."""
    path = edited(tmp_path, r"^platform_positions0_km = .*$",
                  f"platform_positions0_km = [[1.0, 2.0], {where}, [1.0, -2.0]]")
    refused(path, "platform_positions0", "platform 1", "d_min", centre)
    assert main(["simulate", str(path), "--seeds", "0:1", "--steps", "2"]) == 2
    one_error_line(capsys, "platform 1", "d_min")


def test_a_platform_just_outside_d_min_is_accepted(tmp_path):
    path = edited(tmp_path, r"^platform_positions0_km = .*$",
                  "platform_positions0_km = [[1.0, 2.0], [4.49, 1.0], [1.0, -2.0]]")  # 510 m from the truth
    assert load_scenario(path).n_platforms == 3


def test_every_shipped_scenario_still_loads():
    for name in shipped_scenarios():
        load_scenario(name)


# ---------------------------------------------------------------- target turns


def test_overlapping_target_turns_are_refused(tmp_path):
    path = edited(tmp_path, "", "target_turns = [[0.0, 40.0, 0.05], [30.0, 60.0, -0.05]]")
    refused(path, "target_turns[1]", "overlaps target_turns[0]")
    unordered = edited(tmp_path, "", "target_turns = [[30.0, 60.0, -0.05], [0.0, 40.0, 0.05]]", name="u.toml")
    refused(unordered, "overlaps")
    touching = edited(tmp_path, "", "target_turns = [[0.0, 40.0, 0.05], [40.0, 60.0, -0.05]]", name="t.toml")
    assert load_scenario(touching).target_turns.shape == (2, 3)  # [0, 40) then [40, 60): no step turns twice


# ---------------------------------------------------------------- text and booleans in arrays


ARRAYS = [
    (r"^platform_positions0_km = .*$", 'platform_positions0_km = [[1.0, "2"], [0.5, 0.0], [1.0, -2.0]]',
     "platform_positions0_km", "[0][1]"),
    (r"^target_state0 = .*$", 'target_state0 = ["5000", 0.0, 1000.0, 0.0]', "target_state0", "[0]"),
    (r"^target_state0 = .*$", "target_state0 = [true, 0.0, 1000.0, 0.0]", "target_state0", "[0]"),
    (r"^ekf_state0 = .*$", "ekf_state0 = [3000.0, 0.0, false, 0.0]", "ekf_state0", "[2]"),
    (r"^ekf_cov0 = .*$", 'ekf_cov0 = [[5e6, 0.0, 0.0, 0.0], [0.0, "5e6", 0.0, 0.0], [0.0, 0.0, 5e6, 0.0], '
     "[0.0, 0.0, 0.0, 5e6]]", "ekf_cov0", "[1][1]"),
    (r"^ekf_accel_var = .*$", "ekf_accel_var = [0.0, true]", "ekf_accel_var", "[1]"),
    (r"^center_km = .*$", 'center_km = [3.0, "-1.5"]', "threats[0].center_km", "[1]"),
    (r"^center_km = .*$", "center_km = [true, -1.5]", "threats[0].center_km", "[0]"),
    ("", 'target_turns = [[0.0, "40", 0.05]]', "target_turns", "[0][1]"),
    ("", "platform_headings0_deg = [0.0, true, 10.0]", "platform_headings0_deg", "[1]"),
]


@pytest.mark.parametrize("pattern, line, field, element", ARRAYS, ids=[a[2] + a[3] for a in ARRAYS])
def test_text_or_a_boolean_inside_an_array_is_refused(tmp_path, pattern, line, field, element):
    refused(edited(tmp_path, pattern, line), field, element, "not a number")


@pytest.mark.parametrize("value", ['["1", 3.0]', "[1.0, true]"])
def test_a_family_range_in_km_with_text_or_a_boolean_is_refused(value):
    ranges = {"target_range_km": value, "target_bearing_deg": "[0, 10]", "platform_spacing_m": "[100, 200]",
              "platform_heading_deg": "[0, 0]", "threat_along": "[0.5, 0.5]", "threat_across_m": "[0, 0]"}
    import tomllib

    table = tomllib.loads("\n".join(f"{k} = {v}" for k, v in ranges.items()))
    with pytest.raises(ScenarioError, match=r"target_range_km.*not a number"):
        family_from_dict(table, load_scenario("paper-a"))


def test_numbers_in_arrays_are_still_read_exactly(tmp_path):
    path = edited(tmp_path, r"^target_state0 = .*$", "target_state0 = [5000, 0, 1000.5, 0]")
    np.testing.assert_array_equal(load_scenario(path).target_state0, [5000.0, 0.0, 1000.5, 0.0])
