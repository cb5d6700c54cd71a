"""Fixtures shared by the planner and report tests."""

import pytest

from compare.testing import replayed_requests
from models import load_scenario


@pytest.fixture(scope="session")
def paper_a():
    return load_scenario("paper-a")


@pytest.fixture(scope="session")
def requests_a(paper_a):
    """The 100 requests of a greedy closed-loop run of paper-a (seed 0), in order."""
    return replayed_requests("greedy", paper_a, steps=100)


REPORT_SUITE = """name = "report-tiny"
description = "greedy, orbit and nlp at H = 1, 2 on paper-a"
scenarios = ["paper-a"]
seeds = "0:2"
steps = 4
horizons = [1, 2]

[[planners]]
name = "greedy"

[[planners]]
name = "orbit"

[[planners]]
name = "nlp"
"""


@pytest.fixture(scope="session")
def report_store(tmp_path_factory):
    """A finished store of a tiny suite for the report tests (2 seeds, 4 steps): the
    suite file and the results folder, which the tests copy before they change it."""
    from compare.cli import main

    folder = tmp_path_factory.mktemp("report")
    suite = folder / "report-tiny.toml"
    suite.write_text(REPORT_SUITE)
    out = folder / "store"
    assert main(["run", str(suite), "--out", str(out)]) == 0
    return suite, out
