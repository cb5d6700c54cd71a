"""Kinematics and the shared safety layer of paper section 4.

Every planner's headings pass through ``apply_safety`` before the platforms
move: first the hard-clearance rotation of section 4.1 around the predicted
target position, then the turn-rate clamp of section 4.3, applied last so that
it wins.  Each intervention is recorded, never hidden.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bearings import wrap_angle

# A next position within this relative distance of the d_min circle counts as on it:
# a rotation lands on the circle only up to rounding.
CLEARANCE_RTOL = 1e-9


def step_positions(positions_m, headings_rad, speed_mps: float, dt_s: float) -> np.ndarray:
    """Eq. 13 with the norm constraint of eq. 14: ``p + v T [cos psi, sin psi]``."""
    headings_rad = np.asarray(headings_rad, dtype=float)
    u = speed_mps * dt_s * np.stack([np.cos(headings_rad), np.sin(headings_rad)], axis=-1)
    return np.asarray(positions_m, dtype=float) + u


def rotate_for_clearance(positions_m, headings_rad, center_m, d_min_m: float, step_m: float):
    """Section 4.1: rotate each heading by the least angle that keeps ``p + u`` outside
    the ``d_min_m`` circle around ``center_m``.

    A heading whose next position lies outside the circle (or on it, up to
    ``CLEARANCE_RTOL``) is kept.
    Otherwise it is turned onto the nearer of the two headings that land on the
    circle; if no reachable point is on or outside it, the platform heads
    straight away from the centre.  Returns ``(headings, rotated)``.
    """
    positions_m = np.asarray(positions_m, dtype=float)
    headings = np.array(headings_rad, dtype=float)
    d = positions_m - np.asarray(center_m, dtype=float)  # from centre to platform
    dist = np.hypot(d[:, 0], d[:, 1])
    nxt = step_positions(positions_m, headings, step_m, 1.0) - center_m
    inside = np.hypot(nxt[:, 0], nxt[:, 1]) < d_min_m * (1.0 - CLEARANCE_RTOL)
    if not inside.any():
        return headings, inside
    away = np.arctan2(d[:, 1], d[:, 0])
    # |d + L u|^2 = d_min^2  <=>  cos(psi - away) = rho
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (d_min_m**2 - dist**2 - step_m**2) / (2.0 * step_m * dist)
    half = np.arccos(np.clip(rho, -1.0, 1.0))
    plus, minus = away + half, away - half
    nearer = np.where(np.abs(wrap_angle(plus - headings)) <= np.abs(wrap_angle(minus - headings)),
                      plus, minus)
    on_circle = np.where(rho > 1.0, away, nearer)  # rho > 1: no reachable point outside
    return np.where(inside, wrap_angle(on_circle), headings), inside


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

    headings: np.ndarray  # (N,) headings actually flown, rad
    rotated: np.ndarray  # (N,) clearance rotation applied
    clamped: np.ndarray  # (N,) turn-rate clamp applied
    violated: np.ndarray  # (N,) next position inside d_min of the centre after the clamp
    clearance_m: np.ndarray  # (N,) distance of the next position from the centre

    @property
    def intervened(self) -> np.ndarray:
        return self.rotated | self.clamped


def apply_safety(positions_m, previous_rad, headings_rad, center_m, scenario) -> SafetyResult:
    """Clearance rotation around ``center_m`` (the predicted target position
    ``x_{k+1|k}``), then the turn-rate clamp relative to ``previous_rad``.
    """
    step_m = scenario.speed_mps * scenario.dt_s
    headings, rotated = rotate_for_clearance(positions_m, headings_rad, center_m, scenario.d_min_m, step_m)
    headings, clamped = clamp_turn(previous_rad, headings, scenario.max_turn_rad)
    nxt = step_positions(positions_m, headings, step_m, 1.0) - np.asarray(center_m, dtype=float)
    clearance = np.hypot(nxt[:, 0], nxt[:, 1])
    violated = clearance < scenario.d_min_m * (1.0 - CLEARANCE_RTOL)
    return SafetyResult(headings, rotated, clamped, violated, clearance)
