"""The largest work the toolkit accepts, in one place (documented in docs/scenarios.md).

They keep a typo (``--steps 1000000000000``, ``--seeds 0:100000000``, 20,000
platforms) from ending in an out-of-memory crash or a run that never ends:
anything above them is refused as bad input before any work starts.
"""

from __future__ import annotations

MAX_STEPS = 100_000  # steps of one run (a scenario's `steps`, a suite's, --steps)
MAX_PLATFORMS = 100  # platforms of a scenario
MAX_SEEDS = 100_000  # seeds of one simulate call or one suite
MAX_SEED = 2**63 - 1  # the largest seed (runs.csv stores seeds as 64-bit integers)
MAX_HORIZON = 100  # a planner's horizon H, in steps
MAX_ROWS = 5_000_000  # rows of runs.csv of one suite or simulate call: runs x (steps + 1), ~1.5 GB
MAX_TOML_DEPTH = 16  # nesting of arrays and tables in a scenario or suite file
MAX_TOML_BYTES = 4 * 2**20  # size of a scenario or suite file
MAX_DISTANCE_M = 1e12  # any distance a run can reach (start positions, flown, the target's travel)
MAX_JOBS = 1024  # local worker processes of `run --jobs` (each a Python process of some 100 MB)
MAX_NOISE_SCALE = 1e6  # the bearing-noise multiplier of simulate --noise-scale and a suite's noise_scale
# a planner's heading, |psi| in rad: beyond it a float's spacing exceeds 1e-10 rad, so the
# angle it names (and its cosine and sine) is rounding noise; a plan beyond it has failed
MAX_HEADING_RAD = 1e6


def count_problem(value, maximum: int, minimum: int = 1) -> str | None:
    """Why ``value`` is not a whole number in [minimum, maximum], or None if it is."""
    if isinstance(value, bool) or not isinstance(value, int):
        return f"must be a whole number, got {value!r}"
    if value < minimum:
        return f"must be at least {minimum}, got {value}"
    if value > maximum:
        return f"must be at most {maximum:,}, got {value:,}"
    return None
