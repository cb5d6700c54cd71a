"""The command line's argument readers: seeds, steps, options and lists, each one line
and status 2 when wrong (``compare.cli`` and ``compare.commands`` use them)."""

from __future__ import annotations

import argparse

from models import InputError
from models.limits import MAX_STEPS, count_problem
from models.tomlfile import TomlError, parse_toml

from .suite.load import seed_list


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and status 2."""

    def error(self, message):
        raise InputError(f"{message} (see {self.prog} --help)")


def parse_seeds(text: str) -> list[int]:
    """``"0:50"`` (a half-open range), ``"7"`` or ``"1,3,5"`` -> a list of seeds."""
    try:
        return list(seed_list(text))
    except ValueError as exc:
        raise InputError(f"--seeds: {exc}") from None


def check_steps(steps: int | None) -> None:
    """``--steps``: a whole number in [1, MAX_STEPS] (or not given)."""
    if steps is not None and count_problem(steps, MAX_STEPS):
        raise InputError(f"--steps: {count_problem(steps, MAX_STEPS)}")


def parse_options(pairs: list[str], flag: str = "--option") -> dict:
    """``["horizon=5", "solver=ipopt"]`` -> options; values are read as TOML when they can be.
    ``flag`` (``--option``, ``--estimator-option``) names the argument in an error."""
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise InputError(f"{flag}: expected key=value, got {pair!r}")
        try:
            options[key] = parse_toml(f"v = {value}")["v"]
        except TomlError as exc:
            if "nested" in exc.problem:
                raise InputError(f"{flag} {key}: {exc.problem}") from None
            options[key] = value
    return options


def parse_list(text: str | None, flag: str, convert=str) -> list | None:
    if text is None:
        return None
    try:
        values = [convert(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{flag}: cannot read {text!r} (a comma-separated list)") from None
    if not values:
        raise InputError(f"{flag}: empty list {text!r}")
    return values


def check_last(args, steps) -> None:
    if args.last and steps is not None:
        raise InputError("--last: give --steps or --last, not both")

