"""``aoa-compare report DIR`` without a browser: one self-contained page (tables as HTML
tables, figures inline, no outside resource), an unfinished store reported as such,
refusals in one line with nothing written, user text escaped."""

import base64
import contextlib
import csv
import io
import json
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest

from compare.cli import main
from compare.report.reading import read_results
from compare.store import Store
from compare.store.files import SUMS_NAME, read_run_csv, sums_text
from compare.suite import load_suite
from compare.report.render import CELL_DIGITS, number_text
from compare.report.grid import EXPOSED_MARK
from cli_errors import one_error_line


class Page(HTMLParser):
    """The tags of a page with their attributes, and its tables' sections."""

    def __init__(self, text: str):
        super().__init__()
        self.tags: list = []  # (tag, attrs dict)
        self.tables: list = []  # per <table>: the tags directly inside it (thead, tbody, caption)
        self._open: list = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if self._open and self._open[-1] == "table":
            self.tables[-1].append(tag)
        if tag == "table":
            self.tables.append([])
        if tag not in ("img", "meta", "br"):
            self._open.append(tag)

    def handle_endtag(self, tag):
        if tag in self._open:
            while self._open.pop() != tag:
                pass

    def attrs(self, tag: str) -> list:
        return [a for t, a in self.tags if t == tag]


def shown(v: float) -> str:
    """A number as a table cell shows it."""
    return number_text(v, digits=CELL_DIGITS)



def copy_store(out: Path, dest: Path) -> Path:
    shutil.copytree(out, dest, ignore=shutil.ignore_patterns(".lock", "report.html"))
    return dest


def metric_of(out: Path, planner: str, horizon: str, step: int, column: str) -> float:
    """A number of the store's metrics.csv (written by aoa-compare run, not by the report)."""
    for row in csv.DictReader((out / "metrics.csv").open()):
        if (row["planner"], row["horizon"], row["step"]) == (planner, horizon, str(step)):
            return float(row[column])
    raise AssertionError(f"no metrics row for {planner} H={horizon} k={step}")


def report_of(store: Path, capsys, *options) -> str:
    assert main(["report", str(store), *options]) == 0
    capsys.readouterr()
    return (store / "report.html").read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def finished(report_store, tmp_path_factory):
    """The report of the finished tiny store: what the command printed, and the page."""
    _, out = report_store
    store = copy_store(out, tmp_path_factory.mktemp("finished") / "store")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["report", str(store)]) == 0
    return printed.getvalue(), (store / "report.html").read_text(encoding="utf-8")


def test_the_report_of_a_finished_store(report_store, finished):
    suite, out = report_store
    printed, text = finished
    expected = len(load_suite(suite).runs())
    assert f"{expected} of {expected} runs finished" in printed
    assert f"All {expected} runs finished." in text
    page = Page(text)
    assert page.tables
    for sections in page.tables:
        assert "thead" in sections and "tbody" in sections and sections.index("thead") < sections.index("tbody")
    for column, metric in (("mse", "MSE [95% CI] (m²) by horizon"), ("diff", "Paired difference")):
        assert metric in text
        assert shown(metric_of(out, "nlp", "2", 4, column)) in text  # run's metrics.csv, in the page
    manifest = json.loads((out / "suite.json").read_text())
    for name, version in manifest["versions"].items():
        assert f'<th scope="row">{name}</th><td>{version}</td>' in text
    assert "<details><summary>The resolved suite (suite.json)" in text


def test_everything_is_embedded(finished):
    _, text = finished
    page = Page(text)
    assert "http://" not in text and "https://" not in text
    assert not page.attrs("link") and "url(" not in text and "@import" not in text
    assert all(not a.get("src") for t, a in page.tags if t != "img")  # no outside script, frame or media
    images = page.attrs("img")
    assert images
    for attrs in images:
        assert attrs["src"].startswith("data:image/png;base64,")
        assert base64.b64decode(attrs["src"].split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert all(a["href"].startswith("#") for a in page.attrs("a"))
    anchors = {a["id"] for t, a in page.tags if "id" in a}
    assert {a["href"][1:] for a in page.attrs("a")} <= anchors


def test_figures_without_trajectories(report_store, finished, tmp_path, capsys):
    suite, out = report_store
    planners = load_suite(suite).planners
    store = copy_store(out, tmp_path / "store")
    with_trajectories = len(Page(finished[1]).attrs("img"))
    without = len(Page(report_of(store, capsys, "--no-trajectories")).attrs("img"))
    assert with_trajectories - without == len(planners)  # one trajectory a planner, at its largest horizon
    assert without == 4  # MSE over k, MSE versus horizon, accuracy against compute of the one scenario; plan time

def test_the_report_reads_the_run_files_as_runs_csv_holds_them(report_store):
    _, out = report_store
    results = read_results(out, live=True)
    pd.testing.assert_frame_equal(results.runs, read_run_csv(out / "runs.csv"))
    assert results.finished_runs == results.expected_runs


def test_an_unfinished_store_says_so(report_store, tmp_path, capsys):
    suite, out = report_store
    store = copy_store(out, tmp_path / "store")
    specs = load_suite(suite).runs()
    gone = [s for s in specs if s.planner_label == "nlp" and s.horizon == 2]
    for spec in gone:  # as if the run were stopped before them; runs.csv is left, stale
        Store(store).run_path(spec.key).unlink()
    assert main(["report", str(store)]) == 0
    assert "(incomplete)" in capsys.readouterr().out
    text = (store / "report.html").read_text(encoding="utf-8")
    finished = len(specs) - len(gone)
    assert f"Incomplete: {finished} of {len(specs)} runs finished" in text
    assert shown(metric_of(out, "nlp", "1", 4, "mse")) in text
    assert f'data-sort="{metric_of(out, "nlp", "2", 4, "mse")!r}"' not in text
    assert '<tr><th scope="row">4</th><th scope="row">2</th><td class="num">no runs</td><td class="num">-</td></tr>' in text


def test_a_failed_run_is_listed(report_store, tmp_path, capsys):
    suite, out = report_store
    store = copy_store(out, tmp_path / "store")
    spec = load_suite(suite).runs()[-1]
    Store(store).run_path(spec.key).unlink()
    Store(store).put_failure(spec.key, {"key": spec.key, "error": "RuntimeError: <toy> failure"})
    for name in ("runs.csv", "metrics.csv", "failures.csv"):  # as in a run stopped before its end
        (store / name).unlink()
    text = report_of(store, capsys, "--no-trajectories")
    assert "1 failed" in text and "Failed runs" in text
    assert "RuntimeError: &lt;toy&gt; failure" in text


@pytest.mark.parametrize("how", ["stopped before its first run", "every run failed"])
def test_a_store_without_finished_runs_is_refused(report_store, tmp_path, capsys, how):
    suite, out = report_store
    store = copy_store(out, tmp_path / "store")
    for path in (store / "runs").iterdir():
        path.unlink()
    for name in ("runs.csv", "metrics.csv", "failures.csv"):
        (store / name).unlink()
    if how == "every run failed":  # as aoa-compare run leaves it: failure records, runs.csv of its header alone
        for spec in load_suite(suite).runs():
            Store(store).put_failure(spec.key, {"key": spec.key, "error": "RuntimeError: toy"})
        (store / "runs.csv").write_text((out / "runs.csv").read_text().splitlines(keepends=True)[0])
        (store / SUMS_NAME).write_text(sums_text((store / "runs.csv").read_bytes()))  # and its checksum
    before = sorted(p.name for p in store.iterdir())
    assert main(["report", str(store)]) == 2
    assert "no finished runs in this store" in one_error_line(capsys)
    assert sorted(p.name for p in store.iterdir()) == before


def test_a_folder_that_is_not_a_store_is_refused(tmp_path, capsys):
    (tmp_path / "runs.csv").write_text("written by aoa-compare simulate\n")
    for folder in (tmp_path, tmp_path / "none"):
        assert main(["report", str(folder)]) == 2
        assert "no suite.json" in one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.csv"]


def test_a_damaged_suite_json_is_one_line(report_store, tmp_path, capsys):
    _, out = report_store
    store = copy_store(out, tmp_path / "store")
    (store / "suite.json").write_text('{"suite": ')
    assert main(["report", str(store)]) == 2
    assert "suite.json: damaged" in one_error_line(capsys)
    assert not (store / "report.html").exists()


def test_bad_steps_and_out_are_one_line(report_store, tmp_path, capsys):
    _, out = report_store
    store = copy_store(out, tmp_path / "store")
    for options, said in ((["--steps", "9"], "--steps"), (["--out", str(tmp_path / "no" / "r.html")], "--out")):
        assert main(["report", str(store), *options]) == 2
        assert said in one_error_line(capsys)
    assert not (store / "report.html").exists() and not (tmp_path / "no").exists()


def test_an_out_that_is_a_folder_or_a_file_of_the_store_is_one_line(report_store, tmp_path, capsys):
    _, out = report_store
    store = copy_store(out, tmp_path / "store")
    before = {p: p.read_bytes() for p in store.rglob("*") if p.is_file()}
    for target, said in ((store, "a folder"), (store / "runs.csv", "own files"), (store / "suite.json", "own files"),
                         (store / "runs" / "x.html", "own files")):
        assert main(["report", str(store), "--out", str(target)]) == 2
        assert said in one_error_line(capsys)
    assert {p: p.read_bytes() for p in store.rglob("*") if p.is_file()} == before


def test_a_baseline_that_is_none_of_the_planners_is_a_damaged_suite_json(report_store, tmp_path, capsys):
    _, out = report_store
    store = copy_store(out, tmp_path / "store")
    manifest = json.loads((store / "suite.json").read_text())
    manifest["suite"]["baseline"] = "nope"
    (store / "suite.json").write_text(json.dumps(manifest))
    for command in ("report", "table", "plot"):
        assert main([command, str(store)]) == 2
        assert "suite.json: damaged" in one_error_line(capsys), command
    assert not (store / "report.html").exists() and not (store / "figures").exists()


def test_steps_and_out(report_store, tmp_path, capsys):
    _, out = report_store
    page = tmp_path / "elsewhere.html"
    assert main(["report", str(out), "--steps", "2,4", "--out", str(page), "--no-trajectories"]) == 0
    capsys.readouterr()
    text = page.read_text(encoding="utf-8")
    for k in (2, 4):
        assert shown(metric_of(out, "nlp", "1", k, "mse")) in text
    assert not (out / "report.html").exists()


def test_user_text_is_escaped(report_store, tmp_path, capsys):
    suite, _ = report_store
    risky = '<script>alert(1)</script> & "q"'
    path = tmp_path / "risky.toml"
    path.write_text(suite.read_text().replace('description = "greedy, orbit and nlp at H = 1, 2 on paper-a"',
                                              f"description = '{risky}'"))
    out = tmp_path / "store"
    assert main(["run", str(path), "--out", str(out), "--planners", "greedy", "--steps", "2"]) == 0
    text = report_of(out, capsys, "--no-trajectories")
    assert "<script>alert" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt; &amp; &quot;q&quot;" in text
    assert text.count("<script>") == 1  # the page's own sorting script


APPROACH = """name = "approach"
seeds = "0:2"
steps = 20
scenarios = ["emitter-approach", "paper-c"]
[[planners]]
name = "greedy"
[[planners]]
name = "orbit"
"""


def test_the_threat_exposure_is_beside_the_mse(tmp_path, capsys):
    """On emitter-approach orbit flies inside a threat's radius by k = 20 (in both runs)
    and greedy does not: orbit's MSE carries the mark, the details count the runs; on
    paper-c, without threats, the page says there is no exposure to report."""
    path = tmp_path / "approach.toml"
    path.write_text(APPROACH)
    out = tmp_path / "store"
    assert main(["run", str(path), "--out", str(out)]) == 0
    text = report_of(out, capsys, "--no-trajectories")
    m = pd.read_csv(out / "metrics.csv")
    last = m[(m["step"] == 20) & (m["scenario"] == "emitter-approach")].set_index("planner")
    assert last.loc["orbit", "exposure_rate"] == 1.0 and last.loc["greedy", "exposure_rate"] == 0.0
    orbit_cell = f'{shown(last.loc["orbit", "mse"])} [{shown(last.loc["orbit", "mse_lo"])}, '
    at = text.index(orbit_cell)
    assert text[at:text.index("</td>", at)].endswith(f"{EXPOSED_MARK}</sup>")
    greedy_cell = f'{shown(last.loc["greedy", "mse"])} ['
    at = text.index(greedy_cell)
    assert EXPOSED_MARK not in text[at:text.index("</td>", at)]
    assert '<th scope="row">orbit</th>' in text and ">2/2<" in text and ">0/2<" in text  # exposed runs
    assert "the scenario has no threats: no exposure to report" in text


def test_no_browser_is_said(monkeypatch, tmp_path):
    from compare.report.browser import browser_problem, open_page
    from models import InputError

    monkeypatch.setenv("AOA_CHROMIUM", str(tmp_path / "no-chromium"))
    problem = browser_problem()
    assert problem is not None
    with pytest.raises(InputError, match="AOA_CHROMIUM names|Playwright"):
        open_page(tmp_path / "page.html")


FAMILY = """name = "fam"
seeds = "0:2"
steps = 3
[[families]]
name = "ap"
base = "emitter-approach"
geometries = "0:3"
target_range_km = [7.0, 13.0]
target_bearing_deg = [-30.0, 30.0]
platform_spacing_km = [1.0, 3.0]
platform_heading_deg = [-30.0, 30.0]
threat_along = [0.3, 0.7]
threat_across_km = [-2.0, 2.0]
[[planners]]
name = "greedy"
[[planners]]
name = "straight"
"""


def test_a_family_is_reported_over_its_geometries(tmp_path, capsys):
    from compare.report.family_tables import family_metrics

    path = tmp_path / "fam.toml"
    path.write_text(FAMILY)
    out = tmp_path / "store"
    assert main(["run", str(path), "--out", str(out)]) == 0
    text = report_of(out, capsys, "--no-trajectories")
    assert "<h2>family ap</h2>" in text
    straight = family_metrics(read_results(out), [3]).query("planner == 'straight'").iloc[0]
    assert f"{straight.better} of 3" in text and number_text(straight.mse, digits=CELL_DIGITS) in text
    for form, mark in (("latex", r"\caption{family ap, k = 3"), ("html", "<caption>family ap, k = 3")):
        assert main(["table", str(out), "--format", form]) == 0  # the family tables, rendered as any table
        printed = capsys.readouterr().out
        assert mark in printed and number_text(straight.mse, latex=form == "latex", digits=CELL_DIGITS) in printed


def test_a_damaged_run_file_is_said_and_left_out(report_store, tmp_path, capsys):
    suite, out = report_store
    store = copy_store(out, tmp_path / "store")
    specs = load_suite(suite).runs()
    damaged = Store(store).run_path(specs[0].key)
    damaged.write_text(damaged.read_text()[:100])
    assert main(["report", str(store), "--no-trajectories"]) == 0
    captured = capsys.readouterr()
    assert f"{damaged} (run {specs[0].key}): damaged (" in captured.err and "left out" in captured.err
    assert f"{len(specs) - 1} of {len(specs)} runs finished" in captured.out
    assert damaged.read_text() == (out / "runs" / damaged.name).read_text()[:100]  # left as it was


def test_a_format_1_store_is_read_from_its_runs_csv(report_store, tmp_path, capsys):
    suite, out = report_store
    store = copy_store(out, tmp_path / "store")
    manifest = json.loads((store / "suite.json").read_text())
    manifest["suite"]["format"] = 1
    (store / "suite.json").write_text(json.dumps(manifest))
    shutil.rmtree(store / "runs")  # its run files have other names: runs.csv is what it offers
    text = report_of(store, capsys, "--no-trajectories")
    expected = len(load_suite(suite).runs())
    assert f"All {expected} runs finished." in text
    assert shown(metric_of(out, "nlp", "2", 4, "mse")) in text


def test_the_typed_suite_is_rebuilt_from_suite_json():
    from compare.suite import shipped_suites
    from compare.suite.model import suite_from_resolved

    for name in shipped_suites():
        suite = load_suite(name)
        stored = json.loads(json.dumps(suite.resolved()))  # as suite.json holds it
        rebuilt = suite_from_resolved(stored, f"{name}/suite.json")
        assert rebuilt.runs() == suite.runs(), name
        assert json.loads(json.dumps(rebuilt.resolved())) == stored, name
