"""The comparison suite: `aoa-compare run`, `table` and `plot` end to end, the
results store (atomic, resumable, refuses a changed suite), the executors
(serial, processes, Dask) agreeing to the bit, and bad input."""

import csv
import io
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from compare.cli import main
from compare.results import TIMING_COLUMNS
from compare.store import Store
from compare.suite import SuiteError, load_suite, shipped_suites
from compare.report.render import number_text
from cli_errors import one_error_line

TESTS = Path(__file__).parent
TOY = "suite_toys:LookaheadToy"  # a planner with a horizon, whatever is registered
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}


def write_suite(folder: Path, name="tiny", seeds='"0:3"', steps=12, horizons="[1, 3]",
                scenarios='["paper-a", "paper-c"]', planners=("greedy", TOY), extra="") -> Path:
    blocks = "\n".join(f'[[planners]]\nname = "{p}"\n' for p in planners)
    path = folder / f"{name}.toml"
    path.write_text(f'name = "{name}"\nscenarios = {scenarios}\nseeds = {seeds}\nsteps = {steps}\n'
                    f"horizons = {horizons}\n{extra}\n{blocks}")
    return path


def read_rows(path: Path) -> list[dict]:
    return list(csv.DictReader(path.open()))


def without_time(rows: list[dict]) -> list[dict]:
    """The plan times (wall and CPU) vary: everything else must agree to the bit."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny suite, run serially once: (suite file, results folder)."""
    folder = tmp_path_factory.mktemp("tiny")
    suite = write_suite(folder)
    out = folder / "serial"
    assert main(["run", str(suite), "--out", str(out)]) == 0
    return suite, out


# ---------------------------------------------------------------- end to end


def test_run_writes_the_store(tiny):
    suite, out = tiny
    rows = read_rows(out / "runs.csv")
    assert len(rows) == 2 * (1 + 2) * 3 * 13  # scenarios x (greedy + 2 horizons) x seeds x (steps + 1)
    assert list(rows[0])[:6] == ["scenario", "planner", "horizon", "estimator", "seed", "step"]
    assert {r["estimator"] for r in rows} == {"ekf"}  # the paper's filter unless the suite says otherwise
    for column in ("sq_err", "mse_filter", "crlb", "bound", "plan_time_s", "intervened", "min_clearance_m", "nees"):
        assert column in rows[0]
    assert {r["horizon"] for r in rows if r["planner"] == "greedy"} == {""}
    assert {r["horizon"] for r in rows if r["planner"] == "lookahead-toy"} == {"1", "3"}
    assert len(list((out / "runs").glob("*.csv"))) == 18
    manifest = json.loads((out / "suite.json").read_text())
    assert manifest["suite"]["seeds"] == [0, 1, 2]
    for package in ("python", "numpy", "casadi", "cvxpy", "clarabel"):
        assert manifest["versions"][package]
    # the per-run files and runs.csv hold the same numbers, exactly
    from compare.store.files import store_digest

    digest = store_digest(manifest["suite"], manifest["versions"])
    one = list(csv.DictReader(io.StringIO(Store(out, digest).run_text("paper-c__lookahead-toy__H3__Eekf__s2"))))
    assert [r for r in rows if r["scenario"] == "paper-c" and r["horizon"] == "3" and r["seed"] == "2"] == one


def test_table_csv_holds_the_numbers_of_runs_csv(tiny, capsys):
    """The tidy CSV: a row per scenario, step, planner and horizon, each number computed
    here again from runs.csv by scipy and the statistics module."""
    _, out = tiny
    assert main(["table", str(out), "--steps", "5,12", "--format", "csv"]) == 0
    table = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [(r["scenario"], r["step"], r["planner"], r["horizon"]) for r in table] == [
        (s, k, p, h) for s in ("paper-a", "paper-c") for p, h in (("greedy", ""), ("lookahead-toy", "1"),
                                                                 ("lookahead-toy", "3")) for k in ("5", "12")]
    runs = read_rows(out / "runs.csv")

    def direct(scenario, planner, horizon, step):
        sel = [r for r in runs if (r["scenario"], r["planner"], r["horizon"]) == (scenario, planner, horizon)]
        sq = np.array([float(r["sq_err"]) for r in sel if r["step"] == step])
        bound = np.mean([float(r["bound"]) for r in sel if r["step"] == step])
        times = [float(r["plan_time_s"]) for r in sel if r["plan_time_s"]]
        half = stats.t.ppf(0.975, len(sq) - 1) * statistics.stdev(sq) / math.sqrt(len(sq))
        return sq.mean(), max(sq.mean() - half, 0.0), sq.mean() + half, sq.mean() / bound, statistics.median(times)

    for r in table:
        want = direct(r["scenario"], r["planner"], r["horizon"], r["step"])
        got = [float(r[c]) for c in ("mse", "mse_lo", "mse_hi", "mse_over_bound", "plan_time_median_s")]
        assert got == pytest.approx(want, rel=1e-9)


def md_tables(text: str) -> dict:
    """Markdown tables by their heading without the problem the scenario states: the rows
    of each as lists of cell texts."""
    tables, name = {}, None
    for line in text.splitlines():
        if line.startswith("### "):
            name = line[4:].split(";")[0]
            head, _, rest = name.partition(" (")  # "paper-a (threat model ...): MSE ..." -> "paper-a: MSE ..."
            name = head + rest[rest.index("):") + 1:] if "):" in rest else name
            tables[name] = []
        elif line.startswith("|") and not line.startswith("|-"):
            tables[name].append([c.strip() for c in line.strip("|").split("|")])
    return tables


def test_table_markdown_has_a_row_per_horizon_and_no_empty_cell(tiny, capsys):
    _, out = tiny
    assert main(["table", str(out)]) == 0  # default steps: those of 50, 100, 200 that exist, else the last
    tables = md_tables(capsys.readouterr().out)
    horizon = tables["paper-a: MSE [95% CI] (m²) by horizon"]
    assert horizon[0] == ["k", "H", "lookahead-toy", "lookahead-toy plan ms"]
    assert [row[:2] for row in horizon[1:]] == [["12", "1"], ["12", "3"]]
    m = pd.read_csv(out / "metrics.csv")
    greedy = m[(m["scenario"] == "paper-a") & (m["planner"] == "greedy") & (m["step"] == 12)].iloc[0]
    shown = f"{number_text(greedy['mse'], digits=3)} [{number_text(greedy['mse_lo'], digits=3)}, " \
            f"{number_text(greedy['mse_hi'], digits=3)}]"
    assert tables["paper-a: MSE [95% CI] (m²), planners without a horizon"] == [["planner", "k = 12"],
                                                                              ["greedy", shown]]
    details = tables["paper-c: details"]
    assert [row[1] for row in details[1:]] == ["greedy", "lookahead-toy H=1", "lookahead-toy H=3"]
    assert "closest threat (m)" in tables["paper-a: details"][0]  # paper-a has a threat,
    assert "closest threat (m)" not in details[0]  # paper-c none
    for rows in tables.values():
        assert all(cell for row in rows for cell in row), rows
        assert len({len(row) for row in rows}) == 1


def test_a_paired_difference_counts_the_seeds_paired(tiny):
    """Without the baseline's first seed the paired differences rest on two seeds of
    three, and their cells say so; the MSE itself still has all three."""
    from compare.report.reading import Results, read_results
    from compare.report.tables import build_tables

    _, out = tiny
    whole = read_results(out)
    runs = whole.runs[~((whole.runs["planner"] == "greedy") & (whole.runs["seed"] == 0))]
    part = Results(out, whole.suite, whole.resolved, whole.versions, runs)
    assert set(part.metrics.loc[part.metrics["planner"] == "lookahead-toy", "diff_n"]) == {2}
    assert set(whole.metrics["diff_n"]) == {3}
    diff = build_tables(part, [12], "diff")[0].grids[0]  # paper-a by horizon
    assert [(cell.n, cell.value) for _, cells in diff.rows for cell in cells[::2]] == [  # a cell, its plan ms
        (2, pytest.approx(float(part.metrics.query(f"scenario == 'paper-a' and horizon == {h} and step == 12 "
                                                    "and planner == 'lookahead-toy'")["diff"].iloc[0])))
        for h in (1, 3)]
    mse = build_tables(part, [12], "mse")[0].grids[0]
    assert {cell.n for _, cells in mse.rows for cell in cells[::2]} == {3}


def test_table_latex_is_booktabs_and_the_baseline_differs_from_itself_by_zero(tiny, capsys):
    _, out = tiny
    assert main(["table", str(out), "--format", "latex", "--metric", "diff", "--steps", "12"]) == 0
    tex = capsys.readouterr().out
    for word in (r"\toprule", r"\midrule", r"\bottomrule",
                 r"\caption{paper-a (threat model penalty, clearance model estimate, safety rule paper): MSE - baseline"):
        assert word in tex
    # horizon, lookahead, best-alternative, reference and details tables of two scenarios
    assert tex.count(r"\begin{tabular}") == 10
    assert "greedy & 0 [0, 0]" in tex


def test_metrics_csv_and_nees(tiny):
    import pandas as pd

    from compare import simulate
    from models import load_scenario
    from planners import make_planner

    _, out = tiny
    m = pd.read_csv(out / "metrics.csv")
    assert len(m) == 2 * 3 * 13
    greedy = m[m["planner"] == "greedy"]
    assert (greedy["diff"] == 0).all()
    assert (m["nees_lo"] < 2).all() and (m["nees_hi"] > 2).all()  # the chi-square band holds E[NEES] = 2
    run = simulate(load_scenario("paper-a"), make_planner("greedy"), seed=1, steps=12)
    e = run.estimate[:, [0, 2]] - run.truth[:, [0, 2]]
    want = [float(ei @ np.linalg.inv(P[np.ix_([0, 2], [0, 2])]) @ ei) for ei, P in zip(e, run.covariance)]
    rows = [r for r in read_rows(out / "runs.csv") if r["scenario"] == "paper-a" and r["planner"] == "greedy"
            and r["seed"] == "1"]
    assert [float(r["nees"]) for r in rows] == pytest.approx(want, rel=1e-9)


def metrics_from_runs_csv(out: Path) -> str:
    """metrics.csv as computed from runs.csv in one go (what `table` does)."""
    from compare.report.reading import suite_metrics
    from compare.store import load_store
    from compare.suite.model import suite_from_resolved

    suite, runs = load_store(out)
    return suite_metrics(suite_from_resolved(suite, "test"), runs).to_csv(index=False, lineterminator="\n")


def test_metrics_csv_built_cell_by_cell_equals_one_computation_from_runs_csv(tiny, tmp_path):
    """`run` computes each cell's metrics as soon as the cell and its baseline are in;
    the file must be byte for byte what the whole of runs.csv gives at the end: for
    the tiny suite, with worker processes, with a baseline that has horizons of its
    own (paired horizon by horizon), and for a store resumed after part of it ran."""
    _, out = tiny
    assert (out / "metrics.csv").read_text() == metrics_from_runs_csv(out)
    suite = write_suite(tmp_path, name="toybase", seeds='"0:4"', steps=6, horizons="[1, 2]",
                        scenarios='["paper-a", "paper-c"]', planners=(TOY, "greedy"),
                        extra='baseline = "lookahead-toy"')
    whole = tmp_path / "whole"
    assert main(["run", str(suite), "--out", str(whole), "--jobs", "2", "--batch", "3"]) == 0
    assert (whole / "metrics.csv").read_text() == metrics_from_runs_csv(whole)
    part = tmp_path / "part"
    assert main(["run", str(suite), "--out", str(part)]) == 0
    for f in sorted((part / "runs").glob("*.csv"))[::3]:  # as if a third of the runs had not run yet
        f.unlink()
    assert main(["run", str(suite), "--out", str(part)]) == 0
    assert (part / "metrics.csv").read_text() == metrics_from_runs_csv(part)


def test_a_baseline_horizon_that_failed_everywhere_pairs_nothing(tmp_path, capsys):
    """The baseline pairs horizon by horizon because the suite gives it two horizons, even
    when every run at one of them failed: those cells get no paired difference (not one
    against the other horizon), in metrics.csv and in `table` alike."""
    import pandas as pd

    suite = write_suite(tmp_path, name="hfail", seeds='"0:3"', steps=5, horizons="[1, 2]",
                        scenarios='["paper-a", "paper-c"]', planners=("greedy",),
                        extra='baseline = "lookahead-toy"')
    suite.write_text(suite.read_text() + f'[[planners]]\nname = "{TOY}"\noptions = {{ fail_horizon = 2 }}\n')
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out)]) == 1
    assert (out / "metrics.csv").read_text() == metrics_from_runs_csv(out)
    m = pd.read_csv(out / "metrics.csv")
    toy = m[m["planner"] == "lookahead-toy"]
    assert (toy["horizon"] == 1).all() and (toy["diff"] == 0).all()  # H = 2 has no rows; H = 1 is itself
    assert m.loc[m["planner"] == "greedy", "diff"].isna().all()  # no horizon: nothing to pair with


def test_plot_writes_the_figures(tiny, capsys):
    _, out = tiny
    assert main(["plot", str(out), "--steps", "6,12", "--trust-planners"]) == 0  # its toy is module:Class
    figures = {p.name for p in (out / "figures").iterdir()}
    for s in ("paper-a", "paper-c"):
        for name in (f"trajectory__{s}__greedy", f"trajectory__{s}__lookahead-toy__H3", f"mse__{s}",
                     f"mse_vs_horizon__{s}", f"accuracy__{s}"):
            assert f"{name}.png" in figures, sorted(figures)
    assert "plan_time.png" in figures
    assert (out / "figures" / "mse__paper-a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "warning" not in capsys.readouterr().err  # seed 0 re-simulated reproduces the stored run


def test_the_mse_figure_has_a_panel_per_horizon_planner_and_two_bands_at_most(tiny):
    """Small multiples: the planners without a horizon (none here but the baseline, which
    every panel shows), then one panel per planner that takes a horizon; in each only
    the baseline's and the panel's best series' bands."""
    from matplotlib.collections import PolyCollection

    from compare.report.plots import mse_evolution_figure
    from compare.report.reading import read_results

    _, out = tiny
    results = read_results(out)
    fig = mse_evolution_figure(results.metrics, "paper-a", results.suite)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["lookahead-toy"]
    labels = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in axes]
    assert "lookahead-toy H=1" in labels[0] and "lookahead-toy H=3" in labels[0]
    assert all("greedy (baseline)" in ls for ls in labels)
    for ax in axes:
        assert 1 <= sum(isinstance(c, PolyCollection) for c in ax.collections) <= 2


def test_plot_pdf_on_request(tmp_path):
    import matplotlib.pyplot as plt

    from compare.report.plots import save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 2])
    paths = save_figure(fig, tmp_path, "f", pdf=True)
    assert [p.name for p in paths] == ["f.png", "f.pdf"]
    assert (tmp_path / "f.pdf").read_bytes()[:5] == b"%PDF-"


# ---------------------------------------------------------------- executors agree to the bit


def test_processes_give_the_same_runs_csv(tiny, tmp_path):
    suite, serial = tiny
    out = tmp_path / "jobs2"
    assert main(["run", str(suite), "--out", str(out), "--jobs", "2"]) == 0
    assert without_time(read_rows(out / "runs.csv")) == without_time(read_rows(serial / "runs.csv"))


def test_batch_size_does_not_change_runs_csv(tiny, tmp_path):
    """Runs of a cell are simulated in lockstep batches; one at a time gives the same bytes."""
    suite, serial = tiny
    for batch in ("1", "2"):
        out = tmp_path / f"batch{batch}"
        assert main(["run", str(suite), "--out", str(out), "--batch", batch]) == 0
        assert without_time(read_rows(out / "runs.csv")) == without_time(read_rows(serial / "runs.csv"))


def test_dask_local_cluster_gives_the_same_runs_csv(tiny, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    suite, serial = tiny
    out = tmp_path / "dask"
    monkeypatch.setenv("PYTHONPATH", ENV["PYTHONPATH"])  # the workers import suite_toys
    assert main(["run", str(suite), "--out", str(out), "--scheduler", "local", "--jobs", "2"]) == 0
    assert without_time(read_rows(out / "runs.csv")) == without_time(read_rows(serial / "runs.csv"))


def test_dask_scheduler_address(tiny, tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")
    suite, serial = tiny
    monkeypatch.setenv("PYTHONPATH", ENV["PYTHONPATH"])
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        out = tmp_path / "address"
        assert main(["run", str(suite), "--out", str(out), "--scheduler", cluster.scheduler_address]) == 0
    assert without_time(read_rows(out / "runs.csv")) == without_time(read_rows(serial / "runs.csv"))


# ---------------------------------------------------------------- resume


def test_killed_suite_resumes_to_the_same_runs_csv(tmp_path, capsys):
    suite = write_suite(tmp_path, name="slow", seeds='"0:6"', steps=30, horizons="[]",
                        scenarios='["paper-a"]', planners=("suite_toys:SlowToy", "greedy"))
    whole = tmp_path / "whole"
    assert main(["run", str(suite), "--out", str(whole)]) == 0
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "compare", "run", str(suite), "--out", str(out)],
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def finished():
        return len(list((out / "runs").glob("*.csv"))) if (out / "runs").is_dir() else 0

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and finished() < 2:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list((out / "runs").glob("*.csv")))
    assert 2 <= done < 12, "the suite was not stopped mid-way"
    assert not (out / "runs.csv").exists()
    capsys.readouterr()
    assert main(["run", str(suite), "--out", str(out)]) == 0
    report = capsys.readouterr().out
    assert f"12 runs ({12 - done} new, {done} already in" in report
    rows = read_rows(out / "runs.csv")
    assert without_time(rows) == without_time(read_rows(whole / "runs.csv"))
    keys = [(r["planner"], r["seed"], r["step"]) for r in rows]
    assert len(keys) == len(set(keys)) == 12 * 31  # no run twice
    # and once more: nothing left to do, nothing counted again
    assert main(["run", str(suite), "--out", str(out)]) == 0
    assert "(0 new, 12 already in" in capsys.readouterr().out
    assert without_time(read_rows(out / "runs.csv")) == without_time(rows)


def test_changed_suite_is_refused(tiny, tmp_path, capsys):
    suite, _ = tiny
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out), "--steps", "4", "--seeds", "0:2"]) == 0
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.rglob("*"))
    capsys.readouterr()
    assert main(["run", str(suite), "--out", str(out), "--steps", "4", "--seeds", "0:3"]) == 2
    err = one_error_line(capsys)
    assert "different suite" in err and "seeds" in err
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.rglob("*")) == before


def test_failed_run_is_recorded_and_the_suite_goes_on(tmp_path, capsys):
    suite = write_suite(tmp_path, seeds='"0:3"', steps=5, horizons="[2]", scenarios='["paper-a"]',
                        planners=("greedy",), extra="")
    text = suite.read_text() + f'[[planners]]\nname = "{TOY}"\noptions = {{ fail_seed = 1 }}\n'
    suite.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "paper-a__lookahead-toy__H2__Eekf__s1 failed: RuntimeError: toy failure on seed 1" in err
    failures = read_rows(out / "failures.csv")
    assert [(f["planner"], f["horizon"], f["seed"]) for f in failures] == [("lookahead-toy", "2", "1")]
    info = json.loads(Store(out).failure_path("paper-a__lookahead-toy__H2__Eekf__s1").read_text())
    assert "Traceback" in info["traceback"]
    rows = read_rows(out / "runs.csv")
    assert {(r["planner"], r["seed"]) for r in rows} == {("greedy", "0"), ("greedy", "1"), ("greedy", "2"),
                                                        ("lookahead-toy", "0"), ("lookahead-toy", "2")}
    assert main(["run", str(suite), "--out", str(out)]) == 1  # recorded: not run again
    assert "(0 new, 6 already in" in capsys.readouterr().out
    assert main(["table", str(out)]) == 0  # the tables use the runs that finished, and say so
    assert "(n=2)" in capsys.readouterr().out
    assert (out / "metrics.csv").read_text() == metrics_from_runs_csv(out)


def test_a_suite_whose_every_run_failed_writes_headers_only(tmp_path, capsys):
    suite = write_suite(tmp_path, seeds='"1:2"', steps=5, horizons="[2]", scenarios='["paper-a"]',
                        planners=(), extra="")
    suite.write_text(suite.read_text() + f'[[planners]]\nname = "{TOY}"\noptions = {{ fail_seed = 1 }}\n')
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out)]) == 1
    assert (out / "runs.csv").read_text().count("\n") == 1  # the header alone
    assert (out / "metrics.csv").read_text() == metrics_from_runs_csv(out)  # the header alone too
    assert len(read_rows(out / "failures.csv")) == 1
    capsys.readouterr()
    assert main(["table", str(out)]) == 2
    assert "no finished runs" in one_error_line(capsys)
    assert main(["plot", str(out)]) == 2
    assert "no finished runs" in one_error_line(capsys)
    assert not (out / "figures").exists()


# ---------------------------------------------------------------- suites and bad input


def test_scenario_overrides_and_labels(tmp_path):
    path = write_suite(tmp_path, scenarios='[{ name = "slow-a", base = "paper-a", speed_kmh = 72.0 }, "paper-c"]',
                       planners=("greedy", TOY))
    text = path.read_text() + f'[[planners]]\nname = "{TOY}"\nlabel = "toy-exact"\noptions = {{ gradient = "exact", horizon = 4 }}\n'
    path.write_text(text)
    suite = load_suite(path)
    assert [e.label for e in suite.scenarios] == ["slow-a", "paper-c"]
    assert suite.scenario("slow-a").speed_mps == pytest.approx(20.0)
    assert suite.scenario("slow-a").d_min_m == 500.0
    assert [(p.label, p.horizons) for p in suite.planners] == [
        ("greedy", (None,)), ("lookahead-toy", (1, 3)), ("toy-exact", (4,))]
    keys = [s.key for s in suite.runs()]
    assert len(keys) == len(set(keys)) == 2 * 4 * 3
    assert "slow-a__toy-exact__H4__Eekf__s2" in keys


def test_shipped_suites_load_or_name_the_missing_planner():
    assert {"quick", "paper", "horizon"} <= set(shipped_suites())
    quick = load_suite("quick")
    assert quick.baseline == "greedy" and quick.steps == 40
    for name in ("paper", "horizon"):
        try:
            suite = load_suite(name)
        except SuiteError as exc:  # a planner of the suite that is not registered here (yet)
            assert "is not registered here" in str(exc), exc
        else:
            assert suite.horizons
    paper = load_suite("paper", planners=["greedy"])
    assert len(paper.runs()) == 4 * 50 and [s.label for s in paper.scenarios] == [
        "paper-a", "paper-b", "paper-c", "paper-d"]


def test_quick_suite_runs(tmp_path):
    out = tmp_path / "quick"
    assert main(["run", "quick", "--out", str(out), "--steps", "5", "--seeds", "0:2"]) == 0
    assert (out / "runs.csv").is_file()


BAD = {
    "unknown scenario": ('["paper-a", "no-such-scenario"]', {}, "no-such-scenario"),
    "unknown planner": ('["paper-a"]', {"planners": ("greedy", "no-such-planner")}, "'no-such-planner' is not registered"),
    "horizon 0": ('["paper-a"]', {"horizons": "[1, 0]"}, "horizons[1]: a horizon must be a whole number >= 1, got 0"),
    "empty seeds": ('["paper-a"]', {"seeds": '"5:5"'}, "empty seed range"),
    "bad option": ('["paper-a"]', {"planners": ("greedy", f"{TOY}\"\noptions = {{ colour = \"red\" }}\n#")},
                   "unknown option 'colour'"),
    "unknown key": ('["paper-a"]', {"extra": "colour = 3"}, "colour: unknown key"),
    "bad override": ('[{ name = "x", base = "paper-a", speed_mps = -1.0 }]', {}, "speed_mps"),
    # "__" joins the labels in a run's key: "x" with "y__z" and "x__y" with "z" would collide
    "label with __": ('[{ name = "x__y", base = "paper-a" }]', {}, "without '__'"),
    "planner label with __": ('["paper-a"]', {"planners": ("greedy", f"{TOY}\"\nlabel = \"y__z\"\n#")},
                              "without '__', got 'y__z'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_suite_is_one_line_status_2_nothing_written(case, tmp_path, capsys):
    scenarios, kw, words = BAD[case]
    suite = write_suite(tmp_path, scenarios=scenarios, **kw)
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out)]) == 2
    err = one_error_line(capsys)
    assert words in err and str(suite) in err, err
    assert not out.exists()


@pytest.mark.parametrize("argv, words", [
    (["--jobs", "0"], "--jobs"),
    (["--jobs", "100000"], "--jobs: must be at most 1,024"),
    (["--planners", "lattice-nope"], "--planners"),
    (["--seeds", "3:1"], "empty seed range"),
    (["--steps", "0"], "--steps"),
    (["--batch", "0"], "--batch"),
])
def test_bad_run_arguments(tiny, argv, words, tmp_path, capsys):
    suite, _ = tiny
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out)] + argv) == 2
    assert words in one_error_line(capsys)
    assert not out.exists()


def test_unknown_suite_and_unwritable_out(tiny, tmp_path, capsys):
    assert main(["run", "no-such-suite", "--out", str(tmp_path / "o")]) == 2
    assert "not a file and not a shipped suite" in one_error_line(capsys)
    suite, _ = tiny
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["run", str(suite), "--out", str(blocker / "sub")]) == 2
    assert "--out" in one_error_line(capsys)
    assert blocker.read_text() == ""
    assert not (tmp_path / "o").exists()


def test_a_folder_that_is_not_a_suites_is_left_alone(tiny, tmp_path, capsys):
    suite, _ = tiny
    out = tmp_path / "simulated"
    out.mkdir()
    (out / "runs.csv").write_text("written by aoa-compare simulate\n")
    assert main(["run", str(suite), "--out", str(out)]) == 2
    assert "not empty and not a suite's folder (holds runs.csv)" in one_error_line(capsys)
    assert (out / "runs.csv").read_text() == "written by aoa-compare simulate\n"
    assert sorted(p.name for p in out.iterdir()) == ["runs.csv"]


def test_table_and_plot_of_a_folder_without_results(tmp_path, capsys):
    for command in (["table", str(tmp_path)], ["plot", str(tmp_path)], ["table", str(tmp_path / "none")]):
        assert main(command) == 2
        assert "no suite.json" in one_error_line(capsys)


def test_table_bad_steps(tiny, capsys):
    _, out = tiny
    assert main(["table", str(out), "--steps", "13"]) == 2
    assert "--steps" in one_error_line(capsys)


HOLD_LOCK = """
import os, sys, time
from compare.store import Store
from compare.suite import load_suite
store = Store(sys.argv[2])
store.open(load_suite(sys.argv[1]).resolved(), {})
if sys.argv[3] == "fork" and os.fork() == 0:  # a child (as a pool's worker is): it must not hold the lock
    time.sleep(20)
    os._exit(0)
print("locked", flush=True)
sys.stdin.readline()
"""


def _holder(suite, folder, mode):
    proc = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(suite), str(folder), mode], env=ENV,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_run_on_the_same_folder_is_refused(tiny, tmp_path):
    """The lock is the process's: another process is refused while it lives, and a child
    it forked (a worker) does not keep the folder locked once it is gone."""
    from models import InputError

    suite = load_suite(tiny[0])
    holder = _holder(tiny[0], tmp_path, "plain")
    try:
        with pytest.raises(InputError, match="another aoa-compare run"):
            Store(tmp_path).open(suite.resolved(), {})
    finally:
        holder.communicate("\n")
    other = tmp_path / "forked"
    other.mkdir()
    holder = _holder(tiny[0], other, "fork")
    holder.kill()
    holder.wait()  # its forked child sleeps on, holding a copy of the lock file's descriptor
    store = Store(other)
    store.open(suite.resolved(), {})
    store.close()


def test_step_metrics_on_hand_made_rows():
    """Every metric of one cell, against numbers worked out by hand."""
    import pandas as pd

    from compare.report.metrics import step_metrics

    def rows(planner, horizon, sq, status, clear_true, clear_est):
        return [{"scenario": "s", "planner": planner, "horizon": horizon, "estimator": "ekf", "seed": seed, "step": 0,
                 "sq_err": e, "mse_filter": 2.0 * e, "crlb": 1.0, "bound": 0.5, "plan_time_s": 1e-3 * (seed + 1),
                 "status": st, "intervened": seed, "violated": 0, "min_clearance_m": ct,
                 "min_clearance_est_m": ce, "nees": float(seed), "threats_inside": seed % 2,
                 "min_threat_distance_m": 1000.0 + seed, "threat_penalty": float(seed)}
                for seed, (e, st, ct, ce) in enumerate(zip(sq, status, clear_true, clear_est))]

    df = pd.DataFrame(rows("base", None, [1.0, 2.0, 3.0, 4.0], ["ok"] * 4, [600.0] * 4, [600.0] * 4)
                      + rows("p", 2, [2.0, 2.0, 5.0, 3e6], ["ok", "fallback", "failed", "ok"],
                             [400.0, 600.0, 600.0, 600.0], [500.0, 499.0, 600.0, 600.0]))
    df["horizon"] = df["horizon"].astype("Int64")
    m = step_metrics(df, {"s": 500.0}, "base", divergence_m=1000.0).set_index("planner")
    p = m.loc["p"]
    sq = np.array([2.0, 2.0, 5.0, 3e6])
    half = stats.t.ppf(0.975, 3) * sq.std(ddof=1) / 2
    assert p["n"] == 4 and p["mse"] == pytest.approx(sq.mean()) and p["median"] == 3.5
    assert p["mse_hi"] == pytest.approx(sq.mean() + half) and p["mse_lo"] == 0.0  # clipped at 0
    d = sq - np.array([1.0, 2.0, 3.0, 4.0])
    assert p["diff"] == pytest.approx(d.mean())
    assert p["diff_hi"] - p["diff"] == pytest.approx(stats.t.ppf(0.975, 3) * d.std(ddof=1) / 2)
    # seed 0 flew inside d_min of the true target (400 m < 500 m): the bound's assumption is broken, no ratio
    assert np.isnan(p["mse_over_bound"]) and p["mse_over_crlb"] == pytest.approx(sq.mean())
    assert m.loc["base", "mse_over_bound"] == pytest.approx(2.5 / 0.5)
    assert p["divergence_rate"] == 0.25  # one error above 1 km
    assert p["violation_rate_true"] == 0.25 and p["violation_rate_est"] == 0.25  # 500.0 is on the circle: kept
    assert p["fallback_rate"] == 0.5 and p["intervened"] == 1.5 and p["nees"] == 1.5
    assert (p["nees_lo"], p["nees_hi"]) == pytest.approx((stats.chi2.ppf(0.025, 8) / 4, stats.chi2.ppf(0.975, 8) / 4))
    assert p["plan_time_median_s"] == pytest.approx(2.5e-3) and p["plan_time_max_s"] == pytest.approx(4e-3)
    # threats_inside by seed 0, 1, 0, 1 at the one step: so also its cumulative sum
    assert p["threats_inside"] == 0.5 and p["exposed_steps"] == 0.5 and p["exposure_rate"] == 0.5
    assert p["min_threat_distance_m"] == 1000.0 and p["threat_penalty"] == 1.5
    assert m.loc["base", "diff"] == 0.0 and m.loc["base", "diff_lo"] == 0.0
