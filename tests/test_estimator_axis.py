"""The estimator as an axis of a suite: runs, their column, pairing and tables per estimator."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest

from compare import simulate
from compare.cli import main
from compare.results import TIMING_COLUMNS
from compare.report.render import number_text
from compare.suite import SuiteError, load_suite
from models import load_scenario
from planners import make_planner

SUITE = """
name = "est"
seeds = "0:3"
steps = 12
scenarios = ["paper-b"]
estimators = {estimators}

[[planners]]
name = "greedy"

[[planners]]
name = "straight"
"""
AXIS = '["ekf", "ukf", { name = "rp-ekf", label = "bank6", options = { components = 6 } }]'


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("axis")
    path = root / "est.toml"
    path.write_text(SUITE.format(estimators=AXIS))
    assert main(["run", str(path), "--out", str(root / "out")]) == 0
    return root


def test_every_run_under_every_estimator_as_simulate_makes_it(store):
    runs = pd.read_csv(store / "out" / "runs.csv", keep_default_na=False)
    assert list(runs["estimator"].unique()) == ["ekf", "ukf", "bank6"]
    assert len(runs) == 2 * 3 * 3 * 13  # planners x estimators x seeds x (steps + 1)
    scenario = load_scenario("paper-b")
    for label, name, options in (("ukf", "ukf", {}), ("bank6", "rp-ekf", {"components": 6})):
        rows = runs[(runs["estimator"] == label) & (runs["planner"] == "straight") & (runs["seed"] == 2)]
        alone = simulate(scenario, make_planner("straight"), seed=2, steps=12, estimator=name, estimator_options=options)
        np.testing.assert_array_equal(rows["sq_err"].to_numpy(float), alone.sq_err)


def test_the_baseline_is_paired_under_the_same_estimator(store):
    m = pd.read_csv(store / "out" / "metrics.csv", keep_default_na=False)
    assert set(m["estimator"]) == {"ekf", "ukf", "bank6"}
    greedy = m[m["planner"] == "greedy"]
    assert (greedy["diff"].astype(float) == 0.0).all()  # each estimator's greedy against itself
    runs = pd.read_csv(store / "out" / "runs.csv", keep_default_na=False)
    last = runs[runs["step"] == 12]
    for est in ("ekf", "ukf", "bank6"):
        a = last[(last["estimator"] == est) & (last["planner"] == "straight")]["sq_err"].to_numpy(float)
        b = last[(last["estimator"] == est) & (last["planner"] == "greedy")]["sq_err"].to_numpy(float)
        row = m[(m["estimator"] == est) & (m["planner"] == "straight") & (m["step"] == 12)]
        assert float(row["diff"].iloc[0]) == pytest.approx((a - b).mean(), rel=1e-12)


def test_a_table_per_scenario_and_estimator(store, capsys):
    assert main(["table", str(store / "out"), "--steps", "12"]) == 0
    text = capsys.readouterr().out
    for est in ("ekf", "ukf", "bank6"):
        assert f"### paper-b, estimator {est} (no threats, clearance model estimate, safety rule paper):" in text


def test_the_same_runs_with_two_processes(store, tmp_path):
    assert main(["run", str(store / "est.toml"), "--out", str(tmp_path / "jobs"), "--jobs", "2"]) == 0
    a, b = (pd.read_csv(d / "runs.csv").drop(columns=list(TIMING_COLUMNS)) for d in (store / "out", tmp_path / "jobs"))
    pd.testing.assert_frame_equal(a, b)


@pytest.mark.parametrize("estimators, message", [
    ('["kalman"]', "estimators[0]: unknown estimator 'kalman'"),
    ('[{ name = "ukf", options = { gamma = 1 } }]', "unknown option 'gamma'"),
    ('[{ name = "rp-ekf", options = { components = 1 } }]', "option components must be in [2, 64]"),
    ('["ukf", "ukf"]', "estimator label 'ukf' appears twice"),
    ("[]", "must be a non-empty list"),
    ('[{ name = "ukf", label = "a__b" }]', "estimators[0].label"),
])
def test_bad_estimators_in_a_suite_are_one_line(tmp_path, capsys, estimators, message):
    path = tmp_path / "bad.toml"
    path.write_text(SUITE.format(estimators=estimators))
    with pytest.raises(SuiteError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_suite(path)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_the_estimators_side_by_side_hold_the_metrics_of_each(store, capsys):
    """``table --by-estimator``: a column per estimator, a row per planner, each cell the
    MSE of metrics.csv for that planner under that estimator; the tidy CSV has a row per
    estimator and planner with the same numbers."""
    assert main(["table", str(store / "out"), "--steps", "12", "--by-estimator", "--format", "html"]) == 0
    text = capsys.readouterr().out
    m = pd.read_csv(store / "out" / "metrics.csv", keep_default_na=False)
    assert "<th scope=\"col\">ekf</th><th scope=\"col\">ukf</th><th scope=\"col\">bank6</th>" in text
    rows = {r.split("</th>")[0].split(">")[-1]: r for r in text.split('<tr><th scope="row">12</th>')[1:]}
    assert set(rows) == {"greedy", "straight"}
    assert main(["table", str(store / "out"), "--steps", "12", "--format", "csv"]) == 0
    table = pd.read_csv(io.StringIO(capsys.readouterr().out), keep_default_na=False)
    assert len(table) == 6  # greedy and straight at k = 12 under three estimators
    for est in ("ekf", "ukf", "bank6"):
        for planner in ("greedy", "straight"):
            want = m[(m["estimator"] == est) & (m["planner"] == planner) & (m["step"] == 12)]["mse"]
            got = table[(table["estimator"] == est) & (table["planner"] == planner)]["mse"]
            assert float(got.iloc[0]) == float(want.iloc[0])
            assert number_text(float(want.iloc[0]), digits=3) in rows[planner]
