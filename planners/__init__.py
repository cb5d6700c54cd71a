"""Planners behind one small interface, found by name through one registry.

``planners`` imports ``models`` only, never ``compare``.
"""

from .base import FAILED, FALLBACK, INACCURATE, OK, STATUSES, Plan, Planner, PlanRequest, plan_request
from .registry import ENTRY_POINT_GROUP, make_planner, planner_class, planner_names

__all__ = [
    "ENTRY_POINT_GROUP",
    "FAILED",
    "FALLBACK",
    "INACCURATE",
    "OK",
    "STATUSES",
    "Plan",
    "PlanRequest",
    "Planner",
    "make_planner",
    "plan_request",
    "planner_class",
    "planner_names",
]
