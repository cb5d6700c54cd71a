"""Stone Soup metric generators that Stone Soup does not have (the ``stonesoup`` extra):
the NEES of a track against its truth, and the posterior CRLB along moving sensors.

Both are ``MetricGenerator``s for Stone Soup's metric managers (``MultiManager``), over
any tracks, truths and detections: our runs exported by ``compare.stonesoup.to_stonesoup``
or a Stone Soup loop's own.

* ``NEESMetric``: at each time a track and a truth share, ``e^T P^-1 e`` with ``e`` the
  track's error (the whole state, or the ``mapping`` components); about the number of
  components on average for a consistent filter.
* ``MovingSensorPCRBMetric``: ``models.bounds.posterior_crlb`` (eqs. 7, 9 at the truth,
  the truth's motion, started at the scenario's ``P_{0|-1}`` and updated with the first
  bearings) along the sensor positions the detections were taken from, as Stone Soup's
  ``PCRBMetric`` reports it (``position_RMSE``), which takes its sensors as fixed.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from stonesoup.base import Property
from stonesoup.metricgenerator.base import MetricGenerator
from stonesoup.types.metric import SingleTimeMetric, TimeRangeMetric
from stonesoup.types.time import TimeRange

from .bounds import posterior_crlb
from .scenario import Scenario


class NEESMetric(MetricGenerator):
    """The normalised estimation error squared of each track against each truth, at every
    time both have a state: a ``TimeRangeMetric`` per pair whose value is the list of
    ``SingleTimeMetric``s, in time order."""

    mapping: Sequence[int] = Property(default=None, doc="the state components compared; None: all")
    tracks_key: str = Property(default="tracks", doc="the manager's key of the tracks")
    truths_key: str = Property(default="groundtruth_paths", doc="the manager's key of the truths")
    generator_name: str = Property(default="nees_generator", doc="the name in a MultiManager")

    def compute_metric(self, manager, **kwargs):
        tracks, truths = self._get_data(manager, self.tracks_key), self._get_data(manager, self.truths_key)
        return [metric for track in tracks for truth in truths
                if (metric := self.compute_over_time(track, truth)) is not None]

    def compute_over_time(self, track, truth):
        """The NEES of ``track`` against ``truth`` at their common times, or None if none."""
        truth_at = {state.timestamp: state for state in truth.states}
        values = []
        for state in track.states:
            if state.timestamp not in truth_at:
                continue
            index = list(range(state.ndim)) if self.mapping is None else list(self.mapping)
            mean = state.mean if hasattr(state, "mean") else state.state_vector
            e = (np.asarray(mean, dtype=float) - np.asarray(truth_at[state.timestamp].state_vector, dtype=float))
            e = e.ravel()[index]
            P = np.asarray(state.covar, dtype=float)[np.ix_(index, index)]
            values.append(SingleTimeMetric(title="NEES", value=float(e @ np.linalg.solve(P, e)),
                                           timestamp=state.timestamp, generator=self))
        if not values:
            return None
        return TimeRangeMetric(title="NEES", value=values, generator=self,
                               time_range=TimeRange(values[0].timestamp, values[-1].timestamp))


class MovingSensorPCRBMetric(MetricGenerator):
    """The posterior CRLB of the position along each truth, with the bearings taken where
    the detections at each of its times say the sensors were: a ``TimeRangeMetric`` per
    truth whose value is ``{"track": truth, "position_MSE": (K+1,), "position_RMSE": (K+1,)}``.

    A detection gives its sensors' positions by its measurement model: our
    ``BearingsModel``'s ``platforms_m`` (all platforms in one detection), or a Stone Soup
    model's ``translation_offset`` (one sensor a detection); every sensor a truth's time
    has a detection from takes a bearing with the noise of eq. 7 of ``scenario``.
    """

    scenario: Scenario = Property(doc="the model: the truth's motion, the prior, eq. 7's noise")
    truths_key: str = Property(default="groundtruth_paths", doc="the manager's key of the truths")
    detections_key: str = Property(default="detections", doc="the manager's key of the detections")
    generator_name: str = Property(default="moving_pcrb_generator", doc="the name in a MultiManager")

    def compute_metric(self, manager, **kwargs):
        sensors = self.sensor_positions(self._get_data(manager, self.detections_key))
        return [self.compute_for(truth, sensors) for truth in self._get_data(manager, self.truths_key)]

    @staticmethod
    def sensor_positions(detections) -> dict:
        """Time -> the (N, 2) positions the detections at that time were taken from."""
        at = defaultdict(list)
        for d in detections:
            model = d.measurement_model
            if hasattr(model, "platforms_m"):
                at[d.timestamp].extend(np.asarray(model.platforms_m, dtype=float))
            else:
                at[d.timestamp].append(np.asarray(model.translation_offset, dtype=float).ravel()[:2])
        return {t: np.array(p) for t, p in at.items()}

    def compute_for(self, truth, sensors: dict) -> TimeRangeMetric:
        """The bound along one truth (every time of it needs detections, from one sensor count)."""
        states = list(truth.states)
        missing = [s.timestamp for s in states if s.timestamp not in sensors]
        if missing:
            raise ValueError(f"MovingSensorPCRBMetric: no detection at {missing[0]} of truth {truth.id}")
        x = np.stack([np.asarray(s.state_vector, dtype=float).ravel() for s in states])
        positions = np.stack([sensors[s.timestamp] for s in states])
        mse = posterior_crlb(self.scenario, x, positions)
        return TimeRangeMetric(title="PCRB Metrics", generator=self,
                               value={"track": truth, "position_MSE": mse, "position_RMSE": np.sqrt(mse)},
                               time_range=TimeRange(states[0].timestamp, states[-1].timestamp))
