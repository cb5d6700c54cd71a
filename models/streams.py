"""The random streams of a run: each one child of the run's seed sequence, named here
once, so that no two consumers draw from the same seed material."""

from __future__ import annotations

import numpy as np

TRUTH, BEARINGS, ESTIMATOR, PRIOR_MEAN = range(4)  # the child each stream is drawn from


def stream_seed(seed: int, child: int) -> np.random.SeedSequence:
    """Child ``child`` of run ``seed``'s seed sequence: the same as
    ``SeedSequence(seed).spawn(child + 1)[child]``, without spawning the others."""
    return np.random.SeedSequence(int(seed), spawn_key=(child,))
