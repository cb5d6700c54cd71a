"""A start for IPOPT where a warm start is far from the optimum: a run's first step, and a
step after the estimate has jumped.  A coarse search over turn-and-hold plans, platform by
platform, on the problem's own exact merit (``HorizonNLP.merit_function``).

Why: on those steps the optimum can be another route altogether (on the bench's replayed
requests at N = 10, H = 40, four of the ten platforms turn round), and IPOPT walks there
from the shifted plan or the first guess in 80 to 180 iterations, inertia-corrected at
every one (docs/performance.md).  A plan of the family "turn towards a heading at the full
rate, then hold it" reaches any route's first leg, and the family is small enough to
search: ``directions`` headings a platform, each platform in turn with the others held
(coordinate descent), ``sweeps`` times at most.  Every candidate keeps the turn limit, so
the best one is a feasible start whatever the plan it started from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .heading_plans import clamp_plan

DIRECTIONS = 12  # headings a platform tries, evenly spaced from its last heading
SWEEPS = 2  # passes over the platforms at most (the second stops early when the first found all)


def turn_and_hold(last_rad: float, target_rad: float, horizon: int, rate_rad: float) -> np.ndarray:
    """The headings (H,) of one platform that turn from ``last_rad`` towards ``target_rad``
    the shorter way round at ``rate_rad`` a step, then hold it (unwrapped from ``last_rad``)."""
    turn = (target_rad - last_rad + np.pi) % (2.0 * np.pi) - np.pi
    return last_rad + np.sign(turn) * np.minimum(np.arange(1, horizon + 1) * rate_rad, abs(turn))


@dataclass(frozen=True)
class SearchResult:
    """The searched plan (H, N), its merit and the merit of the plan it started from, and
    how many plans were scored."""

    psi: np.ndarray
    merit: float
    start_merit: float
    evaluations: int


class StartSearch:
    """The search on one ``HorizonNLP``: its merit mapped over the ``directions``
    candidates of one platform, evaluated in one call (a CasADi map, the parameters
    shared).  ``search(psi, last_headings, params, turn_limit_rad)`` returns the best plan
    found from ``psi`` (turn-clamped first).  Holds CasADi buffers: one per problem and
    thread, as the problem is."""

    def __init__(self, nlp, directions: int = DIRECTIONS, sweeps: int = SWEEPS):
        import casadi as ca

        self.directions, self.sweeps = directions, sweeps
        self.horizon, self.n_platforms = nlp.spec.horizon, nlp.spec.n_platforms
        merit = nlp.merit_function
        args = merit.mx_in()
        single = ca.Function("merit_value", args, [merit(*args)[0]])
        self._one = single
        self._many = single.map(directions, [False, True], [False])  # the parameters shared

    def merit(self, psi: np.ndarray, params: np.ndarray) -> float:
        """The exact merit of the plan ``psi`` (H, N)."""
        return float(self._one(np.ravel(psi), params))

    def search(self, psi: np.ndarray, last_headings: np.ndarray, params: np.ndarray,
               turn_limit_rad: float) -> SearchResult:
        """Coordinate descent from ``psi`` turn-clamped: for each platform in turn, the best
        of its ``directions`` turn-and-hold plans (the others held) replaces its headings
        where it lowers the merit; at most ``sweeps`` passes, stopping after one that
        changed nothing."""
        H, N, M = self.horizon, self.n_platforms, self.directions
        best = clamp_plan(psi, last_headings, turn_limit_rad)
        start = best_merit = self.merit(best, params)
        evaluations = 1
        targets = 2.0 * np.pi * np.arange(M) / M
        for _ in range(self.sweeps):
            changed = False
            for i in range(N):
                candidates = np.repeat(best[None], M, axis=0)  # (M, H, N)
                for m in range(M):
                    candidates[m, :, i] = turn_and_hold(last_headings[i], last_headings[i] + targets[m], H,
                                                        turn_limit_rad)
                values = self._many(candidates.reshape(M, H * N).T, params).full().ravel()
                evaluations += M
                m = int(np.argmin(values))
                if values[m] < best_merit:
                    best, best_merit, changed = candidates[m], float(values[m]), True
            if not changed:
                break
        return SearchResult(best, best_merit, start, evaluations)
