"""Every result says which problem it solved and marks where a planner did not keep it:
the marks (‡ inside d_min of the true target, § a slack used, ¶ another threat model, †
a threat radius) in every format, the best alternative and the lookahead rows against
SciPy's paired t on runs.csv, the Holm correction against a direct computation, each
plan's CPU time stored and used, and a store of format 3 still read."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from compare.cli import main
from compare.report.reading import Results, read_results

SUITE = """name = "fair"
seeds = "0:6"
steps = 10
divergence_m = 3000.0
scenarios = [{ name = "pen", base = "paper-a" },
             { name = "ko", base = "emitter-approach", threat_model = "keep-out", safety_rule = "paper", clearance_model = "estimate" }]
[[planners]]
name = "greedy"
[[planners]]
name = "straight"
[[planners]]
name = "lattice"
horizons = [1, 2]
options = { grid_deg = 30.0, grid2_deg = 60.0 }
[[planners]]
name = "suite_toys:LookaheadToy"
label = "toy"
horizons = [1, 2, 3]
"""
K = 10
BREACHED, RELAXED, OTHER, EXPOSED = "\u2021", "\u00a7", "\u00b6", "\u2020"


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """A store of a penalty and a keep-out scenario (6 seeds, 10 steps): greedy, straight,
    lattice H = 1, 2 and a toy at H = 1, 2, 3."""
    root = tmp_path_factory.mktemp("fair")
    (root / "fair.toml").write_text(SUITE)
    assert main(["run", str(root / "fair.toml"), "--out", str(root / "store")]) == 0
    return root / "store"


def planted(store: Path, change) -> Results:
    """The store's results with ``change(runs, d_min)`` applied to a copy of its runs (the
    metrics are computed from them)."""
    whole = read_results(store)
    runs = whole.runs.copy()
    change(runs, {e.label: e.scenario.d_min_m for e in whole.suite.scenarios})
    return Results(store, whole.suite, whole.resolved, whole.versions, runs)


def cell_rows(runs, scenario, planner, horizon=None):
    at = (runs["scenario"] == scenario) & (runs["planner"] == planner)
    return at & (runs["horizon"].isna() if horizon is None else runs["horizon"] == horizon)


def breach(runs, d_min, scenario, planner, horizon=None, seed=1, step=4):
    """A platform of one run half d_min from the true target at one step."""
    runs.loc[cell_rows(runs, scenario, planner, horizon) & (runs["seed"] == seed) & (runs["step"] == step),
             "min_clearance_m"] = 0.5 * d_min[scenario]


@pytest.fixture
def quick_figures(monkeypatch):
    """The report's figures but the accuracy figure drawn as empty ones (not under test here)."""
    from compare.report import plots

    tiny = lambda *args: plots.plt.subplots(figsize=(1, 1))[0]  # noqa: E731
    for name in ("mse_evolution_figure", "mse_vs_horizon_figure", "plan_time_figure"):
        monkeypatch.setattr(plots, name, tiny)


def csv_of(results, steps) -> pd.DataFrame:
    from compare.report.tidy import csv_table

    return pd.read_csv(io.StringIO(csv_table(results, steps)))


def md_lines(text: str, table: str) -> list:
    """The rows of the Markdown table whose caption holds ``table``, as lists of cells."""
    start = text.index(table)
    body = text[start:text.index("\n\n", text.index("|", start))]
    return [[c.strip() for c in line.strip("|").split("|")] for line in body.splitlines()[4:]]  # after the head


def direct_cells(runs, suite, k) -> pd.DataFrame:
    """Per (scenario, planner, horizon: -1 for none) at step k, from runs.csv's rows alone:
    the MSE and whether a run broke a constraint by k (inside d_min of the true target;
    under keep-out, inside a threat's radius)."""
    scenarios = {e.label: e.scenario for e in suite.scenarios}
    rows = []
    for (s, p, h), g in runs[runs["step"] <= k].groupby(["scenario", "planner", "horizon"], dropna=False):
        keep_out = scenarios[s].threat_model == "keep-out"
        broke = (g["min_clearance_m"] < scenarios[s].d_min_m).any() or (keep_out and (g["threats_inside"] > 0).any())
        rows.append([s, p, -1 if pd.isna(h) else int(h), g.loc[g["step"] == k, "sq_err"].mean(), bool(broke)])
    return pd.DataFrame(rows, columns=["scenario", "planner", "horizon", "mse", "broke"])


def sq_err(runs, scenario, planner, horizon, k) -> pd.Series:
    horizon = None if horizon is None or horizon < 0 else int(horizon)
    rows = runs[cell_rows(runs, scenario, planner, horizon) & (runs["step"] == k)]
    return rows.set_index("seed")["sq_err"].sort_index()


def test_the_best_alternative_is_the_best_clean_cell_paired_as_scipy(store):
    """The cell with the least MSE of each scenario at k = 10 made to breach d_min: no cell
    takes it as its alternative; each cell's alternative is the least MSE of the other
    cells that broke nothing, computed from the rows, and its interval is SciPy's paired t."""
    first = read_results(store)
    best = {}
    for s in ("pen", "ko"):
        d = direct_cells(first.runs, first.suite, K)
        d = d[(d["scenario"] == s) & ~d["broke"]].sort_values("mse")
        best[s] = (d.iloc[0]["planner"], int(d.iloc[0]["horizon"]))

    def change(runs, d_min):
        for s, (p, h) in best.items():
            breach(runs, d_min, s, p, None if h < 0 else h)

    results = planted(store, change)
    t = csv_of(results, [4, K])
    for k in (4, K):
        d = direct_cells(results.runs, results.suite, k)
        for r in d.itertuples():
            row = t[(t["scenario"] == r.scenario) & (t["planner"] == r.planner) & (t["step"] == k)
                    & (t["horizon"].fillna(-1) == r.horizon)]
            others = d[(d["scenario"] == r.scenario) & ~d["broke"]
                       & ~((d["planner"] == r.planner) & (d["horizon"] == r.horizon))]
            alt = others.sort_values("mse", kind="stable").iloc[0]
            assert (row["best_planner"].item(), row["best_horizon"].fillna(-1).item()) == (alt["planner"], alt["horizon"])
            a = sq_err(results.runs, r.scenario, r.planner, r.horizon, k)
            b = sq_err(results.runs, r.scenario, alt["planner"], alt["horizon"], k)
            ci = stats.ttest_rel(a, b).confidence_interval(0.95)
            assert row["best_n"].item() == len(a) == 6
            assert row["best_diff"].item() == pytest.approx((a - b).mean(), rel=1e-12, abs=1e-9)
            assert (row["best_lo"].item(), row["best_hi"].item()) == pytest.approx((ci.low, ci.high), rel=1e-9)
        planted_best = {(s, p, h) for s, (p, h) in best.items()}
        assert not any((r.scenario, r.best_planner, -1 if pd.isna(r.best_horizon) else int(r.best_horizon))
                       in planted_best for r in t[t["step"] == K].itertuples())


def test_a_breaching_cell_is_marked_in_every_format(store, quick_figures):
    """straight and lattice H = 2 on pen made to fly inside d_min at step 4: their cells
    carry ‡ from k = 4 on in Markdown, LaTeX, HTML, the tidy CSV, the report and the
    accuracy figure, in the by-horizon, lookahead, best-alternative, no-horizon and
    baseline-difference tables, and their bound ratio is not given."""
    from compare.report import accuracy
    from compare.report.page import report_html
    from compare.report.render import format_html, format_latex, format_markdown
    from compare.report.tables import build_tables

    def change(runs, d_min):
        breach(runs, d_min, "pen", "straight")
        breach(runs, d_min, "pen", "lattice", 2)

    results = planted(store, change)
    md = format_markdown(build_tables(results, [3, K]))
    pen = md[:md.index("### ko")]
    assert all(BREACHED not in c for row in md_lines(pen, "by horizon") if row[0] == "3" for c in row)
    by_h = {(row[0], row[1]): row for row in md_lines(pen, "by horizon")}
    assert by_h[(str(K), "2")][2].endswith(BREACHED) and not by_h[(str(K), "1")][2].endswith(BREACHED)
    look = {(r[0], r[1], r[2]): r for r in md_lines(pen, ": lookahead")}
    assert BREACHED in look[(str(K), "lattice", "2")][4] and look[(str(K), "lattice", "2")][8] == "1/6 vs 0/6"
    assert md_lines(pen, "without a horizon")[1][2].endswith(BREACHED)  # straight at k = 10
    alternative = {(r[0], r[1]): r for r in md_lines(pen, "best alternative")}
    assert alternative[(str(K), "straight")][3].endswith(BREACHED)
    assert f"{BREACHED} flew inside d_min of the true target" in pen
    details = {(r[0], r[1]): r for r in md_lines(pen, ": details")}
    assert details[(str(K), "straight")][2] == "-" and details[("3", "straight")][2] != "-"
    diff = format_markdown(build_tables(results, [K], "diff"))
    assert md_lines(diff[:diff.index("### ko")], "without a horizon")[1][1].endswith(BREACHED)
    tex = format_latex(build_tables(results, [K]))
    assert any(line.startswith(" & straight") and r"$^\ddagger$" in line for line in tex.splitlines())
    html = format_html(build_tables(results, [K]))
    pen_html = html[:html.index("ko (threat model")]
    assert pen_html.count('<sup class="breached"') >= 5  # by horizon, lookahead, 2 alternatives, no horizon
    t = csv_of(results, [3, K])
    for (planner, h), marked in t[(t["scenario"] == "pen")].groupby(["planner", "horizon"], dropna=False):
        words = marked.set_index("step")["marks"].fillna("")
        planted_here = (planner, None if pd.isna(h) else int(h)) in {("straight", None), ("lattice", 2)}
        assert ("breached" in words[K]) == planted_here and "breached" not in words[3]
    page = report_html(results, [K], trajectories=False)
    # by horizon, lookahead, two best alternatives, no horizon; and the differences to the baseline's two
    assert page.count('<sup class="breached"') >= 7
    points = accuracy.accuracy_points(results.of_estimator("ekf"), "pen").set_index(["planner", "horizon"])
    assert {(p, None if pd.isna(h) else int(h)) for (p, h), b in points["breached"].items() if b} == {
        ("straight", None), ("lattice", 2)}


def test_a_slack_and_another_threat_model_are_marked(store):
    """A plan of lattice H = 1 on pen made to use its slack at step 5 marks its cell § from
    k = 5 and counts one slack plan; on the keep-out scenario the planners that cannot
    keep the circles (greedy, straight, the toy) are marked ¶ and the note says what each
    solved, lattice not; the headings say the problem."""
    from compare.report.render import format_markdown
    from compare.report.tables import build_tables

    def change(runs, d_min):
        runs.loc[cell_rows(runs, "pen", "lattice", 1) & (runs["seed"] == 2) & (runs["step"] == 5), "slack_used"] = 1

    results = planted(store, change)
    md = format_markdown(build_tables(results, [4, K]))
    pen, ko = md[:md.index("### ko")], md[md.index("### ko"):]
    assert pen.startswith("### pen (threat model penalty, clearance model estimate, safety rule paper): ")
    assert ko.startswith("### ko (threat model keep-out, clearance model estimate, safety rule paper): ")
    by_h = {(row[0], row[1]): row for row in md_lines(pen, "by horizon")}
    assert RELAXED in by_h[(str(K), "1")][2] and RELAXED not in by_h[("4", "1")][2]
    details = {(r[0], r[1]): r for r in md_lines(pen, ": details")}
    assert details[(str(K), "lattice H=1")][9] == "1" and details[("4", "lattice H=1")][9] == "0"
    refs = {r[0]: r for r in md_lines(ko, "without a horizon")}
    assert all(c.endswith(OTHER) or OTHER + EXPOSED in c for c in refs["greedy"][1:] + refs["straight"][1:])
    by_h = {(row[0], row[1]): row for row in md_lines(ko, "by horizon")}
    assert OTHER not in by_h[(str(K), "1")][2] and OTHER in by_h[(str(K), "1")][4]  # lattice, the toy
    assert "greedy: eq. 26's penalty" in ko and "straight: none (ignores the threats)" in ko
    t = csv_of(results, [K]).set_index(["scenario", "planner", "horizon"])
    assert t.loc[("ko", "greedy", np.nan), "threat_model_solved"] == "penalty"
    assert t.loc[("ko", "straight", np.nan), "threat_model_solved"] == "none"
    assert t.loc[("ko", "lattice", 2), "threat_model_solved"] == "keep-out"
    assert t.loc[("pen", "straight", np.nan), "marks"] == "other-threat-model"


def test_the_lookahead_rows_carry_breaches_divergence_and_a_holm_correction(store):
    """The toy's H = 3 made clearly better than its H = 1 at every step (its error 100 m^2
    and a little less), and one seed of its H = 2 made to diverge at k = 10: each lookahead row's
    p-value is SciPy's paired t test, the rows that survive Holm are those of a direct
    step-down computation over the section's rows, and the diverged row says so."""
    from compare.report.render import format_markdown
    from compare.report.tables import build_tables

    def change(runs, d_min):
        h1, h3 = cell_rows(runs, "pen", "toy", 1), cell_rows(runs, "pen", "toy", 3)
        base = runs[h1].set_index(["seed", "step"])["sq_err"]
        keys = pd.MultiIndex.from_frame(runs.loc[h3, ["seed", "step"]])
        runs.loc[h3, "sq_err"] = base.reindex(keys).to_numpy() - 100.0 - runs.loc[h3, "seed"].to_numpy()
        runs.loc[cell_rows(runs, "pen", "toy", 2) & (runs["seed"] == 0) & (runs["step"] == K), "sq_err"] = 1e8

    results = planted(store, change)
    steps = list(range(K + 1))
    t = csv_of(results, steps)
    la = t[(t["scenario"] == "pen")].dropna(subset=["lookahead_diff"])
    p = []
    for r in la.itertuples():
        a = sq_err(results.runs, "pen", r.planner, int(r.horizon), r.step)
        b = sq_err(results.runs, "pen", r.planner, int(r.base_horizon), r.step)
        test = stats.ttest_rel(a, b)
        p.append(1.0 if (a - b).std() == 0 and (a - b).mean() == 0 else test.pvalue)
        assert r.lookahead_p == pytest.approx(p[-1], rel=1e-9, abs=1e-300)
    m = len(p)
    assert (la["lookahead_rows"] == m).all()
    survives, order = np.zeros(m, bool), np.argsort(p, kind="stable")
    for i, j in enumerate(order):  # Holm: reject in order while p_(i) <= alpha / (m - i)
        if p[j] > 0.05 / (m - i):
            break
        survives[j] = True
    assert (la["lookahead_holm_p"].to_numpy() <= 0.05).tolist() == survives.tolist()
    assert 0 < survives.sum() < m
    md = format_markdown(build_tables(results, steps))
    rows = md_lines(md[:md.index("### ko")], ": lookahead")
    shown = {(int(r[0]), r[1], int(r[2])): r[7] == "yes" for r in rows}
    assert shown == {(r.step, r.planner, int(r.horizon)): bool(s) for r, s in zip(la.itertuples(), survives)}
    assert f"{len(rows)} lookahead rows in this section" in md and "Holm" in md
    diverged = next(r for r in rows if (r[0], r[1], r[2]) == (str(K), "toy", "2"))
    assert diverged[6] == "diverged" and diverged[9] == "1/6 vs 0/6"


def test_each_plans_cpu_time_is_stored_and_the_tables_use_it(tmp_path, capsys):
    """A planner that sleeps 4 ms a step: its wall time is above 4 ms, its thread CPU time
    (runs.csv's plan_cpu_s) far below; the tables' plan ms is the CPU time's median over
    the plans after the first, the first apart."""
    (tmp_path / "s.toml").write_text('name = "cpu"\nseeds = "0:2"\nsteps = 6\nscenarios = ["paper-a"]\n'
                                     '[[planners]]\nname = "greedy"\n'
                                     '[[planners]]\nname = "suite_toys:SlowToy"\nlabel = "slow"\n')
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")]) == 0
    runs = pd.read_csv(tmp_path / "out" / "runs.csv")
    slow = runs[(runs["planner"] == "slow")].dropna(subset=["plan_time_s"])
    assert (slow["plan_time_s"] >= 0.004).all() and (slow["plan_cpu_s"] < 0.5 * slow["plan_time_s"]).all()
    capsys.readouterr()
    assert main(["table", str(tmp_path / "out"), "--format", "csv"]) == 0
    t = pd.read_csv(io.StringIO(capsys.readouterr().out)).set_index("planner")
    later, first = slow[slow["step"] > 0]["plan_cpu_s"], slow[slow["step"] == 0]["plan_cpu_s"]
    assert t.loc["slow", "plan_cpu_median_s"] == pytest.approx(later.median(), rel=1e-12)
    assert t.loc["slow", "plan_cpu_p95_s"] == pytest.approx(later.quantile(0.95), rel=1e-12)
    assert t.loc["slow", "plan_cpu_mean_s"] == pytest.approx(later.mean(), rel=1e-12)
    assert t.loc["slow", "plan_cpu_first_s"] == pytest.approx(first.mean(), rel=1e-12)
    assert main(["table", str(tmp_path / "out")]) == 0
    details = md_lines(capsys.readouterr().out, ": details")
    slow_row = next(r for r in details if r[1] == "slow")
    assert float(slow_row[-4]) == pytest.approx(later.median() * 1e3, rel=5e-3) and float(slow_row[-4]) < 4.0


def test_a_format_3_store_is_tabulated_and_says_what_it_lacks(store, tmp_path, capsys, quick_figures):
    """The store as format 3 wrote it (no CPU time, no slack column, no threat models
    recorded): table reads it, says "-" and why for what it lacks, marks no ¶; run refuses
    to resume it."""
    old = tmp_path / "old"
    shutil.copytree(store, old)
    runs = pd.read_csv(old / "runs.csv", keep_default_na=False, dtype=str)
    runs.drop(columns=["plan_cpu_s", "slack_used"]).to_csv(old / "runs.csv", index=False, lineterminator="\n")
    manifest = json.loads((old / "suite.json").read_text())
    manifest["suite"]["format"] = 3
    for p in manifest["suite"]["planners"]:
        del p["threat_models"]
    (old / "suite.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert main(["table", str(old), "--last"]) == 0
    text = capsys.readouterr().out
    assert "plan ms -: the store was written before each plan's CPU time was recorded" in text
    assert "slack plans -: the store was written before" in text and OTHER not in text
    assert main(["table", str(old), "--last", "--format", "csv"]) == 0
    t = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert t["plan_cpu_median_s"].isna().all() and t["slack_plans"].isna().all()
    assert set(t.loc[t["scenario"] == "ko", "threat_model_solved"]) == {"unknown"}
    assert main(["report", str(old), "--no-trajectories", "--out", str(tmp_path / "r.html")]) == 0
    assert main(["run", str(tmp_path / "x.toml"), "--out", str(old)]) == 2


def test_the_accuracy_figure_joins_horizons_pairs_its_bars_and_keeps_labels_apart(store):
    """Each horizon planner's points joined in the order of H; a horizon's bar is the
    smallest horizon's MSE plus SciPy's paired interval; the baseline and the smallest
    horizons have none; no two H labels overlap."""
    from compare.report import accuracy

    results = read_results(store)
    points = accuracy.accuracy_points(results, "pen")
    runs = results.runs
    for r in points.itertuples():
        if r.planner in ("toy", "lattice") and r.horizon > 1:
            a, b = sq_err(runs, "pen", r.planner, int(r.horizon), K), sq_err(runs, "pen", r.planner, 1, K)
            ci = stats.ttest_rel(a, b).confidence_interval(0.95)
            assert (r.lo, r.hi) == pytest.approx((b.mean() + ci.low, b.mean() + ci.high), rel=1e-9)
        elif r.planner == "greedy" or not pd.isna(r.horizon):
            assert np.isnan(r.lo) and r.reference == ""
        else:  # straight against the baseline
            a, b = sq_err(runs, "pen", "straight", None, K), sq_err(runs, "pen", "greedy", None, K)
            ci = stats.ttest_rel(a, b).confidence_interval(0.95)
            assert (r.lo, r.hi) == pytest.approx((b.mean() + ci.low, b.mean() + ci.high), rel=1e-9)
    fig = accuracy.accuracy_compute_figure(results, "pen")
    ax = fig.axes[0]
    for planner in ("toy", "lattice"):
        mine = points[points["planner"] == planner].sort_values("horizon")
        assert any(list(line.get_ydata()) == mine["mse"].tolist() and len(mine) > 1 for line in ax.get_lines())
    boxes = [t.get_window_extent(fig.canvas.get_renderer()) for t in ax.texts if t.get_text().startswith("H=")]
    assert len(boxes) == int(points["horizon"].notna().sum())
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


def test_each_planner_declares_the_threat_models_it_solves():
    """The declaration against what the code does: greedy says in every plan under
    keep-out that it flies the penalty, and declares no keep-out; every declaration is of
    the threat models a scenario can state; the rule of what is solved."""
    from models import load_scenario
    from models.scenario import THREAT_MODELS
    from planners import make_planner, planner_class, planner_names
    from planners.base import threat_model_solved
    from compare.testing import replayed_requests

    for name in planner_names():
        declared = planner_class(name).threat_models
        assert set(declared) <= set(THREAT_MODELS) and len(set(declared)) == len(declared)
    keep_out = load_scenario("emitter-approach").replace(threat_model="keep-out")
    greedy = make_planner("greedy")
    greedy.reset(keep_out)
    plan = greedy.plan(replayed_requests("greedy", keep_out, steps=1)[0])
    assert "not honoured" in plan.diagnostics["threats"] and "keep-out" not in planner_class("greedy").threat_models
    assert threat_model_solved(("penalty",), keep_out) == "penalty"
    assert threat_model_solved((), keep_out) is None
    assert threat_model_solved(("penalty", "keep-out"), keep_out) == "keep-out"
    assert threat_model_solved(("penalty", "keep-out"), keep_out, hard_threats=False) == "penalty"
    assert threat_model_solved(("penalty",), load_scenario("paper-b")) is None  # no threats
