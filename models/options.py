"""The one options convention of planners and estimators.

An ``Options`` dataclass declares each option once, with its default and what it
means: ``horizon: int = option(5, "headings planned ahead, H")``.  ``option_docs``
gives the documentation (``aoa-compare planners`` and ``aoa-compare estimators``
print it), and ``make_options`` is the one check of what a user gave: an unknown
key, or a value of the wrong kind for a number, true/false or text option, is an
``InputError`` of one line naming the owner.  Ranges and choices are the owner's
own ``__post_init__`` checks.
"""

from __future__ import annotations

import dataclasses
import math

from .errors import InputError


def option(default, doc: str):
    """A dataclass field with its documentation."""
    return dataclasses.field(default=default, metadata={"doc": doc})


def option_docs(options_class) -> dict[str, str]:
    """name -> documentation of each option of ``options_class`` that has one."""
    return {f.name: f.metadata["doc"] for f in dataclasses.fields(options_class) if "doc" in f.metadata}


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
        return None if math.isfinite(value) else "must be finite"
    if isinstance(default, str):
        return None if isinstance(value, str) else "must be text"
    return None


def make_options(owner: str, options_class, given: dict):
    """``options_class(**given)`` after the one check of unknown keys and kinds; ``owner``
    ("planner nlp", "estimator ukf") begins the one-line ``InputError``."""
    fields = dataclasses.fields(options_class)
    known = [f.name for f in fields]
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise InputError(f"{owner}: unknown option {unknown[0]!r} (options: {', '.join(known) or 'none'})")
    for f in fields:
        if f.name in given:
            problem = _kind_problem(given[f.name], f.default)
            if problem:
                raise InputError(f"{owner}: option {f.name} {problem}, got {given[f.name]!r}")
    return options_class(**given)
