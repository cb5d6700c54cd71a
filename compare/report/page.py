"""``aoa-compare report DIR``: a store's results as one self-contained HTML file.

``DIR/report.html`` holds everything inline: the CSS, a small sorting script, and
every figure as a base64 PNG ``data:`` URI, so it opens with no network and no
other file.  At the top it says what produced it (suite.json: the suite, its
seeds, steps, baseline, estimators and the package versions; the resolved suite
itself in a ``<details>`` block), when, and how many of the suite's runs are
finished.  Then, per scenario (and estimator), headed by the problem it states (threat
model, clearance model, safety rule): the tables of ``compare.report.tables`` (the MSE by
horizon, the lookahead differences, the best alternative, the MSE of the planners
without a horizon, the details: bound ratio, divergence, clearance, fallbacks,
inaccurate and slack plans, threat exposure, plan times), the paired differences to
the baseline, and the figures of ``compare.report.plots`` (with the accuracy against
compute of each scenario, ``compare.report.accuracy``); per family its planners ranked
over the geometries; the failed runs.

The runs are read from the run files (``reading.read_results(live=True)``), each
checked against its run, so a store that is still running or was interrupted is
reported as far as it goes.  Every label and text that comes from the suite is
HTML-escaped.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import json
import sys
from pathlib import Path

import pandas as pd

from models import InputError

from . import accuracy, family_tables, figures, plots
from .grid import EXPOSED_MARK, MARKS, Grid, Section, series_label
from .metrics import plan_time_summary
from .problem import problem_text
from .reading import read_results
from ..results import check_name, check_output, write_output
from ..store.files import SUMS_NAME
from .render import format_html
from .steps import Steps, choose_steps
from .tables import build_tables

REPORT_NAME = "report.html"


def _e(text) -> str:
    """``text`` escaped for HTML text and attribute values."""
    return html.escape(str(text), quote=True)


def _table_html(title: str, keys: list, columns: list, rows: list) -> str:
    """A table of text (a ``Grid`` of kind "page", not numeric) as the renderer prints every table."""
    return format_html([Section("", [Grid(title, keys, columns, rows, 0, kind="page", numeric=False)])],
                       headings=False)


def _horizon_text(h) -> str:
    return "" if h is None or pd.isna(h) else str(int(h))


def _figure_html(fig, caption: str, wide: bool = False) -> str:
    """A matplotlib figure as an inline PNG (``plots.png_bytes``, which closes it); a
    ``wide`` one spans the row of figures."""
    data = base64.b64encode(plots.png_bytes(fig)).decode("ascii")
    attrs = ' class="wide"' if wide else ""
    return (f'<figure{attrs}><img alt="{_e(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


# ---------------------------------------------------------------- the header


def _utc(seconds: float) -> str:
    return dt.datetime.fromtimestamp(seconds, dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def _seeds_text(seeds) -> str:
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}..{seeds[-1]} ({len(seeds)} seeds)"
    shown = ", ".join(map(str, seeds[:20])) + (", ..." if len(seeds) > 20 else "")
    return f"{shown} ({len(seeds)} seed{'s' if len(seeds) != 1 else ''})"


def _planners_text(suite) -> str:
    parts = []
    for p in suite.planners:
        h = f" H={','.join(map(str, p.horizons))}" if p.takes_horizon else ""
        name = "" if p.name == p.label else f" ({p.name})"
        parts.append(f"{p.label}{name}{h}")
    return "; ".join(parts)


def _header_html(results, made_s: float) -> str:
    """What produced the report: the suite, its runs, the packages, the dates."""
    suite = results.suite
    estimators = ", ".join(e.label if e.label == e.name else f"{e.label} ({e.name})" for e in suite.estimators)
    facts = [("suite", suite.name), ("description", suite.description),
             ("results folder", str(results.root.resolve())),
             ("scenarios", ", ".join(e.label for e in suite.scenarios)),
             ("planners", _planners_text(suite)), ("seeds", _seeds_text(suite.seeds)),
             ("steps", suite.steps if suite.steps is not None else "each scenario's own"),
             ("baseline", suite.baseline), ("estimators", estimators),
             ("divergence threshold", f"{suite.divergence_m:g} m"), ("noise scale", f"{suite.noise_scale:g}"),
             ("report made", _utc(made_s)),
             (results.newest_of, _utc(results.newest_s) if results.newest_s is not None else "")]
    out = [f"<h1>{_e(suite.name)}: aoa-compare report</h1>", _status_html(results), '<dl class="facts">']
    out += [f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in facts]
    out += ["</dl>", "<h3>Package versions</h3>",
            _table_html("package versions", ["package"], ["version"],
                        [([k], ["" if v is None else v]) for k, v in results.versions.items()]),
            "<details><summary>The resolved suite (suite.json)</summary>",
            f"<pre>{_e(json.dumps(results.resolved, indent=2))}</pre></details>"]
    return "\n".join(out)


def _status_html(results) -> str:
    """Whether every run of the suite is in: ``N of M runs finished``, and the failed ones."""
    failed = f"; {len(results.failed)} failed" if results.failed else ""
    if results.finished_runs >= results.expected_runs:
        return f'<p class="status complete">All {results.expected_runs} runs finished.</p>'
    return (f'<p class="status incomplete">Incomplete: {results.finished_runs} of {results.expected_runs} runs '
            f"finished{failed}; the tables and figures show the finished runs only.</p>")


def _failures_html(results) -> str:
    if not results.failed:
        return ""
    rows = [([s, p, _horizon_text(h), e, str(seed)], [error]) for s, p, h, e, seed, error in results.failed]
    return ('<section id="failures"><h2>Failed runs</h2>'
            + _table_html("failed runs", ["scenario", "planner", "H", "estimator", "seed"], ["error"], rows)
            + "</section>")


# ---------------------------------------------------------------- the scenarios


def _scenario_facts(entry, suite) -> str:
    """One line on the scenario: its description, platforms, steps, d_min, threats and the
    problem it states (``problem.problem_text``)."""
    s = entry.scenario
    threats = len(s.threats)
    facts = (f"{len(s.platform_positions0)} platforms, {suite.steps_of(entry.label)} steps of {s.dt_s:g} s, "
             f"d_min {s.d_min_m:g} m, {threats} threat{'s' if threats != 1 else ''}; {problem_text(s)}")
    return f'<p class="note">{_e(s.description or s.name)}; {_e(facts)}</p>'


def _warn(line: str) -> None:
    print(f"aoa-compare: {line}", file=sys.stderr)


def _scenario_figures(results, entry, steps: list, trajectories: bool) -> list:
    """The figures of one scenario under the suite's first estimator, as ``plot`` draws them."""
    suite, scen = results.suite, entry.label
    metrics = figures.drawable_metrics(results.metrics, scen, _warn)
    out = [_figure_html(plots.mse_evolution_figure(metrics, scen, suite), f"{scen}: MSE over k", wide=True)]
    if suite.horizon_planners:
        out.append(_figure_html(plots.mse_vs_horizon_figure(metrics, scen, suite, steps),
                                f"{scen}: MSE versus horizon at k = {', '.join(map(str, steps))}"))
    out.append(_figure_html(accuracy.accuracy_compute_figure(results, scen),
                            f"{scen}: MSE at the final step against median plan time; bars: paired 95% intervals "
                            "against the planner's smallest horizon (or the baseline); a red cross: runs inside "
                            "d_min of the true target, hollow: inside a threat's radius"))
    if trajectories:
        for label, h, fig, reproduced in figures.first_seed_trajectories(results, entry, _warn):
            caption = f"{scen}: trajectory of {series_label(label, h)}, seed {suite.seeds[0]}"
            if not reproduced:
                caption += " (warning: does not reproduce the stored run; were the packages or the code changed?)"
            out.append(_figure_html(fig, caption))
    return out


NOTE = ("<p class=\"note\">Diverged: runs whose position error is above the divergence threshold at step k; "
        "inside d_min: runs with a platform closer than d_min to the true target at some step up to k (steps "
        "inside d_min: the mean over runs of those steps; closest to target: the least platform-target distance "
        "over the runs and steps up to k); fallbacks, inaccurate, slack plans: plans of steps 0..k, over every "
        "run, whose planner fell back or failed, was solved only loosely, relaxed a clearance or keep-out row; "
        "exposed runs: runs with a platform inside a threat's keep-out radius \u221a\u03ba at some step up to k. "
        "Marks on a cell: " + "; ".join(f"{m.symbol} {m.note}" for m in MARKS).replace("sqrt(kappa)", "\u221a\u03ba")
        + ".</p>")


def _scenario_sections(results, steps: Steps, trajectories: bool) -> list:
    """(anchor, title, HTML) of each scenario and estimator, in the suite's order."""
    suite = results.suite
    mse, diff = build_tables(results, steps, "mse"), build_tables(results, steps, "diff")
    first = results.of_estimator(suite.estimators[0].label)
    sections = []
    for t, (m, d) in enumerate(zip(mse, diff)):
        entry = next(e for e in suite.scenarios if e.label == m.scenario)
        body = [f"<h2>{_e(m.heading)}</h2>", _scenario_facts(entry, suite)]
        runs = results.runs
        if not ((runs["scenario"] == m.scenario) & (runs["estimator"] == m.estimator)).any():
            body.append("<p>No finished runs of this scenario yet.</p>")
        else:
            body += [format_html([m], headings=False), NOTE,
                     f"<h3>Paired difference to the baseline ({_e(suite.baseline)})</h3>",
                     format_html([d.without("details", "lookahead", "alternative")], headings=False)]
            if m.estimator == suite.estimators[0].label and not first.runs.empty:
                body += ["<h3>Figures</h3>", '<div class="figures">',
                         *_scenario_figures(first, entry, steps.of(m.scenario), trajectories), "</div>"]
        sections.append((f"s{t}", m.heading, "\n".join(body)))
    return sections


def _family_sections(results, steps: Steps, families: list) -> list:
    """A section per family: at each step, its planners ranked by the ratio of their MSE
    to the baseline's on the same geometry (``family_tables.family_metrics``)."""
    suite = results.suite
    fm = family_tables.family_metrics(results, family_tables.family_steps(results, steps))
    sections = {section.scenario: section for section in family_tables.family_sections(fm, suite)}
    out = []
    for i, family in enumerate(families):
        body = [f'<section id="family-{i}"><h2>family {_e(family)}</h2>',
                f'<p class="note">Each planner\'s MSE over the {len(suite.seeds)} seeds of each geometry, '
                "then over the geometries, with 95% intervals over the geometries; geometries exposed: those "
                f"on which a run flew a platform inside a threat's keep-out radius by step k ({EXPOSED_MARK} "
                "on the MSE).</p>"]
        if family not in sections:
            body.append("<p>No finished runs of this family yet.</p>")
        else:
            body.append(format_html([sections[family]], headings=False))
        out.append("\n".join(body) + "</section>")
    return out


STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1400px; padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; } h3 { margin-top: 1.2em; }
dl.facts { display: grid; grid-template-columns: max-content 1fr; gap: 0.2em 1em; }
dl.facts dt { font-weight: 600; } dl.facts dd { margin: 0; }
.status { padding: 0.5em 0.8em; border-radius: 4px; font-weight: 600; }
.complete { background: #e6f4ea; } .incomplete { background: #fdecea; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.2em 0.5em; }
th { background: #f3f3f3; } thead th { cursor: pointer; user-select: none; }
tbody th { font-weight: normal; text-align: left; }
th.asc::after { content: " \\25B2"; } th.desc::after { content: " \\25BC"; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.exposed { background: #fff1e0; } sup.exposed { color: #b35900; }
td.breached { background: #fde8e8; } sup.breached { color: #b00020; }
sup.relaxed { color: #6a3d9a; } sup.other-threat-model { color: #1f5fa8; }
caption { text-align: left; font-weight: 600; white-space: nowrap; padding: 0.2em 0; }
.note { color: #555; font-size: 0.9em; }
.figures { display: grid; grid-template-columns: repeat(auto-fill, minmax(380px, 1fr)); gap: 1em; }
figure { margin: 0; } figure img { width: 100%; height: auto; }
figure.wide { grid-column: 1 / -1; max-width: 1200px; }
figcaption { font-size: 0.85em; color: #555; }
pre { background: #f7f7f7; padding: 0.8em; overflow: auto; max-height: 40em; font-size: 0.8em; }
nav ul { columns: 2; }
"""

# a click on a column heading sorts the table's rows by it (numbers by data-sort or their text)
SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  var heads = table.tHead.rows[0].cells;
  Array.prototype.forEach.call(heads, function (th, col) {
    th.addEventListener("click", function () {
      var up = !th.classList.contains("asc");
      Array.prototype.forEach.call(heads, function (h) { h.classList.remove("asc", "desc"); });
      th.classList.add(up ? "asc" : "desc");
      var body = table.tBodies[0];
      var key = function (row) {
        var cell = row.cells[col];
        var v = cell.dataset.sort !== undefined ? parseFloat(cell.dataset.sort) : parseFloat(cell.textContent);
        return isNaN(v) ? cell.textContent : v;
      };
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        var c = (typeof x === "number" && typeof y === "number") ? x - y : String(x).localeCompare(String(y));
        return up ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def report_html(results, steps: list | None = None, trajectories: bool = True, made_s: float | None = None,
                last: bool = False) -> str:
    """The whole page of the store ``results`` (``reading.read_results``): tables at each
    scenario's steps (``steps.choose_steps`` of ``steps`` and ``last``, chosen once here), the figures,
    the trajectories of the first seed unless ``trajectories`` is false.  ``made_s``: the
    time the page says it was made (now)."""
    made_s = dt.datetime.now(dt.timezone.utc).timestamp() if made_s is None else made_s
    steps = choose_steps(results.runs, steps, last)  # checked before any work, and handed down
    sections = _scenario_sections(results, steps, trajectories)
    families = list(family_tables.families_of(results.suite))
    parts = [_header_html(results, made_s), "<nav><h2>Scenarios</h2><ul>"]
    parts += [f'<li><a href="#{anchor}">{_e(title)}</a></li>' for anchor, title, _ in sections]
    parts += [f'<li><a href="#family-{i}">family {_e(name)}</a></li>' for i, name in enumerate(families)]
    parts.append("</ul></nav>")
    parts += [f'<section id="{anchor}">{body}</section>' for anchor, _, body in sections]
    if families:
        parts += _family_sections(results, steps, families)
    first = results.of_estimator(results.suite.estimators[0].label)
    if not first.runs.empty:
        parts.append('<section id="plan-time"><h2>Plan time of the suite</h2><div class="figures">'
                     + _figure_html(plots.plan_time_figure(plan_time_summary(first.runs), results.suite),
                                    "plan time per step versus horizon (median over scenarios)")
                     + "</div></section>")
    parts.append(_failures_html(results))
    title = f"{results.suite.name}: aoa-compare report"
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{_e(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
            + "\n".join(p for p in parts if p) + f"\n<script>{SCRIPT}</script>\n</body>\n</html>\n")


STORE_FILES = ("suite.json", "runs.csv", SUMS_NAME, "metrics.csv", "failures.csv", ".lock")  # what --out must not replace


def _check_out(root: Path, path: Path, flag: str = "--out") -> None:
    """``--out``: a regular file (or none yet) to write in a folder that exists, and not
    one of the store's own (its files, its lock, its temporary files, anything in runs/)."""
    check_name(path, flag)
    if path.is_dir() and not path.is_symlink():
        hint = f"e.g. {path / REPORT_NAME}" if flag == "--out" else "remove it, or give --out FILE"
        raise InputError(f"{flag} {path}: a folder; give the file to write ({hint})")
    inside = path.parent.resolve() if path.parent.is_dir() else None
    own = path.name in STORE_FILES or (path.name.startswith(".") and path.name.endswith(".tmp"))
    if inside is not None and ((inside == root.resolve() and own) or inside == (root / "runs").resolve()):
        raise InputError(f"{flag} {path}: one of the results folder's own files; give another name")
    check_output(path, flag)


def write_report(root, out=None, steps: list | None = None, trajectories: bool = True,
                 trust_planners: bool = False, last: bool = False) -> tuple:
    """Write the report of the store at ``root`` to ``out`` (default ``root/report.html``)
    atomically; every check is made before anything is written (a failed write is a
    ``results.WriteError``).  ``trust_planners``: a planner of the store that is neither
    built in nor an installed plugin may be imported for its trajectories.  Returns the
    path and the ``reading.Results`` it was made of."""
    path = Path(root) / REPORT_NAME if out is None else Path(out)
    if out is not None:
        _check_out(Path(root), path)
    results = read_results(root, live=True)
    if out is None:  # checked once the folder is known to be a store
        _check_out(Path(root), path, "report")
    results.trust_planners = trust_planners
    write_output(path, report_html(results, steps, trajectories, last=last))
    return path, results
