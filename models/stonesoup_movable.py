"""A turn-rate-limited movable for Stone Soup (the ``stonesoup`` extra): ``HeadingMovable``
flies a constant speed and turns by at most a limit a step (eqs. 13-14, the clamp of
section 4.3), steered by ``HeadingAction``s, the heading to fly next.  It stands on its
own: any Stone Soup sensor manager can steer it (``BruteForceSensorManager`` through
``HeadingActionGenerator``'s headings, ``OptimizeBruteSensorManager`` and
``OptimizeBasinHoppingSensorManager`` through its real-number interface), mounted as a
platform's movement controller under Stone Soup's own sensors, with no planner of ours.
``compare.stonesoup.PlannerSensorManager`` steers it with ours."""

from __future__ import annotations

import math

import numpy as np
from stonesoup.base import Property
from stonesoup.movable import FixedMovable
from stonesoup.sensormanager.action import Action, RealNumberActionGenerator
from stonesoup.sensormanager.reward import RewardFunction
from stonesoup.types.array import StateVector
from stonesoup.types.state import State

from .bearings import wrap_angle
from .errors import InputError
from .safety import clamp_turn, step_positions

# A heading within this much of the turn limit counts as within it (the limit's own rounding).
TURN_TOLERANCE_RAD = 1e-12


class HeadingAction(Action):
    """Fly ``target_value`` (a heading, rad, counter-clockwise from +x) until ``end_time``."""

    def act(self, current_time, timestamp, init_value, **kwargs):
        return self.target_value


class HeadingActionGenerator(RealNumberActionGenerator):
    """The headings a ``HeadingMovable`` may take over one step: within the turn limit of
    its current heading.

    Iterated (Stone Soup's enumerating managers), it yields straight on and headings evenly
    spaced across ``[-limit, +limit]`` at most ``resolution`` apart, both limits included
    (the turn limit alone without a resolution).  As a real number (the optimising
    managers), a value is a heading in ``[min, max]``, the current heading minus and plus
    the limit, unwrapped; ``action_from_value`` wraps it.
    """

    max_turn_rad: float = Property(doc="the turn limit per step")

    @property
    def default_action(self):
        return HeadingAction(generator=self, end_time=self.end_time, target_value=self.owner.heading_rad)

    def __contains__(self, item):
        value = item.target_value if isinstance(item, Action) else item
        return abs(float(wrap_angle(value - self.owner.heading_rad))) <= self.max_turn_rad + TURN_TOLERANCE_RAD

    def turns_rad(self) -> np.ndarray:
        """The turns ``__iter__`` offers: an odd count evenly spaced over the limit, 0 included."""
        step = self.resolution or self.max_turn_rad
        half = max(1, math.ceil(self.max_turn_rad / step - 1e-9))
        return np.linspace(-self.max_turn_rad, self.max_turn_rad, 2 * half + 1)

    def __iter__(self):
        for turn in self.turns_rad():
            yield self.action_from_value(self.owner.heading_rad + turn)

    @property
    def initial_value(self) -> float:
        return float(self.owner.heading_rad)

    @property
    def min(self) -> float:
        return float(self.owner.heading_rad - self.max_turn_rad)

    @property
    def max(self) -> float:
        return float(self.owner.heading_rad + self.max_turn_rad)

    def action_from_value(self, value):
        """The action flying heading ``value`` (wrapped), or None where it is beyond the limit."""
        if not np.isfinite(value) or value not in self:
            return None
        return HeadingAction(generator=self, end_time=self.end_time, target_value=float(wrap_angle(value)))


class HeadingMovable(FixedMovable):
    """A platform at ``[x, y]`` (m) with a heading that flies ``speed_mps`` along it,
    turning by at most ``max_turn_rad`` a step (a heading beyond is clamped to the limit, as
    our safety layer's clamp does).  ``resolution_rad`` spaces the headings its generator
    offers Stone Soup's enumerating managers (the turn limit when None: three headings)."""

    heading_rad: float = Property(default=0.0, doc="the heading flown into the current position")
    speed_mps: float = Property(doc="constant speed")
    max_turn_rad: float = Property(doc="turn limit per step")
    resolution_rad: float = Property(default=None, doc="the spacing of the headings offered; None: the limit")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        for name in ("speed_mps", "max_turn_rad"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and np.isfinite(value) and value > 0):
                raise InputError(f"HeadingMovable: {name} must be a positive finite number, got {value!r}")
        if self.max_turn_rad > math.pi:
            raise InputError(f"HeadingMovable: max_turn_rad must be at most pi, got {self.max_turn_rad!r}")
        if self.resolution_rad is not None and not (np.isfinite(self.resolution_rad) and self.resolution_rad > 0):
            raise InputError(f"HeadingMovable: resolution_rad must be a positive number, got {self.resolution_rad!r}")
        if not np.isfinite(self.heading_rad) or not np.isfinite(np.asarray(self.position, dtype=float)).all():
            raise InputError("HeadingMovable: the heading and the position must be finite numbers")
        self._next_heading = None

    def actions(self, timestamp, start_timestamp=None):
        start = self.states[-1].timestamp if start_timestamp is None else start_timestamp
        return {HeadingActionGenerator(owner=self, attribute="heading_rad", start_time=start, end_time=timestamp,
                                       max_turn_rad=self.max_turn_rad, resolution=self.resolution_rad)}

    def add_actions(self, actions):
        """Fly the first action's heading on the next move; a heading that is not a finite
        number is refused in one line."""
        heading = float(actions[0].target_value)
        if not np.isfinite(heading):
            raise InputError(f"HeadingMovable: a heading must be a finite number, got {heading!r}")
        self._next_heading = heading
        return True

    def act(self, timestamp, *args, **kwargs):
        self.move(timestamp)

    def move(self, timestamp, *args, **kwargs):
        """Fly to ``timestamp`` along the chosen heading (turn-clamped), or straight on; a
        time before the last state's is refused in one line."""
        dt_s = (timestamp - self.states[-1].timestamp).total_seconds()
        if dt_s < 0:
            raise InputError(f"HeadingMovable: cannot move back in time, from {self.states[-1].timestamp} "
                             f"to {timestamp}")
        if self._next_heading is not None:
            heading, _ = clamp_turn(self.heading_rad, self._next_heading, self.max_turn_rad)
            self.heading_rad = float(heading)
        p = step_positions(np.asarray(self.position, dtype=float).ravel(), self.heading_rad, self.speed_mps, dt_s)
        self.states.append(State(StateVector(p), timestamp=timestamp))
        self._next_heading = None


class PlatformSensorsReward(RewardFunction):
    """``reward`` scoring a configuration with the sensors of its platforms added (with no
    actions of their own).  Stone Soup's ``UncertaintyRewardFunction`` scores only the
    sensors a configuration names, and its optimising managers name only what they
    optimise: given platforms, every configuration would score 0."""

    reward: RewardFunction = Property(doc="the reward function to call")

    def __call__(self, config, tracks, metric_time, *args, **kwargs):
        full = dict(config)
        for actionable in config:
            for sensor in getattr(actionable, "sensors", ()):
                full.setdefault(sensor, [])
        return self.reward(full, tracks, metric_time, *args, **kwargs)
