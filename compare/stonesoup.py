"""Our planners in a Stone Soup loop, and our runs as Stone Soup objects (the
``stonesoup`` extra; nothing else imports this module).

* ``PlannerSensorManager``: a Stone Soup ``SensorManager`` that steers turn-limited
  ``HeadingMovable``s (``models.stonesoup_movable``; or Stone Soup platforms whose
  movement controller is one, carrying Stone Soup's own sensors) with any registered
  planner: each step it turns the track's last state, the prediction that step's first
  update started from and the movables' positions and headings into a ``PlanRequest``
  over the interval to the asked time, plans, passes the headings through our safety
  layer (clearance around ``x_{k+1|k}``, eq. 25, then the turn clamp) and returns them as
  actions, in Stone Soup's ``[{actionable: [action]}]`` form.
* ``to_stonesoup(run)``: a run's truth as a ``GroundTruthPath``, its bearings as
  ``Detection``s (one per step, all platforms' bearings in one, with the
  ``BearingsModel`` of the platforms that took them and R at the prior mean, as the
  filter used it) and its estimates as a ``Track`` of ``GaussianState``s, for Stone
  Soup's metric managers (and ours, ``models.stonesoup_metrics``); ``from_stonesoup``
  reads them back into arrays.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass

import numpy as np
from stonesoup.base import Property
from stonesoup.models.transition import TransitionModel
from stonesoup.predictor.kalman import ExtendedKalmanPredictor
from stonesoup.sensormanager.base import SensorManager
from stonesoup.types.array import CovarianceMatrix, StateVector
from stonesoup.types.groundtruth import GroundTruthPath, GroundTruthState
from stonesoup.types.state import GaussianState, State
from stonesoup.types.track import Track

from models import EKF, Belief, CostModel, InputError, Scenario
from models.safety import apply_safety
from models.stonesoup import bearings_model, detection, timestamp
from models.stonesoup_movable import HeadingAction, HeadingActionGenerator, HeadingMovable
from planners import Planner, make_planner, plan_request

from .simulate import measured_bearings, noise_scale_problem
from .suite.model import horizon_problem

__all__ = ["HeadingAction", "HeadingActionGenerator", "HeadingMovable", "PlannerSensorManager", "StoneSoupRun",
           "from_stonesoup", "movables", "to_stonesoup"]


def movables(scenario: Scenario, start: datetime.datetime | None = None,
             resolution_rad: float | None = None) -> list[HeadingMovable]:
    """The scenario's platforms as ``HeadingMovable``s at their starting positions and headings."""
    t0 = timestamp(scenario, 0) if start is None else start
    return [HeadingMovable(states=[State(StateVector(p), timestamp=t0)], position_mapping=(0, 1),
                           heading_rad=float(h), speed_mps=scenario.speed_mps, max_turn_rad=scenario.max_turn_rad,
                           resolution_rad=resolution_rad)
            for p, h in zip(np.asarray(scenario.platform_positions0, dtype=float), scenario.platform_headings0)]


class PlannerSensorManager(SensorManager):
    """One of our planners (a registered name, ``module:Class``, or a ``Planner``) as a Stone
    Soup sensor manager of ``HeadingMovable``s, for one target tracked by one track.

    Each ``choose_actions`` plans over the interval from the movables' time to the asked
    one: the planners see the scenario with that ``dt_s`` (their own cost model, the
    scenario's motion model), and the request's predicted belief and the clearance centre
    are the track's last state predicted over it by ``transition_model`` (the user's Stone
    Soup model; the scenario's when None).  The prior is the prediction the step's first
    update started from, so a step's bearings may go in one update or one per sensor.
    """

    scenario: Scenario = Property(doc="the scenario's model (speeds, limits, noise, threats)")
    movables: list = Property(doc="the HeadingMovables (or platforms moved by one) steered, in the scenario's order")
    planner: object = Property(default="greedy", doc="a registered planner name, module:Class, or a Planner")
    planner_options: dict = Property(default=None, doc="the planner's options (for a name)")
    seed: int = Property(default=0, doc="passed to the planner's reset")
    transition_model: TransitionModel = Property(default=None, doc="the model the track is predicted with")

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("take_sensors_from_platforms", False)
        super().__init__(*args, **kwargs)
        self._check()
        self.platforms = set(self.movables)
        self._plans = {}  # dt_s -> (scenario, planner, cost model): one per interval asked
        self._planner_for(self.scenario.dt_s)
        self._step = 0

    def _check(self) -> None:
        """The checks of the command line, at construction, each one line."""
        if not isinstance(self.scenario, Scenario):
            raise InputError(f"PlannerSensorManager: scenario must be a Scenario, got {type(self.scenario).__name__}")
        n = self.scenario.n_platforms
        if len(self.movables) != n:
            raise InputError(f"PlannerSensorManager: {len(self.movables)} movables for a scenario of {n} platforms")
        for m in self.movables:
            if not isinstance(getattr(m, "movement_controller", m), HeadingMovable):
                raise InputError(f"PlannerSensorManager: movables must be HeadingMovables (or platforms moved by "
                                 f"one), got {type(m).__name__}")
        options = self.planner_options or {}
        if not isinstance(options, dict):
            raise InputError(f"PlannerSensorManager: planner_options must be a dict, got {options!r:.80}")
        if "horizon" in options and horizon_problem(options["horizon"]):
            raise InputError(f"PlannerSensorManager: planner option horizon: {horizon_problem(options['horizon'])}")

    def _planner_for(self, dt_s: float):
        """The scenario, planner and cost model of a plan over ``dt_s`` (built once each)."""
        if dt_s not in self._plans:
            scenario = self.scenario if dt_s == self.scenario.dt_s else self.scenario.replace(dt_s=dt_s)
            if isinstance(self.planner, Planner):
                planner = self.planner
            else:
                planner = make_planner(self.planner, **(self.planner_options or {}))
            planner.reset(scenario, seed=self.seed)
            self._plans[dt_s] = (scenario, planner, CostModel(scenario))
        return self._plans[dt_s]

    def _predict(self, posterior: Belief, scenario: Scenario, start, end) -> Belief:
        """``x_{k+1|k}, P_{k+1|k}``: the user's transition model over [start, end], else the scenario's."""
        if self.transition_model is None:
            return EKF(scenario).predict(posterior)
        state = GaussianState(StateVector(posterior.x), CovarianceMatrix(posterior.P), timestamp=start)
        return _belief(ExtendedKalmanPredictor(self.transition_model).predict(state, timestamp=end))

    def choose_actions(self, tracks, timestamp, nchoose=1, **kwargs):
        """``[{movable: [HeadingAction]}]``: the planned, safe headings to fly until
        ``timestamp``, from the last state of the (one) track."""
        track = next(iter(tracks))
        now = self.movables[0].states[-1].timestamp
        dt_s = (timestamp - now).total_seconds()
        if not dt_s > 0:
            raise InputError(f"PlannerSensorManager: cannot plan back in time, from {now} to {timestamp}")
        scenario, planner, cost = self._planner_for(dt_s)
        posterior = _belief(track.state)
        prior = step_prior(track)
        positions = np.array([np.asarray(m.position, dtype=float).ravel() for m in self.movables])
        headings = np.array([m.heading_rad for m in self.movables])
        predicted = self._predict(posterior, scenario, track.state.timestamp, timestamp)  # the clearance centre too
        plan = planner.plan(plan_request(self._step, prior, posterior, predicted, positions, headings, scenario, cost))
        wanted = np.asarray(plan.headings_rad, dtype=float)
        if wanted.shape != headings.shape or not np.isfinite(wanted).all():
            wanted = headings  # an unusable plan: hold the headings, as the closed loop does
        safe = apply_safety(positions[None], headings[None], wanted[None], predicted.position[None], scenario,
                            Belief(predicted.x[None], predicted.P[None])).headings[0]
        self._step += 1
        return [{m: [HeadingAction(generator=next(iter(m.actions(timestamp))), end_time=timestamp,
                                   target_value=float(h))] for m, h in zip(self.movables, safe)}]


def step_prior(track) -> Belief:
    """The prior of the track's last step: the prediction its first update at the last
    time started from (with one update per sensor the last one starts from the others'
    posterior), or the last state itself where it was not updated."""
    states = list(track.states)
    first = states[-1]
    for state in reversed(states):
        if state.timestamp != first.timestamp:
            break
        first = state
    prediction = getattr(getattr(first, "hypothesis", None), "prediction", None)
    return _belief(first if prediction is None else prediction)


def _belief(state) -> Belief:
    """A Stone Soup state's Gaussian belief (a particle state's mean and covariance)."""
    mean = state.mean if hasattr(state, "mean") else state.state_vector
    return Belief(np.asarray(mean, dtype=float).ravel(), np.asarray(state.covar, dtype=float))


@dataclass(frozen=True)
class StoneSoupRun:
    """A run in Stone Soup's terms (``to_stonesoup``)."""

    truth: GroundTruthPath
    detections: list
    track: Track


def to_stonesoup(run, noise_scale: float = 1.0) -> StoneSoupRun:
    """A run's truth, bearings and estimates as Stone Soup objects; ``noise_scale`` must
    be the run's (its bearings are drawn again from its seed), checked as the command
    line's ``--noise-scale``."""
    problem = noise_scale_problem(noise_scale)
    if problem:
        raise InputError(f"to_stonesoup: noise_scale {problem}")
    scenario = run.scenario
    z = measured_bearings(run, noise_scale)
    times = [timestamp(scenario, k) for k in range(len(run.truth))]
    truth = GroundTruthPath([GroundTruthState(StateVector(x), timestamp=t) for x, t in zip(run.truth, times)],
                            id=f"{run.scenario_name}/{run.seed}")
    detections = [detection(scenario, z[k], run.positions[k], k,
                            bearings_model(scenario, run.positions[k], run.prior_mean[k][[0, 2]]))
                  for k in range(len(times))]
    track = Track([GaussianState(StateVector(x), CovarianceMatrix(P), timestamp=t)
                   for x, P, t in zip(run.estimate, run.covariance, times)], id=f"{run.planner_name}/{run.seed}")
    return StoneSoupRun(truth, detections, track)


def from_stonesoup(exported: StoneSoupRun) -> dict:
    """The arrays of an exported run: ``truth`` (K+1, 4), ``bearings`` (K+1, N),
    ``positions`` (K+1, N, 2), ``estimate`` (K+1, 4), ``covariance`` (K+1, 4, 4)."""
    def stack(states, attr):
        return np.stack([np.asarray(getattr(s, attr), dtype=float) for s in states])

    return {"truth": stack(exported.truth.states, "state_vector")[..., 0],
            "bearings": stack(exported.detections, "state_vector")[..., 0],
            "positions": np.stack([d.measurement_model.platforms_m for d in exported.detections]),
            "estimate": stack(exported.track.states, "state_vector")[..., 0],
            "covariance": stack(exported.track.states, "covar")}
