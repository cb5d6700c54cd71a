"""The cost model and the projected schedule of `aoa-compare run --dry-run`."""

from __future__ import annotations

import re

import pandas as pd
import pytest

from compare.run import executors, taskcost
from compare.cli import main
from compare.suite import load_suite

TINY = 'name = "tiny"\nseeds = "0:3"\nsteps = 5\nscenarios = ["paper-a", "paper-c"]\nhorizons = [1, 2]\n' \
       '[[planners]]\nname = "greedy"\n[[planners]]\nname = "nlp"\n'


def test_project_hands_each_task_to_the_first_free_worker():
    assert taskcost.project([3.0, 2.0, 2.0], 2) == 4.0  # 3 | 2 + 2
    assert taskcost.project([3.0, 2.0, 2.0], 1) == 7.0
    assert taskcost.project([1.0, 1.0, 5.0], 2) == 6.0  # in the given order: 1 | 1, then 5 after a 1
    assert taskcost.project([], 3) == 0.0


def test_recorded_plan_steps_are_means_per_cell():
    runs = pd.DataFrame({"scenario": ["a"] * 4, "planner": ["p"] * 4, "horizon": pd.array([1, 1, 1, None], "Int64"),
                         "estimator": ["ekf"] * 4, "plan_time_s": [1.0, 2.0, 6.0, 4.0]})
    assert taskcost.recorded_plan_steps(runs) == {("a", "p", 1, "ekf"): 3.0, ("a", "p", None, "ekf"): 4.0}


def test_dry_run_counts_the_runs_and_tasks_and_writes_nothing(tmp_path, capsys, monkeypatch):
    """The tasks are cut by the cost model as ``run`` cuts them; the probes are fixed here
    (nlp at H = 2 dear enough to be cut, greedy and the loop cheap), since a cut by
    measured costs depends on the machine's load."""
    def probe(scenario, name, options, steps):
        return (0.05 * dict(options)["horizon"] ** 3, 0.5) if name == "nlp" else (1e-4, 0.0)

    monkeypatch.setattr(taskcost, "probe_planner", probe)
    monkeypatch.setattr(taskcost, "probe_loop", lambda *args, **kwargs: 1e-4)
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out = tmp_path / "never"
    assert main(["run", str(path), "--dry-run", "--workers", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    suite = load_suite(path)
    specs = suite.runs()
    scenarios = {e.label: e.scenario for e in suite.scenarios}
    model = taskcost.TaskCosts(suite, specs, min(executors.BATCH, len(suite.seeds)))
    tasks = executors.batches(specs, executors.BATCH, 3, scenarios, model.task, suite.baseline)
    assert len(tasks) > len(executors.batches(specs, executors.BATCH, 3, scenarios))  # the dear cells cut
    assert f"{len(specs)} runs in {len(tasks)} tasks" in text
    assert re.search(r"projected wall on 3 workers: [0-9.]+ s", text)
    assert not out.exists()


def test_a_task_costs_its_runs_and_one_build():
    suite = load_suite("quick", planners=["greedy"], seeds="0:2", steps=4)
    specs = suite.runs()
    cells = {(s.scenario_label, s.planner_label, s.horizon, s.estimator_label):
             taskcost.CellCost(plan_step_s=0.5, build_s=2.0, loop_step_s=0.25, measured=False) for s in specs}
    batch = specs[:2]
    assert taskcost.task_cost_s(batch, cells) == pytest.approx(2.0 + 2 * 4 * 0.75)


@pytest.mark.parametrize("argv, message", [(["--workers", "0"], "--workers: must be at least 1"),
                                           ([], "--out: a results folder is required")])
def test_bad_dry_run_input_is_one_line(tmp_path, capsys, argv, message):
    args = ["run", "quick"] + (["--dry-run"] if argv else []) + argv
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_dry_run_of_a_suite_that_does_not_load_is_one_line(capsys):
    assert main(["run", "no-such-suite", "--dry-run"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_store_refines_the_model_with_its_runs(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out = tmp_path / "store"
    assert main(["run", str(path), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["run", str(path), "--dry-run", "--out", str(out)]) == 0
    assert "6 cells: 6 timed from the runs in" in capsys.readouterr().out


def test_tasks_are_cut_by_cost_with_the_baseline_first():
    """A cell costing more than the suite's total over the workers is cut until no piece
    does; the baseline's batches come first, then the rest longest first."""
    suite = load_suite("quick", planners=["greedy", "nlp"], seeds="0:6", steps=4)
    specs = suite.runs()

    def cost(batch):  # nlp at H=2 is ten times the rest, a run
        return len(batch) * (10.0 if batch[0].horizon == 2 else 1.0)

    workers = 4
    cells = executors.batches(specs, executors.BATCH, 1)
    limit = sum(cost(c) for c in cells) / workers
    out = executors.batches(specs, executors.BATCH, workers, task_cost=cost, first="greedy")
    assert sorted(s.key for b in out for s in b) == sorted(s.key for s in specs)  # every run once
    assert all(cost(b) <= limit + 1e-9 for b in out)
    assert any(b[0].horizon == 2 and len(b) < 6 for b in out)  # the expensive cells were cut
    planners = [b[0].planner_label for b in out]
    assert planners[:planners.count("greedy")] == ["greedy"] * planners.count("greedy")
    rest = [cost(b) for b in out if b[0].planner_label != "greedy"]
    assert rest == sorted(rest, reverse=True)


def test_the_progress_bar_counts_the_models_seconds_and_says_the_runs(tmp_path, capsys):
    from compare.run.runner import run_suite

    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    suite = load_suite(path)
    (tmp_path / "out").mkdir()
    run_suite(suite, tmp_path / "out", progress=True)
    err = capsys.readouterr().err
    assert f"{len(suite.runs())}/{len(suite.runs())} runs" in err  # beside the bar of estimated seconds


def test_a_damaged_run_file_is_left_out_of_the_timing(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out = tmp_path / "store"
    assert main(["run", str(path), "--out", str(out)]) == 0
    for f in sorted((out / "runs").glob("*.csv")):
        f.write_bytes(b"\xff garbage")
    capsys.readouterr()
    assert main(["run", str(path), "--dry-run", "--out", str(out)]) == 0
    assert "6 cells: 6 probed" in capsys.readouterr().out


def test_the_loop_is_probed_with_each_cells_estimator(tmp_path):
    """A particle filter's loop costs some hundreds of times the batched EKF's a run-step;
    probed with the EKF whatever the suite's estimator, a particle-filter suite would be
    projected at the EKF's cost."""
    pytest.importorskip("stonesoup")
    path = tmp_path / "pf.toml"
    path.write_text('name = "pf"\nseeds = "0:50"\nsteps = 30\nscenarios = ["paper-a"]\n'
                    'estimators = ["ekf", "stonesoup-pf"]\n[[planners]]\nname = "straight"\n')
    suite = load_suite(path)
    cells = taskcost.cell_costs(suite, suite.runs())
    loop = {estimator: c.loop_step_s for (_, _, _, estimator), c in cells.items()}
    assert loop["stonesoup-pf"] > 10 * loop["ekf"]
