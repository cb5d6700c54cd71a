"""The clearance radius about the predicted target: d_min about the estimate (the paper's),
or a chance margin that keeps the true target outside d_min with a stated confidence.

A scenario's ``clearance_model`` chooses (``Scenario.clearance_model``):

- ``"estimate"``: a platform keeps ``d_min`` from the predicted target position
  ``x^ = x_{k+1|k}``, whatever the filter's uncertainty (paper section 4.1).
- ``"chance"``: a platform at ``p`` keeps ``|p - x^| >= d_min + z sigma_n``, where
  ``sigma_n^2 = n' P n`` is the predicted position variance along the line
  ``n = (x^ - p) / |x^ - p|`` from the platform to the predicted target and
  ``z = Phi^-1(c)`` for the scenario's ``clearance_confidence`` c.

Why that keeps the truth out with probability c (docs/deviations.md derives it): the
disc ``{x : |x - p| < d_min}`` lies inside the half-plane ``{x : n'(x - p) < d_min}``
for every unit vector ``n``, so for a true target ``x ~ N(x^, P)``

    P(|x - p| < d_min) <= P(n'(x - p) < d_min) = Phi((d_min - |x^ - p|) / sigma_n),

which is at most ``1 - c`` exactly when ``|x^ - p| >= d_min + z sigma_n``.  The bound is
tight when ``sigma_n`` is small against ``d_min`` (the disc's edge is then flat on the
scale of the spread) and conservative when it is large.

``clearance_radius`` is the one formula, written over an array namespace
(``models.ops``), so the safety layer evaluates it on NumPy arrays and a horizon
planner can put it in its clearance rows on CasADi symbols: a row
``dx^2 + dy^2 >= clearance_radius(ops, dx, dy, ...)^2`` at a stage's position, with
that stage's predicted position covariance (or the current one held over the
horizon).  ``clearance_quantile(scenario)`` gives its ``z`` (0 under ``"estimate"``,
where the radius is ``d_min`` itself).
"""

from __future__ import annotations

from statistics import NormalDist

ESTIMATE, CHANCE = "estimate", "chance"
CLEARANCE_MODELS = (ESTIMATE, CHANCE)
# A position within this relative distance of its clearance radius counts as on it: a
# rotation lands on the circle only up to rounding.
CLEARANCE_RTOL = 1e-9
# The default confidence c: a platform riding the inflated circle has the true target inside
# d_min with probability at most 1e-4 at a step.  A run rides it for tens of platform-steps,
# its estimate errors are correlated from step to step, and the EKF's covariance is
# optimistic with one platform; at c = 0.999 straight flight on single-platform-bot breached
# d_min of the truth in 2 of 20 runs, at 0.9999 in none (docs/deviations.md).
DEFAULT_CONFIDENCE = 0.9999
CONFIDENCE_RANGE = (0.5, 0.999999)  # z from 0 (the estimate's radius) to 4.75
# Added to |p - x^|^2 in the direction's norm so a platform on the estimate itself gets d_min
# (its direction is undefined there), m^2; far below any distance a run sees.
DIRECTION_EPS_M2 = 1e-12


def confidence_problem(value) -> str | None:
    """Why ``value`` cannot be a ``clearance_confidence`` (a number in ``CONFIDENCE_RANGE``), or None."""
    lo, hi = CONFIDENCE_RANGE
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (lo <= value <= hi):
        return f"must be a probability in [{lo}, {hi}], got {value!r:.60}"
    return None


def quantile(confidence: float) -> float:
    """``z = Phi^-1(confidence)``, the standard normal quantile (0 at 0.5)."""
    return NormalDist().inv_cdf(float(confidence))


def clearance_quantile(scenario) -> float:
    """The ``z`` of ``scenario``'s clearance model: 0 under ``"estimate"``, else the
    quantile of its ``clearance_confidence``."""
    if scenario.clearance_model == ESTIMATE:
        return 0.0
    return quantile(scenario.clearance_confidence)


def clearance_radius(ops, dx_m, dy_m, var_xx_m2, cov_xy_m2, var_yy_m2, d_min_m, z):
    """The clearance radius ``d_min + z sigma_n`` (m) for a platform offset ``(dx, dy)``
    from the predicted target (either sign: only the line matters), with the predicted
    position covariance ``[[var_xx, cov_xy], [cov_xy, var_yy]]`` (m^2).

    ``sigma_n^2 = n' P n`` with ``n = (dx, dy) / |(dx, dy)|``.  Elementwise over
    ``ops``'s arrays or symbols (``models.ops.NUMPY``, ``casadi_ops()``); ``z = 0``
    gives ``d_min``.  The promise: a true target ``N(x^, P)`` lies within ``d_min`` of a
    platform at this distance or farther with probability at most ``1 - Phi(z)``.
    """
    r2 = dx_m * dx_m + dy_m * dy_m + DIRECTION_EPS_M2
    along = (dx_m * dx_m * var_xx_m2 + 2.0 * dx_m * dy_m * cov_xy_m2 + dy_m * dy_m * var_yy_m2) / r2
    return d_min_m + z * ops.sqrt(along)
