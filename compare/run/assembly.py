"""runs.csv, failures.csv and metrics.csv of a suite, built while its runs arrive.

A cell (scenario, planner, horizon, estimator) is parsed as soon as its last run
is in, and its metrics are computed as soon as the baseline cells of its scenario
and estimator are in as well.  With worker processes the driver does this while the workers
simulate, so little is left once the last run finishes.  The files are the
same as if everything were computed from runs.csv at the end (tested): a
metric depends only on its cell's runs and its scenario's baseline runs, and
every file is written in the suite's order.
"""

from __future__ import annotations

import io

from ..results import HEADER, write_atomic
from ..store.files import read_run_csv


def _group(cell) -> tuple:
    """The cells that share a baseline: one scenario under one estimator."""
    return cell[0], cell[3]


class ResultsWriter:
    """Tell it each run as it is settled (``add``); ``finish`` writes the three files.

    A run is settled when its file is in the store (finished now, or before
    this call) or when it failed.
    """

    def __init__(self, suite, specs, store):
        self.store, self.suite = store, suite
        self.specs = list(specs)
        self.cells: dict[tuple, list] = {}
        self.cell_of: dict[str, tuple] = {}
        for spec in self.specs:
            self.cells.setdefault(spec.cell, []).append(spec)
            self.cell_of[spec.key] = spec.cell
        self.unsettled = {cell: len(runs) for cell, runs in self.cells.items()}
        self.texts: dict[str, str] = {}  # key -> CSV of a run finished in this call (header included)
        self.finished: set[str] = set()  # keys whose run is in the store
        self.frames: dict[tuple, object] = {}  # settled cell -> its rows (None: no run of it finished)
        self.metrics: dict[tuple, str] = {}  # cell -> its rows of metrics.csv (CSV text)
        self.bases: dict[tuple, object] = {}  # (scenario, estimator) -> its baseline's rows, once all in
        self.by_horizon = suite.pairs_by_horizon  # as `table` and `plot` decide it
        self.d_min = suite.d_min_m

    def add(self, key: str, finished: bool, text: str | None = None) -> None:
        """Run ``key`` is settled: ``finished`` (its file is in the store; ``text`` is its
        CSV when it was run in this call) or failed."""
        if finished:
            self.finished.add(key)
            if text is not None:
                self.texts[key] = text
        cell = self.cell_of[key]
        self.unsettled[cell] -= 1
        if self.unsettled[cell] == 0:
            self.frames[cell] = self._parse(cell)
            self._compute_ready(_group(cell))

    def _text(self, key: str) -> str:
        text = self.texts.get(key)
        return self.store.run_text(key) if text is None else text

    def _parse(self, cell):
        bodies = [self._text(s.key)[len(HEADER):] for s in self.cells[cell] if s.key in self.finished]
        return read_run_csv(io.StringIO(HEADER + "".join(bodies))) if bodies else None

    def _compute_ready(self, group: tuple) -> None:
        """Metrics of every settled cell of ``group`` (``_group``) once its baseline cells
        are settled."""
        cells = [c for c in self.cells if _group(c) == group]
        base_cells = [c for c in cells if c[1] == self.suite.baseline]
        if any(c not in self.frames for c in base_cells):
            return
        from ..report.metrics import step_metrics

        base = self._baseline_rows(group, base_cells)
        for cell in cells:
            if cell in self.frames and cell not in self.metrics and self.frames[cell] is not None:
                metrics = step_metrics(self.frames[cell], self.d_min, self.suite.baseline,
                                       self.suite.divergence_m, base_runs=base, by_horizon=self.by_horizon)
                self.metrics[cell] = metrics.to_csv(index=False, header=False, lineterminator="\n")
                self.frames[cell] = None  # its rows are no longer needed (the baseline's are in self.bases)

    def _baseline_rows(self, group: tuple, base_cells: list):
        """The baseline's rows of ``group`` (None if none finished), joined once."""
        if group not in self.bases:
            import pandas as pd

            frames = [self.frames[c] for c in base_cells if self.frames[c] is not None]
            self.bases[group] = pd.concat(frames, ignore_index=True) if frames else None
        return self.bases[group]

    def finish(self) -> int:
        """Write runs.csv (the run files' bytes in the suite's order), failures.csv and
        metrics.csv (the cells' rows in the suite's order); returns the number of failed runs."""
        if any(self.unsettled.values()):
            raise RuntimeError("ResultsWriter.finish: some runs are not settled")
        runs_text = HEADER + "".join(self._text(s.key)[len(HEADER):] for s in self.specs if s.key in self.finished)
        self.store.write_table(runs_text)  # and its checksum
        failed = [s for s in self.specs if s.key not in self.finished]  # settled, not finished: failed
        self.store.write_failures(failed)
        bodies = (self.metrics[c] for c in self.cells if c in self.metrics)
        from ..report.metrics import METRIC_COLUMNS

        header = ",".join(METRIC_COLUMNS) + "\n"  # alone if no run finished
        write_atomic(self.store.root / "metrics.csv", header + "".join(bodies))
        return len(failed)
