"""The MSE-versus-horizon tables: each scenario at its own final step by default in ``table``,
``plot`` and ``report``; the lookahead table (each H paired to the planner's smallest H)
checked against SciPy's paired t; the cumulative clearance counts."""

import io
from pathlib import Path

import pandas as pd
import pytest

from compare.cli import main

MIXED = """name = "mixed"
seeds = "0:3"
scenarios = [{ name = "long", base = "emitter-approach", steps = 12 },
             { name = "short", base = "paper-c", steps = 6 }]
[[planners]]
name = "greedy"
[[planners]]
name = "straight"
[[planners]]
name = "lattice"
horizons = [1, 2]
options = { grid_deg = 30.0, grid2_deg = 60.0 }
"""
FINAL = {"long": 12, "short": 6}


@pytest.fixture(scope="module")
def mixed(tmp_path_factory) -> Path:
    """A store of a 12-step and a 6-step scenario (3 seeds; greedy, straight, lattice H = 1, 2)."""
    root = tmp_path_factory.mktemp("mixed")
    (root / "mixed.toml").write_text(MIXED)
    assert main(["run", str(root / "mixed.toml"), "--out", str(root / "store")]) == 0
    return root / "store"


def csv_of(store: Path, capsys, *options) -> pd.DataFrame:
    capsys.readouterr()
    assert main(["table", str(store), "--format", "csv", *options]) == 0
    return pd.read_csv(io.StringIO(capsys.readouterr().out))


def test_table_shows_each_scenario_at_its_own_last_step(mixed, capsys):
    for options in ((), ("--last",)):
        t = csv_of(mixed, capsys, *options)
        assert {s: sorted(g["step"].unique()) for s, g in t.groupby("scenario")} == {s: [k] for s, k in FINAL.items()}
    assert main(["table", str(mixed)]) == 0
    text = capsys.readouterr().out
    long, short = text[:text.index("### short")], text[text.index("### short"):]
    assert "| k = 12 |" in long and "| k = 6 |" in short and "k = 6 " not in long


def test_a_step_a_scenario_lacks_is_left_out_and_said(mixed, capsys):
    t = csv_of(mixed, capsys, "--steps", "3,9")
    assert {s: sorted(g["step"].unique()) for s, g in t.groupby("scenario")} == {"long": [3, 9], "short": [3]}
    assert main(["table", str(mixed), "--steps", "3,9"]) == 0
    assert "step 9 left out: beyond the scenario's last step (6)" in capsys.readouterr().out
    assert main(["table", str(mixed), "--steps", "13"]) == 2  # no scenario has it
    assert main(["report", str(mixed), "--steps", "3", "--last", "--no-trajectories"]) == 2


def test_plot_and_report_show_each_scenario_at_its_own_last_step(mixed, capsys, monkeypatch, tmp_path):
    from compare.report import accuracy, plots

    drawn = {}
    real = plots.mse_vs_horizon_figure

    def record(metrics, scenario, suite, steps):
        drawn[scenario] = list(steps)
        return real(metrics, scenario, suite, steps)

    monkeypatch.setattr(plots, "mse_vs_horizon_figure", record)
    tiny = lambda *args: plots.plt.subplots(figsize=(1, 1))[0]  # noqa: E731  the other figures: not under test
    monkeypatch.setattr(plots, "mse_evolution_figure", tiny)
    monkeypatch.setattr(plots, "plan_time_figure", tiny)
    monkeypatch.setattr(accuracy, "accuracy_compute_figure", tiny)
    assert main(["plot", str(mixed), "--no-trajectories"]) == 0
    assert drawn == {s: [k] for s, k in FINAL.items()}
    assert main(["plot", str(mixed), "--no-trajectories", "--steps", "3,9"]) == 0
    assert drawn == {"long": [3, 9], "short": [3]}
    assert "short: step 9 left out" in capsys.readouterr().err
    page = tmp_path / "r.html"
    assert main(["report", str(mixed), "--no-trajectories", "--out", str(page)]) == 0
    text = page.read_text()
    assert "long: MSE versus horizon at k = 12<" in text and "short: MSE versus horizon at k = 6<" in text
    assert main(["report", str(mixed), "--no-trajectories", "--out", str(page), "--steps", "3,9"]) == 0
    text = page.read_text()
    assert "long: MSE versus horizon at k = 3, 9<" in text and "short: MSE versus horizon at k = 3<" in text
    assert "step 9 left out: beyond the scenario&#x27;s last step (6)" in text or \
        "step 9 left out: beyond the scenario's last step (6)" in text


def test_the_lookahead_intervals_are_scipys_paired_t(mixed, capsys):
    """Each lookahead row of the tidy CSV (lattice H = 2 against H = 1, every step) equals
    ``scipy.stats.ttest_rel`` on runs.csv, and the Markdown marks exactly the rows whose
    interval excludes 0."""
    from scipy import stats

    steps = list(range(13))
    t = csv_of(mixed, capsys, "--steps", ",".join(map(str, steps)))
    la = t.dropna(subset=["lookahead_diff"])
    runs = pd.read_csv(mixed / "runs.csv")
    lattice = runs[runs["planner"] == "lattice"]
    expected = 0
    for (scenario, step), g in lattice.groupby(["scenario", "step"]):
        h1 = g[g["horizon"] == 1].set_index("seed")["sq_err"]
        h2 = g[g["horizon"] == 2].set_index("seed")["sq_err"].reindex(h1.index)
        row = la[(la["scenario"] == scenario) & (la["step"] == step)]
        assert len(row) == 1 and row["horizon"].item() == 2 and row["base_horizon"].item() == 1
        assert row["lookahead_n"].item() == len(h1) == 3
        assert row["lookahead_diff"].item() == pytest.approx((h2 - h1).mean(), rel=1e-12, abs=1e-9)
        assert row["lookahead_change"].item() == pytest.approx((h2 - h1).mean() / h1.mean(), rel=1e-12, abs=1e-12)
        if (h2 - h1).std() > 0:
            ci = stats.ttest_rel(h2, h1).confidence_interval(0.95)
            assert (row["lookahead_lo"].item(), row["lookahead_hi"].item()) == pytest.approx(
                (ci.low, ci.high), rel=1e-9, abs=1e-9)
        expected += 1
    assert len(la) == expected == sum(FINAL[s] + 1 for s in FINAL)
    assert main(["table", str(mixed), "--steps", ",".join(map(str, steps))]) == 0
    text = capsys.readouterr().out
    for r in la.itertuples():
        section = text[text.index(f"### {r.scenario} ("):]
        section = section[section.index(": lookahead"):]
        line = next(x for x in section.splitlines() if x.startswith(f"| {r.step} | lattice | 2 | 1 | "))
        assert line.split(" | ")[4].endswith("*") == (r.lookahead_lo > 0 or r.lookahead_hi < 0)


def test_a_clear_gain_is_marked():
    """A planner whose H = 5 is better than its H = 1 on every seed: the interval (SciPy's
    paired t) excludes 0 and the rendered cell carries the mark and its note."""
    import numpy as np
    from scipy import stats

    from compare.report.metrics import lookahead_difference
    from compare.report.render import format_markdown
    from compare.report.grid import SIGNIFICANT_NOTE, Cell, Grid, Section

    rng = np.random.default_rng(1)
    h1 = 100 + rng.random(6) * 10
    h5 = h1 - 20 - rng.random(6)
    runs = pd.DataFrame({"scenario": "s", "planner": "p", "estimator": "ekf", "step": 4,
                         "seed": list(range(6)) * 2, "horizon": [1.0] * 6 + [5.0] * 6, "sq_err": [*h1, *h5]})
    r = lookahead_difference(runs).iloc[0]
    ci = stats.ttest_rel(h5, h1).confidence_interval(0.95)
    assert (r["lookahead_lo"], r["lookahead_hi"]) == pytest.approx((ci.low, ci.high), rel=1e-9)
    assert r["horizon"] == 5 and r["base_horizon"] == 1 and r["lookahead_n"] == 6 and r["lookahead_hi"] < 0
    cell = Cell(r["lookahead_diff"], r["lookahead_lo"], r["lookahead_hi"], 6, excludes_zero=True)
    text = format_markdown([Section("s", [Grid("t", ["k"], ["d"], [(["4"], [cell])], 6, kind="lookahead")])])
    assert "]* |" in text and f"* {SIGNIFICANT_NOTE}" in text


def test_inside_d_min_counts_a_breach_at_any_step_up_to_k(mixed, capsys):
    """Runs breaching d_min at one step and then leaving (made so in runs.csv's rows): the
    details count them at every later step, with the steps inside and the closest
    approach to the true target, as computed directly from the rows."""
    from compare.report.reading import read_results
    from compare.report.render import format_markdown
    from compare.report.tables import build_tables
    from compare.report.tidy import csv_table

    results = read_results(mixed)
    runs = results.runs.copy()
    d_min = {e.label: e.scenario.d_min_m for e in results.suite.scenarios}
    greedy = (runs["planner"] == "greedy") & (runs["scenario"] == "long")
    # seed 0 inside at step 3 (half of d_min), seed 2 at steps 3 and 5 (1 m), each out again after
    runs.loc[greedy & (runs["seed"] == 0) & (runs["step"] == 3), "min_clearance_m"] = 0.5 * d_min["long"]
    runs.loc[greedy & (runs["seed"] == 2) & runs["step"].isin([3, 5]), "min_clearance_m"] = 1.0
    results.runs = runs
    steps = [2, 3, 4, 5, 12]
    t = pd.read_csv(io.StringIO(csv_table(results, steps)))
    for (scenario, planner, horizon), g in runs.groupby(["scenario", "planner", "horizon"], dropna=False):
        for k in steps:
            if k > FINAL[scenario]:
                continue
            upto = g[g["step"] <= k]
            inside = (upto["min_clearance_m"] < d_min[scenario]).groupby(upto["seed"]).sum()
            row = t[(t["scenario"] == scenario) & (t["planner"] == planner) & (t["step"] == k)
                    & (t["horizon"].isna() if pd.isna(horizon) else t["horizon"] == horizon)]
            assert len(row) == 1
            assert row["breach_rate_true"].item() == pytest.approx((inside > 0).mean())
            assert row["breach_steps"].item() == pytest.approx(inside.mean())
            assert row["closest_target_m"].item() == upto["min_clearance_m"].min()
    greedy = t[(t["scenario"] == "long") & (t["planner"] == "greedy")].set_index("step")
    assert greedy.loc[2, "breach_rate_true"] == 0 and greedy.loc[12, "breach_rate_true"] == pytest.approx(2 / 3)
    assert greedy.loc[12, "violation_rate_true"] == 0 and greedy.loc[5, "breach_steps"] == pytest.approx(1.0)
    text = format_markdown(build_tables(results, [12]))
    assert any(line.startswith("| 12 | greedy |") and "| 2/3 | 1 | 1 |" in line for line in text.splitlines())


def test_the_plan_time_is_beside_each_mse(mixed):
    """The horizon table's plan ms is the median of runs.csv's thread CPU times of that
    planner and horizon over every seed and every step after the first."""
    runs = pd.read_csv(mixed / "runs.csv")
    from compare.report.reading import read_results
    from compare.report.tables import build_tables

    horizon = build_tables(read_results(mixed))[0].grids[0]
    assert horizon.kind == "horizon" and horizon.columns == ["lattice", "lattice plan ms"]
    for labels, (cell, ms) in horizon.rows:
        times = runs[(runs["scenario"] == "long") & (runs["planner"] == "lattice")
                     & (runs["horizon"] == int(labels[1])) & (runs["step"] > 0)]["plan_cpu_s"].dropna()
        assert ms == pytest.approx(times.median() * 1e3, rel=1e-12)


KEEP_OUT = """name = "ko"
seeds = "0:2"
steps = 3
scenarios = ["emitter-approach"]
[[planners]]
name = "greedy"
[[planners]]
name = "lattice"
label = "lattice-ko"
horizons = [1]
options = { grid_deg = 30.0, hard_threats = true }
[[planners]]
name = "lattice"
horizons = [1]
options = { grid_deg = 30.0 }
"""


def test_a_hard_threats_override_is_said_in_the_label(tmp_path, capsys):
    (tmp_path / "ko.toml").write_text(KEEP_OUT)
    assert main(["run", str(tmp_path / "ko.toml"), "--out", str(tmp_path / "store")]) == 0
    capsys.readouterr()
    assert main(["table", str(tmp_path / "store")]) == 0
    text = capsys.readouterr().out
    assert "| lattice-ko (keep-out) |" in text and "| 3 | lattice-ko (keep-out) H=1 |" in text
    assert "| lattice |" in text and "lattice (" not in text  # the scenario's own threat model: no mark
