"""The horizon planners on a threaded Dask worker: two runs planning at once in one
process make the runs.csv the serial path makes, to the bit (plan_time_s aside)."""

import csv

import pytest

from compare.cli import main
from compare.results import TIMING_COLUMNS

SUITE = """name = "threaded"
scenarios = ["paper-a", "paper-c"]
seeds = "0:2"
steps = 15
horizons = [1, 3]

[[planners]]
name = "nlp"

[[planners]]
name = "convex"

[[planners]]
name = "convex"
label = "convex-sdp"
options = { model = "sdp", iterations = 1 }
"""


def _rows(path):
    """runs.csv without its wall times, in file order."""
    with open(path) as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


def test_threaded_dask_worker_gives_the_serial_runs_csv(tmp_path):
    distributed = pytest.importorskip("distributed")
    suite = tmp_path / "threaded.toml"
    suite.write_text(SUITE)
    assert main(["run", str(suite), "--out", str(tmp_path / "serial")]) == 0
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        out = tmp_path / "threaded"
        assert main(["run", str(suite), "--out", str(out), "--scheduler", cluster.scheduler_address,
                     "--batch", "1"]) == 0
    serial, threaded = _rows(tmp_path / "serial" / "runs.csv"), _rows(out / "runs.csv")
    assert {r["planner"] for r in serial} >= {"nlp", "convex"}
    assert threaded == serial
