"""The chance clearance model: its margin against SciPy's normal distribution, a Monte
Carlo and a quadrature of the true target's probability inside d_min; the formula on
CasADi symbols; the model as a scenario field, a suite key and a command-line override."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import integrate, stats

from compare.cli import main
from compare.suite import SuiteError, load_suite
from models import Belief, ScenarioError, load_scenario
from models.clearance import CLEARANCE_MODELS, DEFAULT_CONFIDENCE, clearance_quantile, clearance_radius
from models.ops import NUMPY, casadi_ops
from models.safety import apply_safety, step_positions

D_MIN = 1000.0


def random_covariance(rng, sd_lo, sd_hi):
    sds = rng.uniform(sd_lo, sd_hi, 2)
    a = rng.uniform(0.0, math.pi)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return R @ np.diag(sds**2) @ R.T


def on_the_chance_circle(rng, P, z):
    """A platform at the chance radius from an estimate at the origin, in a random direction."""
    b = rng.uniform(-math.pi, math.pi)
    n = np.array([math.cos(b), math.sin(b)])
    radius = clearance_radius(NUMPY, n[0], n[1], P[0, 0], P[0, 1], P[1, 1], D_MIN, z)
    return radius * n, radius, n


def test_the_radius_is_d_min_plus_z_sigma_along_the_line():
    """The half-plane beyond the platform's d_min along the line holds the truth with
    probability exactly 1 - c at the chance radius (SciPy's normal cdf, n' P n written here)."""
    rng = np.random.default_rng(3)
    for c in (0.9, 0.99, DEFAULT_CONFIDENCE):
        z = stats.norm.ppf(c)
        for _ in range(20):
            P = random_covariance(rng, 10.0, 3000.0)
            p, radius, n = on_the_chance_circle(rng, P, z)
            sigma = math.sqrt(n @ P @ n)
            assert radius == pytest.approx(D_MIN + z * sigma, rel=1e-12)
            # P(n'(x - p) > -d_min) for x ~ N(0, P), the half-plane of truths within d_min along -n
            assert stats.norm.cdf((D_MIN - radius) / sigma) == pytest.approx(1.0 - c, rel=1e-9)


def test_the_true_target_is_inside_d_min_with_at_most_the_stated_probability():
    """Monte Carlo (SciPy's multivariate normal, 200,000 draws) of a true target N(x^, P)
    within d_min of a platform on the chance circle: at most 1 - c (plus four standard
    errors), and close to it (at least half) when the spread is small against d_min."""
    rng = np.random.default_rng(8)
    c, draws = 0.99, 200_000
    z = stats.norm.ppf(c)
    for lo, hi, tight in ((5.0, 40.0, True), (100.0, 3000.0, False)):
        for k in range(4):
            P = random_covariance(rng, lo, hi)
            p, _, _ = on_the_chance_circle(rng, P, z)
            x = stats.multivariate_normal(np.zeros(2), P).rvs(draws, random_state=100 + k)
            inside = float(np.mean(np.hypot(*(x - p).T) < D_MIN))
            se = math.sqrt((1 - c) * c / draws)
            assert inside <= (1 - c) + 4 * se
            if tight:
                assert inside >= 0.5 * (1 - c)


def test_a_quadrature_of_the_disc_agrees():
    """The probability inside the d_min disc by SciPy's dblquad over the disc (polar, about
    the platform) is below the bound, for an elongated spread along the line of sight."""
    z = stats.norm.ppf(0.99)
    P = np.array([[300.0**2, 0.0], [0.0, 30.0**2]])
    p = np.array([-clearance_radius(NUMPY, 1.0, 0.0, P[0, 0], P[0, 1], P[1, 1], D_MIN, z), 0.0])
    pdf = stats.multivariate_normal(np.zeros(2), P).pdf
    inside, _ = integrate.dblquad(lambda r, t: r * pdf(p + r * np.array([math.cos(t), math.sin(t)])),
                                  -math.pi / 2, math.pi / 2, 0.0, D_MIN, epsabs=1e-10)
    assert 0.0 < inside <= 0.01


def test_the_formula_runs_on_casadi_symbols():
    import casadi as ca

    ops = casadi_ops()
    dx, dy = ca.SX.sym("dx"), ca.SX.sym("dy")
    P = np.array([[900.0, 120.0], [120.0, 400.0]])
    radius = clearance_radius(ops, dx, dy, P[0, 0], P[0, 1], P[1, 1], D_MIN, 2.5)
    f = ca.Function("f", [dx, dy], [radius, ca.gradient(radius, ca.vertcat(dx, dy))])
    value, grad = f(700.0, -300.0)
    assert float(value) == pytest.approx(clearance_radius(NUMPY, 700.0, -300.0, 900.0, 120.0, 400.0, D_MIN, 2.5))
    assert np.all(np.isfinite(np.array(grad)))


# ---------------------------------------------------------------- the safety layer


def test_the_safety_layer_keeps_the_chance_radius():
    """Under "chance" (the viable rule) each next position keeps the chance radius along its
    own line of sight, n' P n written here; the estimate model would let it come to d_min."""
    s = load_scenario("threat-corridor").replace(safety_rule="viable", clearance_model="chance")
    P = np.diag([200.0**2, 50.0**2])
    belief = Belief([0.0, 0.0, 0.0, 0.0], np.diag([P[0, 0], 1e-4, P[1, 1], 1e-4]))
    z = clearance_quantile(s)
    p = np.array([[3000.0, 0.0], [0.0, 3000.0]])
    headings, closest = np.array([math.pi, -math.pi / 2]), math.inf
    for _ in range(30):  # fly at the estimate
        wanted = np.arctan2(-p[:, 1], -p[:, 0])
        result = apply_safety(p, headings, wanted, np.zeros(2), s, belief)
        p, headings = step_positions(p, result.headings, s.speed_mps, s.dt_s), result.headings
        n = p / np.hypot(*p.T)[:, None]
        radius = D_MIN + z * np.sqrt(np.einsum("ni,ij,nj->n", n, P, n))
        np.testing.assert_allclose(result.radius_m, radius, rtol=1e-9)
        assert not result.violated.any() and np.all(np.hypot(*p.T) >= radius * (1 - 1e-9))
        closest = min(closest, np.hypot(*p.T).min())
    assert closest < D_MIN + z * 200.0  # nearer than the widest radius: the line's own spread is kept


def test_the_chance_model_needs_the_predicted_covariance():
    s = load_scenario("paper-a").replace(clearance_model="chance")
    with pytest.raises(ValueError, match="chance clearance model needs the predicted covariance"):
        apply_safety(np.array([[3000.0, 0.0]]), np.array([0.0]), np.array([0.0]), np.zeros(2), s)


def test_the_paper_rule_under_chance_rotates_onto_the_grown_circle():
    """The paper's rule keeps its rotation, onto the circle of the chance radius along the
    current line of sight."""
    s = load_scenario("paper-a").replace(clearance_model="chance", max_turn_rad=math.pi)
    belief = Belief([0.0, 0.0, 0.0, 0.0], np.diag([100.0**2, 1e-4, 100.0**2, 1e-4]))
    p = np.array([[850.0, 0.0]])  # a straight step ends at 790 m, inside the grown 809 m
    result = apply_safety(p, np.array([math.pi]), np.array([math.pi]), np.zeros(2), s, belief)
    grown = D_MIN / 2 + clearance_quantile(s) * 100.0  # paper-a: d_min 500 m, an isotropic spread
    assert result.rotated[0] and not result.violated[0]
    assert result.clearance_m[0] == pytest.approx(grown, rel=1e-9)


# ---------------------------------------------------------------- plumbing


def test_the_scenario_fields_and_their_checks(tmp_path, capsys):
    s = load_scenario("paper-a")  # no clearance_model in its file: the paper's default
    assert s.clearance_model == "estimate" and s.clearance_confidence == DEFAULT_CONFIDENCE
    assert CLEARANCE_MODELS == ("estimate", "chance") and clearance_quantile(s) == 0.0
    assert clearance_quantile(s.replace(clearance_model="chance")) == pytest.approx(stats.norm.ppf(DEFAULT_CONFIDENCE))
    for field, value in (("clearance_model", "truth"), ("clearance_confidence", 1.0),
                         ("clearance_confidence", 0.2), ("clearance_confidence", float("nan"))):
        with pytest.raises(ScenarioError, match=field):
            s.replace(**{field: value})
    text = 'clearance_model = "chance"\nclearance_confidence = 1.5\n' + load_scenario_text("paper-a")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["simulate", str(path), "--steps", "2", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "clearance_confidence" in err
    assert not (tmp_path / "o").exists()


def load_scenario_text(name):
    from importlib import resources

    return (resources.files("models") / "scenarios" / f"{name}.toml").read_text()


SUITE = """
name = "clear"
seeds = "0:2"
steps = 3
{extra}
scenarios = ["paper-a", {{ name = "a-chance", base = "paper-a", clearance_model = "chance" }}]

[[planners]]
name = "greedy"
"""


def test_the_suite_key_the_override_and_the_store(tmp_path):
    path = tmp_path / "clear.toml"
    path.write_text(SUITE.format(extra=""))
    assert [e.scenario.clearance_model for e in load_suite(path).scenarios] == ["estimate", "chance"]
    path.write_text(SUITE.format(extra='clearance_model = "chance"\nclearance_confidence = 0.99'))
    suite = load_suite(path)
    assert [(e.scenario.clearance_model, e.scenario.clearance_confidence) for e in suite.scenarios] == [
        ("chance", 0.99), ("chance", 0.99)]
    assert [e.scenario.clearance_model for e in load_suite(path, clearance_model="estimate").scenarios] == [
        "estimate", "estimate"]
    out = tmp_path / "store"
    assert main(["run", str(path), "--out", str(out), "--safety-rule", "viable", "--clearance-model", "estimate"]) == 0
    stored = json.loads((out / "suite.json").read_text())["suite"]["scenarios"]
    assert [(e["scenario"]["safety_rule"], e["scenario"]["clearance_model"]) for e in stored] == [
        ("viable", "estimate"), ("viable", "estimate")]
    path.write_text(SUITE.format(extra='clearance_model = "truth"'))
    with pytest.raises(SuiteError, match=r"clear\.toml: clearance_model: must be one of 'estimate', 'chance'"):
        load_suite(path)


def test_a_store_written_before_the_fields_reads_as_estimate(tmp_path, capsys):
    """A suite.json without clearance_model or clearance_confidence (an older store) is the
    estimate model: its tables read."""
    path = tmp_path / "clear.toml"
    path.write_text(SUITE.format(extra=""))
    out = tmp_path / "store"
    assert main(["run", str(path), "--out", str(out)]) == 0
    manifest = out / "suite.json"
    data = json.loads(manifest.read_text())
    for entry in data["suite"]["scenarios"]:
        entry["scenario"].pop("clearance_model")
        entry["scenario"].pop("clearance_confidence")
    manifest.write_text(json.dumps(data, indent=1) + "\n")
    capsys.readouterr()
    assert main(["table", str(out)]) == 0
    assert "a-chance" in capsys.readouterr().out


def test_simulate_takes_the_clearance_model(capsys):
    """`simulate --clearance-model chance` runs the scenario under the chance model (its
    summary's last MSE is the run's); an unknown model is refused by the parser."""
    from compare import simulate
    from planners import make_planner

    capsys.readouterr()
    assert main(["simulate", "threat-corridor", "--planner", "straight", "--seeds", "0:1", "--steps", "20",
                 "--safety-rule", "viable", "--clearance-model", "chance"]) == 0
    last = capsys.readouterr().out.splitlines()[-2].split()
    s = load_scenario("threat-corridor").replace(safety_rule="viable", clearance_model="chance")
    run = simulate(s, make_planner("straight"), seed=0, steps=20)
    assert last[0] == "20" and last[1] == f"{run.sq_err[-1]:.6g}"
    assert run.sq_err[-1] != simulate(s.replace(clearance_model="estimate"), make_planner("straight"), 0, 20).sq_err[-1]
    assert main(["simulate", "paper-a", "--clearance-model", "truth"]) == 2
