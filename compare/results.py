"""Tidy per-step rows of runs, and atomic file writing."""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path

import numpy as np

from models.estimators import DEFAULT_ESTIMATOR
from models.safety import interventions

COLUMNS = [
    "scenario", "planner", "horizon", "estimator", "seed", "step", "sq_err", "mse_filter", "crlb", "bound",
    "plan_time_s", "plan_cpu_s", "status", "slack_used", "intervened", "violated", "min_clearance_m",
    "min_clearance_est_m", "nees", "threats_inside", "min_threat_distance_m", "threat_penalty",
]
HEADER = ",".join(COLUMNS) + "\n"  # the first line of every run file and of runs.csv
# the columns that measure time (wall and thread CPU) and so differ from one run of a seed to the
# next; every other column of a run is fixed by its seed, whatever the executor, to the bit
TIMING_COLUMNS = ("plan_time_s", "plan_cpu_s")


def position_nees(run) -> np.ndarray:
    """Position NEES of ``x_{k|k}`` per step (K+1,): ``e^T P_pos^-1 e`` with ``e`` the
    position error and ``P_pos`` the position block of ``P_{k|k}`` (chi-square, 2 dof,
    for a consistent filter)."""
    e = run.estimate[:, [0, 2]] - run.truth[:, [0, 2]]
    P = run.covariance[:, [0, 2]][:, :, [0, 2]]
    return np.einsum("ki,ki->k", e, np.linalg.solve(P, e[:, :, None])[:, :, 0])


def run_columns(run, horizon: int | None = None, estimator: str = DEFAULT_ESTIMATOR) -> dict[str, list]:
    """The columns of ``COLUMNS`` for ``run``, one entry per measurement time k = 0..K,
    as plain Python values.

    Row k carries the error of ``x_{k|k}`` and the plan made at step k (the
    last row has no plan: its plan fields are empty): its wall time ``plan_time_s``, the
    CPU time of the thread that planned ``plan_cpu_s``, its status and ``slack_used`` (1
    where the plan relaxed a clearance or keep-out row, ``Run.slack_used``).  Clearances are the
    least over platforms, to the true target and to ``x_{k|k-1}``; ``nees`` is
    the position NEES of ``x_{k|k}`` (``position_nees``).  The threat exposure of the
    positions flown at k: ``threats_inside`` (platforms strictly inside a keep-out
    radius), ``min_threat_distance_m`` (NaN without threats) and ``threat_penalty``
    (eq. 26 times the weight, m^2), from ``Run.threats_inside``,
    ``Run.min_threat_distance_m`` and ``Run.threat_penalty_m2``.
    """
    K = run.steps
    rows = K + 1
    # plain Python numbers (tolist) are cheap to format; repr is the same as numpy's
    return {
        "scenario": [run.scenario_name] * rows, "planner": [run.planner_name] * rows,
        "horizon": ["" if horizon is None else horizon] * rows, "estimator": [estimator] * rows,
        "seed": [run.seed] * rows,
        "step": list(range(rows)),
        "sq_err": run.sq_err.tolist(), "mse_filter": run.mse_filter.tolist(),
        "crlb": run.crlb.tolist(), "bound": run.bound.tolist(),
        "plan_time_s": run.plan_time_s.tolist() + [""], "plan_cpu_s": run.plan_cpu_s.tolist() + [""],
        "status": list(run.statuses) + [""], "slack_used": run.slack_used().astype(int).tolist() + [""],
        "intervened": interventions(run).sum(axis=1).tolist() + [""],
        "violated": run.violated.sum(axis=1).tolist() + [""],
        "min_clearance_m": run.clearance_true_m().min(axis=1).tolist(),
        "min_clearance_est_m": run.clearance_est_m().min(axis=1).tolist(),
        "nees": position_nees(run).tolist(),
        "threats_inside": run.threats_inside().tolist(),
        "min_threat_distance_m": run.min_threat_distance_m().tolist(),
        "threat_penalty": run.threat_penalty_m2().tolist(),
    }


def _field(value) -> str:
    """One CSV field: floats by ``repr`` (full precision), text quoted as the csv module
    quotes it (where it holds a comma, a quote or a line break)."""
    text = repr(float(value)) if isinstance(value, (float, np.floating)) else str(value)
    if "," in text or '"' in text or "\n" in text or "\r" in text:
        return '"' + text.replace('"', '""') + '"'
    return text


def _column_text(values: list) -> list[str]:
    """``_field`` of each value, with the common cases (one value, floats, ints) fast."""
    first = values[0]
    if values.count(first) == len(values):  # a constant column: formatted once
        return [_field(first)] * len(values)
    body, last = values[:-1], values[-1]  # the plan columns end with an empty field
    kinds = set(map(type, body))
    if kinds == {float}:  # repr of a float never needs quotes
        return list(map(float.__repr__, body)) + [_field(last)]
    if kinds == {int}:
        return list(map(int.__repr__, body)) + [_field(last)]
    cache = {}  # statuses: a few distinct strings
    return [cache[v] if v in cache else cache.setdefault(v, _field(v)) for v in values]


def runs_csv_text(runs, horizon: int | None = None, estimator: str = DEFAULT_ESTIMATOR) -> str:
    """The rows of ``runs`` (``run_columns``) as CSV text with a header, formatted column by
    column; the same bytes as the csv module's writer (tested).  The store writes one
    such text per run."""
    lines = [HEADER[:-1]]
    for run in runs:
        columns = run_columns(run, horizon, estimator)
        lines.extend(map(",".join, zip(*(_column_text(columns[c]) for c in COLUMNS))))
    return "\n".join(lines) + "\n"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` durably: into a temporary file, synced to the disk, then
    renamed over ``path``, and the folder synced so that the rename is on the disk too.
    After a crash at any moment ``path`` holds its old bytes or all the new ones (a
    temporary file may be left, which the store removes)."""
    path = Path(path)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    sync_folder(path.parent)


def sync_folder(folder) -> None:
    """Sync ``folder``'s entries (a new or renamed file in it) to the disk, where the file
    system can (not every one syncs a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


class WriteError(Exception):
    """A file that could not be written (a full disk, a file-size limit, a read-only
    folder found late): the CLI says it in one line, status 1."""


def write_output(path: Path, data: bytes | str) -> None:
    """``write_atomic``, with a failure a ``WriteError`` of one line naming ``path``."""
    try:
        write_atomic(path, data)
    except OSError as exc:
        raise WriteError(f"{path}: cannot write ({exc.strerror or exc})") from None


def name_problem(path) -> str | None:
    """Why the file system cannot take ``path`` at all (a name in it longer than it
    allows), or None: asked first, as ``Path.exists`` and the like raise on such a name."""
    try:
        os.lstat(path)
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:
            return f"not a name this file system takes ({exc.strerror})"
    return None


def output_problem(path) -> str | None:
    """Why ``write_atomic`` must not write ``path``, or None: its folder must exist, be a
    folder and take a new file; ``path`` itself must be absent or a regular file (never a
    folder, a symbolic link, a FIFO, a device or a socket, which the rename would replace)."""
    path = Path(path)
    if name_problem(path):
        return name_problem(path)
    if not path.parent.is_dir():
        return f"its folder {path.parent} does not exist"
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        return f"cannot be checked ({exc.strerror})"
    if mode is not None and stat.S_ISLNK(mode):
        return "a symbolic link; give the path of a regular file"
    if mode is not None and stat.S_ISDIR(mode):
        return "a folder; give the path of a file"
    if mode is not None and not stat.S_ISREG(mode):
        return "not a regular file (a device, a FIFO or a socket); give the path of a regular file"
    return folder_problem(path.parent)


def folder_problem(folder) -> str | None:
    """Why no file can be written into ``folder`` (a probe file is made and removed:
    ``os.access`` says yes to root even on a read-only mount), or None."""
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".aoa-write-test.", suffix=".tmp")
    except OSError as exc:
        return f"its folder {folder} is not writable ({exc.strerror})"
    os.close(fd)
    Path(probe).unlink(missing_ok=True)
    return None


def check_output(path, flag: str = "--out") -> None:
    """``output_problem`` of ``path`` as a one-line ``InputError``, before any work starts."""
    from models import InputError

    problem = output_problem(path)
    if problem:
        raise InputError(f"{flag} {path}: {problem}")


def check_name(path, flag: str = "--out") -> None:
    """``name_problem`` of ``path`` as a one-line ``InputError``, before anything else asks
    the file system about it."""
    from models import InputError

    problem = name_problem(path)
    if problem:
        raise InputError(f"{flag} {path}: {problem}")


def check_not_linked(folder, flag: str = "--out") -> None:
    """Refuse a folder of a store (``runs/``, ``figures/``) that is a symbolic link: a write
    through it would land in another folder."""
    from models import InputError

    if Path(folder).is_symlink():
        raise InputError(f"{flag} {folder}: a symbolic link; a store's files and folders must be its own, "
                         "not links to another place")
