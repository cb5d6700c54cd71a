"""The ``viable`` safety rule's mathematics: a backup manoeuvre for a constant-speed,
turn-limited platform in discrete steps, and the choice of a heading that keeps one.

A platform flies legs of length ``L = v T``; its heading changes by at most ``phi`` a
step.  A state is the platform's position ``p`` and the heading ``psi`` of the leg that
brought it there.  Its *backup* in direction ``s`` (+1 left, -1 right) turns at the full
rate, ``psi_j = psi + s j phi``, until it may fly straight for ever without coming closer
(below); it keeps clearance if every position it reaches, ``p_0 = p`` included, is
outside the clearance radius about the predicted target at that time.  A state is
*viable* if a backup in either direction keeps clearance.  The ``viable`` rule flies a
heading only if the state it reaches is viable, so that whatever the planner asks next,
a way out remains.  The argument is recursive: a backup's tail is the backup of the state
one step along it, so if a state is viable its backup's first heading leads to a viable
state (docs/deviations.md).

The centre over the backup is the predicted target path under the filter's motion model
(nearly constant velocity): ``x^ + j T w`` for the predicted position ``x^ = x_{k+1|k}``
and velocity ``w``, with the radius of the clearance model (``models.clearance``) and the
predicted position covariance held over the turn.  Straight flight from ``p`` with heading
``psi`` moves the offset ``q = p - x^`` along a line, ``q + j delta`` with ``delta = L u(psi) - T w``;
``|q + j delta|`` never decreases once ``q' delta >= 0``, and the line's direction sweeps
from ``q`` towards ``delta``.  So the backup stops turning at the first position where
``q' delta >= 0`` and ``|q|`` clears the largest radius over that sweep of directions.

The waypoints of a full-rate turn lie on the loiter circle of radius
``r = L / (2 sin(phi/2))`` (Dogancay 2012, eq. 48).  A platform that arrives at distance
``kappa`` heading straight at a stationary target and turns at the full rate comes within
``sqrt(kappa^2 + kappa L + r^2) - r`` of it (``eroded_clearance_m``, eq. 49 as we derive
it, 699.5 m for kappa = 1 km, L = 300 m, phi = 30 deg); ``inflated_clearance_m`` is the
distance at which that approach keeps ``kappa`` (eq. 50).
"""

from __future__ import annotations

import math

import numpy as np

from .bearings import wrap_angle
from .clearance import CLEARANCE_RTOL, clearance_quantile, clearance_radius, quantile
from .covariance import information_update, position_information
from .kinematics import step_positions
from .motion import transition_matrix
from .ops import NUMPY

# Candidate headings of each stage of the search for the least viable change; three stages
# resolve the turn window 2 phi to 2 phi / (GRID - 1)^3.
GRID = 17
STAGES = 3
# The allowance for the estimate's next correction, in standard deviations of it along the
# line of sight: a correction towards a platform beyond it has probability 1e-5 a step
# (docs/deviations.md gives the measurement behind the choice).
CORRECTION_Z = quantile(0.99999)


def loiter_radius_m(step_m: float, max_turn_rad: float) -> float:
    """Eq. 48: the radius of the circle on which the waypoints of a full-rate turn lie."""
    return step_m / (2.0 * math.sin(max_turn_rad / 2.0))


def eroded_clearance_m(d_min_m: float, step_m: float, max_turn_rad: float) -> float:
    """Eq. 49: how close a platform at ``d_min_m`` from a stationary target, heading
    straight at it, comes when it turns at the full rate: its loiter circle's nearest
    point, ``sqrt(d^2 + d L + r^2) - r`` (the waypoints are on that circle, so none comes
    closer).

    The loiter circle's centre is ``p + r u(psi + s (pi + phi) / 2)``; heading straight at
    the target from distance ``d``, that centre is ``sqrt(d^2 + 2 d r sin(phi/2) + r^2)``
    from it, and ``2 r sin(phi/2) = L``.
    """
    r = loiter_radius_m(step_m, max_turn_rad)
    return math.sqrt(d_min_m**2 + d_min_m * step_m + r**2) - r


def inflated_clearance_m(d_min_m: float, step_m: float, max_turn_rad: float) -> float:
    """Eq. 50: the distance ``kappa'`` whose erosion (``eroded_clearance_m``) is
    ``d_min_m``: ``kappa'^2 + L kappa' + r^2 = (d_min + r)^2``."""
    r = loiter_radius_m(step_m, max_turn_rad)
    return (-step_m + math.sqrt(step_m**2 + 4.0 * d_min_m**2 + 8.0 * d_min_m * r)) / 2.0


class Spread:
    """``z`` standard deviations of a position covariance along a direction, on NumPy arrays:
    ``terms = (var_xx, cov_xy, var_yy)`` (m^2) broadcast against the platforms."""

    def __init__(self, z: float, terms):
        self.z, self.terms = float(z), tuple(np.asarray(t, dtype=float) for t in terms)

    def reshaped(self, fn) -> "Spread":
        return Spread(self.z, [fn(t) for t in self.terms])

    def along(self, offset_m):
        """``z sigma_n`` (m) along the line of ``offset_m`` (..., 2): ``models.clearance``'s margin."""
        return clearance_radius(NUMPY, offset_m[..., 0], offset_m[..., 1], *self.terms, 0.0, self.z)

    def sweep(self, offset_m, delta_m):
        """The largest ``z sigma_n`` over the directions from ``offset_m`` to ``delta_m``
        (..., 2), at most pi/2 apart (the sweep of straight flight moving away)."""
        a, b, c = self.terms
        mean, half = (a + c) / 2.0, np.hypot((a - c) / 2.0, b)
        major = 0.5 * np.arctan2(2.0 * b, a - c)  # sigma^2(theta) = mean + half cos(2 (theta - major))
        start = np.arctan2(offset_m[..., 1], offset_m[..., 0])
        cross = offset_m[..., 0] * delta_m[..., 1] - offset_m[..., 1] * delta_m[..., 0]
        span = np.arctan2(cross, np.einsum("...i,...i->...", offset_m, delta_m))
        t = np.mod(major - start, np.pi)  # from the start to the next major axis, counterclockwise
        inside = np.where(span >= 0.0, t <= span, (t == 0.0) | (t >= np.pi + span))

        def variance(theta):
            return mean + half * np.cos(2.0 * (theta - major))

        top = np.where(inside, mean + half, np.maximum(variance(start), variance(start + span)))
        return self.z * np.sqrt(np.maximum(top, 0.0))


class Clearance:
    """The clearance radius about a predicted target on NumPy arrays: ``d_min_m`` plus the
    chance model's margin (``models.clearance``; no ``Spread`` under ``"estimate"``), and
    for the positions a backup reaches after the next one, an allowance for the change
    the next bearings bring to the estimate (``ahead``, a ``Spread`` or None)."""

    def __init__(self, d_min_m: float, now: Spread | None = None, ahead: Spread | None = None):
        self.d_min_m, self.now, self.ahead = float(d_min_m), now, ahead

    @classmethod
    def of(cls, scenario, covariance_m2=None) -> "Clearance":
        """The clearance ``scenario``'s model asks for, about a predicted target whose
        position covariance is ``covariance_m2`` (..., 2, 2) (needed under ``"chance"``)."""
        z = clearance_quantile(scenario)
        if z == 0.0:
            return cls(scenario.d_min_m)
        if covariance_m2 is None:
            raise ValueError("the chance clearance model needs the predicted covariance")
        P = np.asarray(covariance_m2, dtype=float)
        return cls(scenario.d_min_m, Spread(z, (P[..., 0, 0], P[..., 0, 1], P[..., 1, 1])))

    def with_allowance(self, covariance_m2, z: float) -> "Clearance":
        """This clearance with ``z`` standard deviations of ``covariance_m2`` (..., 2, 2)
        added for the positions after the next one."""
        C = np.asarray(covariance_m2, dtype=float)
        return Clearance(self.d_min_m, self.now, Spread(z, (C[..., 0, 0], C[..., 0, 1], C[..., 1, 1])))

    def _map(self, fn) -> "Clearance":
        return Clearance(self.d_min_m, *(None if s is None else s.reshaped(fn) for s in (self.now, self.ahead)))

    def expand(self, axes: int) -> "Clearance":
        """The same clearance with ``axes`` trailing axes on its terms."""
        return self._map(lambda t: np.expand_dims(t, tuple(range(-axes, 0))))

    def at(self, index, shape) -> "Clearance":
        """The clearance of the platforms ``index`` of an array of ``shape``, with one trailing axis."""
        return self._map(lambda t: np.broadcast_to(t, shape)[index][:, None])

    def _spreads(self, ahead: bool):
        return [s for s in (self.now, self.ahead if ahead else None) if s is not None]

    def radius(self, offset_m, ahead: bool = False):
        """The radius (m) for platforms at ``offset_m`` (..., 2) from the predicted target:
        at the next position, or (``ahead``) at a later one."""
        return self.d_min_m + sum(s.along(offset_m) for s in self._spreads(ahead))

    def sweep_radius(self, offset_m, delta_m):
        """The largest later radius (``ahead``) over the directions from ``offset_m`` to ``delta_m``."""
        return self.d_min_m + sum(s.sweep(offset_m, delta_m) for s in self._spreads(True))


def correction_covariance(covariance, centre_m, positions_m, scenario) -> np.ndarray:
    """The covariance (..., 2, 2), m^2, of the change that the next bearings, taken from
    ``positions_m`` (..., N, 2), bring to the predicted target position one step later:
    the position block of ``F (P - P+) F'``, where ``P+`` is ``covariance`` (the predicted
    state covariance, (..., 4, 4)) updated by those bearings about ``centre_m`` (..., 2)
    (eq. 8d in information form).  The estimate the safety layer steers around moves by
    that much, unpredictably, before its next decision."""
    P = np.asarray(covariance, dtype=float)
    centre = np.asarray(centre_m, dtype=float)
    positions = np.asarray(positions_m, dtype=float)
    information = position_information(NUMPY, centre[..., None, 0], centre[..., None, 1], positions[..., 0],
                                       positions[..., 1], scenario.bearing_sigma_rad, scenario.noise_exponent)
    F = transition_matrix(scenario.dt_s)
    change = F @ (P - information_update(NUMPY, P, *information)) @ F.T
    return change[..., ::2, ::2]


def backup_margin(next_m, heading_rad, centre_m, velocity_mps, clearance: Clearance, scenario):
    """The backup manoeuvres of the states ``(next_m, heading_rad)`` (..., 2), (...):
    returns ``(margin, viable, first)`` (...): the least clearance to spare (m) over the
    better direction's backup, whether a backup keeps clearance, and the clearance to
    spare at ``next_m`` itself (m).

    ``centre_m`` and ``velocity_mps`` (..., 2) are the predicted target's position at the
    time the platform is at ``next_m`` and its velocity; ``clearance`` the radius's model,
    its terms broadcast against (...).  A backup that has not reached straight flight
    within a full turn (a target faster than the platform can be) keeps no clearance.
    """
    step_m, phi = scenario.speed_mps * scenario.dt_s, scenario.max_turn_rad
    turn = np.array([phi, -phi])  # the two directions, on a new last axis
    p = np.asarray(next_m, dtype=float)[..., None, :] + np.zeros((2, 1))
    psi = np.asarray(heading_rad, dtype=float)[..., None] + np.zeros(2)
    centre = np.asarray(centre_m, dtype=float)[..., None, :] + np.zeros((2, 1))
    drift = scenario.dt_s * np.asarray(velocity_mps, dtype=float)[..., None, :]
    spread = clearance.expand(1)
    margin = np.full(psi.shape, np.inf)
    done = np.zeros(psi.shape, dtype=bool)
    first = None
    for j in range(int(math.ceil(2.0 * math.pi / phi)) + 2):
        q = p - centre
        dist = np.hypot(q[..., 0], q[..., 1])
        margin = np.where(done, margin, np.minimum(margin, dist - spread.radius(q, ahead=j > 0)))
        first = margin[..., 0] if first is None else first
        delta = step_m * np.stack([np.cos(psi), np.sin(psi)], axis=-1) - drift
        moving_away = np.einsum("...i,...i->...", q, delta) >= 0.0
        done |= moving_away & (dist >= spread.sweep_radius(q, delta) * (1.0 - CLEARANCE_RTOL))
        if done.all():
            break
        psi = np.where(done, psi, psi + turn)
        p = np.where(done[..., None], p, step_positions(p, psi, step_m, 1.0))
        centre = np.where(done[..., None], centre, centre + drift)
    ok = done & (margin >= -clearance.d_min_m * CLEARANCE_RTOL)
    best = np.where(ok.any(axis=-1), np.where(ok, margin, -np.inf).max(axis=-1), margin.max(axis=-1))
    return best, ok.any(axis=-1), first


def viable_headings(positions_m, previous_rad, wanted_rad, centre_m, velocity_mps, clearance: Clearance, scenario):
    """The ``viable`` rule's headings (..., N): ``wanted_rad`` (within the turn limit of
    ``previous_rad``) where the state it reaches is viable, else the viable heading within
    the turn limit nearest to it, else (no viable heading: an estimate that moved more
    than predicted) the heading whose backup spares the most clearance among those whose
    next position is clear, else the heading whose next position is clearest.  Returns
    ``(headings, averted)``, ``averted`` where ``wanted_rad`` was replaced.

    ``centre_m`` and ``velocity_mps`` (..., 1, 2) or (..., N, 2): the predicted target
    ``x_{k+1|k}``; ``clearance``'s terms broadcast against (..., N).  The search is on a
    grid of the turn window, refined towards the wanted heading (``GRID``, ``STAGES``), so
    the heading chosen is viable and within 2 phi / (GRID - 1)^STAGES of the nearest
    viable one, unless a viable island narrower than a grid cell lies nearer.
    """
    step_m, phi = scenario.speed_mps * scenario.dt_s, scenario.max_turn_rad
    positions = np.asarray(positions_m, dtype=float)
    previous = np.asarray(previous_rad, dtype=float)
    wanted = np.asarray(wanted_rad, dtype=float)

    def margin(offsets, at):  # offsets (M, G) from previous[at]: margins and viability (M, G)
        psi = previous[at][:, None] + offsets
        nxt = step_positions(positions[at][:, None, :], psi, step_m, 1.0)
        c = np.broadcast_to(centre_m, positions.shape)[at][:, None, :]
        w = np.broadcast_to(velocity_mps, positions.shape)[at][:, None, :]
        return backup_margin(nxt, psi, c, w, clearance.at(at, wanted.shape), scenario)

    everyone = np.nonzero(np.ones(wanted.shape, dtype=bool))
    _, ok, _ = margin(wrap_angle(wanted - previous)[everyone][:, None], everyone)
    headings = np.array(wanted, dtype=float)
    averted = np.zeros(wanted.shape, dtype=bool)
    at = tuple(a[~ok[:, 0]] for a in everyone)
    if len(at[0]) == 0:
        return headings, averted
    goal = wrap_angle(wanted - previous)[at][:, None]  # the wanted change, within [-phi, phi]
    grid = np.broadcast_to(np.linspace(-phi, phi, GRID), (len(at[0]), GRID))
    spare, ok, first = margin(grid, at)
    found = ok.any(axis=1)
    # no viable heading: the best backup among headings whose next position is clear, else the clearest
    clear = first >= -clearance.d_min_m * CLEARANCE_RTOL
    fallback = np.where(clear.any(axis=1), np.where(clear, spare, -np.inf).argmax(axis=1), first.argmax(axis=1))
    best = np.where(found, np.where(ok, np.abs(grid - goal), np.inf).argmin(axis=1), fallback)
    choice = grid[np.arange(len(best)), best]
    cell = 2.0 * phi / (GRID - 1)
    for _ in range(STAGES - 1):  # refine towards the goal between the choice and its neighbour
        far = choice + np.sign(goal[:, 0] - choice) * np.minimum(cell, np.abs(goal[:, 0] - choice))
        fine = np.linspace(choice, far, GRID, axis=1)
        _, fine_ok, _ = margin(fine, at)
        fine_ok[:, 0] = True  # the choice itself (viable)
        nearest = np.where(fine_ok, np.abs(fine - goal), np.inf).argmin(axis=1)
        choice = np.where(found, fine[np.arange(len(nearest)), nearest], choice)
        cell /= GRID - 1
    headings[at] = wrap_angle(previous[at] + choice)
    averted[at] = True
    return headings, averted


def start_allows(scenario) -> bool:
    """Whether the start allows the ``viable`` rule to keep clearance: every platform's start
    (its position and start heading) is a viable state about the filter's initial mean
    ``x_{0|-1}`` moving at its velocity, with the radius of the scenario's clearance model
    (under ``"chance"`` with the prior's position covariance ``P_{0|-1}``).

    The centres the rule meets move with the estimate, so this is what a scenario's
    geometry must allow, not a promise about every run: an estimate that jumps towards a
    platform by more than the spare clearance can leave no viable heading.
    """
    x0 = np.asarray(scenario.ekf_state0, dtype=float)
    clearance = Clearance.of(scenario, np.asarray(scenario.ekf_cov0, dtype=float)[np.ix_([0, 2], [0, 2])])
    _, ok, _ = backup_margin(scenario.platform_positions0, scenario.platform_headings0, x0[[0, 2]], x0[[1, 3]],
                             clearance, scenario)
    return bool(np.all(ok))
