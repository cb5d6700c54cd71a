"""The steps k a store's tables and figures show, scenario by scenario: by default up
to each scenario's own final step, so that a suite mixing lengths never shows one
scenario at another's step."""

from __future__ import annotations

import pandas as pd

from models import InputError

DEFAULT_STEPS = (50, 100, 200)


def scenario_steps(runs: pd.DataFrame, steps: list[int] | None = None, last: bool = False) -> dict:
    """Scenario -> the steps it is shown at.  By default those of ``DEFAULT_STEPS`` below
    the scenario's own final step, then that final step; with ``last`` its final step
    only; with ``steps``, those of them the scenario has (``steps_notes`` says which are
    left out).  A step no scenario has is one line, an ``InputError``."""
    final = runs.groupby("scenario")["step"].max().astype(int)
    if steps is not None:
        longest = int(final.max())
        for k in steps:
            if k < 0 or k > longest:
                raise InputError(f"--steps: step {k} is outside the runs (steps 0..{longest})")
        return {s: [k for k in steps if k <= K] for s, K in final.items()}
    if last:
        return {s: [K] for s, K in final.items()}
    return {s: [k for k in DEFAULT_STEPS if k < K] + [K] for s, K in final.items()}


def steps_notes(runs: pd.DataFrame, steps: list[int] | None) -> dict:
    """Scenario -> a note on the asked ``steps`` it does not have (no entry where none are left out)."""
    if steps is None:
        return {}
    final = runs.groupby("scenario")["step"].max().astype(int)
    notes = {}
    for s, K in final.items():
        missing = [k for k in steps if k > K]
        if missing:
            notes[s] = (f"step{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))} left out: "
                        f"beyond the scenario's last step ({K})")
    return notes


def choose_steps(runs: pd.DataFrame, steps: list[int] | None, last: bool = False) -> list[int]:
    """Every step shown of some scenario (``scenario_steps``), in order."""
    return sorted({k for ks in scenario_steps(runs, steps, last).values() for k in ks})
