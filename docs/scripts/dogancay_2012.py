"""Doğançay (2012) on its own scenario (``dogancay-2012``), for docs/published.md: the
angular separation of the UAVs (item 6), what each of our choices does to the ratio of
straight flight to the optimised paths at k = 15 (item 5), and the geometry once the UAVs
have arrived.

    python docs/scripts/dogancay_2012.py --seeds 0:200 --steps 15,30   # separations
    python docs/scripts/dogancay_2012.py --choices --seeds 0:200       # the table over choices
    python docs/scripts/dogancay_2012.py --arrival 150 --seeds 0:40    # after the UAVs arrive

Separations: the three pairwise separations of the lines of sight from the true emitter
to the UAVs (as lines, modulo 180 deg, in [0, 90]: what the Fisher information sees),
sorted, as the mean and the 10th-90th percentiles over the seeds.  The D-optimal geometry
of three UAVs at equal range has its lines 60 deg apart (the UAVs 60 and 120 deg apart in
direction): 60, 60, 60 here.  Its D-efficiency, ``sum_{i<j} sin^2(theta_i - theta_j)``
over its largest value 9/4 (the determinant of the information of three bearings at equal
range, Bishop et al. 2010), is 1 there.

Choices: each row changes one of our readings of the paper (or several, where said) and
gives, at k = 15, the ratio of straight flight's mean to the D-optimal step's
(``greedy`` with ``objective = "logdet"``) and to greedy's, in the squared error (with
a 95% interval, a paired bootstrap over the seeds), in the filter's trace ``tr_pos
P_{k|k}`` and in the posterior CRLB along the flown paths; and the D-optimal step's
separations at k = 30, their D-efficiency, its mean range then and its MSE over its trace
at k = 15 (1 for a consistent filter).  Three readings need what the scenario file cannot
say, so they are made here:

- the no-fly zones kept by the paper's waypoint rule (``ZoneWaypointRule``): the
  planner's heading is rotated so that the next waypoint is outside each zone, inflated
  to eq. 50's radius (``models.viability.inflated_clearance_m``), before the safety
  layer's turn clamp, the same rotate-then-clamp the paper's rule keeps d_min with
  (``models.safety.rotate_for_clearance``); the planners then see no threat penalty;
- the D-optimal step on the information of the next bearings alone
  (``NextBearingsOnly``), not of the prior's and every earlier bearing's with them;
- straight flight that holds each UAV's first heading (``HoldHeading``), or flies at the
  true emitter (``FlyAt``).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from compare.simulate import simulate_batch
from models import load_scenario
from models.safety import rotate_for_clearance
from models.viability import inflated_clearance_m
from planners import make_planner
from planners.base import OK, Plan, Planner, plan_request

PLANNERS = (("greedy", {}), ("greedy-logdet", {"objective": "logdet"}), ("straight", {}))
LOGDET = {"objective": "logdet"}
FLAT_M2 = 1e9  # a position variance far above what the next bearings leave (NextBearingsOnly)
BOOTSTRAP = 2000  # resamples of the seeds for the interval of a ratio of means


# ---------------------------------------------------------------- what a scenario file cannot say


class ZoneWaypointRule(Planner):
    """``inner``'s headings, then each no-fly zone ``(centre_m, radius_m)`` kept by the
    waypoint rule: a heading whose next waypoint falls inside a zone is rotated by the
    least angle that puts it on the zone's circle (``rotate_for_clearance``).  The safety
    layer's turn clamp follows, as after the paper's d_min rotation."""

    name = "zone-waypoint-rule"
    threat_models = ()  # the zones are kept here, not in the cost

    def __init__(self, inner: Planner, zones):
        super().__init__()
        self.inner, self.zones = inner, tuple(zones)

    def reset(self, scenario, seed: int = 0) -> None:
        self.inner.reset(scenario, seed)

    def plan(self, request) -> Plan:
        plan = self.inner.plan(request)
        headings = np.array(plan.headings_rad, dtype=float)
        step_m = request.scenario.speed_mps * request.scenario.dt_s
        for centre_m, radius_m in self.zones:
            headings, _ = rotate_for_clearance(request.positions_m, headings, centre_m, radius_m, step_m)
        return Plan(headings, plan.status, plan.objective)


class NextBearingsOnly(Planner):
    """``inner`` (greedy with the D-optimal objective) asked about the next bearings alone:
    its prior's position covariance replaced by a flat one (``FLAT_M2`` on the diagonal),
    so that the log-determinant it steps down is that of the information of the next
    bearings only, not of the prior's and every earlier bearing's with them."""

    name = "next-bearings-only"
    threat_models = ()

    def __init__(self, inner: Planner):
        super().__init__()
        self.inner = inner

    def reset(self, scenario, seed: int = 0) -> None:
        self.inner.reset(scenario, seed)

    def plan(self, request) -> Plan:
        P = np.array(request.prior.P, dtype=float)
        P[0::2, 0::2] = np.diag([FLAT_M2, FLAT_M2])
        flat = plan_request(request.step, (request.prior.x, P), request.posterior, request.predicted,
                            request.positions_m, request.headings_rad, request.scenario, request.cost)
        return self.inner.plan(flat)


class HoldHeading(Planner):
    """Straight flight in the strict sense: every UAV holds the heading it started with."""

    name = "hold-heading"
    threat_models = ()

    def plan(self, request) -> Plan:
        return Plan(np.array(request.headings_rad, dtype=float), OK)


class FlyAt(Planner):
    """Every UAV flies at a fixed point (here the true emitter)."""

    name = "fly-at"
    threat_models = ()

    def __init__(self, point_m):
        super().__init__()
        self.point_m = np.asarray(point_m, dtype=float)

    def plan(self, request) -> Plan:
        d = self.point_m - request.positions_m
        return Plan(np.arctan2(d[:, 1], d[:, 0]), OK)


# ---------------------------------------------------------------- the readings


@dataclass(frozen=True)
class Reading:
    """One reading of the paper's set-up: scenario changes, how the no-fly zones are kept
    (``"penalty"`` as shipped, ``"rule"`` the waypoint rule, ``"none"``), the estimator and
    the straight-flight baseline (``"estimate"`` as shipped, ``"hold"``, ``"truth"``)."""

    label: str
    changes: tuple = ()
    zones: str = "penalty"
    estimator: str = "ekf"
    baseline: str = "estimate"
    next_only: bool = False  # the D-optimal step on the next bearings' information alone

    def scenario(self):
        s = load_scenario("dogancay-2012")
        changes = dict(self.changes)
        if "prior_sd_m" in changes:
            sd = changes.pop("prior_sd_m")
            changes["ekf_cov0"] = np.diag([sd**2, 1e-4, sd**2, 1e-4])
        s = s.replace(**changes)
        return s.replace(threats=()) if self.zones != "penalty" else s

    def zone_circles(self):
        """The zones the waypoint rule keeps, at eq. 50's inflated radii (m)."""
        if self.zones != "rule":
            return ()
        s = load_scenario("dogancay-2012").replace(**{k: v for k, v in self.changes if k == "max_turn_rad"})
        step_m = s.speed_mps * s.dt_s
        return tuple((t.center_m, inflated_clearance_m(math.sqrt(t.kappa_m2), step_m, s.max_turn_rad))
                     for t in s.threats)

    def planner(self, name: str, options: dict, scenario) -> Planner:
        if name == "straight" and self.baseline == "hold":
            inner = HoldHeading()
        elif name == "straight" and self.baseline == "truth":
            inner = FlyAt(scenario.target_state0[[0, 2]])
        else:
            inner = make_planner(name, **options)
            if self.next_only and options == LOGDET:
                inner = NextBearingsOnly(inner)
        zones = self.zone_circles()
        return ZoneWaypointRule(inner, zones) if zones else inner


VARIANCE = (("noise_exponent", 0.8),)
SHIPPED = Reading("as shipped (σ d^0.8 a standard deviation; zones as eq. 26's penalty; EKF; at the estimate)")
ALTERNATIVE = Reading("variance and the waypoint rule", VARIANCE, zones="rule")
ALTERNATIVE_NEXT = Reading("variance, the waypoint rule, D-optimal on the next bearings alone", VARIANCE,
                           zones="rule", next_only=True)
READINGS = (
    SHIPPED,
    Reading("noise: the variance grows as d^0.8 (γ = 0.8)", VARIANCE),
    Reading("zones: the waypoint rule (eq. 50's radii), no penalty", zones="rule"),
    Reading("zones: none", zones="none"),
    Reading("prior: mean drawn from the prior", (("prior_mean", "drawn"),)),
    Reading("prior: 1 km standard deviation", (("prior_sd_m", 1000.0),)),
    Reading("prior: 10 km standard deviation", (("prior_sd_m", 10000.0),)),
    Reading("d_min = 0.5 km", (("d_min_m", 500.0),)),
    Reading("turn limit: none", (("max_turn_rad", math.pi),)),
    Reading("turn limit: 20°", (("max_turn_rad", math.radians(20.0)),)),
    Reading("estimator: UKF", estimator="ukf"),
    Reading("estimator: rp-ekf (a bank of 8 EKFs)", estimator="rp-ekf"),
    Reading("straight: each UAV holds its first heading", baseline="hold"),
    Reading("straight: at the true emitter", baseline="truth"),
    ALTERNATIVE,
    Reading("variance, the waypoint rule, UKF", VARIANCE, zones="rule", estimator="ukf"),
    Reading("variance, the waypoint rule, rp-ekf", VARIANCE, zones="rule", estimator="rp-ekf"),
    Reading("variance, the waypoint rule, holding the heading", VARIANCE, zones="rule", baseline="hold"),
    Reading("D-optimal on the next bearings alone, the waypoint rule", zones="rule", next_only=True),
    ALTERNATIVE_NEXT,
)


# ---------------------------------------------------------------- measures


def separations_deg(positions, target_xy) -> np.ndarray:
    """Sorted pairwise separations (S, 3) of three lines of sight, modulo 180 deg."""
    d = positions - target_xy  # (S, 3, 2)
    a = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    pairs = [np.abs((a[:, i] - a[:, j] + 90.0) % 180.0 - 90.0) for i, j in ((0, 1), (1, 2), (0, 2))]
    return np.sort(np.stack(pairs, axis=1), axis=1)


def d_efficiency(separations) -> np.ndarray:
    """``sum sin^2`` of the pairwise separations over its largest value, 9/4 (S,)."""
    return np.sum(np.sin(np.radians(separations)) ** 2, axis=-1) / 2.25


def ratio_interval(baseline, optimised, rng) -> tuple[float, float, float]:
    """The ratio of the means and its 95% interval, resampling the seeds in pairs."""
    idx = rng.integers(0, len(baseline), (BOOTSTRAP, len(baseline)))
    boot = baseline[idx].mean(axis=1) / optimised[idx].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(baseline.mean() / optimised.mean()), float(lo), float(hi)


def fly(reading: Reading, name: str, options: dict, seeds, steps: int):
    scenario = reading.scenario()
    planners = [reading.planner(name, options, scenario) for _ in seeds]
    return simulate_batch(scenario, planners, seeds, steps=steps, estimator=reading.estimator)


def choice_row(reading: Reading, seeds, k: int = 15, steps: int = 30) -> str:
    """One Markdown row of the table over choices (see the module docstring)."""
    runs = {label: fly(reading, label.split("-")[0], options, seeds, steps) for label, options in PLANNERS}
    metric = {label: {"se": np.array([r.sq_err[k] for r in rs]),
                      "trace": np.array([r.mse_filter[k] for r in rs]),
                      "crlb": np.array([r.crlb[k] for r in rs])} for label, rs in runs.items()}
    rng = np.random.default_rng(0)
    cells = []
    for label in ("greedy-logdet", "greedy"):
        m, lo, hi = ratio_interval(metric["straight"]["se"], metric[label]["se"], rng)
        cells.append(f"{m:.1f} [{lo:.1f}, {hi:.1f}]")
    for what in ("trace", "crlb"):
        cells.append(f"{metric['straight'][what].mean() / metric['greedy-logdet'][what].mean():.1f}")
    ld = runs["greedy-logdet"]
    target = np.asarray(ld[0].truth[0])[[0, 2]]
    final = np.array([r.positions[steps] for r in ld])
    sep = separations_deg(final, target)
    range_km = np.linalg.norm(final - target, axis=-1).mean() / 1000.0
    consistency = metric["greedy-logdet"]["se"].mean() / metric["greedy-logdet"]["trace"].mean()
    cells += [", ".join(f"{v:.0f}" for v in sep.mean(axis=0)), f"{d_efficiency(sep).mean():.2f}",
              f"{range_km:.1f}", f"{consistency:.1f}"]
    return f"| {reading.label} | " + " | ".join(cells) + " |"


def choices_table(seeds) -> None:
    print("| reading | MSE ratio, D-optimal [95%] | MSE ratio, greedy [95%] | trace ratio | CRLB ratio "
          "| D-optimal's separations at k = 30 (deg) | their D-efficiency | its mean range at k = 30 (km) "
          "| its MSE / trace at k = 15 |")
    print("|---|---|---|---:|---:|---|---:|---:|---:|")
    for reading in READINGS:
        print(choice_row(reading, seeds), flush=True)


def arrival(seeds, steps: int) -> None:
    """When the UAVs arrive (all three within 1.5 d_min of the emitter) and their geometry
    after: as shipped, under the variance reading with the waypoint rule, and that with
    the D-optimal step on the next bearings alone."""
    checkpoints = [k for k in (15, 30, 50, 75, 100, 150, 200) if k <= steps]
    for reading in (SHIPPED, ALTERNATIVE, ALTERNATIVE_NEXT):
        for label, options in PLANNERS[:2]:
            if reading.next_only and options != LOGDET:
                continue  # greedy's step is the same as under ALTERNATIVE
            runs = fly(reading, label.split("-")[0], options, seeds, steps)
            s = reading.scenario()
            target = s.target_state0[[0, 2]]
            ranges = np.array([np.linalg.norm(r.positions - target, axis=-1).max(axis=1) for r in runs])
            arrived = [int(np.argmax(row < 1.5 * s.d_min_m)) if (row < 1.5 * s.d_min_m).any() else -1
                       for row in ranges]
            first = [a for a in arrived if a >= 0]
            when = f"at median k = {int(np.median(first))}" if first else "never"
            print(f"{reading.label}, {label}: all three within 1.5 d_min {when} ({len(first)}/{len(runs)} runs)")
            for k in checkpoints:
                sep = separations_deg(np.array([r.positions[k] for r in runs]), target)
                eff = d_efficiency(sep)
                print(f"    k = {k:3d}: separations {', '.join(f'{v:.0f}' for v in sep.mean(0))} deg, "
                      f"D-efficiency {eff.mean():.2f}, farthest UAV {ranges[:, k].mean() / 1000:.1f} km")


def separations(seeds, steps) -> None:
    scenario = load_scenario("dogancay-2012")
    target = np.asarray(scenario.target_state0, dtype=float)[[0, 2]]
    for label, options in PLANNERS:
        runs = simulate_batch(scenario, [make_planner(label.split("-")[0], **options) for _ in seeds], seeds,
                              steps=max(steps))
        for k in steps:
            sep = separations_deg(np.array([r.positions[k] for r in runs]), target)
            lo10, hi90 = np.percentile(sep, [10, 90], axis=0)
            cells = ", ".join(f"{m:.0f} [{a:.0f}, {b:.0f}]" for m, a, b in zip(sep.mean(0), lo10, hi90))
            print(f"{label:14s} k = {k:2d}: separations (deg) {cells}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:200")
    parser.add_argument("--steps", default="15,30")
    parser.add_argument("--choices", action="store_true", help="the table over our choices (item 5)")
    parser.add_argument("--arrival", type=int, default=0, metavar="K", help="fly K steps: the geometry after arrival")
    args = parser.parse_args(argv)
    lo, hi = (int(v) for v in args.seeds.split(":"))
    seeds = list(range(lo, hi))
    if args.choices:
        choices_table(seeds)
    elif args.arrival:
        arrival(seeds, args.arrival)
    else:
        separations(seeds, [int(k) for k in args.steps.split(",")])


if __name__ == "__main__":
    main()
