"""One reading of a store for everything that reports on it (``table``, ``plot``, ``report``):
its typed suite, package versions, finished runs and their metrics."""

from __future__ import annotations

import functools
import io
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from models import InputError

from ..suite.model import FORMAT, Suite, suite_from_resolved


def suite_metrics(suite: Suite, runs: pd.DataFrame) -> pd.DataFrame:
    """``metrics.step_metrics`` of ``runs`` under ``suite``: its clearance radii, baseline,
    divergence threshold and pairing, as ``aoa-compare run`` writes them to metrics.csv."""
    from .metrics import step_metrics

    return step_metrics(runs, suite.d_min_m, suite.baseline, suite.divergence_m, by_horizon=suite.pairs_by_horizon)


@dataclass
class Results:
    """A store as read once: ``suite`` (typed; ``resolved`` is suite.json's own data),
    ``versions`` (of suite.json), ``runs`` (the finished runs' rows, as runs.csv holds
    them), the runs that ``failed`` (scenario, planner, horizon, estimator, seed,
    error), the time ``newest_s`` (POSIX seconds) of what ``newest_of`` names, and,
    computed on first use, ``metrics``."""

    root: Path
    suite: Suite
    resolved: dict
    versions: dict
    runs: pd.DataFrame
    failed: list = field(default_factory=list)
    newest_s: float | None = None
    newest_of: str = "runs.csv written"
    trust_planners: bool = False  # whether a planner neither built in nor installed may be imported

    @functools.cached_property
    def metrics(self) -> pd.DataFrame:
        return suite_metrics(self.suite, self.runs)

    @property
    def expected_runs(self) -> int:
        """The runs the suite asks for."""
        return len(self.suite.seeds) * len(self.suite.estimators) * len(self.suite.scenarios) * sum(
            len(p.horizons) for p in self.suite.planners)

    @property
    def finished_runs(self) -> int:
        """The runs in ``runs`` (each has one row per step, step 0 included)."""
        return int((self.runs["step"] == 0).sum())

    def of_estimator(self, label: str) -> "Results":
        """The same store with only the runs under estimator ``label`` (itself when it has
        no other estimator, so its metrics are computed once)."""
        if [e.label for e in self.suite.estimators] == [label]:
            return self
        return Results(self.root, self.suite, self.resolved, self.versions, self.runs[self.runs["estimator"] == label],
                       self.failed, self.newest_s, self.newest_of, self.trust_planners)


def read_results(root, live: bool = False) -> Results:
    """The store at ``root``.  Its runs come from runs.csv; with ``live``, from the run
    files, each checked against its run (a damaged one is said on stderr and left
    out), so that a store still running or interrupted is read as far as it goes (a
    store of an earlier format names its run files otherwise: its runs.csv is read).
    One line, an ``InputError``, for a folder that is not a store and a store without a
    finished run."""
    from ..store.folder import load_store
    from ..store.files import READABLE_FORMATS, read_manifest

    root = Path(root)
    if not os.path.lexists(root / "suite.json"):
        raise InputError(f"{root}: not a results folder of aoa-compare run (no suite.json; "
                         f"write one with aoa-compare run SUITE --out {root})")
    manifest = read_manifest(root, READABLE_FORMATS)
    suite = suite_from_resolved(manifest["suite"], str(root / "suite.json"))
    results = Results(root, suite, manifest["suite"], manifest.get("versions", {}), pd.DataFrame())
    if live and manifest["suite"]["format"] == FORMAT:
        results.runs, results.failed, results.newest_s = _from_run_files(root, suite.runs(), manifest)
        results.newest_of = "newest run file"
    if results.runs.empty and (not live or (root / "runs.csv").is_file()):
        _, results.runs = load_store(root)  # one line if it has no runs.csv
        problem = coverage_problem(results.runs, suite)
        if problem:
            raise InputError(f"{root / 'runs.csv'}: damaged ({problem}); run the suite's command again to "
                             "rewrite it from the run files")
        results.newest_s, results.newest_of = (root / "runs.csv").stat().st_mtime, "runs.csv written"
    if results.runs.empty:
        raise InputError(f"{root}: no finished runs in this store (0 of {results.expected_runs})")
    return results


def coverage_problem(runs: pd.DataFrame, suite: Suite) -> str | None:
    """Why the rows of ``runs`` (runs.csv) are not whole runs of ``suite``, or None: each
    run in it must be one of the suite's, with one row for each step 0..steps."""
    steps = {(s.scenario_label, s.planner_label, -1 if s.horizon is None else s.horizon, s.estimator_label,
              s.seed): s.steps for s in suite.runs()}
    if runs.empty:
        return None
    cols = ["scenario", "planner", "horizon", "estimator", "seed"]
    keys = pd.DataFrame({"scenario": runs["scenario"].astype(str), "planner": runs["planner"].astype(str),
                         "horizon": runs["horizon"].fillna(-1).astype("int64"),
                         "estimator": runs["estimator"].astype(str), "seed": runs["seed"], "step": runs["step"]})
    got = keys.groupby(cols, sort=False)["step"].agg(["size", "min", "max", "nunique"])
    for key, (size, first, last, distinct) in zip(got.index, got.itertuples(index=False)):
        key = (key[0], key[1], int(key[2]), key[3], int(key[4]))
        said = ",".join(str(v) if i != 2 or v != -1 else "-" for i, v in enumerate(key))[:80]  # "-": no horizon
        if key not in steps:
            return f"rows of a run that is not the suite's ({said})"
        if not (size == distinct == steps[key] + 1 and first == 0 and last == steps[key]):
            return f"run {said} has {size} rows, expected {steps[key] + 1}"
    return None


def _from_run_files(root: Path, specs, manifest: dict) -> tuple:
    """The rows of the finished runs of ``specs`` in the suite's order (as runs.csv would
    hold them), the runs that failed, and the newest run file's time; each run file
    checked as ``run`` checks it (``Store.run_problem``) against the store of ``manifest``."""
    from ..results import HEADER
    from ..store.folder import Store
    from ..store.files import MAX_FAILURE_BYTES, StoreFileError, failure_problem, read_run_csv, read_store_file
    from ..store.files import store_digest

    store = Store(root, store_digest(manifest["suite"], manifest.get("versions", {})))
    names = {p.name for p in store.runs_dir.iterdir()} if store.runs_dir.is_dir() else set()
    bodies, failed, newest = [], [], None
    for spec in specs:
        path = store.run_path(spec.key)
        if path.name in names:
            problem = store.run_problem(spec)
            if problem is None:
                bodies.append(store.run_text(spec.key)[len(HEADER):])
                newest = max(newest or 0.0, path.stat().st_mtime)
                continue
            print(f"aoa-compare: {path} (run {spec.key}): damaged ({problem}), left out", file=sys.stderr)
        failure = store.failure_path(spec.key)
        try:
            record = read_store_file(failure, MAX_FAILURE_BYTES) if failure.name in names else b""
        except StoreFileError:
            record = b""
        if record and failure_problem(record, spec) is None:
            error = json.loads(record.decode("utf-8"))["error"]
            failed.append((spec.scenario_label, spec.planner_label, spec.horizon, spec.estimator_label,
                           spec.seed, error))
    return read_run_csv(io.StringIO(HEADER + "".join(bodies))), failed, newest
