"""Benchmarks (never timed tests): one planning step on replayed closed-loop
requests, the planners against other frameworks, the closed loop's own cost, and
a suite's wall time on one and two worker processes."""
