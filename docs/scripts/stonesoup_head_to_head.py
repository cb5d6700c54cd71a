"""Our planners against Stone Soup's sensor managers, set up as Stone Soup's tutorials set
a problem up (docs/stonesoup.md, "Against Stone Soup's sensor managers").

Every arm flies the same Stone Soup objects: platforms (``FixedPlatform``s moved by our
turn-limited ``HeadingMovable``, 30 m/s, 40 deg a step) carrying Stone Soup's own bearing
sensor (``RadarBearing``, 1 deg), tracked by Stone Soup's filter with one update per
sensor, as its tutorials do.  Two set-ups:

* ``ekf``: Stone Soup's EKF tracks; its managers score actions with its
  ``UncertaintyRewardFunction`` (the sensor-management tutorials' reward):
  ``BruteForceSensorManager`` over the movable's headings, ``OptimizeBruteSensorManager``
  (9 grid points) and ``OptimizeBasinHoppingSensorManager`` (10 iterations) over its
  real-number interface, given the platforms as what they optimise and their reward
  through ``PlatformSensorsReward`` (without it every configuration scores 0).
* ``pf``: Stone Soup's particle filter tracks (its ``ParticlePredictor``,
  ``ParticleUpdater``, ``ESSResampler``, ``MCMCRegulariser``, as its actionable-platform
  example); its brute force scores actions with ``ExpectedKLDivergence`` (that example's
  reward).

Against them, on the same tracker, ``PlannerSensorManager`` with our planners.  Each seed
gives every arm the same truth (the scenario's stationary target) and the same
measurement noise (one standard normal per step and platform, times the sensor's
standard deviation); the particle filter's own draws (NumPy's global generator, Stone
Soup's) start from the seed in every arm.  Every arm's headings pass through our safety
layer (clearance around the tracker's predicted target, then the turn clamp), so that
all keep the same clearance; a breach is a platform within ``d_min`` of the true target.
The arms of a seed run one after another in one process (the order rotating by seed), so
their decision times are measured side by side.

    python docs/scripts/stonesoup_head_to_head.py --seeds 0:30 --steps 40 --setup pf

Prints, per arm, the position RMSE at a few steps, the paired difference of the position
error against the reference arm (``--reference``) at those steps (mean and 95% interval
over the seeds, metres; positive: the arm's error is larger), the median and mean wall
time of a decision, and the breaches.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from stonesoup.platform import FixedPlatform
from stonesoup.predictor.kalman import ExtendedKalmanPredictor
from stonesoup.predictor.particle import ParticlePredictor
from stonesoup.regulariser.particle import MCMCRegulariser
from stonesoup.resampler.particle import ESSResampler
from stonesoup.sensor.radar.radar import RadarBearing
from stonesoup.sensormanager import BruteForceSensorManager
from stonesoup.sensormanager.optimise import OptimizeBasinHoppingSensorManager, OptimizeBruteSensorManager
from stonesoup.sensormanager.reward import ExpectedKLDivergence, UncertaintyRewardFunction
from stonesoup.types.array import CovarianceMatrix, StateVector, StateVectors
from stonesoup.types.groundtruth import GroundTruthState
from stonesoup.types.hypothesis import SingleHypothesis
from stonesoup.types.prediction import GaussianStatePrediction
from stonesoup.types.state import ParticleState
from stonesoup.types.track import Track
from stonesoup.updater.kalman import ExtendedKalmanUpdater
from stonesoup.updater.particle import ParticleUpdater

from compare.stonesoup import HeadingAction, PlannerSensorManager, movables
from models import load_scenario
from models.safety import apply_safety
from models.stonesoup import timestamp, transition_model
from models.stonesoup_movable import PlatformSensorsReward

SHOWN = (10, 20, 30, 40)
OURS = (("greedy", "greedy", {}), ("greedy-logdet", "greedy", {"objective": "logdet"}),
        ("nlp-h5", "nlp", {"horizon": 5}),
        ("nlp-h10-logdet", "nlp", {"horizon": 10, "objective": "logdet", "stage": "terminal"}),
        ("nlp-h20-logdet", "nlp", {"horizon": 20, "objective": "logdet", "stage": "terminal"}))
DEFAULT_OURS = ("greedy", "greedy-logdet", "nlp-h5")  # the lookahead ones only when --arms names them


def problem(platforms: int):
    """paper-b (one platform) or paper-a (three) with Stone Soup's sensor: range-independent
    1 deg noise (gamma = 0), a prior of 1 km and 1 m/s around a guess 1.4 km off, and a
    little process noise in the filter (q = 1e-3 m^2/s^4), as a Stone Soup tracker has."""
    base = load_scenario("paper-b" if platforms == 1 else "paper-a")
    return base.replace(noise_exponent=0.0, ekf_state0=np.array([4000.0, 0.0, 0.0, 0.0]),
                        ekf_cov0=np.diag([1e6, 1.0, 1e6, 1.0]), ekf_accel_var=np.array([1e-3, 1e-3]),
                        threats=(), platform_headings0=None)


def tracker(scenario, setup: str, particles: int):
    """(predictor, updater, prior state) of Stone Soup's filter for ``setup``."""
    model = transition_model(scenario)
    t0 = timestamp(scenario, 0)
    if setup == "ekf":
        prior = GaussianStatePrediction(StateVector(scenario.ekf_state0), CovarianceMatrix(scenario.ekf_cov0),
                                        timestamp=t0)
        return ExtendedKalmanPredictor(model), ExtendedKalmanUpdater(measurement_model=None), prior
    cloud = np.random.multivariate_normal(scenario.ekf_state0, scenario.ekf_cov0, particles).T
    prior = ParticleState(StateVectors(cloud), weight=np.full(particles, 1.0 / particles), timestamp=t0)
    prior.parent = prior
    updater = ParticleUpdater(measurement_model=None, resampler=ESSResampler(), regulariser=MCMCRegulariser())
    return ParticlePredictor(model), updater, prior


def arms(setup: str) -> dict:
    """Label -> a function (platforms, predictor, scenario) -> a sensor manager."""
    def reward(predictor):
        if setup == "ekf":
            return UncertaintyRewardFunction(predictor, ExtendedKalmanUpdater(measurement_model=None))
        return ExpectedKLDivergence(predictor=predictor, updater=ParticleUpdater(measurement_model=None))

    stone_soup = {
        "ss-brute": lambda ps, pr, s: BruteForceSensorManager(platforms=set(ps), reward_function=reward(pr)),
        # the optimising managers optimise what they are given as sensors (the platforms here), and
        # UncertaintyRewardFunction scores only the sensors a configuration names: add the platforms'
        "ss-optbrute": lambda ps, pr, s: OptimizeBruteSensorManager(
            sensors=set(ps), take_sensors_from_platforms=False, n_grid_points=9,
            reward_function=PlatformSensorsReward(reward=reward(pr))),
        "ss-basinhop": lambda ps, pr, s: OptimizeBasinHoppingSensorManager(
            sensors=set(ps), take_sensors_from_platforms=False, n_iter=10,
            reward_function=PlatformSensorsReward(reward=reward(pr))),
    }
    if setup == "pf":
        stone_soup = {"ss-brute": stone_soup["ss-brute"]}  # ExpectedKLDivergence, as the example
    ours = {label: (lambda ps, pr, s, name=name, options=options:
                    PlannerSensorManager(scenario=s, movables=ps, planner=name, planner_options=options))
            for label, name, options in OURS}
    return {**stone_soup, **ours}


def safe(chosen: dict, platforms, centre_xy, scenario) -> dict:
    """Stone Soup's chosen headings through our safety layer (clearance around the
    tracker's predicted target, then the turn clamp), as ours are."""
    order = [p for p in platforms if p in chosen and chosen[p]]
    if not order:
        return chosen
    positions = np.array([np.ravel(p.position) for p in order])
    headings = np.array([p.heading_rad for p in order])
    wanted = np.array([chosen[p][0].target_value for p in order])
    out = apply_safety(positions[None], headings[None], wanted[None], np.asarray(centre_xy)[None], scenario).headings[0]
    fixed = dict(chosen)
    for p, h in zip(order, out):
        a = chosen[p][0]
        fixed[p] = [HeadingAction(generator=a.generator, end_time=a.end_time, target_value=float(h))]
    return fixed


def update_all(state, platforms, predictor, updater, truth, noise_rad, t):
    """One Stone Soup update per sensor at ``t`` (the tutorials' way), appended to a list."""
    out = []
    for i, platform in enumerate(platforms):
        sensor = next(iter(platform.sensors))
        (det,) = sensor.measure({truth}, noise=np.array([[noise_rad[i]]]))
        prediction = predictor.predict(state, timestamp=t)
        state = updater.update(SingleHypothesis(prediction, det))
        out.append(state)
    return out


def run_arm(label, make, scenario, setup, seed, steps, noise, particles, resolution_rad):
    """One arm's run of ``seed``: (position error (steps + 1,), decision seconds, breaches)."""
    np.random.seed(seed)  # Stone Soup's particle filter and resampler draw from NumPy's global generator
    sigma = scenario.bearing_sigma_rad
    platforms = [FixedPlatform(movement_controller=m, sensors=[RadarBearing(
        ndim_state=4, position_mapping=(0, 2), noise_covar=np.array([[sigma**2]]))])
        for m in movables(scenario, resolution_rad=resolution_rad)]
    predictor, updater, prior = tracker(scenario, setup, particles)
    manager = make(platforms, predictor, scenario)
    target = np.asarray(scenario.target_state0, dtype=float)
    errors, seconds, breaches, track = [], [], 0, Track()
    for k in range(steps + 1):
        t = timestamp(scenario, k)
        if k:
            start = time.perf_counter()
            chosen = manager.choose_actions({track}, t)[0]
            seconds.append(time.perf_counter() - start)
            if label.startswith("ss-"):
                centre = np.ravel(predictor.predict(track.state, timestamp=t).mean)[[0, 2]]
                chosen = safe(chosen, platforms, centre, scenario)
            for actionable, actions in chosen.items():
                if actions:
                    actionable.add_actions(actions)
                actionable.act(t)
        truth = GroundTruthState(StateVector(target), timestamp=t)
        updates = update_all(track.state if k else prior, platforms, predictor, updater, truth, sigma * noise[k], t)
        for u in updates:
            track.append(u)
        errors.append(float(np.hypot(*(np.ravel(track.state.mean)[[0, 2]] - target[[0, 2]]))))
        breaches += sum(np.hypot(*(np.ravel(p.position) - target[[0, 2]])) < scenario.d_min_m for p in platforms)
    return np.array(errors), seconds, breaches


def paired(a, b):
    d = np.asarray(a) - np.asarray(b)
    half = 1.96 * d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else float("nan")
    return d.mean(), d.mean() - half, d.mean() + half


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:30")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--platforms", type=int, choices=(1, 3), default=1)
    parser.add_argument("--setup", choices=("ekf", "pf"), default="pf")
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--resolution-deg", type=float, default=10.0, help="the spacing of the brute force's headings")
    parser.add_argument("--arms", default=None, help="comma-separated labels (default: Stone Soup's managers of the "
                                                     "set-up, greedy, greedy-logdet, nlp-h5)")
    parser.add_argument("--reference", default="ss-brute")
    args = parser.parse_args(argv)
    lo, hi = (int(v) for v in args.seeds.split(":"))
    scenario = problem(args.platforms)
    table = arms(args.setup)
    labels = args.arms.split(",") if args.arms else [a for a in table if a.startswith("ss-") or a in DEFAULT_OURS]
    unknown = [a for a in labels if a not in table]
    if unknown:
        parser.error(f"--arms: unknown {', '.join(unknown)} (of {', '.join(table)})")
    errors = {label: [] for label in labels}
    seconds = {label: [] for label in labels}
    breaches = dict.fromkeys(labels, 0)
    for seed in range(lo, hi):
        noise = np.random.default_rng(seed).standard_normal((args.steps + 1, scenario.n_platforms))
        order = labels[seed % len(labels):] + labels[:seed % len(labels)]
        for label in order:
            e, s, b = run_arm(label, table[label], scenario, args.setup, seed, args.steps, noise, args.particles,
                              math.radians(args.resolution_deg))
            errors[label].append(e)
            seconds[label].extend(s)
            breaches[label] += b
    shown = [k for k in SHOWN if k <= args.steps]
    print(f"{args.setup}, {scenario.n_platforms} platform(s), seeds {args.seeds}, {args.steps} steps, "
          f"brute-force headings {args.resolution_deg:g} deg apart")
    for label in labels:
        e = np.array(errors[label])
        rmse = "  ".join(f"k={k}: {math.sqrt(np.mean(e[:, k] ** 2)):7.1f}" for k in shown)
        line = f"{label:14s} RMSE (m) {rmse}  decision ms median {1e3 * statistics.median(seconds[label]):8.2f} " \
               f"mean {1e3 * statistics.fmean(seconds[label]):8.2f}  breaches {breaches[label]}"
        if args.reference in errors and label != args.reference:
            ref = np.array(errors[args.reference])
            line += "  vs " + args.reference + ": " + "  ".join(
                "k={}: {:+.1f} [{:+.1f}, {:+.1f}]".format(k, *paired(e[:, k], ref[:, k])) for k in shown)
        print(line)


if __name__ == "__main__":
    main()
