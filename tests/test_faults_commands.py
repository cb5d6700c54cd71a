"""Faults of the newer commands: counts within the limits of
``models.limits``, output paths checked before the work, bounded estimator options and
family ranges, TOML keys bounded before parsing, scenario names as plain text in figures."""

import pytest

from compare.cli import main
from cli_errors import one_error_line

SUITE = """name = "t"
scenarios = ["paper-a"]
seeds = "0:2"
steps = 3

[[planners]]
name = "greedy"

[[planners]]
name = "straight"
"""



@pytest.fixture
def suite_file(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(SUITE)
    return path


@pytest.fixture
def no_work(monkeypatch):
    """Any benchmark or reproduction work started is a failure: the checks come first."""
    def started(*args, **kwargs):
        raise AssertionError("the work started before the check")
    monkeypatch.setattr("compare.bench.frameworks.run_backend", started)
    monkeypatch.setattr("compare.bench.frameworks.replayed_requests", started)
    monkeypatch.setattr("compare.report.reproduce.run_greedy", started)


# ---------------------------------------------------------------- row 4: outputs checked before the work


def test_row4_bench_frameworks_out_a_file_is_refused_before_the_benchmark(tmp_path, no_work, capsys):
    (tmp_path / "f").write_text("a file")
    assert main(["bench", "frameworks", "--only", "sqp", "--platforms", "1", "--horizons", "1",
                 "--out", str(tmp_path / "f")]) == 2
    one_error_line(capsys, "--out")


def test_row4_reproduce_where_a_figure_is_a_folder_is_refused_before_the_work(tmp_path, no_work, capsys):
    (tmp_path / "ro" / "fig1.png").mkdir(parents=True)
    assert main(["reproduce", "--out", str(tmp_path / "ro"), "--seeds", "0:2", "--steps", "2"]) == 2
    one_error_line(capsys, "fig1.png")


# ---------------------------------------------------------------- row 9: --dry-run --workers


def test_row9_dry_run_workers_are_capped_at_the_tasks(suite_file, capsys):
    assert main(["run", str(suite_file), "--dry-run", "--workers", str(10**20)]) == 0  # 10**9: 8 GB before
    out = capsys.readouterr().out
    assert "capped" in out and "on 4 workers" in out


# ---------------------------------------------------------------- row 10: a family range that overflows


@pytest.mark.parametrize("field", ["threat_along", "target_bearing_rad"])
def test_row10_a_family_range_whose_width_overflows_is_one_line(tmp_path, capsys, field):
    ranges = {"target_range_km": "[7.0, 13.0]", "target_bearing_deg": "[-30.0, 30.0]",
              "platform_spacing_km": "[1.0, 3.0]", "platform_heading_deg": "[-30.0, 30.0]",
              "threat_along": "[0.3, 0.7]", "threat_across_km": "[-2.0, 2.0]"}
    if field == "target_bearing_rad":
        del ranges["target_bearing_deg"]
    ranges[field] = "[-1e308, 1e308]"
    path = tmp_path / "f.toml"
    path.write_text('name = "f"\nseeds = "0:2"\nsteps = 2\n[[planners]]\nname = "greedy"\n'
                    '[[families]]\nname = "fam"\nbase = "emitter-approach"\ngeometries = "0:2"\n'
                    + "".join(f"{k} = {v}\n" for k, v in ranges.items()))
    assert main(["run", str(path), "--dry-run"]) == 2
    one_error_line(capsys, str(path), "fam", field)


# ---------------------------------------------------------------- row 11: estimator options


@pytest.mark.parametrize("estimator, option", [("ukf", "alpha=1e200"), ("ukf", "beta=1e308"),
                                               ("ukf", "kappa=1e300"), ("rp-ekf", "spread_sd=1e308")])
def test_row11_extreme_estimator_options_are_refused_before_anything_runs(tmp_path, capsys, estimator, option):
    out = tmp_path / "eo"
    assert main(["simulate", "paper-a", "--estimator", estimator, "--estimator-option", option,
                 "--steps", "3", "--out", str(out)]) == 2
    one_error_line(capsys, option.split("=")[0])
    assert not out.exists()


def test_row11_in_a_suite_at_load(suite_file, capsys):
    text = SUITE.replace('steps = 3\n', 'steps = 3\nestimators = [{ name = "ukf", options = { alpha = 1e200 } }]\n')
    suite_file.write_text(text)
    assert main(["run", str(suite_file), "--dry-run"]) == 2
    one_error_line(capsys, "alpha")


# ---------------------------------------------------------------- row 12: the limits everywhere a count comes in


def test_row12_reproduce_steps_above_the_limit(tmp_path, no_work, capsys):
    assert main(["reproduce", "--out", str(tmp_path / "ro"), "--seeds", "0:2", "--steps", "100001"]) == 2
    one_error_line(capsys, "--steps", "100,000")
    assert not (tmp_path / "ro").exists()


@pytest.mark.parametrize("flags, flag", [(["--steps", "100001"], "--steps"), (["--horizons", "101"], "--horizons"),
                                         (["--budget", "nan"], "--budget"), (["--budget", "-1"], "--budget")])
def test_row12_bench_frameworks_counts_are_bounded(tmp_path, no_work, capsys, flags, flag):
    args = ["bench", "frameworks", "--only", "sqp", "--platforms", "1", "--horizons", "1",
            "--out", str(tmp_path / "b")]
    assert main(args + flags) == 2
    one_error_line(capsys, flag)
    assert not (tmp_path / "b").exists()


# ---------------------------------------------------------------- row 13: dotted TOML keys


@pytest.mark.parametrize("text", ['.'.join(['a'] * 2000) + ' = 1\n', '[' + '.'.join(['a'] * 2000) + ']\n',
                                  'x = { ' + '.'.join(['"a"'] * 2000) + ' = 1 }\n'])
def test_row13_deep_dotted_keys_are_refused_before_parsing(tmp_path, monkeypatch, capsys, text):
    import tomllib

    def parse(*args, **kwargs):
        raise AssertionError("parsed before the key depth was checked")

    monkeypatch.setattr(tomllib, "loads", parse)
    path = tmp_path / "k.toml"
    path.write_text(text)
    assert main(["simulate", str(path)]) == 2
    one_error_line(capsys, "dotted key")


def test_row13_dots_in_strings_and_numbers_are_not_keys():
    from models.tomlfile import parse_toml

    text = 'name = "' + ".".join(["a"] * 100) + '"\nx = 1.5\n# ' + ".".join(["c"] * 100) + "\n" \
           "y = '''" + ".".join(["d"] * 100) + "'''\n[t.u]\nv.w = 2\n"
    data = parse_toml(text)
    assert data["x"] == 1.5 and data["t"]["u"]["v"]["w"] == 2 and data["name"].count(".") == 99


# ---------------------------------------------------------------- row 14: TeX in a scenario name


def test_row14_a_scenario_name_with_tex_is_plain_text_in_the_figures(tmp_path, capsys):
    from importlib import resources

    text = (resources.files("models") / "scenarios" / "paper-a.toml").read_text()
    lines = [line if not line.startswith("name =") else 'name = "cost $\\\\frac$ x"' for line in text.splitlines()]
    path = tmp_path / "m.toml"
    path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "om"
    assert main(["simulate", str(path), "--planner", "straight", "--steps", "2", "--out", str(out)]) == 0
    assert (out / "mse.png").stat().st_size > 0 and (out / "trajectory.png").stat().st_size > 0


def test_row14_plain_keeps_the_text():
    from compare.report.plots import plain_text

    assert plain_text("cost $\\frac$ x") == "cost \\$\\frac\\$ x" and plain_text("a-b") == "a-b"
