"""``aoa-compare bench frameworks``: one row per backend and configuration, the same rows
in its Markdown table and its CSV, feasible plans from the constrained solvers; the
warm-up rule (the cold step apart, the budget buying warm steps after it, the mean over
every step) and the growth from warm medians and from means; bad input is one line and
status 2."""

import csv
import math

import numpy as np
import pytest

from compare.cli import main
from compare.bench.frameworks import COLUMNS, bench_frameworks
from compare.bench.growth import growth_exponents
from compare.bench.steps import MIN_WARM_STEPS, step_summary, time_in_order


def test_rows_table_and_csv_agree(tmp_path, capsys):
    rows = bench_frameworks(counts=(3,), horizons=(2,), steps=6, out=tmp_path, only=["ipopt", "qp 1 it"])
    labels = [r["backend"] for r in rows]
    assert labels == ["nlp ipopt", "nlp ipopt default (auto)", "nlp ipopt multiple", "convex qp 1 it clarabel",
                      "convex qp 1 it cvxpy+clarabel", "convex qp 1 it cvxpy+scs", "convex qp 1 it clarabel lifted"]
    with open(tmp_path / "frameworks.csv") as f:
        written = list(csv.DictReader(f))
    assert [r["backend"] for r in written] == labels and list(written[0]) == list(COLUMNS)
    table = (tmp_path / "frameworks.md").read_text().split("\n\n")[0].splitlines()
    assert len(table) == 2 + len(rows) and all(label in line for label, line in zip(labels, table[2:]))
    assert (tmp_path / "frameworks.png").stat().st_size > 0
    for r, w in zip(rows, written):
        assert r["steps"] == 6 and r["fallbacks"] == 0
        # the cold step apart, the warm median over the five steps after it, the mean over all six
        t = r["times_ms"]
        assert len(t) == 6 and r["cold_ms"] == t[0] and r["median_ms"] == pytest.approx(np.median(t[1:]))
        assert r["mean_ms"] == pytest.approx(sum(t) / 6)
        assert float(w["cold_ms"]) == pytest.approx(r["cold_ms"]) and float(w["mean_ms"]) == pytest.approx(r["mean_ms"])
        assert abs(r["ours"] + r["casadi"] + r["modelling"] + r["solver"] - 1.0) < 1e-9
        assert r["max_violation"] <= 1e-6  # constraints inside the problem: plans keep them
    ipopt, default, multiple, clarabel, cvxpy = rows[:5]
    assert default["gap_median"] == ipopt["gap_median"]  # at H = 2 the default is single shooting
    assert ipopt["gap_median"] >= 0.0  # the best converged objective is at most IPOPT's own
    # the two transcriptions of one problem, both converged: the same optimum
    assert abs(multiple["gap_median"] - ipopt["gap_median"]) <= 1e-5
    # the two Clarabel backends make the same plans, to the solver's tolerance
    assert clarabel["gap_median"] == pytest.approx(cvxpy["gap_median"], abs=1e-8)
    assert clarabel["gap_p95"] == pytest.approx(cvxpy["gap_p95"], abs=1e-8)


@pytest.mark.parametrize("argv, words", [
    (["--horizons", "0"], "at least 1"),
    (["--only", "no-such-backend"], "no backend matches"),
    (["--platforms", "x"], "--platforms"),
    (["--replay", "convex"], "--replay"),
])
def test_bad_input_is_one_line_status_2(argv, words, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["bench", "frameworks", *argv, "--steps", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists()


def test_replay_of_the_nlp_closed_loop(tmp_path):
    """``replay="nlp"``: the requests are the default nlp planner's own closed loop, so the
    default backend at the same horizon replans its own flown plan (the same optimum as the
    other transcription) and the written table says which closed loop was replayed."""
    rows = bench_frameworks(counts=(1,), horizons=(3,), steps=4, out=tmp_path, only=["nlp ipopt"], replay="nlp")
    assert {r["replay"] for r in rows} == {"nlp"} and all(r["fallbacks"] == 0 for r in rows)
    assert abs(rows[2]["gap_median"] - rows[0]["gap_median"]) <= 1e-5  # multiple beside single
    assert "Requests replayed: the closed loop of nlp" in (tmp_path / "frameworks.md").read_text()


def _row(backend, n, h, times_ms) -> dict:
    return {"backend": backend, "N": n, "H": h, **step_summary(np.asarray(times_ms) / 1e3), "times_ms": times_ms}


def test_growth_exponents_from_warm_medians_and_from_means():
    """Warm steps made to grow as H^2 N^3 and cold steps as H N (independent power laws):
    the exponents from the warm medians are 2 and 3; those from the means are the slopes
    of the means worked out here, over the steps both cells ran (a cell cut to three steps
    is compared over the other's first three, and has no warm median to compare)."""
    def times(n, h, steps=30):
        return [1000.0 * h * n] + [float(h**2 * n**3)] * (steps - 1)

    rows = [_row("b", n, h, times(n, h, 3 if (n, h) == (3, 40) else 30)) for n in (3, 10) for h in (10, 40)]
    rows += [_row("c", 3, h, [7.0 * h] * 6) for h in (5, 20)]
    growth = {(g["backend"], g["in"], g["at"]): g for g in growth_exponents(rows)}

    def mean(n, h, k):
        return (1000.0 * h * n + (k - 1) * h**2 * n**3) / k

    full = growth[("b", "H", "N = 10")]
    assert full["median_exponent"] == pytest.approx(2.0) and full["mean_steps"] == 30
    assert full["mean_exponent"] == pytest.approx(math.log(mean(10, 40, 30) / mean(10, 10, 30)) / math.log(4))
    cut = growth[("b", "H", "N = 3")]
    assert math.isnan(cut["median_exponent"]) and cut["mean_steps"] == 3
    assert cut["mean_exponent"] == pytest.approx(math.log(mean(3, 40, 3) / mean(3, 10, 3)) / math.log(4))
    in_n = growth[("b", "N", "H = 10")]
    assert in_n["median_exponent"] == pytest.approx(3.0)
    assert in_n["mean_exponent"] == pytest.approx(math.log(mean(10, 10, 30) / mean(3, 10, 30)) / math.log(10 / 3))
    c = growth[("c", "H", "N = 3")]  # a grid without H = 40: its two largest horizons
    assert (c["from"], c["to"]) == (5, 20) and c["median_exponent"] == pytest.approx(1.0)
    assert c["mean_exponent"] == pytest.approx(1.0)


class _Clock:
    """A clock that a planner stub advances by each request's cost (s)."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class _Stub:
    def __init__(self, clock):
        self.clock = clock

    def plan(self, cost_s):
        self.clock.now += cost_s
        return cost_s


def _in_order(costs, budget_s):
    clock = _Clock()
    return time_in_order(_Stub(clock), costs, budget_s, clock=clock)[0]


def test_the_budget_buys_warm_steps_after_the_cold_one():
    """A 5 s cold step and 1 s warm steps with a 5.5 s budget: the cold step is not charged
    to the budget, so six warm steps run (the one that passes it kept; charged with the
    cold step it would have stopped after one warm step); with a budget shorter than the cold step,
    the cold step runs alone; without one, every request."""
    costs = [5.0] + [1.0] * 9
    assert _in_order(costs, 5.5) == [5.0] + [1.0] * 6
    assert _in_order(costs, 4.99) == [5.0]
    assert _in_order([0.5, 1.0, 1.0, 1.0], 0.9) == [0.5, 1.0]
    assert _in_order(costs, float("inf")) == costs


def test_the_cold_step_apart_and_the_mean_over_every_step():
    """Worked by hand: steps of 5, 1, 2, 3, 4, 100 s: cold 5 s, the warm median 3 s (of
    1, 2, 3, 4, 100), the mean 115/6 s, the 95th percentile (linear) 5 + 0.75 * 95 s;
    with fewer warm steps than the minimum the median is left out, the mean is not."""
    s = step_summary([5.0, 1.0, 2.0, 3.0, 4.0, 100.0])
    assert (s["cold_ms"], s["median_ms"], s["steps"]) == (5000.0, 3000.0, 6)
    assert s["mean_ms"] == pytest.approx(1e3 * 115 / 6) and s["p95_ms"] == pytest.approx(1e3 * (5 + 0.75 * 95))
    assert MIN_WARM_STEPS == 5  # the minimum the row above just meets
    short = step_summary([5.0, 1.0, 2.0, 3.0])
    assert math.isnan(short["median_ms"]) and short["mean_ms"] == pytest.approx(1e3 * 11 / 4)


def test_the_in_order_planner_bench_reports_the_cold_step_apart():
    """``bench nlp`` meets its requests in order: its rows carry the cold step, the mean,
    and no warm median over too few warm steps."""
    from compare.bench.planners import bench_nlp

    (row,) = bench_nlp(counts=(1,), horizons=(1,), solvers=("sqp",), steps=MIN_WARM_STEPS)
    assert math.isnan(row["median_ms"]) and 0 < row["cold_ms"] <= row["max_ms"]
    assert 0 < row["mean_ms"] <= row["max_ms"]


@pytest.fixture
def no_work(monkeypatch):
    """Any benchmark work started is a failure: the refusal comes first."""
    def started(*args, **kwargs):
        raise AssertionError("the benchmark started")

    for name in ("compare.bench.frameworks.run_backend", "compare.bench.frameworks.replayed_requests",
                 "compare.bench.planners.bench_planner"):
        monkeypatch.setattr(name, started)


@pytest.mark.parametrize("argv, flag", [
    (["frameworks", "--platforms", ""], "--platforms"),
    (["frameworks", "--horizons", ""], "--horizons"),
    (["frameworks", "--horizons", " , "], "--horizons"),
    (["greedy", "--platforms", ""], "--platforms"),
])
def test_an_empty_list_is_refused_not_the_default_grid(argv, flag, tmp_path, no_work, capsys):
    out = tmp_path / "out"
    assert main(["bench", *argv, "--steps", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and "empty" in err, err
    assert not out.exists()


@pytest.mark.parametrize("field", ["counts", "horizons"])
def test_an_empty_grid_in_python_is_one_line(field):
    from models import InputError

    with pytest.raises(InputError, match="at least one value"):
        bench_frameworks(**{field: ()}, steps=2, only=["sqp"])


def test_fatrop_only_when_asked():
    """FATROP's restoration phase can loop without end (an upstream bug seen on
    single-platform requests), so the default run leaves it out; ``fatrop=True`` adds it."""
    from compare.bench.frameworks import backends

    def solvers(**kwargs):
        return {options.get("solver") for _, _, options, _ in backends(**kwargs)}

    assert "fatrop" not in solvers() and "fatrop" in solvers(fatrop=True)
