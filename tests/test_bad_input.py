"""Bad input at every entry point: one line naming the file or argument, the field and
the problem; status 2; nothing written and no folder left behind."""

from pathlib import Path

import pytest

from compare.cli import main
from compare.store import run_name
from cli_errors import one_error_line

PAPER_A_PATH = Path(__file__).parents[1] / "models" / "scenarios" / "paper-a.toml"
PAPER_A = PAPER_A_PATH.read_text()



def suite_file(folder: Path, body: str = "", scenarios='["paper-a"]', planners='[[planners]]\nname = "greedy"\n',
               name="bad") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f'name = "{name}"\nscenarios = {scenarios}\nseeds = "0:2"\nsteps = 3\n{body}\n{planners}')
    return path


def refused(argv, capsys, *words, out=None):
    """``argv`` exits with status 2 and one line holding ``words``; ``out`` is not created."""
    assert main(argv) == 2
    err = one_error_line(capsys)
    for word in words:
        assert word in err, err
    if out is not None:
        assert not Path(out).exists()
    return err


# ---------------------------------------------------------------- text that is not UTF-8, nesting


def test_a_scenario_file_that_is_not_utf8(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_bytes(b"\xff" + PAPER_A.encode())
    out = tmp_path / "out"
    refused(["simulate", str(path), "--steps", "2", "--out", str(out)], capsys, str(path), "UTF-8", out=out)
    suite = suite_file(tmp_path, scenarios=f'["{path}"]')
    refused(["run", str(suite), "--out", str(out)], capsys, str(suite), "UTF-8", out=out)
    suite = suite_file(tmp_path, scenarios=f'[{{ name = "x", base = "{path}", steps = 4 }}]')
    refused(["run", str(suite), "--out", str(out)], capsys, str(suite), "UTF-8", out=out)


def test_a_suite_file_that_is_not_utf8(tmp_path, capsys):
    suite = suite_file(tmp_path)
    suite.write_bytes(suite.read_bytes() + b"\n# caf\xe9\n")
    out = tmp_path / "out"
    refused(["run", str(suite), "--out", str(out)], capsys, str(suite), "UTF-8", "0xe9", out=out)


@pytest.mark.parametrize("where", ["scenario", "suite", "option"])
def test_deep_nesting_is_one_line(where, tmp_path, capsys):
    deep = "[" * 100_000 + "]" * 100_000
    out = tmp_path / "out"
    if where == "scenario":
        path = tmp_path / "s.toml"
        path.write_text(PAPER_A + f"\nx = {deep}\n")
        refused(["simulate", str(path), "--out", str(out)], capsys, str(path), "nested more than", out=out)
    elif where == "suite":
        path = suite_file(tmp_path, body=f"x = {deep}")
        refused(["run", str(path), "--out", str(out)], capsys, str(path), "nested more than", out=out)
    else:
        refused(["simulate", "paper-a", "-o", f"horizon={deep}", "--out", str(out)], capsys, "--option horizon",
                "nested", out=out)


def test_a_file_longer_than_the_limit_is_one_line(tmp_path, capsys):
    from models.limits import MAX_TOML_BYTES

    path = tmp_path / "s.toml"
    path.write_text(PAPER_A + "#" * MAX_TOML_BYTES + "\n")
    out = tmp_path / "out"
    refused(["simulate", str(path), "--out", str(out)], capsys, str(path), "longer than 4 MiB", out=out)


def test_nesting_within_the_limit_is_read():
    from models.limits import MAX_TOML_DEPTH
    from models.tomlfile import TomlError, parse_toml

    ok = "[" * (MAX_TOML_DEPTH - 1) + "]" * (MAX_TOML_DEPTH - 1)
    assert "x" in parse_toml(f"x = {ok}")
    with pytest.raises(TomlError, match="nested"):
        parse_toml(f"x = [{ok}]")


# ---------------------------------------------------------------- values the model cannot compute with

ABSURD = {  # field: (line in paper-a, its replacement with {v}, the field the error must name)
    "speed": ("speed_mps = 30.0", "speed_mps = {v}", "speed_mps"),
    "dt": ("dt_s = 2.0", "dt_s = {v}", "dt_s"),
    "d_min": ("d_min_km = 0.5", "d_min_m = {v}", "d_min_m"),
    "sigma": ("bearing_sigma_deg = 1.0", "bearing_sigma_rad = {v}", "bearing_sigma_rad"),
    "gamma": ("noise_exponent = 0.2", "noise_exponent = {v}", "noise_exponent"),
    "coordinate": ("platform_positions0_km = [[1.0, 2.0]", "platform_positions0_km = [[{v}, 2.0]",
                   "platform_positions0"),
    "target": ("target_state0 = [5000.0, 0.0", "target_state0 = [{v}, 0.0", "target_state0"),
    "ekf_cov0": ("ekf_cov0 = [[5e6, 0.0", "ekf_cov0 = [[{v}, 0.0", "ekf_cov0"),
    "fd_step": ("fd_step_m = 1.0", "fd_step_m = {v}", "fd_step_m"),
    "threat_weight": ("threat_weight_km2 = 1.0", "threat_weight_m2 = {v}", "threat_weight_m2"),
    "accel": ("target_accel_var = [0.0, 0.0]", "target_accel_var = [{v}, 0.0]", "target_accel_var"),
}


@pytest.mark.parametrize("value", ["1e200", "1e308"])
@pytest.mark.parametrize("case", sorted(ABSURD))
def test_finite_but_absurd_values_are_refused_naming_the_field(case, value, tmp_path, capsys):
    old, new, field = ABSURD[case]
    assert old in PAPER_A
    path = tmp_path / "s.toml"
    path.write_text(PAPER_A.replace(old, new.format(v=value), 1))
    out = tmp_path / "out"
    status = main(["simulate", str(path), "--steps", "2", "--out", str(out)])
    if status == 0:  # a value the model computes with: every number finite, every plan made
        import csv
        import math

        rows = list(csv.DictReader((out / "runs.csv").open()))
        assert all(math.isfinite(float(r[c])) for r in rows for c in ("sq_err", "mse_filter", "crlb", "bound"))
        assert {r["status"] for r in rows} == {"ok", ""}
        return
    assert status == 2
    err = one_error_line(capsys)
    assert str(path) in err and field in err, err
    assert not out.exists()


def test_a_tiny_bearing_sigma_is_refused_and_small_values_run(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(PAPER_A.replace("bearing_sigma_deg = 1.0", "bearing_sigma_rad = 1e-300", 1))
    refused(["simulate", str(path), "--steps", "2"], capsys, "bearing_sigma_rad")
    path.write_text(PAPER_A.replace("speed_mps = 30.0", "speed_mps = 1e-300", 1))
    assert main(["simulate", str(path), "--steps", "2"]) == 0


def test_more_steps_than_the_scenario_are_checked_for_those_steps(tmp_path, capsys):
    """4e9 m flown in the scenario's 200 steps is within the limit; in 100,000 it is not."""
    path = tmp_path / "s.toml"
    path.write_text(PAPER_A.replace("speed_mps = 30.0", "speed_mps = 1e7", 1))
    out = tmp_path / "out"
    refused(["simulate", str(path), "--steps", "100000", "--out", str(out)], capsys, "--steps", "speed_mps", out=out)
    suite = suite_file(tmp_path, scenarios=f'["{path}"]').read_text().replace("steps = 3", "steps = 100000")
    (tmp_path / "long.toml").write_text(suite)
    refused(["run", str(tmp_path / "long.toml"), "--out", str(out)], capsys, "steps", "speed_mps", out=out)


# ---------------------------------------------------------------- maxima of the work


@pytest.mark.parametrize("argv, words", [
    (["simulate", "paper-a", "--steps", "1000000000000"], ("--steps", "at most 100,000")),
    (["simulate", "paper-a", "--seeds", "0:100000000"], ("--seeds", "at most 100,000")),
    (["simulate", "paper-a", "--seeds", "0:100000", "--steps", "1000"], ("--seeds", "rows")),
    (["simulate", "paper-a", "--seeds", "99999999999999999999"], ("--seeds", "<=")),
    (["run", "quick", "--seeds", "0:100000000"], ("seeds", "at most 100,000")),
    (["run", "quick", "--steps", "1000000000000"], ("--steps", "at most 100,000")),
    (["run", "quick", "--seeds", "0:100000", "--steps", "100"], ("runs.csv would have", "rows")),
])
def test_maxima_of_the_work(argv, words, tmp_path, capsys):
    out = tmp_path / "out"
    refused(argv + ["--out", str(out)], capsys, *words, out=out)


def test_too_many_platforms_and_too_long_a_horizon(tmp_path, capsys):
    path = tmp_path / "many.toml"
    positions = ", ".join(f"[{1000.0 + i}, -3000.0]" for i in range(20_000))
    path.write_text(PAPER_A.replace("platform_positions0_km = [[1.0, 2.0], [0.5, 0.0], [1.0, -2.0]]",
                                    f"platform_positions0 = [{positions}]", 1))
    out = tmp_path / "out"
    refused(["simulate", str(path), "--out", str(out)], capsys, "platform_positions0", "at most 100 platforms",
            out=out)
    suite = suite_file(tmp_path, body="horizons = [1000]",
                       planners='[[planners]]\nname = "greedy"\n[[planners]]\nname = "suite_toys:LookaheadToy"\n')
    refused(["run", str(suite), "--out", str(out)], capsys, "horizons[0]", "at most 100", out=out)


# ---------------------------------------------------------------- labels


@pytest.mark.parametrize("where", ["planner", "scenario"])
@pytest.mark.parametrize("label", ["abc\n", "a" * 300, "a|b"])
def test_a_label_is_checked_whole_and_for_its_length(where, label, tmp_path, capsys):
    text = label.replace("\n", "\\n")
    if where == "planner":
        suite = suite_file(tmp_path, planners=f'[[planners]]\nname = "greedy"\nlabel = "{text}"\n')
    else:
        suite = suite_file(tmp_path, scenarios=f'[{{ name = "{text}", base = "paper-a" }}]')
    out = tmp_path / "out"
    refused(["run", str(suite), "--out", str(out)], capsys, str(suite), "at most 64", out=out)


def test_run_file_names_do_not_depend_on_the_labels():
    names = {run_name(f"{'s' * n}__{'p' * m}__H{h}__s{seed}") for n in (1, 64) for m in (1, 64)
             for h in ("-", "3") for seed in (0, 2**63 - 1)}
    assert len(names) == 16
    assert {len(n) for n in names} == {32} and all(set(n) <= set("0123456789abcdef") for n in names)


# ---------------------------------------------------------------- the noise scale


@pytest.mark.parametrize("scale", ["nan", "-1.0", "inf", "1e300"])
def test_noise_scale_is_checked_the_same_everywhere(scale, tmp_path, capsys):
    out = tmp_path / "out"
    a = refused(["simulate", "paper-a", "--steps", "2", "--noise-scale", scale, "--out", str(out)], capsys,
                "--noise-scale", out=out)
    suite = suite_file(tmp_path, body=f"noise_scale = {scale}")
    b = refused(["run", str(suite), "--out", str(out)], capsys, "noise_scale", out=out)
    assert a.split("--noise-scale: ")[1] == b.split("noise_scale: ")[1]  # the same check, the same words
    from compare.simulate import simulate_batch
    from models import load_scenario
    from planners import make_planner

    with pytest.raises(ValueError, match="noise_scale"):
        simulate_batch(load_scenario("paper-a"), [make_planner("greedy")], [0], steps=2, noise_scale=float(scale))


# ---------------------------------------------------------------- figure names


def test_figure_names_never_collide(tmp_path, capsys):
    """Scenarios a_b and a with planners c and b_c: joined by '_' two of the trajectories
    would share a name; every figure the command says it wrote is a file of its own."""
    suite = suite_file(tmp_path, scenarios='[{ name = "a_b", base = "paper-a" }, { name = "a", base = "paper-a" }]',
                       planners='[[planners]]\nname = "greedy"\nlabel = "c"\n'
                                '[[planners]]\nname = "greedy"\nlabel = "b_c"\n')
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["plot", str(out)]) == 0
    said = int(capsys.readouterr().out.split()[1])
    files = sorted(p.name for p in (out / "figures").iterdir())
    assert said == len(files) == 2 * (2 + 2) + 1, files  # a scenario: 2 trajectories, mse, accuracy


@pytest.mark.parametrize("argv, words", [
    (["simulate", "paper-a", "--planner", "nlp", "-o", "horizon=100000"], ("--option horizon", "at most 100")),
    (["bench", "greedy", "--platforms", "1,x"], ("--platforms", "cannot read")),
    (["bench", "greedy", "--platforms", "20000"], ("--platforms", "[1, 100]")),
])
def test_horizon_and_platform_counts_of_the_other_commands(argv, words, capsys):
    refused(argv, capsys, *words)
