"""Threat exposure beside the MSE: the run columns, their metrics, and older stores.

The expected values are computed here from the paper (eq. 26 and the keep-out
radius sqrt(kappa)), not by the code under test.
"""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pandas as pd
import pytest

from compare.cli import main
from compare.report.grid import EXPOSED_MARK
from compare.report.metrics import step_metrics
from compare.results import COLUMNS, HEADER, run_columns, runs_csv_text
from compare.simulate import simulate
from compare.store import load_store
from compare.store.files import read_run_csv, rows_problem
from compare.suite.model import RunSpec
from models import load_scenario
from models.scenario import Threat
from planners import make_planner

EXPOSURE_METRICS = ["threats_inside", "exposed_steps", "exposure_rate", "min_threat_distance_m", "threat_penalty"]


def _paper_exposure(positions_m, threats, weight_m2):
    """Per time k, written out from the paper: (platforms with |p - c|^2 < kappa for some
    threat, least |p - c|, w * sum_i sum_j 1 / (1 - exp(-|p_j - c_i|^2 / kappa_i)) (eq. 26))."""
    inside, nearest, penalty = [], [], []
    for frame in positions_m:
        count, least, total = 0, math.inf, 0.0
        for x, y in frame:
            hit = False
            for t in threats:
                d2 = (x - t.center_m[0]) ** 2 + (y - t.center_m[1]) ** 2
                hit = hit or d2 < t.kappa_m2
                least = min(least, math.sqrt(d2))
                total += 1.0 / (1.0 - math.exp(-d2 / t.kappa_m2))
            count += hit
        inside.append(count)
        nearest.append(least if threats else math.nan)
        penalty.append(weight_m2 * total)
    return inside, nearest, penalty


def _spec(run, steps):
    return RunSpec(run.scenario_name, run.planner_name, run.planner_name, (), None, run.seed, steps, 1.0)


def test_the_run_columns_are_the_papers_exposure_of_the_flown_positions():
    """orbit on emitter-approach flies into both keep-out radii: the columns say so, as the paper counts."""
    scenario = load_scenario("emitter-approach")
    run = simulate(scenario, make_planner("orbit"), seed=0, steps=20)
    inside, nearest, penalty = _paper_exposure(run.positions.tolist(), scenario.threats, scenario.threat_weight_m2)
    columns = run_columns(run)
    assert sum(inside) > 0  # the check below covers steps inside a radius
    assert columns["threats_inside"] == inside
    assert all(isinstance(v, int) for v in columns["threats_inside"])
    np.testing.assert_allclose(columns["min_threat_distance_m"], nearest, rtol=1e-12)
    np.testing.assert_allclose(columns["threat_penalty"], penalty, rtol=1e-9)
    back = read_run_csv(io.StringIO(runs_csv_text([run])))  # written and read back exactly
    assert back["threats_inside"].tolist() == inside
    assert back["min_threat_distance_m"].tolist() == columns["min_threat_distance_m"]
    assert back["threat_penalty"].tolist() == columns["threat_penalty"]


def test_hand_placed_platforms_inside_two_threats_count_once_and_the_boundary_is_outside():
    a, b = Threat(center_m=(0.0, 0.0), kappa_m2=1e6), Threat(center_m=(500.0, 0.0), kappa_m2=1e6)
    # the platforms start clear of both threats (a start inside one is refused); the positions are placed below
    scenario = load_scenario("emitter-approach").replace(
        threats=(a, b), platform_positions0=[[-3000.0, 2000.0], [-3000.0, 0.0], [-3000.0, -2000.0]])
    run = simulate(scenario, make_planner("straight"), seed=0, steps=2)
    run.positions = np.array([
        [[250.0, 0.0], [5000.0, 0.0], [0.0, 999.0]],  # inside both (once) / far / inside a only
        [[0.0, 1000.0], [5000.0, 0.0], [9000.0, 0.0]],  # on a's boundary, |p - c_b| = 1118 m: outside
        [[-3000.0, 0.0], [5000.0, 0.0], [9000.0, 0.0]],  # all outside
    ])
    assert run.threats_inside().tolist() == [2, 0, 0]
    np.testing.assert_allclose(run.min_threat_distance_m(), [250.0, 1000.0, 3000.0], rtol=1e-15)
    _, _, penalty = _paper_exposure(run.positions.tolist(), (a, b), scenario.threat_weight_m2)
    np.testing.assert_allclose(run.threat_penalty_m2(), penalty, rtol=1e-9)


def test_without_threats_no_platform_is_inside_the_distance_is_nan_and_the_penalty_0():
    scenario = load_scenario("paper-c")
    assert not scenario.threats
    run = simulate(scenario, make_planner("greedy"), seed=1, steps=6)
    columns = run_columns(run)
    assert columns["threats_inside"] == [0] * 7
    assert all(math.isnan(v) for v in columns["min_threat_distance_m"])
    assert columns["threat_penalty"] == [0.0] * 7
    text = runs_csv_text([run])
    assert rows_problem(text, _spec(run, 6)) is None  # NaN is a number to the store's check
    back = read_run_csv(io.StringIO(text))
    assert back["min_threat_distance_m"].isna().all() and (back["threat_penalty"] == 0.0).all()


def test_the_store_check_refuses_a_missing_exposure_field_even_in_the_last_row():
    run = simulate(load_scenario("paper-a"), make_planner("greedy"), seed=0, steps=3)
    lines = runs_csv_text([run]).split("\n")
    assert rows_problem("\n".join(lines), _spec(run, 3)) is None
    fields = lines[4].split(",")  # the row of step 3, k = K
    fields[COLUMNS.index("threats_inside")] = ""
    lines[4] = ",".join(fields)
    assert "not a number" in rows_problem("\n".join(lines), _spec(run, 3))


def _hand_runs() -> pd.DataFrame:
    """Three seeds of one cell, steps 0..2, rows out of order; only the exposure varies.
    threats_inside by seed: 0 -> [0, 1, 2], 1 -> [0, 0, 0], 2 -> [1, 0, 0]."""
    inside = {0: [0, 1, 2], 1: [0, 0, 0], 2: [1, 0, 0]}
    distance = {0: [900.0, 800.0, 700.0], 1: [3000.0, 2500.0, 2000.0], 2: [600.0, 1200.0, 1500.0]}
    penalty = {0: [6.0, 9.0, 12.0], 1: [3.0, 3.0, 3.0], 2: [15.0, 6.0, 3.0]}
    rows = []
    for step in (2, 0, 1):
        for seed in (1, 2, 0):
            last = step == 2
            rows.append(["s", "p", "", "ekf", seed, step, 1.0, 1.0, 1.0, 1.0, "" if last else 0.01,
                         "" if last else 0.01, "" if last else "ok", "" if last else 0, "" if last else 0,
                         "" if last else 0, 5000.0, 5000.0, 2.0, inside[seed][step], distance[seed][step],
                         penalty[seed][step]])
    text = HEADER + "".join(",".join(map(str, r)) + "\n" for r in rows)
    return read_run_csv(io.StringIO(text))


def test_step_metrics_aggregate_the_exposure_over_seeds_and_steps():
    m = step_metrics(_hand_runs(), {"s": 100.0}, "p", 1e4).set_index("step").sort_index()
    # per seed, platform-steps inside from 0 to k: seed 0 -> [0, 1, 3], seed 1 -> [0, 0, 0], seed 2 -> [1, 1, 1]
    np.testing.assert_allclose(m["threats_inside"], [1 / 3, 1 / 3, 2 / 3])
    np.testing.assert_allclose(m["exposed_steps"], [1 / 3, 2 / 3, 4 / 3])
    # seeds exposed by k: {2}, {0, 2}, {0, 2}
    np.testing.assert_allclose(m["exposure_rate"], [1 / 3, 2 / 3, 2 / 3])
    np.testing.assert_allclose(m["min_threat_distance_m"], [600.0, 800.0, 700.0])
    np.testing.assert_allclose(m["threat_penalty"], [8.0, 6.0, 6.0])


def test_step_metrics_say_unknown_not_0_where_the_runs_do_not_record_the_exposure():
    runs = _hand_runs()
    runs["threats_inside"] = pd.array([pd.NA] * len(runs), dtype="Int64")
    runs["min_threat_distance_m"] = np.nan
    runs["threat_penalty"] = np.nan
    m = step_metrics(runs, {"s": 100.0}, "p", 1e4)
    assert m[EXPOSURE_METRICS].isna().all().all()
    assert m["mse"].notna().all()


def _run_suite(tmp_path, text, capsys):
    path = tmp_path / "s.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 0
    capsys.readouterr()
    return path, out


APPROACH = ('name = "exposure"\nseeds = "0:2"\nsteps = 20\nbaseline = "greedy"\nscenarios = ["emitter-approach"]\n'
            '[[planners]]\nname = "greedy"\n[[planners]]\nname = "orbit"\n[[planners]]\nname = "straight"\n')


def test_on_emitter_approach_orbit_and_straight_fly_inside_a_keep_out_radius_and_greedy_does_not(tmp_path, capsys):
    """Two seeds, 20 steps: orbit and straight enter a radius from step 14 on (11-12 platform-steps
    a run); greedy, penalised by eq. 26, keeps more than 3 km from both threat centres."""
    _, out = _run_suite(tmp_path, APPROACH, capsys)
    metrics = pd.read_csv(out / "metrics.csv")
    last = metrics[metrics["step"] == 20].set_index("planner")
    radius_m = math.sqrt(load_scenario("emitter-approach").threats[0].kappa_m2)
    nearest_m = metrics.groupby("planner")["min_threat_distance_m"].min()  # over steps and seeds
    for planner in ("orbit", "straight"):
        assert last.loc[planner, "exposed_steps"] > 0 and last.loc[planner, "exposure_rate"] == 1.0
        assert nearest_m[planner] < radius_m
    assert last.loc["greedy", "exposed_steps"] == 0 and last.loc["greedy", "exposure_rate"] == 0
    assert last.loc["greedy", "exposed_steps"] < last.loc["orbit", "exposed_steps"]
    assert nearest_m["greedy"] > 2 * radius_m
    penalty = metrics.groupby("planner")["threat_penalty"].sum()  # over the steps, mean over seeds
    assert penalty["greedy"] < penalty["orbit"]
    # the metrics are the runs' own: exposed_steps at K is the mean over seeds of each run's sum
    runs = pd.read_csv(out / "runs.csv")
    per_run = runs.groupby(["planner", "seed"])["threats_inside"].sum().groupby("planner").mean()
    assert last.loc["orbit", "exposed_steps"] == pytest.approx(per_run["orbit"])


def test_the_tables_mark_the_planners_that_flew_inside_a_keep_out_radius(tmp_path, capsys):
    """The same store tabulated: orbit and straight carry the mark from k = 14 (the first
    step inside a radius), greedy never; the details say how many runs entered."""
    _, out = _run_suite(tmp_path, APPROACH, capsys)
    assert main(["table", str(out), "--steps", "10,20"]) == 0
    text = capsys.readouterr().out
    rows = {line.split(" | ")[0].strip("| "): line.split(" | ")[1:] for line in text.splitlines()
            if line.startswith(("| greedy", "| orbit", "| straight"))}
    assert not any(EXPOSED_MARK in cell for cell in rows["greedy"])
    for planner in ("orbit", "straight"):  # k = 10, then k = 20
        assert EXPOSED_MARK not in rows[planner][0] and rows[planner][1].endswith(EXPOSED_MARK + " |")
    details = [line.split(" | ") for line in text[text.index(": details"):].splitlines() if line.startswith("| 20 | ")]
    exposed_runs = {cells[1]: cells[10] for cells in details}  # after the clearance and plan-count columns
    assert exposed_runs == {"greedy": "0/2", "orbit": "2/2", "straight": "2/2"}
    assert main(["table", str(out), "--steps", "20", "--format", "html"]) == 0
    # orbit's and straight's cells at k = 20: in the reference table and the best-alternative table
    assert capsys.readouterr().out.count('<sup class="exposed"') == 4


def test_simulate_writes_the_exposure_columns(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "emitter-approach", "--planner", "orbit", "--seeds", "0:1",
                 "--steps", "16", "--out", str(out)]) == 0
    runs = read_run_csv(out / "runs.csv")
    assert list(runs.columns) == COLUMNS
    assert runs["threats_inside"].sum() > 0


def test_a_format_2_store_is_tabulated_with_unknown_exposure_but_not_resumed(tmp_path, capsys):
    suite = 'name = "old"\nseeds = "0:2"\nsteps = 3\nscenarios = ["paper-a"]\n[[planners]]\nname = "greedy"\n'
    path, out = _run_suite(tmp_path, suite, capsys)
    manifest = json.loads((out / "suite.json").read_text())
    manifest["suite"]["format"] = 2
    (out / "suite.json").write_text(json.dumps(manifest))
    old = pd.read_csv(out / "runs.csv", dtype=str, keep_default_na=False)  # as format 2 wrote it: no exposure
    old.drop(columns=["threats_inside", "min_threat_distance_m", "threat_penalty"]).to_csv(
        out / "runs.csv", index=False, lineterminator="\n")
    _, runs = load_store(out)
    assert list(runs.columns) == COLUMNS
    assert runs[["threats_inside", "min_threat_distance_m", "threat_penalty"]].isna().all().all()
    m = step_metrics(runs, {"paper-a": 1.0}, "greedy", 1e4)
    assert m[EXPOSURE_METRICS].isna().all().all() and m["mse"].notna().all()
    assert main(["table", str(out)]) == 0
    text = capsys.readouterr().out
    assert "### paper-a" in text and "written before exposure was recorded" in text
    assert EXPOSED_MARK not in text  # unknown is not exposed
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "format 2" in err

