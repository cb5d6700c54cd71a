"""The scenario's threat model (penalty or keep-out) and its prior mean (fixed or drawn)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from compare import simulate
from compare.cli import main
from compare.simulate import simulate_batch
from models import Belief, CostModel, ScenarioError, load_scenario, shipped_scenarios
from models.estimators import make_estimator
from models.motion import propagate, sample_process_noise, truth_transitions
from models.scenario import DRAWN, FIXED, KEEP_OUT, PENALTY, draw_prior_mean, keep_out_threats
from models.streams import BEARINGS, ESTIMATOR, PRIOR_MEAN, TRUTH, stream_seed
from models.scenario_files import scenario_from_dict
from planners import make_planner
from planners.greedy import KEEP_OUT_NOT_HONOURED

SHIPPED = Path(__file__).parents[1] / "models" / "scenarios"
PAPER_A_TEXT = (SHIPPED / "paper-a.toml").read_text()
PAPER_C_TEXT = (SHIPPED / "paper-c.toml").read_text()
RUN_ARRAYS = ("positions", "headings", "truth", "estimate", "covariance", "prior_mean", "objective",
              "rotated", "clamped", "recovered", "violated", "crlb", "bound")


def _same_run(a, b) -> None:
    for name in RUN_ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.statuses == b.statuses


# ---------------------------------------------------------------- the fields


def test_fields_default_to_the_papers_and_parse(tmp_path):
    for name in shipped_scenarios():
        s = load_scenario(name)
        assert s.prior_mean == FIXED
        if name.startswith("paper-"):
            assert s.threat_model == PENALTY
    assert load_scenario("threat-corridor").threat_model == KEEP_OUT
    path = tmp_path / "s.toml"
    path.write_text('threat_model = "keep-out"\nprior_mean = "drawn"\n' + PAPER_A_TEXT)
    s = load_scenario(path)
    assert (s.threat_model, s.prior_mean) == (KEEP_OUT, DRAWN)


@pytest.mark.parametrize("field, value", [("threat_model", '"hard"'), ("threat_model", "true"),
                                          ("prior_mean", '"random"'), ("prior_mean", "1")])
def test_a_bad_value_is_one_line_and_status_2(tmp_path, capsys, field, value):
    path = tmp_path / "s.toml"
    path.write_text(f"{field} = {value}\n" + PAPER_A_TEXT)
    with pytest.raises(ScenarioError, match=f"{field}: must be one of"):
        load_scenario(path)
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--steps", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and field in err, err
    assert not out.exists()


def test_keep_out_is_the_scenarios_unless_overridden():
    a = load_scenario("paper-a")
    kept = a.replace(threat_model=KEEP_OUT)
    no_threats = kept.replace(threats=())
    assert [keep_out_threats(a), keep_out_threats(a, True), keep_out_threats(a, False)] == [False, True, False]
    assert [keep_out_threats(kept), keep_out_threats(kept, True), keep_out_threats(kept, False)] == [True, True, False]
    assert not keep_out_threats(no_threats) and not keep_out_threats(no_threats, True)


# ---------------------------------------------------------------- planners under keep-out


def _blocked(threat_model: str):
    """Two platforms flying at a target 6 km out with a threat (radius 400 m) on the path
    the first one flies when threats are ignored, and no penalty weight: eq. 26 does not
    steer, only keep-out can."""
    return scenario_from_dict({
        "name": "blocked", "dt_s": 10.0, "steps": 25, "target_state0": [6000.0, 0.0, 0.0, 0.0],
        "platform_positions0": [[0.0, 300.0], [0.0, -1500.0]], "platform_headings0": [0.0, 0.0],
        "speed_mps": 30.0, "max_turn_rad": 0.5, "d_min_m": 800.0, "bearing_sigma_rad": 0.01,
        "ekf_state0": [5500.0, 0.0, 300.0, 0.0],
        "ekf_cov0": np.diag([1e6, 1e-4, 1e6, 1e-4]).tolist(), "threat_weight_m2": 0.0,
        "threats": [{"center_m": [2400.0, 2300.0], "kappa_m2": 400.0**2}], "threat_model": threat_model})


@pytest.mark.parametrize("options", [{}, {"horizon": 2, "grid_deg": 10.0, "stage": "terminal"}])
def test_lattice_keeps_out_of_the_circles(options):
    """Every plan the lattice calls ``ok`` under keep-out flies outside the circle; at
    horizon 1 the platform is cornered once here (every heading within the turn limit
    enters), which its plan says (``fallback``); two steps ahead it never enters."""
    penalty = simulate(_blocked(PENALTY), make_planner("lattice", **options), seed=0)
    assert penalty.threats_inside().sum() > 0  # the test means something: the tracking cost flies in
    kept = simulate(_blocked(KEEP_OUT), make_planner("lattice", **options), seed=0)
    inside = kept.threats_inside()[1:] > 0  # after the plan of step k
    ok = np.array(kept.statuses) == "ok"
    assert not np.any(inside & ok) and all(d.get("keep_out") for d in kept.diagnostics)
    assert kept.threats_inside().sum() < penalty.threats_inside().sum()
    if options.get("horizon") == 2:
        assert kept.threats_inside().sum() == 0
    forced = simulate(_blocked(PENALTY), make_planner("lattice", hard_threats=True, **options), seed=0)
    _same_run(forced, kept)  # the override asks for what the scenario's keep-out gives
    overridden = simulate(_blocked(KEEP_OUT), make_planner("lattice", hard_threats=False, **options), seed=0)
    _same_run(overridden, penalty)  # the override restores eq. 26 exactly


def test_keep_out_costs_are_inf_exactly_inside():
    s = _blocked(KEEP_OUT)
    cost = CostModel(s)
    rng = np.random.default_rng(0)
    positions = rng.uniform([1900.0, 1800.0], [2900.0, 2800.0], size=(500, 2, 2))
    prior = Belief(s.ekf_state0, s.ekf_cov0)
    J = cost.keep_out_costs(prior, positions)
    inside = (np.sum((positions - [2400.0, 2300.0]) ** 2, axis=-1) < 400.0**2).any(axis=-1)
    assert inside.any() and (~inside).any()
    assert np.all(np.isinf(J[inside])) and np.all(np.isfinite(J[~inside]))
    np.testing.assert_array_equal(J[~inside], CostModel(s.replace(threats=())).greedy_costs(prior, positions)[~inside])


def test_greedy_says_it_cannot_keep_out():
    kept = simulate(_blocked(KEEP_OUT), make_planner("greedy"), seed=0, steps=3)
    assert all(d == {"threats": KEEP_OUT_NOT_HONOURED} for d in kept.diagnostics)
    penalty = simulate(_blocked(PENALTY), make_planner("greedy"), seed=0, steps=3)
    assert all(d == {} for d in penalty.diagnostics)
    np.testing.assert_array_equal(kept.positions, penalty.positions)  # the same steering either way


# ---------------------------------------------------------------- the prior mean


@pytest.fixture(scope="module")
def drawn_c():
    return load_scenario("paper-c").replace(prior_mean=DRAWN)


def test_fixed_is_the_default_path_and_todays_streams(tmp_path):
    """An explicit ``fixed`` is the default to the bit, starts at ``ekf_state0``, and its
    truth is the one drawn from the seed's first child stream (the stream it had before
    the prior's stream was added), rebuilt here from the public motion model."""
    default = load_scenario("paper-c")
    path = tmp_path / "paper-c.toml"
    path.write_text('prior_mean = "fixed"\n' + PAPER_C_TEXT)
    explicit = load_scenario(path)
    a = simulate(default, make_planner("greedy"), seed=5, steps=12)
    b = simulate(explicit, make_planner("greedy"), seed=5, steps=12)
    _same_run(a, b)
    np.testing.assert_array_equal(a.prior_mean[0], default.ekf_state0)
    truth_rng = np.random.default_rng(np.random.SeedSequence(5).spawn(2)[0])
    noise = sample_process_noise(truth_rng, default.dt_s, default.target_accel_var, steps=12)
    x, F = np.array(default.target_state0), truth_transitions(default, 12)
    for k in range(12):
        x = propagate(F[k], x) + noise[k]
        np.testing.assert_array_equal(a.truth[k + 1], x)


def test_drawn_is_reproducible_per_seed_common_to_planners_and_batched_as_alone(drawn_c):
    seeds = [3, 4, 3, 9]
    alone = [simulate(drawn_c, make_planner("greedy"), seed=s, steps=8) for s in seeds]
    batch = simulate_batch(drawn_c, [make_planner("greedy") for _ in seeds], seeds, steps=8)
    for run, single in zip(batch, alone):
        _same_run(run, single)
    _same_run(alone[0], alone[2])  # one seed, one run
    assert not np.array_equal(alone[0].prior_mean[0], alone[1].prior_mean[0])
    assert not np.array_equal(alone[0].prior_mean[0], drawn_c.ekf_state0)
    other = simulate(drawn_c, make_planner("straight"), seed=3, steps=8)  # common random numbers
    np.testing.assert_array_equal(other.prior_mean[0], alone[0].prior_mean[0])
    np.testing.assert_array_equal(other.truth, alone[0].truth)
    fixed = simulate(drawn_c.replace(prior_mean=FIXED), make_planner("greedy"), seed=3, steps=8)
    np.testing.assert_array_equal(fixed.truth, alone[0].truth)  # only the filter's start moves


def test_drawn_mean_has_a_stream_of_its_own(drawn_c):
    """The drawn mean is ``draw_prior_mean`` on the seed's PRIOR_MEAN child, rebuilt here
    from NumPy's SeedSequence; that child's seed material is no other stream's (a particle
    filter's ``ESTIMATOR`` stream once shared it)."""
    run = simulate(drawn_c, make_planner("straight"), seed=7, steps=1)
    rng = np.random.default_rng(np.random.SeedSequence(7).spawn(PRIOR_MEAN + 1)[PRIOR_MEAN])
    np.testing.assert_array_equal(run.prior_mean[0], draw_prior_mean(drawn_c, rng))
    words = {child: tuple(stream_seed(7, child).generate_state(4)) for child in (TRUTH, BEARINGS, ESTIMATOR, PRIOR_MEAN)}
    assert len(set(words.values())) == 4


def test_drawn_initial_error_is_distributed_as_the_prior():
    """Over 3,000 seeds the initial error ``x_{0|-1} - x_0``, whitened by the prior's
    Cholesky factor, has the moments of N(0, I): its mean (n |mean|^2 ~ chi2(4)), its
    second moment (sum of squares ~ chi2(4n)) and each cross moment (approximately
    normal with variance n), each checked at a level of about 1e-4."""
    P0 = np.array([[4e6, 1e3, 1.5e6, 0.0], [1e3, 25.0, 0.0, 5.0],
                   [1.5e6, 0.0, 2e6, -2e2], [0.0, 5.0, -2e2, 16.0]])
    s = load_scenario("paper-a").replace(prior_mean=DRAWN, ekf_cov0=P0, threats=())
    seeds = list(range(3000))
    runs = simulate_batch(s, [make_planner("straight") for _ in seeds], seeds, steps=1)
    e = np.array([r.prior_mean[0] - r.truth[0] for r in runs])
    w = np.linalg.solve(np.linalg.cholesky(P0), e.T).T  # N(0, I) if the draw is right
    n, level = len(w), 1e-4
    assert len(np.unique(e[:, 0])) == n
    assert len(w) * np.sum(w.mean(axis=0) ** 2) < stats.chi2.ppf(1 - level, 4)
    lo, hi = stats.chi2.ppf([level / 2, 1 - level / 2], 4 * n)
    assert lo < np.sum(w**2) < hi
    z = stats.norm.ppf(1 - level / 2)
    for i in range(4):
        for j in range(i + 1, 4):
            assert abs(np.sum(w[:, i] * w[:, j])) / np.sqrt(n) < z, (i, j)
    # and the sample covariance is the prior's to within sampling error (a loose look in the original units)
    assert np.all(np.abs(np.cov(e.T) - P0) <= 0.1 * np.sqrt(np.outer(np.diag(P0), np.diag(P0))))


@pytest.mark.parametrize("estimator", ["ekf", "ukf", "rp-ekf"])
def test_each_estimator_starts_at_the_drawn_mean(drawn_c, estimator):
    """Each estimator's state at a run's drawn mean is the state it starts from when the
    scenario's own ``ekf_state0`` is that mean."""
    means = np.array([drawn_c.ekf_state0 + [300.0, 1.0, -200.0, 0.5], drawn_c.ekf_state0 - [100.0, 0, 50.0, 0]])
    state = make_estimator(estimator, drawn_c).start([0, 1], means)
    for i, m in enumerate(means):
        alone = make_estimator(estimator, drawn_c.replace(ekf_state0=m)).start([i])
        for a, b in zip(dataclasses.astuple(state), dataclasses.astuple(alone)):
            np.testing.assert_array_equal(a[i], b[0])


# ---------------------------------------------------------------- the horizon planners' override

@pytest.mark.parametrize("name", ["nlp", "convex"])
def test_horizon_planners_take_the_scenarios_threat_model(name):
    """Under a keep-out scenario nlp and convex fly what ``hard_threats = true`` flies;
    ``hard_threats = false`` flies what the same scenario under the penalty flies."""
    kept = load_scenario("threat-corridor")
    penalty = kept.replace(threat_model=PENALTY)
    run = lambda s, **o: simulate(s, make_planner(name, horizon=3, **o), seed=1, steps=5)  # noqa: E731
    by_scenario = run(kept)
    _same_run(by_scenario, run(kept, hard_threats=True))
    _same_run(run(kept, hard_threats=False), run(penalty))
    assert not np.array_equal(by_scenario.positions, run(penalty).positions)
