"""``aoa-compare bench frameworks``: one row per backend and configuration, the same rows
in its Markdown table and its CSV, feasible plans from the constrained solvers; bad
input is one line and status 2."""

import csv

import pytest

from compare.cli import main
from compare.bench.frameworks import COLUMNS, bench_frameworks


def test_rows_table_and_csv_agree(tmp_path, capsys):
    rows = bench_frameworks(counts=(3,), horizons=(2,), steps=6, out=tmp_path, only=["ipopt", "qp 1 it"])
    labels = [r["backend"] for r in rows]
    assert labels == ["nlp ipopt", "nlp ipopt default (auto)", "nlp ipopt multiple", "convex qp 1 it clarabel",
                      "convex qp 1 it cvxpy+clarabel", "convex qp 1 it cvxpy+scs"]
    with open(tmp_path / "frameworks.csv") as f:
        written = list(csv.DictReader(f))
    assert [r["backend"] for r in written] == labels and list(written[0]) == list(COLUMNS)
    table = (tmp_path / "frameworks.md").read_text().split("\n\n")[0].splitlines()
    assert len(table) == 2 + len(rows) and all(label in line for label, line in zip(labels, table[2:]))
    assert (tmp_path / "frameworks.png").stat().st_size > 0
    for r in rows:
        assert r["steps"] == 6 and r["fallbacks"] == 0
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


def test_growth_exponents_are_the_log_log_slopes():
    """Times made to grow as H^2 N^3 (an independent power law) give exponents 2 and 3;
    a grid without H = 40 falls back on its two largest horizons."""
    from compare.bench.frameworks import growth_exponents

    rows = [{"backend": "b", "N": n, "H": h, "median_ms": 0.5 * h**2 * n**3} for n in (1, 3, 10) for h in (5, 10, 40)]
    rows += [{"backend": "c", "N": 3, "H": h, "median_ms": 7.0 * h} for h in (5, 20)]
    growth = {(g["backend"], g["in"], g["at"]): g for g in growth_exponents(rows)}
    assert growth[("b", "H", "N = 3")]["exponent"] == pytest.approx(2.0)
    assert growth[("b", "N", "H = 40")]["exponent"] == pytest.approx(3.0)
    assert (growth[("b", "N", "H = 5")]["from"], growth[("b", "N", "H = 5")]["to"]) == (3, 10)
    c = growth[("c", "H", "N = 3")]
    assert (c["from"], c["to"]) == (5, 20) and c["exponent"] == pytest.approx(1.0)


def test_fatrop_only_when_asked():
    """FATROP's restoration phase can loop without end (an upstream bug seen on
    single-platform requests), so the default run leaves it out; ``fatrop=True`` adds it."""
    from compare.bench.frameworks import backends

    def solvers(**kwargs):
        return {options.get("solver") for _, _, options, _ in backends(**kwargs)}

    assert "fatrop" not in solvers() and "fatrop" in solvers(fatrop=True)
