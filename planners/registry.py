"""One registry of planners: the built-ins, the ``aoa_pathopt.planners`` entry
points of installed packages, and ``module:Class`` given directly."""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from models import InputError

from .base import Planner

ENTRY_POINT_GROUP = "aoa_pathopt.planners"

BUILTIN = {
    "greedy": "planners.greedy:GreedyPlanner",
}


def _plugins() -> dict[str, str]:
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def planner_names() -> list[str]:
    """Every planner name that ``make_planner`` accepts (``module:Class`` aside)."""
    return sorted(set(BUILTIN) | set(_plugins()))


def planner_class(name: str) -> type[Planner]:
    """The class behind ``name``: a registered name or ``module:Class``."""
    target = BUILTIN.get(name) or _plugins().get(name)
    if target is None and ":" in name:
        target = name
    if target is None:
        raise InputError(f"unknown planner {name!r} (available: {', '.join(planner_names())}, or module:Class)")
    module_name, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise InputError(f"planner {name!r}: cannot load {target}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, Planner)):
        raise InputError(f"planner {name!r}: {target} is not a subclass of planners.Planner")
    return cls


def make_planner(name: str, **options) -> Planner:
    """A new planner by name, with its options (``InputError`` if either is wrong)."""
    return planner_class(name)(**options)
