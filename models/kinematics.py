"""The platforms' kinematics (paper eqs. 13-14): constant speed, a heading per step."""

from __future__ import annotations

import numpy as np


def step_positions(positions_m, headings_rad, speed_mps: float, dt_s: float) -> np.ndarray:
    """Eq. 13 with the norm constraint of eq. 14: ``p + v T [cos psi, sin psi]``."""
    headings_rad = np.asarray(headings_rad, dtype=float)
    u = speed_mps * dt_s * np.stack([np.cos(headings_rad), np.sin(headings_rad)], axis=-1)
    return np.asarray(positions_m, dtype=float) + u


def rollout_positions(positions_m, headings_rad, speed_mps: float, dt_s: float) -> np.ndarray:
    """Eq. 13 along a plan: from ``positions_m`` (N, 2), the positions after each of the
    headings ``headings_rad`` (H, N) in turn, (H, N, 2)."""
    legs = step_positions(0.0, headings_rad, speed_mps, dt_s)
    return np.asarray(positions_m, dtype=float) + np.cumsum(legs, axis=0)
