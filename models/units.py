"""Unit suffixes of the input files: a field whose name ends in a unit may be given in
another unit by changing the suffix (``d_min_km = 0.5`` for ``d_min_m``); the
conversion to SI happens once, at load time."""

from __future__ import annotations

import math

import numpy as np

from .errors import ScenarioError

UNITS = {
    "length": {"m": 1.0, "km": 1e3},
    "area": {"m2": 1.0, "km2": 1e6},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "time": {"s": 1.0, "ms": 1e-3, "min": 60.0},
    "speed": {"mps": 1.0, "kmps": 1e3, "kmh": 1.0 / 3.6},
}


def convert_units(table: dict, known: set, unit_fields: dict, prefix: str = "") -> dict:
    """Map a table's keys to canonical fields (``unit_fields``: canonical name -> (base
    name, dimension)), multiplying by the unit factor once; an unknown key or suffix is
    a ``ScenarioError`` naming ``prefix + key``."""
    by_base = {base: (canon, dim) for canon, (base, dim) in unit_fields.items()}
    out: dict = {}
    for key, value in table.items():
        canon, factor = _resolve_key(key, known, by_base, prefix)
        if canon in out:
            raise ScenarioError(prefix + key, f"gives {prefix + canon} a second time")
        out[canon] = value if factor == 1.0 else _scale(value, factor, prefix + key)
    return out


def _resolve_key(key: str, known: set, by_base: dict, prefix: str):
    if key in known:
        return key, 1.0
    for base, (canon, dim) in by_base.items():
        if key.startswith(base + "_"):
            suffix = key[len(base) + 1:]
            if suffix in UNITS[dim]:
                return canon, UNITS[dim][suffix]
            raise ScenarioError(prefix + key, f"unknown unit suffix '{suffix}' for {prefix + canon} "
                                f"(use one of: {', '.join(UNITS[dim])})")
    raise ScenarioError(prefix + key, "unknown key")


def _scale(value, factor: float, key: str):
    problem = number_array_problem(value)
    if problem:
        raise ScenarioError(key, problem)
    try:
        with np.errstate(over="ignore"):  # an overflow is an infinity, refused as not finite
            return (np.asarray(value, dtype=float) * factor).tolist()
    except (TypeError, ValueError):
        raise ScenarioError(key, f"must be a number or an array of numbers, got {value!r:.80}") from None


def _is_number(value) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))


def number_array_problem(value) -> str | None:
    """Why ``value`` is not a number or a (nested) array of numbers, or None: an element
    that is text or true/false is named by its place (``element [0][1] is '2' (text)``),
    never converted, as NumPy would (``"2"`` to 2.0, ``true`` to 1.0).  The shape is the
    reader's to check."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "fiu":
            return None
        value = value.tolist()
    stack = [(value, "")]
    while stack:
        node, where = stack.pop()
        if isinstance(node, (list, tuple)):
            stack.extend((child, f"{where}[{i}]") for i, child in reversed(list(enumerate(node))))
        elif not _is_number(node):
            kind = "text" if isinstance(node, str) else "true/false" if isinstance(node, (bool, np.bool_)) \
                else type(node).__name__
            place = f"element {where}" if where else "the value"
            return f"{place} is {node!r:.40} ({kind}), not a number"
    return None
