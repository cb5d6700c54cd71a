"""The results store of a suite: one folder, one file per finished run, resumable.

Layout of DIR::

    suite.json        the resolved suite (scenarios in SI) and the package versions
    runs/<name>.csv   one finished run: its tidy rows (``compare.results.COLUMNS``), sealed
                      by a checksum line (``compare.store.files.seal_run_text``)
    runs/<name>.failed.json  a run whose planner raised or killed its process: the error
    runs.csv          the tidy long table of every finished run, in the suite's order
                      (the run files' rows, byte for byte)
    runs.csv.sha256   runs.csv's checksum (``sha256sum -c runs.csv.sha256`` checks it)
    failures.csv      the failed runs (may be empty)
    metrics.csv       per (scenario, planner, horizon, step): ``compare.report.metrics.step_metrics``

Each file is written through a temporary file, synced, and a rename, its folder
synced after (``results.write_atomic``), so a run is either in the store whole or
not at all, even after a crash of the machine.  A run's file is named by a
digest of its key (``run_name``), so its name is the same length and characters
whatever the labels, and no run can be counted twice.  On resume every file is
checked against its checksum, its suite and its run (``run_text_problem``,
``failure_problem``); a damaged one is said in one line, removed and run again,
never trusted.  ``suite.json`` is written before ``runs/``, so a folder
interrupted at any moment resumes; a suite.json damaged since is rebuilt from
the same suite file where the run files are that suite's (``Store.open``).
``.lock`` keeps two processes off one folder.

Every file read from a store is opened without following a link or blocking and
read up to a size cap (``read_store_file``): a FIFO, a device, a link or a file
too long is damaged, never read; that reading and those checks are
``compare.store.files``'.  ``runs/``, ``.lock`` and ``suite.json`` are never
symbolic links, so no write lands outside the folder.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import io
import json
import os
import stat
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from models import InputError

from models.estimators import DEFAULT_ESTIMATOR

from ..results import COLUMNS, HEADER, check_not_linked, check_output, sync_folder, write_atomic
from .manifest import same_suite_problem
from .files import (DTYPES, EXPOSURE, MAX_FAILURE_BYTES, MAX_RUNS_CSV_BYTES, PLAN_ACCOUNTS, READABLE_FORMATS,
                    SEALED_FORMAT,
                    SUMS_NAME, ManifestDamaged, StoreFileError, failure_problem, finite_problem, read_manifest,
                    read_run_csv, read_store_file, run_file_bytes, run_text_problem, runs_csv_problem, seal_run_text,
                    sealed_digest, store_digest, sums_text, unsealed_run_text)

if TYPE_CHECKING:
    import pandas as pd

class FolderBusy(InputError):
    """Another process holds a store's lock."""


class Store:
    """A suite's folder.  ``open`` checks it against the suite, then ``done`` and
    ``failed`` tell what is finished, ``put``/``put_failure`` add a run atomically.
    ``digest`` is the store's ``store_digest`` (set by ``open``; a reader gives it)."""

    def __init__(self, root, digest: str | None = None):
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self.digest = digest
        self._lock = None

    # -- opening: refuse a folder that holds another suite or other packages
    def open(self, resolved: dict, versions: dict) -> bool:
        """Lock DIR, then record the suite (a new store) or check it (resume).
        Returns True if the store already held this suite (a damaged suite.json is
        rebuilt where its run files say they are this suite's, ``_rebuildable``).

        A folder holding only what an interrupted start leaves (the lock, temporary
        files, an empty ``runs/``) is a new store; anything else without suite.json
        is not a suite's and is left alone."""
        manifest = self.root / "suite.json"
        for name in ("runs", ".lock", "suite.json"):  # a write through a link lands in another place
            check_not_linked(self.root / name, "--out")
        for name in ("runs.csv", SUMS_NAME, "metrics.csv", "failures.csv"):  # written at the end: checked now
            check_output(self.root / name, "--out")
        others = sorted(p.name for p in self.root.iterdir() if not _leftover(p))
        if others and not manifest.exists():  # never write over what is not a suite's (simulate's runs.csv)
            raise InputError(f"--out {self.root}: not empty and not a suite's folder (holds {others[0]}); "
                             "use a new or empty folder")
        self.digest = store_digest(resolved, versions)
        damage = None
        if manifest.exists():  # checked before the lock is taken: a refusal writes nothing
            try:
                problem = same_suite_problem(read_manifest(self.root), resolved, versions)
                if problem:
                    raise InputError(f"--out {self.root} {problem}")
            except ManifestDamaged as exc:
                damage = self._rebuildable(exc)
        self._acquire()
        for tmp in self.root.glob(".*.tmp"):  # left by a process killed mid-write
            if not tmp.is_dir():
                tmp.unlink(missing_ok=True)
        if manifest.exists() and damage is None:
            self._make_runs_dir()
            self._clean_temporaries()
            return True
        write_atomic(manifest, json.dumps({"suite": resolved, "versions": versions}, indent=1) + "\n")
        self._make_runs_dir()  # after suite.json: a folder killed in between resumes
        if damage is not None:
            self._clean_temporaries()
            print(f"aoa-compare: {manifest}: damaged ({damage}); rebuilt from the suite file (its run files are "
                  "this suite's)", file=sys.stderr)
        return damage is not None

    def _rebuildable(self, exc: ManifestDamaged) -> str:
        """What is wrong with a damaged suite.json that this suite may rebuild: one whose
        store holds a run file sealed by this suite (``digest``: the same suite and package
        versions).  Otherwise nothing says the folder is this suite's (its runs.csv may be
        the only copy of another's), and ``exc`` is raised, said so."""
        files = [p for p in self.runs_dir.iterdir() if p.suffix == ".csv"] if self.runs_dir.is_dir() else []
        if any(sealed_digest(p) == self.digest for p in files):
            return exc.problem
        whose = "its run files are not this suite's (another suite or other package versions wrote them)" if files \
            else "it has no run file to say it is this suite's"
        raise InputError(f"{self.root / 'suite.json'}: damaged ({exc.problem}), and {whose}: run the suite file "
                         "that made it, restore the file, or use a new --out") from None

    def _make_runs_dir(self) -> None:
        if not self.runs_dir.is_dir():
            self.runs_dir.mkdir()
            sync_folder(self.root)

    def _acquire(self) -> None:
        """Take the folder's lock: a POSIX record lock, held by this process alone (a
        child process it forks does not inherit it, so a worker that outlives its
        driver never keeps the folder locked) and released when the process dies."""
        try:  # never through a link, never a FIFO or a device
            fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o666)
        except OSError as exc:
            raise InputError(f"--out {self.root}: cannot lock the folder ({exc.strerror})") from None
        fh = os.fdopen(fd, "a+")
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OSError(errno.EINVAL, ".lock is not a regular file")
            fcntl.lockf(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            fh.close()
            if exc.errno not in (errno.EACCES, errno.EAGAIN):
                raise InputError(f"--out {self.root}: cannot lock the folder ({exc.strerror})") from None
            raise FolderBusy(f"--out {self.root}: another aoa-compare run is using this folder") from None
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
        return self.runs_dir / f"{run_name(key)}.csv"

    def failure_path(self, key: str) -> Path:
        return self.runs_dir / f"{run_name(key)}.failed.json"

    def run_problem(self, spec) -> str | None:
        """What is wrong with the file of run ``spec`` (``run_text_problem``), or None."""
        try:
            return run_text_problem(read_store_file(self.run_path(spec.key), run_file_bytes(spec)), spec, self.digest)
        except StoreFileError as exc:
            return str(exc)

    def _failure_problem(self, spec) -> str | None:
        try:
            return failure_problem(read_store_file(self.failure_path(spec.key), MAX_FAILURE_BYTES), spec)
        except StoreFileError as exc:
            return str(exc)

    def settled(self, specs, say=print) -> tuple[set, set]:
        """The keys of ``specs`` finished and failed in the store, each file checked against
        its run; a damaged file is said (``say``, one line), removed, and its run left to do."""
        done, failed = set(), set()
        names = {p.name for p in self.runs_dir.iterdir()}
        for spec in specs:
            for path, problem_of, into in ((self.run_path(spec.key), self.run_problem, done),
                                           (self.failure_path(spec.key), self._failure_problem, failed)):
                if path.name not in names:
                    continue
                problem = problem_of(spec)
                if problem is None:
                    into.add(spec.key)
                    continue
                say(f"aoa-compare: {path} (run {spec.key}): damaged, {problem}; running it again")
                path.unlink(missing_ok=True)
        return done, failed - done

    def put(self, key: str, text: str) -> None:
        """Run ``key``'s CSV ``text`` into its file, sealed (``seal_run_text``)."""
        write_atomic(self.run_path(key), seal_run_text(text, self.digest))
        self.failure_path(key).unlink(missing_ok=True)  # a retried run that now succeeded

    def put_failure(self, key: str, info: dict) -> None:
        write_atomic(self.failure_path(key), json.dumps(info, indent=1) + "\n")

    # -- what the tables are made of
    def run_text(self, key: str) -> str:
        """The CSV of a finished run (its seal checked and taken off), of this version's columns."""
        try:
            text = read_store_file(self.run_path(key), MAX_RUNS_CSV_BYTES).decode("utf-8", "replace")
        except StoreFileError as exc:
            raise InputError(f"{self.run_path(key)}: {exc}; run the suite's command again") from None
        text, problem = unsealed_run_text(text, self.digest)
        if problem:
            raise InputError(f"{self.run_path(key)}: damaged since it was checked ({problem}); run the suite's "
                             "command again")
        if not text.startswith(HEADER):
            raise InputError(f"{self.run_path(key)}: not a run of this version (its columns differ); "
                             "use a new --out")
        return text

    def write_table(self, text: str) -> None:
        """runs.csv, then its checksum (``SUMS_NAME``): a crash between the two leaves a
        runs.csv that its readers call damaged, which ``run`` rewrites."""
        data = text.encode("utf-8")
        write_atomic(self.root / "runs.csv", data)
        write_atomic(self.root / SUMS_NAME, sums_text(data))

    def write_failures(self, failed_specs) -> None:
        """failures.csv: the runs ``failed_specs`` (failed, and not finished since), in order,
        each with the error its failure file records."""
        import pandas as pd

        rows = []
        for s in failed_specs:
            info = json.loads(read_store_file(self.failure_path(s.key), MAX_FAILURE_BYTES).decode("utf-8"))
            rows.append({"scenario": s.scenario_label, "planner": s.planner_label, "horizon": s.horizon,
                         "estimator": s.estimator_label, "seed": s.seed, "error": info.get("error", "")})
        failures = pd.DataFrame(rows, columns=["scenario", "planner", "horizon", "estimator", "seed", "error"])
        failures["horizon"] = failures["horizon"].astype("Int64")
        write_atomic(self.root / "failures.csv", failures.to_csv(index=False, lineterminator="\n"))


def load_store(root) -> tuple[dict, pd.DataFrame]:
    """The resolved suite and runs.csv of a finished (or partly finished) store, with every
    column of ``COLUMNS``, checked against its checksum (``runs_csv_problem``, from format
    4 on) and for values the loop never writes (``finite_problem``): a store of an older
    format gets the estimator it ran (the EKF) and the exposure and plan-account columns
    it lacks as missing values (NaN), never 0."""
    import pandas as pd

    root = Path(root)
    manifest = root / "suite.json"
    if not os.path.lexists(manifest):
        raise InputError(f"{root}: no suite.json here (write one with aoa-compare run SUITE --out {root})")
    suite = read_manifest(root, READABLE_FORMATS)["suite"]
    if not os.path.lexists(root / "runs.csv"):
        raise InputError(f"{root}: no runs.csv yet (finish the suite: aoa-compare run SUITE --out {root})")
    try:
        data = read_store_file(root / "runs.csv", MAX_RUNS_CSV_BYTES)
        if data and not data.endswith(b"\n"):  # cut inside its last row
            raise StoreFileError("cut short (no final line break)")
        if suite["format"] >= SEALED_FORMAT:
            sums = read_store_file(root / SUMS_NAME, 1024) if os.path.lexists(root / SUMS_NAME) else None
            problem = runs_csv_problem(data, sums)
            if problem:
                raise StoreFileError(problem)
        runs = read_run_csv(io.BytesIO(data))
    except StoreFileError as exc:
        raise InputError(f"{root / 'runs.csv'}: damaged ({exc}); run the suite's command again to rewrite it "
                         "from the run files") from None
    except Exception as exc:  # noqa: BLE001 - any parse failure of a damaged file is one line
        raise InputError(f"{root / 'runs.csv'}: damaged ({type(exc).__name__}); run the suite's command "
                         "again to rewrite it from the run files") from None
    if "estimator" not in runs:  # a store from before the estimator axis: the paper's EKF ran
        runs.insert(COLUMNS.index("estimator"), "estimator", DEFAULT_ESTIMATOR)
        runs["estimator"] = runs["estimator"].astype("string")
    problem = finite_problem(runs)
    if problem:
        raise InputError(f"{root / 'runs.csv'}: damaged ({problem}); run the suite's command again to rewrite it "
                         "from the run files")
    for name in EXPOSURE + PLAN_ACCOUNTS:  # a store from before these columns: unknown, not 0
        if name not in runs:
            runs[name] = pd.Series(float("nan"), index=runs.index, dtype=DTYPES.get(name, "float64"))
    return suite, runs


def run_name(key: str) -> str:
    """The file name (without suffix) of run ``key``: a digest, the same length and
    characters whatever the labels."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()[:32]


def _leftover(path: Path) -> bool:
    """Whether ``path`` in a folder is what an interrupted start leaves: the lock, a
    temporary file, or an empty ``runs/``."""
    if path.name == ".lock" or (path.name.startswith(".") and path.name.endswith(".tmp")):
        return True
    return path.name == "runs" and path.is_dir() and not any(path.iterdir())


def refuse_suite_folder(out) -> None:
    """``simulate --out``: refuse a suite's results folder (its runs.csv is the suite's)."""
    path = Path(out)
    if (path / "suite.json").exists() or (path / "runs").is_dir():
        raise InputError(f"--out {out}: a suite's results folder (holds suite.json or runs/); "
                         "simulate writes its own runs.csv: use another folder")


def ensure_folder(out: str) -> Path:
    """Create ``out`` if needed and check it is a writable folder (one-line errors)."""
    return create_folder(out)[0]


def create_folder(out: str) -> tuple[Path, bool]:
    """``ensure_folder``, and whether this call made the folder: decided by the ``mkdir``
    itself, so of two processes starting on one new folder only one thinks it made it.
    The probe file of the writability check is this process's own (a unique temporary
    file), so two processes never write or remove each other's."""
    path = Path(out)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir()
        created = True
    except FileExistsError:
        created = False
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    if not path.is_dir():
        raise InputError(f"--out {out}: not a folder")
    try:  # (a leftover of a kill is a temporary file) os.access says yes to root even on a read-only mount
        fd, probe = tempfile.mkstemp(dir=path, prefix=".aoa-write-test.", suffix=".tmp")
        os.close(fd)
        Path(probe).unlink(missing_ok=True)  # (a run that took the lock meanwhile may have removed it)
    except OSError as exc:
        if created:
            path.rmdir()
        raise InputError(f"--out {out}: not writable ({exc.strerror})") from None
    return path, created
