"""Tidy per-step rows of runs, and atomic file writing."""

from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path

import numpy as np

COLUMNS = [
    "scenario", "planner", "horizon", "seed", "step", "sq_err", "mse_filter", "crlb", "bound",
    "plan_time_s", "status", "intervened", "violated", "min_clearance_m", "min_clearance_est_m", "nees",
]


def position_nees(run) -> np.ndarray:
    """Position NEES of ``x_{k|k}`` per step (K+1,): ``e^T P_pos^-1 e`` with ``e`` the
    position error and ``P_pos`` the position block of ``P_{k|k}`` (chi-square, 2 dof,
    for a consistent filter)."""
    e = run.estimate[:, [0, 2]] - run.truth[:, [0, 2]]
    P = run.covariance[:, [0, 2]][:, :, [0, 2]]
    return np.einsum("ki,ki->k", e, np.linalg.solve(P, e[:, :, None])[:, :, 0])


def run_rows(run, horizon: int | None = None) -> list[dict]:
    """One row per measurement time k = 0..K of ``run``, with the columns of ``COLUMNS``.

    Row k carries the error of ``x_{k|k}`` and the plan made at step k (the
    last row has no plan: its plan fields are empty).  Clearances are the
    least over platforms, to the true target and to ``x_{k|k-1}``; ``nees`` is
    the position NEES of ``x_{k|k}`` (``position_nees``).
    """
    true_c = run.clearance_true_m().min(axis=1).tolist()
    est_c = run.clearance_est_m().min(axis=1).tolist()
    K = run.steps
    # plain Python numbers (tolist) make the rows cheap; repr is the same as numpy's
    sq_err, mse, nees = run.sq_err.tolist(), run.mse_filter.tolist(), position_nees(run).tolist()
    crlb, bound, plan_time = run.crlb.tolist(), run.bound.tolist(), run.plan_time_s.tolist()
    intervened = (run.rotated | run.clamped | run.recovered).sum(axis=1).tolist()
    violated = run.violated.sum(axis=1).tolist()
    h = "" if horizon is None else horizon
    rows = []
    for k in range(K + 1):
        planned = k < K
        rows.append({
            "scenario": run.scenario_name, "planner": run.planner_name,
            "horizon": h, "seed": run.seed, "step": k,
            "sq_err": sq_err[k], "mse_filter": mse[k], "crlb": crlb[k], "bound": bound[k],
            "plan_time_s": plan_time[k] if planned else "",
            "status": run.statuses[k] if planned else "",
            "intervened": intervened[k] if planned else "",
            "violated": violated[k] if planned else "",
            "min_clearance_m": true_c[k], "min_clearance_est_m": est_c[k], "nees": nees[k],
        })
    return rows


def _text(v):
    return repr(float(v)) if isinstance(v, (float, np.floating)) else v


def csv_text(rows: list[dict]) -> str:
    """The rows as CSV text with a header, floats in full precision (``repr``)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows([[_text(row.get(c, "")) for c in COLUMNS] for row in rows])
    return buf.getvalue()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
