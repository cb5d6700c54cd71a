"""Random geometry families: one scenario drawn per geometry seed from stated ranges.

A family takes a base scenario and redraws its geometry.  The base is read in
its own line-of-sight frame: the platforms' centroid at the origin and the
target along +x.  A draw places the target at ``target_range_m`` in the
direction ``target_bearing_rad`` from the centroid; lines the platforms up
across that direction, ``platform_spacing_m`` apart; turns each platform's
start heading ``platform_heading_rad`` off the direction of the target; puts
each of the base's threats (keeping its ``kappa``) at ``threat_along`` times
the target range along the line of sight and ``threat_across_m`` across it;
and carries the base's filter prior with it (the offset of ``ekf_state0`` from
the truth, and both velocities, turned by the bearing; ``ekf_cov0`` as it is).
Every other field is the base's.

Each range is ``[lo, hi]`` with ``lo <= hi``, drawn uniformly (``lo == hi``
fixes the value).  A draw is valid when the scenario validates and every
platform starts outside ``d_min`` of the target and outside every threat's
keep-out radius ``sqrt(kappa)``; an invalid draw is redrawn from the same
stream, at most ``MAX_TRIES`` times.  The stream is seeded by the geometry
seed alone, so the same family and seed give the same scenario wherever it is
drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError
from .scenario import Scenario
from .units import convert_units

# canonical range -> (base name in a file, unit dimension or None for a pure number)
RANGE_FIELDS = {
    "target_range_m": ("target_range", "length"),
    "target_bearing_rad": ("target_bearing", "angle"),
    "platform_spacing_m": ("platform_spacing", "length"),
    "platform_heading_rad": ("platform_heading", "angle"),
    "threat_along": ("threat_along", None),
    "threat_across_m": ("threat_across", "length"),
}
MAX_TRIES = 100
MAX_GEOMETRIES = 10_000
FAMILY_STREAM = 0x6A0F  # separates the geometry draws from every run's noise streams


@dataclass(frozen=True)
class Family:
    """A base scenario and the SI ranges its geometry is drawn from."""

    base: Scenario
    ranges: dict  # canonical name -> (lo, hi), SI

    def draw(self, geometry: int, name: str) -> Scenario:
        """The scenario of geometry seed ``geometry``, named ``name``; a ``ScenarioError``
        if no valid draw comes within ``MAX_TRIES``."""
        rng = np.random.default_rng([FAMILY_STREAM, int(geometry)])
        for _ in range(MAX_TRIES):
            scenario = self._attempt(rng, name)
            if scenario is not None:
                return scenario
        raise ScenarioError("ranges", f"no valid geometry in {MAX_TRIES} draws for geometry seed {geometry} "
                            "(platforms start within d_min of the target or inside a threat's radius): "
                            "widen the ranges or move the threats")

    def _value(self, rng, name: str, size=None):
        lo, hi = self.ranges[name]
        return rng.uniform(lo, hi, size) if hi > lo else (np.full(size, lo) if size else lo)

    def _attempt(self, rng, name: str) -> Scenario | None:
        base, n = self.base, self.base.n_platforms
        r, beta = self._value(rng, "target_range_m"), self._value(rng, "target_bearing_rad")
        spacing = self._value(rng, "platform_spacing_m")
        turn = self._value(rng, "platform_heading_rad", n)
        along, across = self._value(rng, "threat_along", len(base.threats)), \
            self._value(rng, "threat_across_m", len(base.threats))
        los, perp = np.array([math.cos(beta), math.sin(beta)]), np.array([-math.sin(beta), math.cos(beta)])
        positions = ((np.arange(n) - (n - 1) / 2.0) * spacing)[:, None] * perp
        target_xy = r * los
        rot = np.array([[los[0], perp[0]], [los[1], perp[1]]])  # base frame -> drawn frame
        truth0, guess0 = base.target_state0, base.ekf_state0
        offset = rot @ (guess0[[0, 2]] - truth0[[0, 2]])
        v_true, v_guess = rot @ truth0[[1, 3]], rot @ guess0[[1, 3]]
        threats = tuple({"center_m": (a * r * los + c * perp).tolist(), "kappa_m2": t.kappa_m2}
                        for t, a, c in zip(base.threats, np.atleast_1d(along), np.atleast_1d(across)))
        try:
            scenario = base.replace(
                name=name, platform_positions0=positions, platform_headings0=beta + np.atleast_1d(turn),
                target_state0=[target_xy[0], v_true[0], target_xy[1], v_true[1]],
                ekf_state0=[target_xy[0] + offset[0], v_guess[0], target_xy[1] + offset[1], v_guess[1]],
                threats=threats)
        except ScenarioError:  # a start the scenario refuses (inside d_min or a threat's radius): redrawn
            return None
        return scenario


def family_from_dict(table: dict, base: Scenario) -> Family:
    """A family's ranges from a suite table (unit suffixes allowed: ``target_range_km``,
    ``target_bearing_deg``); every range must be given.  One-line ``ScenarioError``s."""
    ranges = convert_units(table, set(RANGE_FIELDS), {k: v for k, v in RANGE_FIELDS.items() if v[1]})
    missing = [k for k in RANGE_FIELDS if k not in ranges]
    if missing:
        raise ScenarioError(missing[0], "is required: a range [lo, hi]")
    out = {}
    for name, value in ranges.items():
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise ScenarioError(name, f"must be a range [lo, hi] of two numbers, got {value!r}")
        lo, hi = (float(v) for v in value)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ScenarioError(name, f"is not finite: {value!r}")
        if lo > hi:
            raise ScenarioError(name, f"is inverted: lo {lo} > hi {hi}")
        if not math.isfinite(hi - lo):  # the uniform draw would overflow
            raise ScenarioError(name, f"is too wide: hi - lo of {value!r} is not a finite number")
        out[name] = (lo, hi)
    if out["target_range_m"][0] <= 0:
        raise ScenarioError("target_range_m", f"must be positive, got {list(out['target_range_m'])}")
    if out["platform_spacing_m"][0] < 0:
        raise ScenarioError("platform_spacing_m", f"cannot be negative, got {list(out['platform_spacing_m'])}")
    return Family(base, out)
