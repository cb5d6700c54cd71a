"""Fixtures shared by the planner tests."""

import pytest

from compare.bench import replayed_requests
from models import load_scenario


@pytest.fixture(scope="session")
def paper_a():
    return load_scenario("paper-a")


@pytest.fixture(scope="session")
def requests_a(paper_a):
    """The 100 requests of a greedy closed-loop run of paper-a (seed 0), in order."""
    return replayed_requests("greedy", paper_a, steps=100)
