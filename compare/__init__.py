"""Closed-loop simulation, comparison suites, tables, plots and the ``aoa-compare`` CLI."""

from .simulate import Run, simulate

__all__ = ["Run", "simulate"]
