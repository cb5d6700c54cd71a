"""Faults of the commands: names too long for the file system, messages that name the
field, option or state to change, headings no planner can mean, and Ctrl-C under
``--jobs``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from compare.cli import main
from compare.simulate import simulate
from models import load_scenario
from planners import FAILED, Plan, Planner
from cli_errors import one_error_line

TESTS = Path(__file__).parent
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS.parent), str(TESTS), os.environ.get("PYTHONPATH", "")])}
SUITE = 'name = "t"\nscenarios = ["paper-a"]\nseeds = "0:2"\nsteps = 3\n[[planners]]\nname = "greedy"\n' \
        '[[planners]]\nname = "straight"\n'
LONG = "a" * 300  # more than the 255 bytes of a name on every common file system


# ---------------------------------------------------------------- names too long


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    folder = tmp_path_factory.mktemp("round4")
    (folder / "t.toml").write_text(SUITE)
    assert main(["run", str(folder / "t.toml"), "--out", str(folder / "store")]) == 0
    return folder


@pytest.mark.parametrize("argv, flag", [
    (["simulate", "paper-a", "--steps", "2", "--out", "{long}"], "--out"),
    (["run", "{dir}/t.toml", "--out", "{long}"], "--out"),
    (["run", "{dir}/t.toml", "--dry-run", "--out", "{long}"], "--out"),
    (["report", "{dir}/store", "--no-trajectories", "--out", "{long}.html"], "--out"),
    (["simulate", "{long}"], "scenario"),
    (["run", "{long}", "--dry-run"], "suite"),
    (["table", "{long}"], "{long}"),
    (["bench", "frameworks", "--out", "{long}"], "--out"),
], ids=["simulate-out", "run-out", "dry-run-out", "report-out", "scenario", "suite", "table", "bench-out"])
def test_a_name_longer_than_the_file_system_takes_is_one_line(finished, argv, flag, capsys, monkeypatch):
    monkeypatch.chdir(finished)
    argv = [a.format(long=LONG, dir=finished) for a in argv]
    assert main(argv) == 2
    one_error_line(capsys, flag.format(long=LONG[:40]))
    assert not any(p.name.startswith("aaaa") for p in finished.iterdir())


# ---------------------------------------------------------------- messages that name the right thing


def test_families_that_is_not_a_list_is_named(tmp_path, capsys):
    suite = tmp_path / "f.toml"
    suite.write_text(SUITE.replace('scenarios = ["paper-a"]', 'scenarios = ["paper-a"]\nfamilies = 5'))
    assert main(["run", str(suite), "--dry-run"]) == 2
    err = one_error_line(capsys, "families")
    assert "scenarios:" not in err, err


def test_an_estimator_option_without_a_value_is_named(capsys):
    assert main(["simulate", "paper-a", "--estimator", "ukf", "--estimator-option", "alpha"]) == 2
    err = one_error_line(capsys, "--estimator-option", "alpha")
    assert "--option:" not in err, err


def test_a_whole_number_stored_as_a_float_in_suite_json_says_what_it_is(finished, tmp_path, capsys):
    import shutil

    store = Path(shutil.copytree(finished / "store", tmp_path / "s"))
    data = json.loads((store / "suite.json").read_text())
    data["suite"]["steps"] = 5.0
    (store / "suite.json").write_text(json.dumps(data))
    assert main(["table", str(store)]) == 2
    err = one_error_line(capsys, "suite.steps", "5.0")
    assert "missing" not in err, err


def test_runs_csv_coverage_names_a_planner_without_a_horizon_as_such(finished, tmp_path, capsys):
    import shutil

    from compare.store.files import SUMS_NAME

    store = Path(shutil.copytree(finished / "store", tmp_path / "s"))
    lines = (store / "runs.csv").read_text().splitlines(keepends=True)
    (store / "runs.csv").write_text("".join(lines[:-1]))  # the last run loses its last row
    (store / SUMS_NAME).unlink(missing_ok=True)  # so that the coverage check, not the checksum, finds it
    data = json.loads((store / "suite.json").read_text())
    data["suite"]["format"] = 3  # a store of the previous format: no checksum to check
    (store / "suite.json").write_text(json.dumps(data))
    assert main(["table", str(store)]) == 2
    err = one_error_line(capsys, "runs.csv", "straight,-,")
    assert ",-1," not in err, err


@pytest.mark.skipif(not hasattr(__import__("resource"), "RLIMIT_FSIZE"), reason="needs RLIMIT_FSIZE")
def test_a_new_store_that_cannot_be_written_says_nothing_is_kept(finished, tmp_path):
    """With a file-size limit the first file (suite.json) cannot be written: the folder is
    removed again, and the message must not promise finished runs."""
    def limit():
        import resource
        resource.setrlimit(resource.RLIMIT_FSIZE, (512, 512))

    out = tmp_path / "new"
    proc = subprocess.run([sys.executable, "-m", "compare", "run", str(finished / "t.toml"), "--out", str(out)],
                          env=ENV, capture_output=True, text=True, timeout=120, preexec_fn=limit)
    assert proc.returncode == 1, proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "cannot write" in err, err
    assert "finished runs are kept" not in err and not out.exists(), err


# ---------------------------------------------------------------- headings no planner can mean


class HugeHeadings(Planner):
    """Headings of 1e300 rad at step 1, else straight on: cos and sin of such a number
    are noise, so the plan means nothing."""

    name = "huge"

    def plan(self, request):
        heading = 1e300 if request.step == 1 else 0.0
        return Plan(np.full(request.scenario.n_platforms, heading))


def test_headings_outside_a_sane_range_are_a_failed_plan():
    run = simulate(load_scenario("paper-a"), HugeHeadings(), seed=0, steps=3)
    assert run.statuses == ["ok", FAILED, "ok"], run.statuses
    np.testing.assert_array_equal(run.headings[2], run.headings[1])  # held


# ---------------------------------------------------------------- Ctrl-C under --jobs


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_ctrl_c_under_jobs_ends_the_workers_at_once_and_keeps_finished_runs(tmp_path):
    """Greedy's runs finish first (the baseline's batches go first); then each worker is
    stuck in a 60-second plan.  SIGINT to the driver, as Ctrl-C sends it, must end the
    workers as SIGTERM does: at once, finished runs kept."""
    suite = tmp_path / "s.toml"
    suite.write_text('name = "s"\nscenarios = ["paper-a"]\nseeds = "0:2"\nsteps = 2\n[[planners]]\nname = "greedy"\n'
                     f'[[planners]]\nname = "suite_toys:StuckToy"\noptions = {{ marker = "{tmp_path}" }}\n')
    out = tmp_path / "out"
    driver = subprocess.Popen([sys.executable, "-m", "compare", "run", str(suite), "--out", str(out), "--jobs", "2",
                               "--batch", "1"], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (len(list(tmp_path.glob("stuck-*"))) < 2
                                               or len(list((out / "runs").glob("*.csv"))) < 2):
            time.sleep(0.05)
        stuck = [int(p.name.split("-")[1]) for p in tmp_path.glob("stuck-*")]
        assert len(stuck) == 2, "the workers did not get stuck"
        sent = time.monotonic()
        driver.send_signal(signal.SIGINT)
        _, err = driver.communicate(timeout=15)
        took = time.monotonic() - sent
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()
    assert driver.returncode == 130, err
    assert "interrupted" in err and "finished runs are kept" in err, err
    assert took < 10, took  # not the 60 s of the plans in flight
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(_alive(pid) for pid in stuck):
        time.sleep(0.05)
    left = [pid for pid in stuck if _alive(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, "the workers outlived the interrupt"
    assert len([p for p in (out / "runs").iterdir() if p.suffix == ".csv"]) == 2  # greedy's two runs


def _alive(pid: int) -> bool:
    try:
        state = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("State:"))
    except (OSError, StopIteration):
        return False
    return "zombie" not in state
