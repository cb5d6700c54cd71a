"""Stone Soup, both ways (the ``stonesoup`` extra; skipped without it): Stone Soup's own
EKF against ours, its particle filter reproducible from a seed and in lockstep, our
planners as its sensor manager, our runs exported to its objects."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

stonesoup = pytest.importorskip("stonesoup")

from stonesoup.predictor.kalman import ExtendedKalmanPredictor  # noqa: E402
from stonesoup.resampler.particle import SystematicResampler  # noqa: E402
from stonesoup.types.hypothesis import SingleHypothesis  # noqa: E402
from stonesoup.types.prediction import GaussianStatePrediction  # noqa: E402
from stonesoup.types.array import StateVectors  # noqa: E402
from stonesoup.types.state import ParticleState  # noqa: E402
from stonesoup.types.track import Track  # noqa: E402
from stonesoup.types.update import GaussianStateUpdate  # noqa: E402
from stonesoup.updater.kalman import ExtendedKalmanUpdater  # noqa: E402

from compare.simulate import measured_bearings, simulate, simulate_batch  # noqa: E402
from compare.stonesoup import PlannerSensorManager, from_stonesoup, movables, to_stonesoup  # noqa: E402
from models import EKF, InputError, load_scenario  # noqa: E402
from models.estimators import make_estimator, stonesoup_estimator_names  # noqa: E402
from models.stonesoup import bearings_model, detection, estimator_stream, timestamp, transition_model  # noqa: E402
from models.stonesoup_pf import SeededSystematicResampler  # noqa: E402
from planners import make_planner  # noqa: E402

PAPER_A = load_scenario("paper-a")


def test_stonesoup_ekf_equals_ours_step_by_step():
    """Stone Soup's EKF predictor and updater with our bearings as one Stone Soup
    measurement (R at the prior mean) against our EKF, over a 200-step paper-a run:
    the bearings and positions of a greedy run fed to both, each step compared."""
    run = simulate(PAPER_A, make_planner("greedy"), seed=4, steps=200)
    z = measured_bearings(run)
    predictor = ExtendedKalmanPredictor(transition_model(PAPER_A))
    updater = ExtendedKalmanUpdater(measurement_model=None, use_joseph_cov=True, force_symmetric_covariance=True)
    ours = EKF(PAPER_A)
    belief = ours.initial
    state = GaussianStatePrediction(belief.x, belief.P, timestamp=timestamp(PAPER_A, 0))
    for k in range(run.steps + 1):
        np.testing.assert_allclose(np.ravel(state.state_vector).astype(float), belief.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(state.covar, float), belief.P, rtol=1e-9,
                                   atol=1e-9 * np.abs(belief.P).max())
        model = bearings_model(PAPER_A, run.positions[k], np.ravel(state.state_vector).astype(float)[[0, 2]])
        state = updater.update(SingleHypothesis(state, detection(PAPER_A, z[k], run.positions[k], k, model)))
        belief = ours.update(belief, z[k], run.positions[k])
        np.testing.assert_allclose(np.ravel(state.state_vector).astype(float), belief.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(state.covar, float), belief.P, rtol=1e-9,
                                   atol=1e-9 * np.abs(belief.P).max())
        assert np.array_equal(belief.x, run.estimate[k])  # the bearings are the run's own
        state = predictor.predict(state, timestamp=timestamp(PAPER_A, k + 1))
        belief = ours.predict(belief)


def test_seeded_resampler_is_stone_soups_with_the_runs_generator():
    """The resampler drawing from a run's generator picks what Stone Soup's own picks
    when NumPy's global generator is in the same state."""
    rng = np.random.default_rng(1)
    particles = ParticleState(StateVectors(rng.standard_normal((4, 50))), log_weight=np.log(rng.dirichlet(np.ones(50))))
    np.random.seed(7)
    theirs = SystematicResampler().resample(particles)
    ours = SeededSystematicResampler(random_state=np.random.RandomState(7)).resample(particles)
    assert np.array_equal(np.asarray(ours.state_vector), np.asarray(theirs.state_vector))


@pytest.mark.parametrize("move", [{}, {"move_window": 2, "move_steps": 2}, {"move": "stonesoup"}])
def test_particle_filter_is_fixed_by_its_seed_and_equal_in_lockstep(move):
    """A seed fixes a particle filter run, whichever move step; each run of a batch is
    the run alone, to the bit; and different seeds draw different particles."""
    scenario = load_scenario("paper-b")
    options = {"particles": 200, **move}
    seeds = [3, 4, 3]
    batch = simulate_batch(scenario, [make_planner("greedy") for _ in seeds], seeds, steps=6,
                           estimator="stonesoup-pf", estimator_options=options)
    for run, seed in zip(batch, seeds):
        alone = simulate(scenario, make_planner("greedy"), seed=seed, steps=6, estimator="stonesoup-pf",
                         estimator_options=options)
        assert np.array_equal(run.estimate, alone.estimate) and np.array_equal(run.covariance, alone.covariance)
    assert np.array_equal(batch[0].estimate, batch[2].estimate)
    assert not np.array_equal(batch[0].estimate, batch[1].estimate)
    assert not np.array_equal(estimator_stream(3).standard_normal(3), estimator_stream(4).standard_normal(3))


@pytest.mark.parametrize("name", ["stonesoup-ekf", "stonesoup-ukf"])
def test_stonesoup_kalman_filters_in_the_loop(name):
    """The Kalman filters run in the closed loop; Stone Soup's EKF there is ours to
    rounding over a short run (the plans see the same beliefs)."""
    ekf = simulate(PAPER_A, make_planner("greedy"), seed=2, steps=30)
    theirs = simulate(PAPER_A, make_planner("greedy"), seed=2, steps=30, estimator=name)
    assert np.isfinite(theirs.estimate).all()
    if name == "stonesoup-ekf":
        np.testing.assert_allclose(theirs.estimate, ekf.estimate, rtol=1e-7, atol=1e-6)
    else:
        assert np.sqrt(theirs.sq_err[-1]) < 100.0  # it tracks


def test_export_round_trips_and_refilters_to_the_run():
    """The exported truth, bearings, positions and estimates read back as the run's
    arrays; our EKF run again on the exported detections gives the run's estimates."""
    run = simulate(PAPER_A, make_planner("greedy"), seed=5, steps=15)
    exported = to_stonesoup(run)
    back = from_stonesoup(exported)
    assert np.array_equal(back["truth"], run.truth)
    assert np.array_equal(back["positions"], run.positions)
    assert np.array_equal(back["estimate"], run.estimate)
    assert np.array_equal(back["covariance"], run.covariance)
    assert [s.timestamp for s in exported.track] == [s.timestamp for s in exported.truth]
    np.testing.assert_allclose(back["bearings"], measured_bearings(run), rtol=0, atol=1e-12)  # wrapped once
    ekf, belief = EKF(PAPER_A), EKF(PAPER_A).initial
    for k, det in enumerate(exported.detections):
        belief = ekf.update(belief, back["bearings"][k], det.measurement_model.platforms_m)
        np.testing.assert_allclose(belief.x, run.estimate[k], rtol=1e-9, atol=1e-6)
        belief = ekf.predict(belief)


def test_sensor_manager_steers_as_the_closed_loop_does():
    """Fed the closed loop's beliefs (a Stone Soup track whose last update carries the
    prediction it came from), the manager's movables fly the loop's positions."""
    run = simulate(PAPER_A, make_planner("greedy"), seed=1, steps=8)
    z = measured_bearings(run)
    platforms = movables(PAPER_A)
    manager = PlannerSensorManager(scenario=PAPER_A, movables=platforms, planner="greedy")
    ekf = EKF(PAPER_A)
    prior = ekf.initial
    for k in range(run.steps):
        posterior = ekf.update(prior, z[k], run.positions[k])
        t, t_next = timestamp(PAPER_A, k), timestamp(PAPER_A, k + 1)
        prediction = GaussianStatePrediction(prior.x, prior.P, timestamp=t)
        hypothesis = SingleHypothesis(prediction, detection(PAPER_A, z[k], run.positions[k], k, None))
        track = Track([GaussianStateUpdate(posterior.x, posterior.P, hypothesis=hypothesis, timestamp=t)])
        for platform, actions in manager.choose_actions({track}, t_next)[0].items():
            platform.add_actions(actions)
            platform.act(t_next)
        positions = np.array([np.ravel(p.position) for p in platforms])
        np.testing.assert_allclose(positions, run.positions[k + 1], rtol=0, atol=1e-9)
        prior = ekf.predict(posterior)


def test_listing_and_bad_names():
    assert stonesoup_estimator_names() == ["stonesoup-ekf", "stonesoup-pf", "stonesoup-ukf"]
    with pytest.raises(InputError, match="unknown estimator 'stonesoup-kalman'"):
        make_estimator("stonesoup-kalman", PAPER_A)
    with pytest.raises(InputError, match=r"option particles must be in \[10, 100000\]"):
        make_estimator("stonesoup-pf", PAPER_A, particles=3)
    with pytest.raises(InputError, match="move must be one of all-bearings, stonesoup, none"):
        make_estimator("stonesoup-pf", PAPER_A, move="mcmc")
    with pytest.raises(InputError, match=r"option move_steps must be in \[1, 100\]"):
        make_estimator("stonesoup-pf", PAPER_A, move_steps=0)


def test_without_the_extra_a_stonesoup_name_is_one_line_status_2(tmp_path):
    """With Stone Soup hidden, naming one of its estimators is one line naming the extra,
    exit status 2, and the listing is empty."""
    hide = tmp_path / "hide"
    hide.mkdir()
    (hide / "stonesoup.py").write_text("raise ImportError('hidden for the test')\n")
    code = ("import sys; from compare.cli import main; from models.estimators import stonesoup_estimator_names; "
            "assert stonesoup_estimator_names() == []; "
            "sys.exit(main(['simulate', 'paper-a', '--steps', '2', '--estimator', 'stonesoup-pf']))")
    done = subprocess.run([sys.executable, "-c", code], env={"PYTHONPATH": str(hide), "PATH": ""},
                          capture_output=True, text=True, cwd=str(tmp_path))
    assert done.returncode == 2, done.stderr
    lines = [ln for ln in done.stderr.strip().split("\n") if ln]
    assert len(lines) == 1 and "pip install -e '.[stonesoup]'" in lines[0], done.stderr
