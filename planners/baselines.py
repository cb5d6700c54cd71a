"""Baseline planners: what no optimisation, a textbook geometry, exhaustive search
and chance give, registered like any other planner.

- ``straight``: every platform flies at the current estimate.
- ``orbit``: close in, then circle the estimate just outside d_min, the
  platforms spread evenly in angle.
- ``lattice`` (``planners.lattice``): exhaustive search of a heading lattice on the
  shared cost model (horizons 1 and 2), an optimality reference for small problems.
- ``random``: a seeded random heading within the turn limit.

The simulator applies the shared safety layer to all of them, as to every planner.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from models.bearings import wrap_angle
from models.safety import CLEARANCE_RTOL, clear_arc

from .base import OK, Plan, Planner, PlanRequest, option


def _bearing_from(center_m, positions_m) -> np.ndarray:
    d = np.asarray(positions_m, dtype=float) - np.asarray(center_m, dtype=float)
    return np.arctan2(d[:, 1], d[:, 0])


# ---------------------------------------------------------------- straight


class StraightPlanner(Planner):
    """Each platform heads straight at the current estimate ``x_{k|k}`` (the
    posterior position): the usual "no optimisation" baseline.  Close to the
    target the safety layer turns it away from the d_min circle.  A platform
    exactly on the estimate keeps its heading.
    """

    name = "straight"
    description = "fly straight at the current target estimate (no optimisation)"
    threat_models = ()  # it never looks at the threats

    @dataclass(frozen=True)
    class Options:
        pass

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        to_target = request.posterior.position - request.positions_m
        headings = np.arctan2(to_target[:, 1], to_target[:, 0])
        on_it = ~to_target.any(axis=1)
        headings = np.where(on_it, request.headings_rad, headings)
        return Plan(headings, OK, solve_time_s=time.perf_counter() - start)


# ---------------------------------------------------------------- orbit

LOOKAHEAD_RAD = math.radians(30.0)  # the chased point leads the platform's slot by this angle ...
MIN_LEAD_RAD = math.radians(10.0)  # ... and the platform itself by at least this (never turn back)
MAX_LEAD_RAD = math.radians(150.0)  # ... and by at most this (never aim through the target)
FAR_FRACTION = 0.6  # far out, the chased point lies on a circle of this fraction of the platform's range


def slot_spacing(n_platforms: int) -> float:
    """Angle between neighbouring slots around the target.

    ``2 pi / N`` for N >= 3 and ``pi / 2`` for N = 2: either makes
    ``sum_i exp(2j theta_i) = 0``, the condition for the optimal bearings-only
    geometry of N sensors at equal range (Dogancay & Hmam 2008); ``2 pi / N``
    also spreads the platforms all round (for N = 2 it would put them on one
    line through the target, the worst geometry).  0 for one platform.
    """
    if n_platforms >= 3:
        return 2.0 * math.pi / n_platforms
    return math.pi / 2.0 if n_platforms == 2 else 0.0


class OrbitPlanner(Planner):
    """Close in, then circle the predicted target position ``x_{k+1|k}`` at radius
    ``R = d_min (1 + margin)``, the platforms held in evenly spaced slots
    (``slot_spacing``).

    Slots: at the first step after ``reset`` each platform is given a slot in
    its own cyclic order around the estimate (so no two paths need to cross);
    the assignment is kept for the run.  The slot pattern's phase is the
    circular mean of the platforms' angles less their slot offsets, so it turns
    with the platforms, at the angular speed ``v / R`` a platform holds on the
    circle.  Guidance is carrot chasing: each platform heads for a point on a
    circle around the estimate that leads its slot by ``LOOKAHEAD_RAD`` (clipped
    to lead the platform itself by 10 to 150 degrees).  Far out the chased
    circle has ``FAR_FRACTION`` of the platform's range, so it spirals in
    towards its slot's side of the target; on the circle it follows the circle.
    A platform ahead of its slot chases a point on a wider circle (up to
    ``2 R`` when a whole slot ahead), which slows its angular rate until the
    others catch up; one behind chases the ``R`` circle from inside it, which
    is faster.  The chords cut inside ``R``, so in practice the platforms ride
    between d_min and R, the safety layer holding them off d_min.  Threats are
    ignored; clearance is the safety layer's.  On ``paper-a`` the three
    platforms start bunched on one side and are about 120 degrees apart after
    some 150-200 steps.
    """

    name = "orbit"
    description = "close in, then circle the estimate just outside d_min, platforms evenly spaced in angle"
    threat_models = ()  # threats are ignored

    @dataclass(frozen=True)
    class Options:
        margin: float = option(0.1, "orbit radius R = d_min (1 + margin)", at_least=0.0, at_most=10.0)
        clockwise: bool = option(False, "direction of the orbit")

    _ranks = None

    def reset(self, scenario, seed: int = 0) -> None:
        self._ranks = None

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        s = request.scenario
        n = s.n_platforms
        center = request.predicted.position
        radius = s.d_min_m * (1.0 + self.options.margin)
        sense = -1.0 if self.options.clockwise else 1.0
        beta = _bearing_from(center, request.positions_m)  # angle of each platform around the estimate
        if self._ranks is None or len(self._ranks) != n:
            self._ranks = np.argsort(np.argsort(beta, kind="stable"), kind="stable")  # cyclic order
        spacing = slot_spacing(n)
        offsets = spacing * self._ranks
        phase = np.angle(np.exp(1j * (beta - offsets)).sum())  # the pattern follows the platforms
        slot = phase + offsets
        ahead = sense * wrap_angle(beta - slot)  # > 0: ahead of the slot in the direction of flight
        chase = beta + sense * np.clip(LOOKAHEAD_RAD - ahead, MIN_LEAD_RAD, MAX_LEAD_RAD)
        widen = np.clip(ahead / spacing, 0.0, 1.0) if spacing else np.zeros(n)
        distance = np.hypot(*(request.positions_m - center).T)
        chase_radius = np.maximum(radius * (1.0 + widen), FAR_FRACTION * distance)  # spiral in from far out
        target = center + chase_radius[:, None] * np.stack([np.cos(chase), np.sin(chase)], axis=1)
        d = target - request.positions_m
        headings = np.arctan2(d[:, 1], d[:, 0])
        return Plan(headings, OK, solve_time_s=time.perf_counter() - start,
                    diagnostics={"slot_rad": wrap_angle(slot), "ahead_rad": ahead})


# ---------------------------------------------------------------- random


class RandomPlanner(Planner):
    """A heading drawn uniformly at random within the turn limit of the last one,
    to show what chance gives.

    With ``keep_clear`` (default) the draw is uniform over the turn-feasible
    headings whose next position stays outside the d_min circle around
    ``x_{k+1|k}``, where there are any (else over the whole turn range, and the
    safety layer does what it can).  One uniform number per platform per step
    from a NumPy Generator seeded by ``reset(scenario, seed)``, so a seed fixes
    the run exactly.
    """

    name = "random"
    description = "a seeded random heading within the turn limit (what chance gives)"
    threat_models = ()  # the draw never looks at the threats

    @dataclass(frozen=True)
    class Options:
        keep_clear: bool = option(True, "draw only among headings that keep d_min, where there are any")

    def __init__(self, **options):
        super().__init__(**options)
        self._rng = np.random.default_rng(0)

    def reset(self, scenario, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        s = request.scenario
        u = self._rng.random(s.n_platforms)
        phi = s.max_turn_rad
        turns = phi * (2.0 * u - 1.0)
        if self.options.keep_clear:
            center = request.predicted.position
            step_m = s.speed_mps * s.dt_s
            away, half = clear_arc(request.positions_m, center, s.d_min_m * (1.0 + CLEARANCE_RTOL), step_m)
            for i in range(s.n_platforms):
                pieces = _clear_turns(wrap_angle(away[i] - request.headings_rad[i]), half[i], phi)
                if pieces:
                    turns[i] = _uniform_on(pieces, u[i])
        return Plan(wrap_angle(request.headings_rad + turns), OK, solve_time_s=time.perf_counter() - start)


def _clear_turns(away_rel: float, half: float, phi: float) -> list[tuple[float, float]]:
    """The turns ``t`` in ``[-phi, phi]`` with ``|wrap(t - away_rel)| <= half``, as intervals."""
    if np.isnan(half):
        return []
    if half >= math.pi:
        return [(-phi, phi)]
    pieces = []
    for shift in (-2.0 * math.pi, 0.0, 2.0 * math.pi):
        lo, hi = max(away_rel - half + shift, -phi), min(away_rel + half + shift, phi)
        if hi > lo:
            pieces.append((lo, hi))
    return pieces


def _uniform_on(pieces, u: float) -> float:
    """The point at fraction ``u`` of the total length of ``pieces``."""
    lengths = np.array([hi - lo for lo, hi in pieces])
    at = u * lengths.sum()
    for (lo, hi), length in zip(pieces, lengths):
        if at <= length:
            return lo + at
        at -= length
    return pieces[-1][1]
