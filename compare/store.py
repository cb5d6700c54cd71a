"""The results store of a suite: one folder, one file per finished run, resumable.

Layout of DIR::

    suite.json        the resolved suite (scenarios in SI) and the package versions
    runs/<key>.csv    one finished run: its tidy rows (``compare.results.COLUMNS``)
    runs/<key>.failed.json   a run whose planner raised: the error and traceback
    runs.csv          the tidy long table of every finished run, in the suite's order
                      (the run files' rows, byte for byte)
    failures.csv      the failed runs (may be empty)
    metrics.csv       per (scenario, planner, horizon, step): ``compare.metrics.step_metrics``

Each file is written through a temporary file and a rename, so a run is
either in the store whole or not at all; a run's file is named by its key, so
no run can be counted twice.  ``.lock`` keeps two processes off one folder.
"""

from __future__ import annotations

import fcntl
import json
import platform
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING

from models import InputError

from .results import COLUMNS, HEADER, write_atomic

if TYPE_CHECKING:
    import pandas as pd

VERSIONED = ("numpy", "casadi", "cvxpy", "clarabel", "pandas", "aoa-pathopt")

# dtypes of runs.csv: the plan fields of the last row are empty, so the integers are nullable
DTYPES = {"scenario": "string", "planner": "string", "horizon": "Int64", "seed": "int64",
          "step": "int64", "status": "string", "intervened": "Int64", "violated": "Int64"}


def package_versions() -> dict:
    out = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def read_run_csv(source) -> pd.DataFrame:
    """A per-run file or runs.csv as a frame, every float exactly as written."""
    import pandas as pd  # here, not at the top: a suite's workers start before pandas is loaded

    # pandas 3 reads floats exactly by default (and deprecates the option); pandas 2 needs it
    exact = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}
    return pd.read_csv(source, dtype=DTYPES, keep_default_na=False, **exact,
                       na_values={c: ["", "nan"] for c in COLUMNS if c not in ("scenario", "planner")})


def _first_difference(old, new, path="suite") -> str | None:
    if isinstance(old, dict) and isinstance(new, dict):
        for key in list(old) + [k for k in new if k not in old]:
            if key == "source":
                continue  # where a file was found is not what it says
            if key not in old or key not in new:
                return f"{path}.{key}"
            diff = _first_difference(old[key], new[key], f"{path}.{key}")
            if diff:
                return diff
        return None
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new)):
            diff = _first_difference(a, b, f"{path}[{i}]")
            if diff:
                return diff
        return None
    return None if old == new else path


def _show(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


class Store:
    """A suite's folder.  ``open`` checks it against the suite, then ``done`` and
    ``failed`` tell what is finished, ``put``/``put_failure`` add a run atomically."""

    def __init__(self, root):
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self._lock = None

    # -- opening: refuse a folder that holds another suite or other packages
    def open(self, resolved: dict, versions: dict) -> bool:
        """Lock DIR, then record the suite (a new store) or check it (resume).
        Returns True if the store already held this suite."""
        manifest = self.root / "suite.json"
        others = sorted(p.name for p in self.root.iterdir()
                        if p.name != ".lock" and not (p.name.startswith(".") and p.name.endswith(".tmp")))
        if others and not manifest.exists():  # never write over what is not a suite's (simulate's runs.csv)
            raise InputError(f"--out {self.root}: not empty and not a suite's folder (holds {others[0]}); "
                             "use a new or empty folder")
        self._acquire()
        if manifest.exists():
            try:
                stored = json.loads(manifest.read_text())
            except (OSError, ValueError) as exc:
                raise InputError(f"{manifest}: cannot be read ({exc}); use a new --out") from None
            self._check_same(stored, resolved, versions)
            self.runs_dir.mkdir(exist_ok=True)
            self._clean_temporaries()
            return True
        self.runs_dir.mkdir(exist_ok=True)
        write_atomic(manifest, json.dumps({"suite": resolved, "versions": versions}, indent=1) + "\n")
        return False

    def _check_same(self, stored: dict, resolved: dict, versions: dict) -> None:
        where = _first_difference(stored.get("suite"), resolved)
        if where is not None:
            old = _lookup(stored.get("suite"), where)
            new = _lookup(resolved, where)
            raise InputError(f"--out {self.root} holds a different suite ({where}: {_show(old)} there, "
                             f"{_show(new)} now); resume it with the same suite or use a new --out")
        old_versions = stored.get("versions", {})
        for name, value in versions.items():
            if old_versions.get(name) != value:
                raise InputError(f"--out {self.root} was started with {name} {old_versions.get(name)} "
                                 f"(now {value}); results would mix versions: finish it with the "
                                 "same packages or use a new --out")

    def _acquire(self) -> None:
        fh = open(self.root / ".lock", "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            raise InputError(f"--out {self.root}: another aoa-compare run is using this folder") from None
        self._lock = fh

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def _clean_temporaries(self) -> None:
        for tmp in self.runs_dir.glob(".*.tmp"):  # left by a process killed mid-write
            tmp.unlink(missing_ok=True)

    # -- runs
    def run_path(self, key: str) -> Path:
        return self.runs_dir / f"{key}.csv"

    def failure_path(self, key: str) -> Path:
        return self.runs_dir / f"{key}.failed.json"

    def done(self) -> set:
        return {p.name[:-4] for p in self.runs_dir.glob("*.csv")}

    def failed(self) -> set:
        return {p.name[: -len(".failed.json")] for p in self.runs_dir.glob("*.failed.json")}

    def put(self, key: str, text: str) -> None:
        write_atomic(self.run_path(key), text)
        self.failure_path(key).unlink(missing_ok=True)  # a retried run that now succeeded

    def put_failure(self, key: str, info: dict) -> None:
        write_atomic(self.failure_path(key), json.dumps(info, indent=1) + "\n")

    # -- what the tables are made of
    def run_text(self, key: str) -> str:
        """The CSV of a finished run, checked to be of this version's columns."""
        text = self.run_path(key).read_text()
        if not text.startswith(HEADER):
            raise InputError(f"{self.run_path(key)}: not a run of this version (its columns differ); "
                             "use a new --out")
        return text

    def write_failures(self, failed_specs) -> None:
        """failures.csv: the runs ``failed_specs`` (failed, and not finished since), in order,
        each with the error its failure file records."""
        import pandas as pd

        rows = []
        for s in failed_specs:
            info = json.loads(self.failure_path(s.key).read_text())
            rows.append({"scenario": s.scenario_label, "planner": s.planner_label,
                         "horizon": s.horizon, "seed": s.seed, "error": info.get("error", "")})
        failures = pd.DataFrame(rows, columns=["scenario", "planner", "horizon", "seed", "error"])
        failures["horizon"] = failures["horizon"].astype("Int64")
        write_atomic(self.root / "failures.csv", failures.to_csv(index=False, lineterminator="\n"))


def _lookup(data, path: str):
    import re

    node = data
    for name, index in re.findall(r"\.([^.\[]+)|\[(\d+)\]", path[len("suite"):]):
        try:
            node = node[int(index)] if index else node[name]
        except (KeyError, IndexError, TypeError):
            return None
    return node


def load_store(root) -> tuple[dict, pd.DataFrame]:
    """The resolved suite and runs.csv of a finished (or partly finished) store."""
    root = Path(root)
    manifest = root / "suite.json"
    if not manifest.is_file():
        raise InputError(f"{root}: no suite.json here (write one with aoa-compare run SUITE --out {root})")
    if not (root / "runs.csv").is_file():
        raise InputError(f"{root}: no runs.csv yet (finish the suite: aoa-compare run SUITE --out {root})")
    suite = json.loads(manifest.read_text())["suite"]
    return suite, read_run_csv(root / "runs.csv")


def ensure_folder(out: str) -> Path:
    """Create ``out`` if needed and check it is a writable folder (one-line errors)."""
    path = Path(out)
    existed = path.exists()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    if not path.is_dir():
        raise InputError(f"--out {out}: not a folder")
    probe = path / ".aoa-write-test"  # os.access says yes to root even on a read-only mount
    try:
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        if not existed:
            path.rmdir()
        raise InputError(f"--out {out}: not writable ({exc.strerror})") from None
    return path
