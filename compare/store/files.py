"""The files of a store read back and checked, never trusted: every file opened without
following a link or blocking and read up to its size cap (``read_store_file``), runs.csv
read as a frame with its dtypes and checked against its checksum (``runs_csv_problem``),
suite.json checked field by field (``read_manifest``), a run file checked against its
checksum, its suite and its run row by row (``run_text_problem``), a failure record
against its run (``failure_problem``).  ``compare.store.folder`` writes what this module reads.

A run file is its run's CSV (a header, then a row per step) sealed by one last line,
``#sha256 <digest of the rows> suite <store_digest>``: the rows' digest is over their
text, whatever the columns; the suite's ties the file to the suite and package versions
that wrote it, so a file copied from another store, or kept after suite.json was lost,
is never taken for another suite's run.  runs.csv's digest is in ``SUMS_NAME``, in the
form ``sha256sum -c`` checks.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import stat
from pathlib import Path
from typing import TYPE_CHECKING

from models import InputError, Scenario
from models.limits import MAX_ROWS

from ..results import COLUMNS, HEADER
from ..suite.model import FORMAT
from .manifest import unsourced

if TYPE_CHECKING:
    import pandas as pd

# dtypes of runs.csv: the plan fields of the last row are empty, so the integers are nullable
DTYPES = {"scenario": "string", "planner": "string", "horizon": "Int64", "estimator": "string", "seed": "int64",
          "step": "int64", "status": "string", "slack_used": "Int64", "intervened": "Int64", "violated": "Int64",
          "threats_inside": "Int64"}
EXPOSURE = ["threats_inside", "min_threat_distance_m", "threat_penalty"]  # threat exposure, new in format 3
PLAN_ACCOUNTS = ["plan_cpu_s", "slack_used"]  # each plan's CPU time and slack use, new in format 4

# the most bytes read of each file of a store (a file longer is damaged, never read whole)
MAX_ROW_BYTES = 2048  # one row of a run file: four labels of at most 64 characters and 18 numbers
MAX_MANIFEST_BYTES = 64 * 2**20  # suite.json (100,000 seeds and 10,000 family scenarios fit)
MAX_FAILURE_BYTES = 2**20  # a run's .failed.json
MAX_RUNS_CSV_BYTES = MAX_ROWS * MAX_ROW_BYTES


class StoreFileError(Exception):
    """A file of a store that is not a regular file of at most its size: why, in a few words."""


class ManifestDamaged(InputError):
    """A suite.json whose content is damaged (not JSON, a field missing or of another kind):
    ``run`` with the same suite may rebuild it (``Store.open``).  ``problem`` says what."""

    def __init__(self, message: str, problem: str):
        super().__init__(message)
        self.problem = problem


SUMS_NAME = "runs.csv.sha256"  # runs.csv's checksum, as ``sha256sum runs.csv`` writes it
SEAL = "#sha256 "  # the start of a run file's last line


def _hex(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def store_digest(resolved: dict, versions: dict) -> str:
    """The digest of a store's suite (``Suite.resolved()``, its sources aside) and package
    versions: what every run file of the store carries in its seal."""
    return _hex(json.dumps({"suite": unsourced(resolved), "versions": versions}, sort_keys=True,
                           separators=(",", ":")))


def seal_run_text(text: str, digest: str) -> str:
    """``text`` (a header line, then rows) with its seal line: the digest of the rows' text
    and the store's ``digest``."""
    rows = text[text.index("\n") + 1:]
    return f"{text}{SEAL}{_hex(rows)} suite {digest}\n"


def _seal_of(text: str) -> tuple[str, str, str] | None:
    """``(csv text, rows digest, suite digest)`` of a sealed run file's text, or None."""
    if not text.endswith("\n"):
        return None
    start = text.rfind("\n", 0, len(text) - 1) + 1
    words = text[start:-1].split(" ")
    if not text.startswith(SEAL, start) or len(words) != 4 or words[2] != "suite":
        return None
    return text[:start], words[1], words[3]


def unsealed_run_text(text: str, digest: str) -> tuple[str, str | None]:
    """``(text without its seal, None)`` for a run file whose rows match their checksum and
    whose suite is ``digest``'s, else ``(text, what is wrong)``."""
    sealed = _seal_of(text)
    if sealed is None:
        return text, "no checksum line at its end (cut short, or not a run file of this version)"
    csv, rows, suite = sealed
    if "\n" not in csv or _hex(csv[csv.index("\n") + 1:]) != rows:
        return text, "its rows do not match their checksum (changed after they were written)"
    if suite != digest:
        return text, "written for another suite or other package versions"
    return csv, None


def sealed_digest(path) -> str | None:
    """The suite digest in the seal of the run file at ``path`` (read from its end only, never
    through a link), or None where it has none."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            return None
        os.lseek(fd, max(0, info.st_size - 4 * len(SEAL) - 256), os.SEEK_SET)
        tail = os.read(fd, 512).decode("utf-8", "replace")
    except OSError:
        return None
    finally:
        os.close(fd)
    sealed = _seal_of("\n" + tail)
    return sealed[2] if sealed else None


def read_store_file(path, max_bytes: int) -> bytes:
    """The bytes of ``path``, a file of a store: a regular file (never a symbolic link, a
    FIFO, a device or a socket, which could hang a reader or never end) of at most
    ``max_bytes``, or a ``StoreFileError`` saying what it is instead."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)  # a FIFO must not block the open
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise StoreFileError("a symbolic link") from None
        raise StoreFileError(f"cannot be read ({exc.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise StoreFileError("not a regular file (a FIFO, a device or a socket)")
        if info.st_size > max_bytes:
            raise StoreFileError(f"{info.st_size:,} bytes, more than the {max_bytes:,} it can hold")
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 2**24))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise StoreFileError(f"cannot be read ({exc.strerror})") from None
    finally:
        os.close(fd)
    if left <= 0:
        raise StoreFileError(f"more than the {max_bytes:,} bytes it can hold")
    return b"".join(chunks)


def run_file_bytes(spec) -> int:
    """The most bytes a run file of ``spec`` can hold (its seal line included)."""
    return len(HEADER) + (spec.steps + 2) * MAX_ROW_BYTES


def read_run_csv(source) -> pd.DataFrame:
    """A per-run file or runs.csv as a frame, every float exactly as written."""
    import pandas as pd  # here, not at the top: a suite's workers start before pandas is loaded

    # pandas 3 reads floats exactly by default (and deprecates the option); pandas 2 needs it
    exact = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}
    return pd.read_csv(source, dtype=DTYPES, keep_default_na=False, **exact,
                       na_values={c: ["", "nan"] for c in COLUMNS if c not in ("scenario", "planner", "estimator")})


# what suite.json must hold for the store to be read: key -> type, of the file and of its suite
MANIFEST = {"suite": dict, "versions": dict}
MANIFEST_SUITE = {"format": int, "name": str, "seeds": list, "steps": (int, type(None)), "horizons": list,
                  "baseline": str, "divergence_m": (int, float), "noise_scale": (int, float),
                  "scenarios": list, "planners": list}
KINDS = {dict: "an object", str: "text", list: "a list", int: "a whole number",  # the words of a field's kind
         (int, type(None)): "a whole number or null", (int, float): "a number"}


# formats whose runs.csv and suite.json table and plot read (format 1 differs in the run
# files' names only, which matter to a resume alone; formats 1 and 2 lack the exposure
# columns, formats 1 to 3 the plan accounts, which load_store fills as unknown; formats
# before 4 have no checksums, and are read as they were written)
READABLE_FORMATS = (1, 2, 3, FORMAT)
SEALED_FORMAT = 4  # the first whose run files and runs.csv carry checksums


def read_manifest(root, formats=(FORMAT,)) -> dict:
    """suite.json of the store at ``root``, checked to be of one of ``formats`` (by default
    the one this version writes); any damage is an ``InputError`` of one line naming the
    file and what is wrong."""
    path = Path(root) / "suite.json"

    def damaged(problem):
        return ManifestDamaged(f"{path}: damaged ({problem}); run the suite's command again to rebuild it from "
                               "the suite file, or restore it", problem)

    try:
        data = json.loads(read_store_file(path, MAX_MANIFEST_BYTES).decode("utf-8"))
    except StoreFileError as exc:
        raise InputError(f"{path}: {exc}; use a new --out, or restore the file") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise damaged(f"not JSON: {str(exc).splitlines()[0][:80]}") from None
    for where, table, fields in (("", data, MANIFEST), ("suite.", data.get("suite") if isinstance(data, dict)
                                                       else None, MANIFEST_SUITE)):
        if not isinstance(table, dict):
            raise damaged(f"{where or 'the file'} is not an object")
        for key, kind in fields.items():
            if key not in table:
                raise damaged(f"{where}{key} is missing")
            if not isinstance(table[key], kind):
                raise damaged(f"{where}{key} must be {KINDS[kind]}, got {json.dumps(table[key])[:40]}")
    suite = data["suite"]
    if suite["format"] not in formats:
        raise InputError(f"{path}: a store of format {suite['format']} (this version writes {FORMAT}); "
                         "use a new --out")
    for group, keys in (("scenarios", ("label", "scenario")), ("planners", ("label", "name", "options", "horizons"))):
        for i, entry in enumerate(suite[group]):
            if not isinstance(entry, dict) or any(k not in entry for k in keys):
                raise damaged(f"suite.{group}[{i}] lacks {', '.join(keys)}")
    for i, entry in enumerate(suite["scenarios"]):
        try:
            Scenario(**entry["scenario"])  # what table and plot rebuild from it
        except (TypeError, ValueError) as exc:
            raise damaged(f"suite.scenarios[{i}]: {str(exc).splitlines()[0][:80]}") from None
    return data


# what each column of a run file holds, by index: floats, whole numbers, the status (the plan
# columns are empty in the last row, k = K)
_FLOATS = [COLUMNS.index(c) for c in ("sq_err", "mse_filter", "crlb", "bound", "plan_time_s", "plan_cpu_s",
                                      "min_clearance_m", "min_clearance_est_m", "nees", "min_threat_distance_m",
                                      "threat_penalty")]
# the columns the loop never writes a non-finite value in: the filter's error, trace and NEES
# and the bounds (a scenario is refused where they cannot be computed), plan times and
# clearances (a threat's distance is NaN without threats, its penalty inf on its centre)
FINITE = ("sq_err", "mse_filter", "crlb", "bound", "plan_time_s", "plan_cpu_s", "min_clearance_m",
          "min_clearance_est_m", "nees")
_FINITE = [COLUMNS.index(c) for c in FINITE]
_INTS = [COLUMNS.index(c) for c in ("slack_used", "intervened", "violated", "threats_inside")]
_STATUS = COLUMNS.index("status")
_STEP = COLUMNS.index("step")  # the columns before it name the run
_PLAN = [COLUMNS.index(c) for c in ("plan_time_s", "plan_cpu_s", "status", "slack_used", "intervened", "violated")]


def run_text_problem(data: bytes, spec, digest: str) -> str | None:
    """What is wrong with ``data`` as the file of run ``spec`` in the store of ``digest``
    (``store_digest``), or None: UTF-8 text sealed by this store (``unsealed_run_text``)
    whose rows are this run's (``rows_problem``)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return "not UTF-8 text"
    text, problem = unsealed_run_text(text, digest)
    return problem or rows_problem(text, spec)


def rows_problem(text: str, spec) -> str | None:
    """What is wrong with ``text`` as the CSV of run ``spec``, or None: this version's
    header, then exactly the rows k = 0..steps of this run (its scenario, planner, horizon
    and seed in every row), every field of its column's kind, and the ``FINITE`` columns
    finite.  The one check of a run's rows, as ``run`` writes them and as it reads them back."""
    from planners import STATUSES

    if not text.startswith(HEADER):
        return "not a run file of this version (its header differs)"
    if not text.endswith("\n"):
        return "cut short (no final line break)"
    lines = text[len(HEADER):-1].split("\n") if len(text) > len(HEADER) else []
    if len(lines) != spec.steps + 1:
        return f"{len(lines)} rows, expected {spec.steps + 1} (steps 0..{spec.steps})"
    own = [spec.scenario_label, spec.planner_label, "" if spec.horizon is None else str(spec.horizon),
           spec.estimator_label, str(spec.seed)]
    for k, line in enumerate(lines):
        fields = line.split(",")
        if len(fields) != len(COLUMNS):
            return f"row of step {k}: {len(fields)} fields, expected {len(COLUMNS)}"
        if fields[:_STEP] != own:
            return f"row of step {k} belongs to another run ({','.join(fields[:_STEP])[:80]})"
        if fields[_STEP] != str(k):
            return f"row {k} says step {fields[_STEP][:20]!r}"
        last = k == spec.steps
        if last and any(fields[i] for i in _PLAN):
            return "the plan fields of the last step must be empty"
        try:
            for i in _FLOATS:
                if not (last and i in _PLAN):
                    float(fields[i])
            for i in _INTS:
                if not (last and i in _PLAN):
                    int(fields[i])
        except ValueError:
            return f"a field of step {k} is not a number ({line[:60]!r})"
        for i in _FINITE:
            if not (last and i in _PLAN) and not math.isfinite(float(fields[i])):
                return f"{COLUMNS[i]} of step {k} is not finite ({fields[i][:20]}), which the loop never writes"
        if not last and fields[_STATUS] not in STATUSES:
            return f"status of step {k} is {fields[_STATUS][:20]!r}, not one of {', '.join(STATUSES)}"
    return None


def failure_problem(data: bytes, spec) -> str | None:
    """What is wrong with ``data`` as the failure file of run ``spec``, or None."""
    try:
        info = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return "not JSON"
    if not isinstance(info, dict) or info.get("key") != spec.key or not isinstance(info.get("error"), str):
        return "not the failure record of this run"
    return None


def runs_csv_problem(data: bytes, sums: bytes | None) -> str | None:
    """What is wrong with ``data`` as runs.csv whose ``SUMS_NAME`` file holds ``sums`` (None:
    there is none), or None: the file must match its checksum."""
    if sums is None:
        return f"no checksum: {SUMS_NAME} is missing"
    words = sums.decode("utf-8", "replace").split()
    if len(words) != 2 or words[1] != "runs.csv" or words[0] != hashlib.sha256(data).hexdigest():
        return f"it does not match its checksum in {SUMS_NAME} (changed after it was written)"
    return None


def sums_text(data: bytes) -> str:
    """The ``SUMS_NAME`` file of runs.csv's ``data``."""
    return f"{hashlib.sha256(data).hexdigest()}  runs.csv\n"


def finite_problem(runs) -> str | None:
    """The first value of runs.csv's frame ``runs`` that ``rows_problem`` would refuse as not
    finite, or None (the last step's empty plan times aside; a column an older store lacks
    is not there to check)."""
    import numpy as np

    planned = runs["status"].notna().to_numpy()
    for column in FINITE:
        if column not in runs:  # a store of an older format, without this column
            continue
        values = runs[column].to_numpy(float)
        bad = ~np.isfinite(values)
        if column in ("plan_time_s", "plan_cpu_s"):  # the last step has no plan
            bad &= planned
        if bad.any():
            row = runs.iloc[int(np.argmax(bad))]
            return (f"{column} of run {row['scenario']},{row['planner']},{row['seed']} at step {row['step']} "
                    f"is not finite ({values[bad][0]})")
    return None
