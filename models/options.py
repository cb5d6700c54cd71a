"""The one options convention of planners and estimators.

An ``Options`` dataclass declares each option once, with its default, what it means
and, for a number, its bounds: ``horizon: int = option(5, "headings planned ahead, H",
at_least=1, at_most=100)``.  ``option_docs`` gives the documentation with the bounds
(``aoa-compare planners`` and ``aoa-compare estimators`` print it), and
``make_options`` is the one check of what a user gave: an unknown key, a value of the
wrong kind for a number, true/false or text option, or a number outside its bounds,
is an ``InputError`` of one line naming the owner, the option and the bound.  Choices
of text and conditions between options are the owner's own ``__post_init__`` checks.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .errors import InputError


def _number(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


@dataclass(frozen=True)
class Bounds:
    """The interval a number option must lie in: from ``lo`` to ``hi`` (infinite for no
    bound), each end included unless ``lo_open`` / ``hi_open``; printed as ``[1, 100]``,
    ``(0, 1e+06]`` or ``(0, inf)``."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def __str__(self) -> str:
        left = "(" if self.lo_open or self.lo == -math.inf else "["
        right = ")" if self.hi_open or self.hi == math.inf else "]"
        return f"{left}{_number(self.lo)}, {_number(self.hi)}{right}"

    def problem(self, value) -> str | None:
        """Why the number ``value`` lies outside, or None (NaN lies outside every interval)."""
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return None if above and below else f"must be in {self}"


def option(default, doc: str, *, at_least=None, above=None, at_most=None, below=None):
    """A dataclass field with its documentation and, for a number, its bounds: at most one
    lower (``at_least`` included, ``above`` excluded) and one upper (``at_most``,
    ``below``), each where a value beyond makes its owner meaningless."""
    if at_least is not None and above is not None or at_most is not None and below is not None:
        raise ValueError("option: give at most one lower bound (at_least or above) and one upper (at_most or below)")
    metadata = {"doc": doc}
    if any(b is not None for b in (at_least, above, at_most, below)):
        lo = next((b for b in (at_least, above) if b is not None), -math.inf)
        hi = next((b for b in (at_most, below) if b is not None), math.inf)
        metadata["bounds"] = Bounds(lo, hi, lo_open=above is not None, hi_open=below is not None)
    return dataclasses.field(default=default, metadata=metadata)


def option_bounds(options_class) -> dict[str, Bounds]:
    """name -> ``Bounds`` of each option of ``options_class`` that declares them."""
    return {f.name: f.metadata["bounds"] for f in dataclasses.fields(options_class) if "bounds" in f.metadata}


def option_docs(options_class) -> dict[str, str]:
    """name -> documentation of each option of ``options_class`` that has one, its bounds
    appended (``...; in [1, 100]``)."""
    out = {}
    for f in dataclasses.fields(options_class):
        if "doc" in f.metadata:
            bounds = f.metadata.get("bounds")
            out[f.name] = f.metadata["doc"] + (f"; in {bounds}" if bounds is not None else "")
    return out


def option_defaults(options_class) -> dict[str, str]:
    """name -> the default of each option of ``options_class``, as ``repr`` text."""
    out = {}
    for f in dataclasses.fields(options_class):
        if f.default is not dataclasses.MISSING:
            out[f.name] = repr(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = repr(f.default_factory())
        else:
            out[f.name] = "(required)"
    return out


def _kind_problem(value, default) -> str | None:
    """What is wrong with ``value`` for an option whose default is ``default``, or None:
    true/false for a bool, a whole number for an int, a finite real for a float, text
    for a str; an option without such a default (None, a tuple) is its owner's to check."""
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "must be true or false"
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be {type(default).__name__}"
        if isinstance(default, int) and not isinstance(value, int):
            return "must be int"
        return None if _finite(value) else "must be finite"
    if isinstance(default, str):
        return None if isinstance(value, str) else "must be text"
    return None


def make_options(owner: str, options_class, given: dict):
    """``options_class(**given)`` after the one check of unknown keys, kinds and bounds
    (a number of an option whose default is None, such as ``max_iter``, is checked
    against its bounds too); ``owner`` ("planner nlp", "estimator ukf") begins the
    one-line ``InputError``."""
    fields = dataclasses.fields(options_class)
    known = [f.name for f in fields]
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise InputError(f"{owner}: unknown option {unknown[0]!r} (options: {', '.join(known) or 'none'})")
    for f in fields:
        if f.name in given:
            value = given[f.name]
            problem = _kind_problem(value, f.default)
            bounds = f.metadata.get("bounds")
            if problem is None and bounds is not None and _is_real(value):
                problem = bounds.problem(value) if _finite(value) else "must be finite"
            if problem:
                raise InputError(f"{owner}: option {f.name} {problem}, got {value!r:.80}")
    return options_class(**given)


def _is_real(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _finite(value) -> bool:
    """Whether the number ``value`` is a finite float (a whole number too large for one,
    as TOML reads ``-o n=999...9``, is not: it would overflow where it is used)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False
