"""The documentation's examples, run: every fenced block of README.md and docs/*.md.

The convention (what a docs writer needs to know):

* Every fenced block names its language: ``sh``, ``python``, ``toml`` or ``text``.
  Any other (or none) fails ``test_every_block_is_accounted_for``.
* ``<!-- docs-test: skip REASON -->`` on the line above a block (blank lines
  between allowed) leaves it unrun; the skipped blocks are listed in ``SKIPPED``
  below, so a new skip has to be added there on purpose.  Use it only for what a
  test cannot run: ``pip install``, a Dask cluster's address, a measurement that
  takes minutes, the test suite itself.
* A block whose first line is ``# NAME.py`` or ``# NAME.toml[: comment]`` is a file:
  before any block of a document runs, all of that document's files are written
  into one fresh folder (``NAME`` may hold a directory), which is the working
  folder and the ``PYTHONPATH`` of its commands.  A ``pyproject.toml`` file is
  "installed" there by writing its distribution's metadata (name, version, entry
  points) as pip would, so its plugins are found by name without pip.
* ``sh`` blocks: each line (``\\``-continued lines joined, ``#`` comments dropped) is
  one ``aoa-compare ...`` command, run as ``python -m compare ...`` in that folder;
  it must exit 0.  Commands of one block run in order, so a later one may read
  what an earlier one wrote (``run ... --out DIR`` then ``table DIR``).  To keep
  each run tiny the test rewrites the arguments: ``simulate``, ``run`` and
  ``reproduce`` get ``--seeds 0:2 --steps 3`` (replacing what the text gives, or
  appended), and the ``--steps`` of ``table``, ``plot`` and ``report`` becomes ``3``.
  ``python docs/scripts/NAME.py ...`` runs that script of the repository as written
  (so only a cheap one may stand in an unskipped block).  Any other command in an
  unskipped block fails.
* ``python`` blocks (not files) run as written, as a script in that folder, and
  any ``test_*`` function a block defines is then called; so keep them cheap.
* ``toml`` blocks are loaded by the real loaders: a ``pyproject.toml`` by
  ``tomllib`` (its entry points must name a file block's class), a table with
  ``scenarios``, ``families`` or ``planners`` by ``compare.suite.load_suite``, any
  other by ``models.load_scenario``; an unknown key fails.
* ``text`` blocks are illustrations (a folder tree) and must hold no command.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
LANGUAGES = {"sh", "python", "toml", "text"}
TINY_RUN = {"--seeds": "0:2", "--steps": "3"}  # for simulate, run, reproduce
TINY_STEPS = "3"  # the --steps of table, plot and report: the last step of a tiny run
TIMEOUT_S = 300  # a hung command fails its test instead of hanging the suite

# (document, first line of the block): every block marked skip, on purpose
SKIPPED = {
    ("README.md", "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]'"),
    ("README.md", "python -m pytest -q -n 2"),
    ("docs/suites.md", "aoa-compare run paper --scheduler tcp://scheduler.example:8786 --out out/paper"),
    ("docs/writing-a-planner.md", "pip install ./my-spiral"),
    ("docs/performance.md", "aoa-compare bench greedy"),
    ("docs/performance.md", "for round in 1 2; do"),
    ("docs/library.md", "aoa-compare run library --out DIR --jobs 2 \\"),
    ("docs/horizon.md", "aoa-compare run horizon --dry-run --workers 2      # the projection"),
    ("docs/horizon.md", "git show cc6022e:compare/suite/shipped/horizon.toml > horizon-cc6022e.toml   # the suite as it was"),
    ("docs/horizon.md", "aoa-compare run docs/scripts/horizon_h40.toml --out H40 --jobs 2"),
    ("docs/horizon.md", "aoa-compare run docs/scripts/horizon_rti.toml --out DIR --jobs 2"),
    ("docs/library.md", "P=greedy,straight,orbit,random,nlp-mse-sum,nlp-logdet-terminal,convex"),
    ("docs/published.md", "aoa-compare run docs/scripts/dogancay_lookahead.toml --out DOG --jobs 2"),
    ("docs/stonesoup.md", "pip install -e '.[stonesoup]'"),
    ("docs/stonesoup.md", "python docs/scripts/stonesoup_step.py --runs 4 --steps 200 --rounds 3"),
    ("docs/stonesoup.md", "python docs/scripts/stonesoup_head_to_head.py --seeds 0:30 --steps 40 --setup pf"),
    ("docs/published.md", "python docs/scripts/dogancay_2012.py --seeds 0:200 --steps 15,30"),
    ("docs/published.md", "python docs/scripts/gordon_1993.py --seeds 0:100 --particles 5000"),
}


@dataclasses.dataclass(frozen=True)
class Block:
    doc: Path
    line: int  # of the opening fence, 1-based
    lang: str
    text: str
    skip: str | None  # the reason of a docs-test skip marker

    @property
    def name(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line}"

    @property
    def file_name(self) -> str | None:
        """The file a ``# NAME.py`` / ``# NAME.toml`` first line makes of this block."""
        first = self.text.split("\n", 1)[0]
        m = re.fullmatch(r"#\s*([\w./-]+\.(?:py|toml))(?::.*)?", first.strip())
        return m.group(1) if m and self.lang in ("python", "toml") else None


def blocks_of(doc: Path) -> list[Block]:
    out, lines = [], doc.read_text(encoding="utf-8").split("\n")
    i, skip = 0, None
    while i < len(lines):
        line = lines[i]
        marker = re.fullmatch(r"\s*<!--\s*docs-test:\s*skip\s+(.+?)\s*-->\s*", line)
        if marker:
            skip = marker.group(1)
        elif line.startswith("```"):
            lang, start, body = line[3:].strip(), i + 1, []
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                body.append(lines[i])
                i += 1
            out.append(Block(doc, start, lang, "\n".join(body) + "\n", skip))
            skip = None
        elif line.strip():
            skip = None  # a marker applies to the next block only, across blank lines
        i += 1
    return out


ALL = [b for doc in DOCS for b in blocks_of(doc)]
RUN_SH = [b for b in ALL if b.lang == "sh" and b.skip is None]
RUN_PY = [b for b in ALL if b.lang == "python" and b.skip is None and b.file_name is None]
TOMLS = [b for b in ALL if b.lang == "toml" and b.skip is None]


def commands(block: Block) -> list[str]:
    """The block's command lines, continuations joined, blank lines dropped."""
    joined = block.text.replace("\\\n", " ")
    return [ln.strip() for ln in joined.split("\n") if ln.strip() and not ln.strip().startswith("#")]


def tiny(argv: list[str]) -> list[str]:
    """``argv`` (after ``aoa-compare``) with the tiny arguments of the module doc."""
    argv = list(argv)
    command = argv[0] if argv else ""
    if command in ("simulate", "run", "reproduce"):
        replace = TINY_RUN
    elif command in ("table", "plot", "report"):
        replace = {"--steps": TINY_STEPS} if "--steps" in argv else {}
    else:
        replace = {}
    for flag, value in replace.items():
        if flag in argv:
            argv[argv.index(flag) + 1] = value
        else:
            argv += [flag, value]
    return argv


def _install_metadata(folder: Path, pyproject: dict) -> None:
    """What ``pip install`` records of a package's entry points, written by hand."""
    project = pyproject["project"]
    dist = folder / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\n"
                                   f"Version: {project['version']}\n")
    groups = project.get("entry-points", {})
    (dist / "entry_points.txt").write_text("".join(
        f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) + "\n" for group, eps in groups.items()))


def materialise(doc: Path, folder: Path) -> None:
    """Write every file block of ``doc`` into ``folder`` (and install any pyproject)."""
    for b in blocks_of(doc):
        if b.file_name is None:
            continue
        path = folder / b.file_name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(b.text, encoding="utf-8")
        if path.name == "pyproject.toml":
            _install_metadata(folder, tomllib.loads(b.text))


def environment(folder: Path) -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), str(ROOT)]), "MPLBACKEND": "Agg"}


def skip_without_its_extra(block: Block) -> None:
    """The blocks of docs/stonesoup.md need the ``stonesoup`` extra (CI installs it)."""
    if block.doc.name == "stonesoup.md":
        pytest.importorskip("stonesoup")


def run_checked(argv: list[str], folder: Path, what: str) -> None:
    done = subprocess.run(argv, cwd=folder, env=environment(folder), capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert done.returncode == 0, f"{what} exited {done.returncode}:\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"


# ------------------------------------------------------------------------------------ the blocks


@pytest.mark.parametrize("block", RUN_SH, ids=lambda b: b.name)
def test_shell_block_runs(block, tmp_path):
    skip_without_its_extra(block)
    materialise(block.doc, tmp_path)
    lines = commands(block)
    assert lines, f"{block.name}: an empty sh block"
    for line in lines:
        argv = shlex.split(line, comments=True)
        if argv[:1] == ["aoa-compare"]:
            run_checked([sys.executable, "-m", "compare", *tiny(argv[1:])], tmp_path, f"{block.name}: {line}")
        elif argv[:1] == ["python"] and len(argv) > 1 and re.fullmatch(r"docs/scripts/[\w-]+\.py", argv[1]):
            run_checked([sys.executable, str(ROOT / argv[1]), *argv[2:]], tmp_path, f"{block.name}: {line}")
        else:
            pytest.fail(f"{block.name}: {line!r} is neither an aoa-compare command nor a docs script; "
                        "mark the block <!-- docs-test: skip REASON --> if a test cannot run it")


@pytest.mark.parametrize("block", RUN_PY, ids=lambda b: b.name)
def test_python_block_runs(block, tmp_path):
    skip_without_its_extra(block)
    materialise(block.doc, tmp_path)
    script = tmp_path / "docs_block.py"
    script.write_text(block.text + "\n\nfor _name, _f in list(globals().items()):\n"
                      "    if _name.startswith('test_') and callable(_f):\n        _f()\n", encoding="utf-8")
    run_checked([sys.executable, str(script)], tmp_path, block.name)


@pytest.mark.parametrize("block", TOMLS, ids=lambda b: b.name)
def test_toml_block_loads(block, tmp_path, monkeypatch):
    from compare.suite import load_suite
    from models import load_scenario

    skip_without_its_extra(block)
    materialise(block.doc, tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))  # a file block's plugin, as its commands see it
    before = set(sys.modules)
    path = tmp_path / (block.file_name or "block.toml")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(block.text, encoding="utf-8")
    data = tomllib.loads(block.text)
    try:
        if path.name == "pyproject.toml":
            for group, eps in data["project"]["entry-points"].items():
                for target in eps.values():
                    module, _, cls = target.partition(":")
                    source = tmp_path / f"{module}.py"
                    assert source.exists(), f"{block.name}: entry point {target!r} names no file block"
                    assert f"class {cls}(" in source.read_text(), f"{block.name}: no class {cls} in {source.name}"
        elif {"scenarios", "families", "planners"} & set(data):
            load_suite(path)
        else:
            load_scenario(path)
    finally:
        for name in set(sys.modules) - before:  # the docs' own modules, e.g. my_planner
            if getattr(sys.modules[name], "__file__", "") and str(tmp_path) in sys.modules[name].__file__:
                del sys.modules[name]


# ------------------------------------------------------------------------------ the bookkeeping


def test_every_block_is_accounted_for():
    """Every block is run, loaded, written as a file, an illustration, or skipped on purpose."""
    counts = {"sh run": 0, "python run": 0, "toml loaded": 0, "python file": 0, "text": 0, "skipped": 0}
    skipped = set()
    for b in ALL:
        assert b.lang in LANGUAGES, f"{b.name}: fenced block language {b.lang!r} (use one of {sorted(LANGUAGES)})"
        if b.skip is not None:
            counts["skipped"] += 1
            skipped.add((str(b.doc.relative_to(ROOT)), b.text.split("\n", 1)[0]))
        elif b.lang == "text":
            counts["text"] += 1
            assert not any(ln.strip().startswith(("aoa-compare", "python", "pip")) for ln in b.text.split("\n")), (
                f"{b.name}: a command in a text block would escape the test")
        elif b.lang == "python" and b.file_name is not None:
            counts["python file"] += 1
        else:
            counts[{"sh": "sh run", "python": "python run", "toml": "toml loaded"}[b.lang]] += 1
    assert skipped == SKIPPED, f"skipped blocks changed: new {skipped - SKIPPED}, gone {SKIPPED - skipped}"
    assert counts["sh run"] == len(RUN_SH) and counts["python run"] == len(RUN_PY)
    print(counts)


def test_the_docs_suite_files_load():
    """Every suite file under docs/scripts (run by commands the docs show) is a valid suite."""
    from compare.suite import load_suite

    for path in sorted((ROOT / "docs" / "scripts").glob("*.toml")):
        assert load_suite(str(path)).runs(), path.name


def test_python_files_compile():
    """A python file block (run only through the blocks that import it) is valid Python."""
    for b in ALL:
        if b.lang == "python" and b.file_name is not None:
            compile(b.text, b.name, "exec")


def test_readme_test_command_is_what_ci_runs():
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().split("\n") if "pytest" in ln
          and not ln.strip().startswith("#")]
    assert ci, ".ci/run runs no pytest command"
    readme = [b for b in blocks_of(ROOT / "README.md") if b.lang == "sh"]
    assert any(commands(b) == ci for b in readme), f"README.md has no block that is exactly {ci}"


def _table_names(doc: Path, heading: str) -> set[str]:
    """The backticked names in the first column of the table under ``heading``."""
    text = doc.read_text(encoding="utf-8")
    section = text[text.index(heading):]
    section = section[:section.find("\n#", 1)]
    rows = [ln for ln in section.split("\n") if ln.startswith("| `")]
    return {name for row in rows for name in re.findall(r"`([^`]+)`", row.split("|")[1])}


def test_documented_columns_cover_the_files():
    """Every column runs.csv and metrics.csv have is in docs/suites.md."""
    from compare.report.metrics import METRIC_COLUMNS
    from compare.results import COLUMNS

    doc = ROOT / "docs" / "suites.md"
    assert set(COLUMNS) <= _table_names(doc, "### runs.csv")
    assert set(METRIC_COLUMNS) <= _table_names(doc, "### metrics.csv")


def test_links_point_at_files():
    """Relative links of the docs name files that exist."""
    for doc in DOCS:
        for target in re.findall(r"\]\(([^)\s]+)\)", doc.read_text(encoding="utf-8")):
            path = target.split("#", 1)[0]
            if path and "://" not in path:
                assert (doc.parent / path).exists(), f"{doc.relative_to(ROOT)}: link to missing {target}"
