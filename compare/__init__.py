"""Closed-loop simulation, comparison suites, tables, plots and the ``aoa-compare`` CLI.

The loop, the suite and the store are at the top; running a suite is ``compare.run``,
reading and presenting a store ``compare.report``, the benchmarks ``compare.bench``
(docs/architecture.md draws the tree)."""

from .simulate import Run, simulate

__all__ = ["Run", "simulate"]
