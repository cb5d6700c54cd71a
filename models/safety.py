"""The shared safety layer of paper section 4.

Every planner's headings pass through ``apply_safety`` before the platforms
move: first the hard-clearance rotation of section 4.1 around the predicted
target position, then the turn-rate clamp of section 4.3, applied last so that
it wins.  That is the ``"paper"`` rule, the default.  The ``"recover"`` rule
adds one step after the clamp (``recover_clearance``).  The ``"viable"`` rule
clamps, then flies a heading only if a backup manoeuvre from where it leads
keeps clearance (``models.viability``).  The radius kept is the scenario's
clearance model's (``models.clearance``: d_min, or a chance margin about the
estimate).  Each intervention is recorded, never hidden.  The kinematics
(``step_positions``, ``rollout_positions``) are ``models.kinematics``'s,
importable from here.

Positions are (..., N, 2) and headings (..., N): leading axes are a batch of
runs in lockstep, each computed exactly as it would be alone.  Centres are
(2,) or broadcast against the positions ((..., 1, 2) for a batch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bearings import wrap_angle
from .clearance import CLEARANCE_RTOL
from .kinematics import rollout_positions, step_positions  # noqa: F401 - re-exported: callers take them from here
from .viability import CORRECTION_Z, Clearance, correction_covariance, viable_headings

PAPER_RULE = "paper"  # section 4 as written: rotate, then clamp (the clamp wins)
RECOVER_RULE = "recover"  # then, where the clamp broke a clearance the turn limit allows, recover it
VIABLE_RULE = "viable"  # clamp, then fly only headings from which a backup manoeuvre keeps clearance
SAFETY_RULES = (PAPER_RULE, RECOVER_RULE, VIABLE_RULE)
# SafetyResult's (and a run's) flags of a heading the safety layer changed
INTERVENTIONS = ("rotated", "clamped", "recovered", "averted")


def _next_distance(positions_m, headings_rad, center_m, step_m: float) -> np.ndarray:
    nxt = step_positions(positions_m, headings_rad, step_m, 1.0) - np.asarray(center_m, dtype=float)
    return np.hypot(nxt[..., 0], nxt[..., 1])


def clear_arc(positions_m, center_m, d_min_m: float, step_m: float):
    """The headings whose next position is outside the ``d_min_m`` circle around
    ``center_m`` form the arc ``|psi - away| <= half``; returns ``(away, half)`` (..., N).

    ``away`` points from the centre through the platform.  ``half`` is ``pi``
    when every heading is clear and NaN when none is.
    """
    d = np.asarray(positions_m, dtype=float) - np.asarray(center_m, dtype=float)
    dist = np.hypot(d[..., 0], d[..., 1])
    away = np.arctan2(d[..., 1], d[..., 0])
    # |d + L u|^2 >= d_min^2  <=>  cos(psi - away) >= rho
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rho = (d_min_m**2 - dist**2 - step_m**2) / (2.0 * step_m * dist)
    half = np.where(rho > 1.0, np.nan, np.arccos(np.clip(rho, -1.0, 1.0)))
    return away, half


def rotate_for_clearance(positions_m, headings_rad, center_m, d_min_m: float, step_m: float, arc=None):
    """Section 4.1: rotate each heading by the least angle that keeps ``p + u`` outside
    the ``d_min_m`` circle around ``center_m``.

    A heading whose next position lies outside the circle (or on it, up to
    ``CLEARANCE_RTOL``) is kept.  Otherwise it is turned onto the nearer of the
    two headings that land on the circle; if no reachable point is on or
    outside it, the platform heads straight away from the centre.  ``arc``, if
    given, is a callable returning ``clear_arc`` of these positions (computed once
    by ``apply_safety`` for both its uses).
    Returns ``(headings, rotated)``.
    """
    headings = np.array(headings_rad, dtype=float)
    inside = _next_distance(positions_m, headings, center_m, step_m) < d_min_m * (1.0 - CLEARANCE_RTOL)
    if not inside.any():
        return headings, inside
    away, half = _arc(arc, positions_m, center_m, d_min_m, step_m)
    plus, minus = away + half, away - half
    nearer = np.where(np.abs(wrap_angle(plus - headings)) <= np.abs(wrap_angle(minus - headings)),
                      plus, minus)
    on_circle = np.where(np.isnan(half), away, nearer)
    return np.where(inside, wrap_angle(on_circle), headings), inside


def recover_clearance(positions_m, previous_rad, headings_rad, center_m, d_min_m: float,
                      step_m: float, max_turn_rad: float, arc=None):
    """After the clamp: where a heading breaks clearance although some heading within
    the turn limit keeps it, take the clear, turn-feasible heading nearest to it.

    The paper's rotate-then-clamp can miss such a heading when the least
    rotation lies beyond the turn limit on one side and a clear heading lies
    within it on the other.  The candidates are the two ends of the clear arc
    and the two turn limits; the first nearest of those both clear and
    turn-feasible wins.  ``arc`` as in ``rotate_for_clearance``.
    Returns ``(headings, recovered)``.
    """
    headings = np.array(headings_rad, dtype=float)
    breach = _next_distance(positions_m, headings, center_m, step_m) < d_min_m * (1.0 - CLEARANCE_RTOL)
    recovered = np.zeros_like(breach)
    if not breach.any():
        return headings, recovered
    away, half = _arc(arc, positions_m, center_m, d_min_m, step_m)
    at = np.nonzero(breach & ~np.isnan(half))  # the breaches some heading avoids
    away, half, previous = away[at][:, None], half[at][:, None], np.asarray(previous_rad, dtype=float)[at][:, None]
    candidates = np.concatenate([away + half, away - half, previous + max_turn_rad, previous - max_turn_rad], axis=1)
    ok = ((np.abs(wrap_angle(candidates - previous)) <= max_turn_rad * (1.0 + 1e-12))
          & (np.abs(wrap_angle(candidates - away)) <= half * (1.0 + 1e-12)))
    miss = np.where(ok, np.abs(wrap_angle(candidates - headings[at][:, None])), np.inf)
    best = np.argmin(miss, axis=1)  # the first of equally near candidates
    found = ok.any(axis=1)
    chosen = wrap_angle(candidates[np.arange(len(best)), best])
    where = tuple(a[found] for a in at)
    headings[where] = chosen[found]
    recovered[where] = True
    return headings, recovered


def _arc(arc, positions_m, center_m, d_min_m, step_m):
    return clear_arc(positions_m, center_m, d_min_m, step_m) if arc is None else arc()


def clamp_turn(previous_rad, headings_rad, max_turn_rad: float):
    """Section 4.3: limit the heading change to ``max_turn_rad``; returns ``(headings, clamped)``."""
    previous_rad = np.asarray(previous_rad, dtype=float)
    change = wrap_angle(np.asarray(headings_rad, dtype=float) - previous_rad)
    clamped = np.abs(change) > max_turn_rad
    change = np.clip(change, -max_turn_rad, max_turn_rad)
    return wrap_angle(previous_rad + change), clamped


@dataclass(frozen=True)
class SafetyResult:
    """What the safety layer did at one step, per platform."""

    headings: np.ndarray  # (..., N) headings actually flown, rad
    rotated: np.ndarray  # (..., N) clearance rotation applied
    clamped: np.ndarray  # (..., N) turn-rate clamp applied
    recovered: np.ndarray  # (..., N) a clear heading within the turn limit replaced a breach ("recover" rule)
    averted: np.ndarray  # (..., N) a heading whose backup would breach was replaced ("viable" rule)
    violated: np.ndarray  # (..., N) next position inside the clearance radius of the centre, as flown
    clearance_m: np.ndarray  # (..., N) distance of the next position from the centre
    radius_m: np.ndarray  # (..., N) the clearance radius at the next position (d_min, or the chance radius)

    @property
    def intervened(self) -> np.ndarray:
        return interventions(self)


def interventions(result) -> np.ndarray:
    """Where the safety layer changed a heading: any of the ``INTERVENTIONS`` flags of
    ``result``, a ``SafetyResult`` or a closed-loop run (K, N)."""
    return np.logical_or.reduce([getattr(result, name) for name in INTERVENTIONS])


def apply_safety(positions_m, previous_rad, headings_rad, center_m, scenario, predicted=None) -> SafetyResult:
    """The safety layer about the predicted target ``center_m`` (..., 2), the position
    ``x_{k+1|k}`` (eq. 25).  ``predicted`` is the predicted belief ``(x_{k+1|k}, P_{k+1|k})``
    (a ``models.Belief``, batched like ``center_m``): its position covariance sets the
    radius under the scenario's ``clearance_model = "chance"`` (``models.clearance``; it is
    needed there), and the ``viable`` rule takes its velocity for the predicted target path
    and its covariance for the allowance for the next correction
    (``models.viability``); None means a stationary target known exactly.

    Under ``"paper"`` and ``"recover"``: the clearance rotation, then the turn-rate clamp
    relative to ``previous_rad`` (it wins); ``"recover"`` then mends a clearance that the
    clamp broke and the turn limit allows (``recover_clearance``).  Their rotation is onto
    one circle per platform, of the radius along its current line of sight.  Under
    ``"viable"``: the clamp, then the nearest heading whose next state keeps a backup
    manoeuvre clear (``models.viability.viable_headings``).  A next position inside its
    own clearance radius (``radius_m``) is reported in ``violated``.
    """
    step_m = scenario.speed_mps * scenario.dt_s
    center_m = np.asarray(center_m, dtype=float)[..., None, :]  # against every platform
    clearance = Clearance.of(scenario, None if predicted is None else predicted.position_covariance)
    max_turn = scenario.max_turn_rad
    if scenario.safety_rule == VIABLE_RULE:
        headings, clamped = clamp_turn(previous_rad, headings_rad, max_turn)
        headings, averted = _viable(positions_m, previous_rad, headings, center_m, scenario, predicted, clearance)
        rotated = recovered = np.zeros_like(clamped)
    else:
        d_min = clearance.expand(1).radius(np.asarray(positions_m, dtype=float) - center_m)  # d_min, "estimate"
        arcs = []  # clear_arc, computed once if a heading needs it

        def arc():
            if not arcs:
                arcs.append(clear_arc(positions_m, center_m, d_min, step_m))
            return arcs[0]

        headings, rotated = rotate_for_clearance(positions_m, headings_rad, center_m, d_min, step_m, arc)
        headings, clamped = clamp_turn(previous_rad, headings, max_turn)
        if scenario.safety_rule == RECOVER_RULE:
            headings, recovered = recover_clearance(positions_m, previous_rad, headings, center_m, d_min,
                                                    step_m, max_turn, arc)
        else:
            recovered = np.zeros_like(clamped)
        averted = np.zeros_like(clamped)
    offset = step_positions(positions_m, headings, step_m, 1.0) - center_m
    distance = np.hypot(offset[..., 0], offset[..., 1])
    radius = np.broadcast_to(clearance.expand(1).radius(offset), distance.shape)
    violated = distance < radius * (1.0 - CLEARANCE_RTOL)
    return SafetyResult(headings, rotated, clamped, recovered, averted, violated, distance, radius)


def _viable(positions_m, previous_rad, headings_rad, center_m, scenario, predicted, clearance):
    """The ``viable`` rule after the clamp, about the predicted path of ``predicted``."""
    if predicted is None:
        velocity = np.zeros(2)
    else:
        velocity = np.asarray(predicted.velocity, dtype=float)[..., None, :]
        change = correction_covariance(predicted.P, center_m[..., 0, :], positions_m, scenario)
        clearance = clearance.with_allowance(change, CORRECTION_Z)
    return viable_headings(positions_m, previous_rad, headings_rad, center_m, velocity, clearance.expand(1), scenario)
