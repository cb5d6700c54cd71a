"""What a Stone Soup user meets on our side of the bridge (the ``stonesoup`` extra; skipped
without it): the turn-limited movable on its own under Stone Soup's managers, the planner
manager's prior, interval and motion model, the checks at construction, and the NEES and
moving-sensor PCRB metric generators."""

from __future__ import annotations

import datetime
import math

import numpy as np
import pytest

pytest.importorskip("stonesoup")

from stonesoup.metricgenerator.manager import MultiManager  # noqa: E402
from stonesoup.metricgenerator.pcrbmetric import PCRBMetric  # noqa: E402
from stonesoup.models.measurement.nonlinear import Cartesian2DToBearing  # noqa: E402
from stonesoup.models.transition.linear import CombinedLinearGaussianTransitionModel, ConstantVelocity  # noqa: E402
from stonesoup.platform import FixedPlatform  # noqa: E402
from stonesoup.predictor.kalman import ExtendedKalmanPredictor, KalmanPredictor  # noqa: E402
from stonesoup.sensor.radar.radar import RadarBearing  # noqa: E402
from stonesoup.sensormanager import BruteForceSensorManager  # noqa: E402
from stonesoup.sensormanager.optimise import OptimizeBruteSensorManager  # noqa: E402
from stonesoup.sensormanager.reward import UncertaintyRewardFunction  # noqa: E402
from stonesoup.types.array import StateVector  # noqa: E402
from stonesoup.types.hypothesis import SingleHypothesis  # noqa: E402
from stonesoup.types.prediction import GaussianStatePrediction  # noqa: E402
from stonesoup.types.state import GaussianState, State  # noqa: E402
from stonesoup.types.track import Track  # noqa: E402
from stonesoup.types.update import GaussianStateUpdate  # noqa: E402
from stonesoup.updater.kalman import ExtendedKalmanUpdater  # noqa: E402

from compare import simulate  # noqa: E402
from compare.simulate import measured_bearings  # noqa: E402
from compare.stonesoup import PlannerSensorManager, movables, to_stonesoup  # noqa: E402
from models import EKF, Belief, InputError, load_scenario  # noqa: E402
from models.bounds import posterior_crlb  # noqa: E402
from models.stonesoup import detection, timestamp  # noqa: E402
from models.stonesoup_metrics import MovingSensorPCRBMetric, NEESMetric  # noqa: E402
from models.stonesoup_movable import HeadingAction, HeadingMovable, PlatformSensorsReward  # noqa: E402
from planners import Plan, Planner  # noqa: E402

PAPER_A = load_scenario("paper-a")
T0 = datetime.datetime(2000, 1, 1)


def movable(heading_deg=0.0, turn_deg=40.0, resolution_deg=None, speed=30.0):
    return HeadingMovable(states=[State(StateVector([0.0, 0.0]), timestamp=T0)], position_mapping=(0, 1),
                          heading_rad=math.radians(heading_deg), speed_mps=speed, max_turn_rad=math.radians(turn_deg),
                          resolution_rad=None if resolution_deg is None else math.radians(resolution_deg))


def offered_turns_deg(m):
    generator = next(iter(m.actions(T0 + datetime.timedelta(seconds=2))))
    return [round(math.degrees(a.target_value - m.heading_rad), 9) for a in generator], generator


# ---------------------------------------------------------------- the movable's action set


def test_headings_offered_stay_within_the_limit_and_include_straight_on():
    """A 40 deg limit at a 30 deg resolution: -40, -20, 0, 20, 40 (evenly spaced, both
    limits, straight on), every one of them in the generator's own action set."""
    turns, generator = offered_turns_deg(movable(resolution_deg=30.0))
    assert turns == [-40.0, -20.0, 0.0, 20.0, 40.0]
    assert all(a in generator for a in generator)


@pytest.mark.parametrize("resolution_deg,count", [(None, 3), (10.0, 9), (7.0, 13), (40.0, 3)])
def test_the_movable_passes_its_resolution(resolution_deg, count):
    turns, _ = offered_turns_deg(movable(resolution_deg=resolution_deg))
    assert len(turns) == count and 0.0 in turns and max(np.diff(turns)) <= (resolution_deg or 40.0) + 1e-9


def test_real_number_interface_for_the_optimising_managers():
    """min, max and the initial value are the current heading and the limit; a value
    beyond the limit is no action."""
    m = movable(heading_deg=170.0, turn_deg=30.0)
    _, generator = offered_turns_deg(m)
    assert (generator.min, generator.initial_value, generator.max) == pytest.approx(
        tuple(math.radians(d) for d in (140.0, 170.0, 200.0)))
    assert generator.action_from_value(math.radians(200.0)).target_value == pytest.approx(math.radians(-160.0))
    assert generator.action_from_value(math.radians(201.0)) is None
    assert generator.action_from_value(float("nan")) is None


def bearing_platform(x, y, heading_deg, resolution_deg):
    """A Stone Soup platform moved by a HeadingMovable, carrying Stone Soup's own bearing sensor."""
    controller = HeadingMovable(states=[State(StateVector([x, y]), timestamp=T0)], position_mapping=(0, 1),
                                heading_rad=math.radians(heading_deg), speed_mps=30.0,
                                max_turn_rad=math.radians(40.0), resolution_rad=math.radians(resolution_deg))
    sensor = RadarBearing(ndim_state=4, position_mapping=(0, 2), noise_covar=np.array([[math.radians(1.0) ** 2]]))
    return FixedPlatform(movement_controller=controller, sensors=[sensor])


def test_stone_soups_managers_steer_the_movable_on_its_own():
    """Stone Soup's brute force (over the offered headings, 10 deg apart) and its optimising
    brute force (over the real-number interface, 9 grid points over the same +-40 deg, the
    platform given as what it optimises, its sensors scored through
    PlatformSensorsReward) steer a platform of ours carrying Stone Soup's sensor, with
    Stone Soup's EKF reward: they choose the same heading, within the limit, and the
    platform flies it."""
    reward = UncertaintyRewardFunction(ExtendedKalmanPredictor(PAPER_A_TRANSITION), ExtendedKalmanUpdater(None))
    track = Track([GaussianState(StateVector([3000.0, 0.0, 2000.0, 0.0]), np.diag([1e6, 1.0, 1e6, 1.0]),
                                 timestamp=T0)])
    t1 = T0 + datetime.timedelta(seconds=2)
    brute, optimised = bearing_platform(0.0, 0.0, 0.0, 10.0), bearing_platform(0.0, 0.0, 0.0, 10.0)
    managers = {brute: BruteForceSensorManager(platforms={brute}, reward_function=reward),
                optimised: OptimizeBruteSensorManager(sensors={optimised}, take_sensors_from_platforms=False,
                                                      reward_function=PlatformSensorsReward(reward=reward),
                                                      n_grid_points=9)}
    headings = []
    for platform, manager in managers.items():
        actions = manager.choose_actions({track}, t1)[0][platform]  # (a platform's sensor has no actions)
        heading = actions[0].target_value
        assert abs(heading) <= math.radians(40.0) + 1e-12
        platform.add_actions(actions)
        platform.act(t1)
        np.testing.assert_allclose(np.ravel(platform.position), 60.0 * np.array([math.cos(heading), math.sin(heading)]))
        headings.append(heading)
    assert headings[0] == pytest.approx(headings[1], abs=1e-9)
    assert reward({optimised: actions}, {track}, t1) == 0.0  # Stone Soup's reward alone does not see the sensor


PAPER_A_TRANSITION = CombinedLinearGaussianTransitionModel([ConstantVelocity(1e-6), ConstantVelocity(1e-6)])


# ---------------------------------------------------------------- the planner manager


class Recording(Planner):
    """Flies straight on and keeps each request it is handed."""

    name = "recording"

    def __init__(self, **options):
        super().__init__(**options)
        self.requests = []

    def plan(self, request):
        self.requests.append(request)
        return Plan(np.array(request.headings_rad))


def per_sensor_track(scenario, prior, bearings, positions, k):
    """A Stone Soup track whose step-k bearings went in one EKF update per sensor."""
    ekf, belief = EKF(scenario), prior
    states, prediction = [], GaussianStatePrediction(prior.x, prior.P, timestamp=timestamp(scenario, k))
    for i in range(scenario.n_platforms):
        belief = ekf.update(belief, bearings[i:i + 1], positions[i:i + 1])
        hypothesis = SingleHypothesis(prediction, detection(scenario, bearings[i:i + 1], positions[i:i + 1], k, None))
        update = GaussianStateUpdate(belief.x, belief.P, hypothesis=hypothesis, timestamp=timestamp(scenario, k))
        states.append(update)
        prediction = GaussianStatePrediction(belief.x, belief.P, timestamp=timestamp(scenario, k))  # the next one's
    return Track(states), belief


def test_prior_with_one_update_per_sensor_is_the_steps_prediction():
    """With one update per sensor, the request's prior is the prediction the step started
    from (not the posterior after N - 1 sensors), and its posterior the last update."""
    run = simulate(PAPER_A, Recording(), seed=2, steps=3)
    z, recording = measured_bearings(run), Recording()
    manager = PlannerSensorManager(scenario=PAPER_A, movables=movables(PAPER_A), planner=recording)
    ekf = EKF(PAPER_A)
    prior = ekf.initial
    track, posterior = per_sensor_track(PAPER_A, prior, z[0], run.positions[0], 0)
    manager.choose_actions({track}, timestamp(PAPER_A, 1))
    (request,) = recording.requests
    np.testing.assert_array_equal(request.prior.x, prior.x)
    np.testing.assert_array_equal(request.prior.P, prior.P)
    np.testing.assert_array_equal(request.posterior.x, posterior.x)


def test_interval_and_motion_model_are_the_users():
    """Asked two scenario steps ahead with a Stone Soup transition model, the manager plans
    over 2 dt (the request's scenario), predicts with the user's model (the request's
    predicted belief is Stone Soup's Kalman prediction) and the movables fly 2 v dt."""
    model = CombinedLinearGaussianTransitionModel([ConstantVelocity(0.05), ConstantVelocity(0.05)])
    recording, platforms = Recording(), movables(PAPER_A)
    manager = PlannerSensorManager(scenario=PAPER_A, movables=platforms, planner=recording, transition_model=model)
    state = GaussianState(StateVector(PAPER_A.ekf_state0), PAPER_A.ekf_cov0, timestamp=T0)
    t2 = T0 + datetime.timedelta(seconds=2 * PAPER_A.dt_s)
    chosen = manager.choose_actions({Track([state])}, t2)[0]
    (request,) = recording.requests
    assert request.scenario.dt_s == 2 * PAPER_A.dt_s
    expected = KalmanPredictor(model).predict(state, timestamp=t2)
    np.testing.assert_allclose(request.predicted.x, np.ravel(expected.state_vector), rtol=1e-12)
    np.testing.assert_allclose(request.predicted.P, expected.covar, rtol=1e-12)
    for platform, actions in chosen.items():
        start = np.ravel(platform.position).copy()
        platform.add_actions(actions)
        platform.act(t2)
        assert np.hypot(*(np.ravel(platform.position) - start)) == pytest.approx(2 * PAPER_A.speed_mps * PAPER_A.dt_s)


def test_platforms_with_stone_soups_sensors():
    """The manager steers Stone Soup platforms moved by HeadingMovables (their sensors
    Stone Soup's own) as it steers the movables themselves."""
    bare, mounted = movables(PAPER_A), [FixedPlatform(movement_controller=m) for m in movables(PAPER_A)]
    track = Track([GaussianState(StateVector(PAPER_A.ekf_state0), PAPER_A.ekf_cov0, timestamp=timestamp(PAPER_A, 0))])
    t1 = timestamp(PAPER_A, 1)
    for group in (bare, mounted):
        manager = PlannerSensorManager(scenario=PAPER_A, movables=group, planner="greedy")
        for actionable, actions in manager.choose_actions({track}, t1)[0].items():
            actionable.add_actions(actions)
            actionable.act(t1)
    np.testing.assert_array_equal([np.ravel(p.position) for p in bare], [np.ravel(p.position) for p in mounted])


# ---------------------------------------------------------------- checks at construction


@pytest.mark.parametrize("kwargs,message", [
    ({"planner": "nlp", "planner_options": {"horizon": 1000}}, "horizon: a horizon must be at most 100"),
    ({"movables": movables(PAPER_A)[:2]}, "2 movables for a scenario of 3 platforms"),
    ({"movables": [object()] * 3}, "movables must be HeadingMovables"),
    ({"planner": "no-such-planner"}, "no-such-planner"),
    ({"planner_options": {"gradient": "magic"}}, "gradient must be 'fd' or 'exact'"),
])
def test_manager_checks_at_construction(kwargs, message):
    with pytest.raises(InputError, match=message) as error:
        PlannerSensorManager(**{"scenario": PAPER_A, "movables": movables(PAPER_A), **kwargs})
    assert "\n" not in str(error.value)


def test_export_checks_the_noise_scale():
    run = simulate(PAPER_A, Recording(), seed=0, steps=2)
    for bad in (float("nan"), -1.0, float("inf")):
        with pytest.raises(InputError, match="to_stonesoup: noise_scale must be a number in"):
            to_stonesoup(run, noise_scale=bad)


def test_movable_refuses_time_travel_and_nan():
    m = movable()
    m.move(T0 + datetime.timedelta(seconds=2))
    with pytest.raises(InputError, match="cannot move back in time"):
        m.move(T0 + datetime.timedelta(seconds=1))
    generator = next(iter(m.actions(T0 + datetime.timedelta(seconds=4))))
    with pytest.raises(InputError, match="a heading must be a finite number"):
        m.add_actions([HeadingAction(generator=generator, end_time=generator.end_time, target_value=float("nan"))])
    with pytest.raises(InputError, match="speed_mps must be a positive finite number"):
        movable(speed=float("nan"))


# ---------------------------------------------------------------- metric generators


def metrics_of(exported, *generators):
    manager = MultiManager(list(generators))
    manager.add_data({"tracks": {exported.track}, "groundtruth_paths": {exported.truth},
                      "detections": set(exported.detections)})
    return manager.generate_metrics()


def test_nees_metric_over_an_exported_run():
    run = simulate(PAPER_A, Recording(), seed=3, steps=12)
    result = metrics_of(to_stonesoup(run), NEESMetric(mapping=(0, 2)), NEESMetric(generator_name="full"))
    for name, index in (("nees_generator", [0, 2]), ("full", [0, 1, 2, 3])):
        (metric,) = result[name].values()
        e = (run.estimate - run.truth)[:, index]
        P = run.covariance[:, index][:, :, index]
        expected = np.einsum("ki,ki->k", e, np.linalg.solve(P, e[..., None])[..., 0])
        np.testing.assert_allclose([m.value for m in metric.value], expected, rtol=1e-12)


def test_moving_sensor_pcrb_is_our_bound_along_the_exported_run():
    run = simulate(PAPER_A, Recording(), seed=4, steps=12)
    result = metrics_of(to_stonesoup(run), MovingSensorPCRBMetric(scenario=PAPER_A))
    (metric,) = result["moving_pcrb_generator"].values()
    np.testing.assert_array_equal(metric.value["position_MSE"], posterior_crlb(PAPER_A, run.truth, run.positions))
    assert np.all(np.diff(run.positions[:, 0], axis=0) != 0)  # the sensors moved


def test_moving_sensor_pcrb_equals_stone_soups_for_a_fixed_sensor():
    """gordon-1993's observer stands still: Stone Soup's own PCRBMetric (fixed sensors),
    started from the information after the first bearing (its recursion adds none at the
    first time), gives our bound at every step."""
    s = load_scenario("gordon-1993")
    run = simulate(s, Recording(), seed=0, steps=10)
    exported = to_stonesoup(run)
    x0 = run.truth[0]
    d = x0[[0, 2]] - run.positions[0, 0]
    h = np.array([-d[1], 0.0, d[0], 0.0]) / (d @ d)  # eq. 9's row at the truth
    first = np.linalg.inv(np.linalg.inv(s.ekf_cov0) + np.outer(h, h) / s.bearing_sigma_rad**2)
    bearing = Cartesian2DToBearing(ndim_state=4, mapping=(0, 2), noise_covar=np.array([[s.bearing_sigma_rad**2]]),
                                   translation_offset=StateVector([0.0, 0.0]))
    from models.stonesoup import transition_model  # the filter's model, the truth's here

    # (2, 1, 1): its column i is then a (2, 1) offset, the shape Cartesian2DToBearing indexes; a
    # StateVectors' column is 1-D, which that model cannot take (Stone Soup 1.9)
    theirs = PCRBMetric(prior=GaussianState(StateVector(x0), first), transition_model=transition_model(s),
                        measurement_model=bearing, sensor_locations=np.zeros((2, 1, 1)))
    (their_metric,) = metrics_of(exported, theirs)["pcrb_generator"].values()
    (ours,) = metrics_of(exported, MovingSensorPCRBMetric(scenario=s))["moving_pcrb_generator"].values()
    # Stone Soup differentiates Cartesian2DToBearing numerically: 2e-5 relative, measured
    np.testing.assert_allclose(ours.value["position_RMSE"], their_metric.value["position_RMSE"], rtol=1e-4)
    assert ours.value["position_RMSE"][0] == pytest.approx(their_metric.value["position_RMSE"][0], rel=1e-12)
