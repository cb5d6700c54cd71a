"""Planner and estimator options bounded where a value makes the planner meaningless:
the bounds declared with each option (``models.options.option``), checked by
``make_options`` in one line naming the option and its bound, and printed by
``aoa-compare planners`` and ``aoa-compare estimators``."""

from __future__ import annotations

import dataclasses
import math

import pytest

from compare.cli import main
from models import InputError, load_scenario
from models.estimators import ESTIMATORS, make_estimator
from models.options import make_options, option, option_bounds
from planners import make_planner, planner_class, planner_names
from cli_errors import one_error_line

BUILT_IN = ["greedy", "nlp", "convex", "lattice", "straight", "orbit", "random"]


def numeric_options(options_class) -> list[str]:
    """The options whose value is a number (their default, or their type, says so)."""
    out = []
    for f in dataclasses.fields(options_class):
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        number = isinstance(f.default, (int, float)) and not isinstance(f.default, bool)
        if number or kind.startswith(("int |", "float |")):
            out.append(f.name)
    return out


@pytest.mark.parametrize("name", BUILT_IN)
def test_every_numeric_planner_option_is_bounded_and_its_default_within(name):
    cls = planner_class(name)
    bounds = option_bounds(cls.Options)
    for field in numeric_options(cls.Options):
        assert field in bounds, f"{name}: option {field} has no bounds"
    for field, bound in bounds.items():
        default = next(f.default for f in dataclasses.fields(cls.Options) if f.name == field)
        assert default is None or bound.problem(default) is None, (name, field, default)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_every_numeric_estimator_option_is_bounded(name):
    cls = ESTIMATORS[name]
    bounds = option_bounds(cls.Options)
    assert set(numeric_options(cls.Options)) <= set(bounds), name


ISSUE = [  # the values of the issue: each made every plan fall back, exit 0
    ("nlp", {"horizon": 2, "slack_weight": 1e308}, "slack_weight"),
    ("nlp", {"max_iter": 99999999999999999999}, "max_iter"),
    ("convex", {"trust_region_rad": 1e308}, "trust_region_rad"),
    ("convex", {"slack_weight": 1e308}, "slack_weight"),
    ("convex", {"iterations": 10**11}, "iterations"),
    ("lattice", {"grid_deg": 1e-300}, "grid_deg"),  # was a ValueError traceback
    ("lattice", {"max_evaluations": 10**23}, "max_evaluations"),
]


@pytest.mark.parametrize("planner, options, field", ISSUE, ids=[f"{p}-{f}" for p, _, f in ISSUE])
def test_an_option_outside_its_bound_is_one_line(planner, options, field, capsys):
    argv = ["simulate", "paper-a", "--planner", planner, "--steps", "2"]
    for key, value in options.items():
        argv += ["-o", f"{key}={value}"]
    assert main(argv) == 2
    err = one_error_line(capsys, f"planner {planner}", f"option {field}", "must be in")
    bound = option_bounds(planner_class(planner).Options)[field]
    assert str(bound) in err, err


@pytest.mark.parametrize("planner, field", [("convex", "slack_weight"), ("lattice", "max_evaluations"),
                                            ("nlp", "max_time_s")])
def test_a_whole_number_too_large_for_a_float_is_one_line(planner, field, capsys):
    """TOML reads 400 nines as a whole number; it must be refused, not an OverflowError."""
    assert main(["simulate", "paper-a", "--planner", planner, "-o", f"{field}={'9' * 400}", "--steps", "2"]) == 2
    one_error_line(capsys, f"option {field}")


def test_a_suite_planner_option_outside_its_bound_is_refused_at_load(tmp_path, capsys):
    suite = tmp_path / "s.toml"
    suite.write_text('name = "s"\nscenarios = ["paper-a"]\nseeds = "0:1"\nsteps = 2\n'
                     '[[planners]]\nname = "convex"\noptions = { slack_weight = 1e308 }\n')
    assert main(["run", str(suite), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "planners[0]", "slack_weight", "must be in")
    assert not (tmp_path / "o").exists()


def test_values_on_the_bounds_are_accepted():
    for name in BUILT_IN:
        cls = planner_class(name)
        for field, bound in option_bounds(cls.Options).items():
            for value in (bound.lo, bound.hi):
                if math.isfinite(value) and bound.problem(value) is None:
                    make_options(f"planner {name}", cls.Options, {field: value})


def test_the_bounds_mechanism():
    @dataclasses.dataclass(frozen=True)
    class Options:
        count: int = option(3, "a count", at_least=1, at_most=10)
        weight: float = option(1.0, "a weight", above=0.0, at_most=1e6)
        cap: float | None = option(None, "a cap", above=0.0)
        name: str = option("x", "a name")

    bounds = option_bounds(Options)
    assert set(bounds) == {"count", "weight", "cap"}
    assert str(bounds["count"]) == "[1, 10]" and str(bounds["weight"]) == "(0, 1e+06]"
    assert str(bounds["cap"]) == "(0, inf)"
    assert make_options("planner toy", Options, {"count": 10, "weight": 1e6, "cap": 1e-9}).count == 10
    for given, words in [({"count": 0}, "count must be in [1, 10], got 0"),
                         ({"count": 11}, "count must be in [1, 10], got 11"),
                         ({"weight": 0.0}, "weight must be in (0, 1e+06], got 0.0"),
                         ({"weight": 1e308}, "weight must be in (0, 1e+06]"),
                         ({"cap": -1.0}, "cap must be in (0, inf)")]:
        with pytest.raises(InputError, match=r"^planner toy: option " + words.replace("[", r"\[").replace(
                "(", r"\(").replace(")", r"\)").replace("+", r"\+")):
            make_options("planner toy", Options, given)
    with pytest.raises(ValueError):  # a bound is declared once, on one side each
        option(1, "x", at_least=0, above=0)


def test_the_listings_print_the_bounds(capsys):
    assert main(["planners"]) == 0
    out = capsys.readouterr().out
    assert "slack_weight: " in out and str(option_bounds(planner_class("nlp").Options)["slack_weight"]) in out
    assert str(option_bounds(planner_class("lattice").Options)["max_evaluations"]) in out
    assert main(["estimators"]) == 0
    out = capsys.readouterr().out
    assert "alpha" in out and str(option_bounds(ESTIMATORS["ukf"].Options)["alpha"]) in out


@pytest.mark.parametrize("estimator, options, field", [("ukf", {"alpha": 1e300}, "alpha"),
                                                        ("rp-ekf", {"components": 65}, "components"),
                                                        ("rp-ekf", {"spread_sd": 1e-300}, "spread_sd")])
def test_estimator_bounds_are_the_same_mechanism(estimator, options, field):
    with pytest.raises(InputError, match=rf"estimator {estimator}: option {field} must be in"):
        make_estimator(estimator, load_scenario("paper-a"), **options)


def test_planners_still_take_their_defaults():
    for name in planner_names():
        if name in BUILT_IN:
            make_planner(name)
