"""The report opened in headless Chromium, as a person would open it: the page renders
its tables and every figure, logs no error, fetches nothing, and its columns sort.

Needs Debian's ``chromium`` and Playwright for Python (the ``test`` extra).  Where
they are missing the test is skipped, except in CI (``CI=true`` or
``AOA_REQUIRE_BROWSER=1``, which ``.ci/run`` sets), where it fails.
"""

import csv
import os
import shutil
import struct

import pytest

from compare.report.browser import browser_problem, open_page
from compare.cli import main
from compare.report.render import CELL_DIGITS, number_text

REQUIRED = os.environ.get("AOA_REQUIRE_BROWSER") == "1" or os.environ.get("CI") == "true"

# click the heading of the MSE/bound column of the first details table: once (ascending),
# then again (descending); return that column's sort values before, after one and after two
SORT_JS = """() => {
  const table = Array.from(document.querySelectorAll("table.sortable"))
    .find(t => t.caption && t.caption.textContent.includes(": details"));
  const col = Array.from(table.tHead.rows[0].cells).findIndex(th => th.textContent === "MSE/bound");
  const values = () => Array.from(table.tBodies[0].rows, r => parseFloat(r.cells[col].dataset.sort));
  const before = values();
  table.tHead.rows[0].cells[col].click();
  const up = values();
  table.tHead.rows[0].cells[col].click();
  return {before: before, up: up, down: values()};
}"""


@pytest.fixture(scope="module")
def browser():
    problem = browser_problem()
    if problem and REQUIRED:
        pytest.fail(f"the browser test must run here (CI): {problem}")
    if problem:
        pytest.skip(f"no headless browser: {problem}")


def png_size(path) -> tuple:
    """Width and height of a PNG from its IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


def test_the_report_renders_in_chromium(browser, report_store, tmp_path, capsys):
    _, out = report_store
    store = tmp_path / "store"
    shutil.copytree(out, store, ignore=shutil.ignore_patterns(".lock", "report.html"))
    assert main(["report", str(store)]) == 0
    capsys.readouterr()
    page_path = store / "report.html"
    shot = tmp_path / "report.png"
    check = open_page(page_path, screenshot=shot, evaluate=SORT_JS)

    width, height = png_size(shot)
    assert width > 0 and height > 0
    assert check.console_errors == []
    assert check.requests == []  # nothing outside the file, not even a favicon fetched from a server
    assert "report-tiny" in check.title
    rows = [r for r in csv.DictReader((out / "metrics.csv").open()) if r["step"] == "4"]
    nlp = next(r for r in rows if (r["planner"], r["horizon"]) == ("nlp", "2"))
    for number in (nlp["mse"], nlp["diff"], nlp["mse_over_bound"]):
        assert number_text(float(number), digits=CELL_DIGITS) in check.text
    assert "orbit" in check.text and "greedy" in check.text
    shown = page_path.read_text(encoding="utf-8").count("<img ")
    assert len(check.images) == shown > 0
    for image in check.images:
        assert image["complete"] and image["width"] > 0 and image["height"] > 0, image
    sort = check.result
    assert sort["up"] == sorted(sort["before"]) != sorted(sort["before"], reverse=True) == sort["down"]
