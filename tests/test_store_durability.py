"""What a store promises after a crash or an edit: every file written durably (the file
synced before its rename, its folder after), a run file and runs.csv carrying a
checksum of their rows (a mismatch is damage, said and run again), a run file whose
numbers the loop cannot produce is damaged, and a damaged or emptied suite.json
rebuilt from the same suite file where the run files are that suite's."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from compare.cli import main
from compare.results import write_atomic
from compare.store.files import SUMS_NAME, seal_run_text, store_digest, unsealed_run_text
from cli_errors import one_error_line

from test_faults_store import SUITE, store, tiny  # noqa: F401 - the suite file, a finished store and a copy of it


def run_files(root):
    return sorted(p for p in (root / "runs").iterdir() if p.name.endswith(".csv"))


def resumed(suite, store, capsys) -> tuple[str, str]:
    """``run`` again on ``store``: (its summary line, its standard error)."""
    assert main(["run", str(suite), "--out", str(store)]) == 0
    said = capsys.readouterr()
    return said.out.strip().splitlines()[-1], said.err


def change_number(text: str, row: int = 2, column: str = "sq_err") -> str:
    """``text`` (a run file or runs.csv) with the last digit of one number changed: in
    line ``row`` (0 is the header), column ``column``."""
    from compare.results import COLUMNS

    lines = text.split("\n")
    fields = lines[row].split(",")
    value = fields[COLUMNS.index(column)]
    at = max(i for i, c in enumerate(value) if c.isdigit() and i < (value.find("e") % (len(value) + 1)))
    fields[COLUMNS.index(column)] = value[:at] + ("1" if value[at] != "1" else "2") + value[at + 1:]
    lines[row] = ",".join(fields)
    return "\n".join(lines)


def without_time(text) -> list:
    """A run file's rows without its seal and its plan times (wall and CPU time, the one
    thing a run again may change)."""
    from compare.results import COLUMNS, TIMING_COLUMNS

    text = text.decode() if isinstance(text, bytes) else text
    keep = [i for i, name in enumerate(COLUMNS) if name not in TIMING_COLUMNS]
    return [[row.split(",")[i] for i in keep] for row in text.splitlines() if not row.startswith("#")]


# ---------------------------------------------------------------- durability


def test_write_atomic_syncs_the_file_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        calls.append(("fsync", "dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "file"))
        real_fsync(fd)

    def replace(a, b):
        calls.append(("replace", Path(b).name))
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    write_atomic(tmp_path / "x.csv", "a,b\n")
    assert calls == [("fsync", "file"), ("replace", "x.csv"), ("fsync", "dir")], calls
    assert (tmp_path / "x.csv").read_text() == "a,b\n"


@pytest.mark.parametrize("damage", ["emptied", "cut in half", "not JSON"])
def test_a_damaged_suite_json_is_rebuilt_from_the_same_suite_and_nothing_is_redone(tiny, store, capsys, damage):
    suite, _ = tiny
    original = (store / "suite.json").read_bytes()
    runs = {p.name: p.read_bytes() for p in run_files(store)}
    text = {"emptied": b"", "cut in half": original[:len(original) // 2], "not JSON": b"{nope"}[damage]
    (store / "suite.json").write_bytes(text)
    summary, err = resumed(suite, store, capsys)
    assert "(0 new, 4 already in" in summary, summary
    assert "suite.json" in err and "rebuilt" in err, err
    assert (store / "suite.json").read_bytes() == original
    assert {p.name: p.read_bytes() for p in run_files(store)} == runs
    assert main(["table", str(store)]) == 0


def test_a_damaged_suite_json_is_not_rebuilt_from_another_suite(tiny, store, tmp_path, capsys):
    """The same labels, another option: the run files are not this suite's, so nothing is
    taken for its runs and nothing is removed."""
    other = tmp_path / "other.toml"
    other.write_text(SUITE.replace('name = "greedy"', 'name = "greedy"\noptions = { gradient = "exact" }'))
    (store / "suite.json").write_bytes(b"")
    before = {p.name: p.read_bytes() for p in run_files(store)}
    assert main(["run", str(other), "--out", str(store)]) == 2
    one_error_line(capsys, "suite.json", "damaged", "not this suite's")
    assert (store / "suite.json").read_bytes() == b""
    assert {p.name: p.read_bytes() for p in run_files(store)} == before


@pytest.mark.parametrize("damage", ["emptied", "cut short", "last row cut"])
def test_a_damaged_run_file_is_said_and_run_again_alone(tiny, store, capsys, damage):
    suite, _ = tiny
    path = run_files(store)[0]
    data = path.read_bytes()
    path.write_bytes({"emptied": b"", "cut short": data[:len(data) // 2],
                      "last row cut": data[:data.rindex(b"\n", 0, data.rindex(b"\n")) + 1]}[damage])
    summary, err = resumed(suite, store, capsys)
    assert "(1 new, 3 already in" in summary, summary
    assert path.name in err and "damaged" in err, err
    assert without_time(path.read_bytes()) == without_time(data)  # a seed fixes a run exactly


# ---------------------------------------------------------------- checksums


def test_one_digit_changed_in_a_run_file_is_damage_and_run_again(tiny, store, capsys):
    suite, _ = tiny
    path = run_files(store)[0]
    data = path.read_text()
    path.write_text(change_number(data))  # sq_err of step 1
    summary, err = resumed(suite, store, capsys)
    assert "(1 new, 3 already in" in summary, summary
    assert "checksum" in err and path.name in err, err
    assert without_time(path.read_text()) == without_time(data)


def test_one_digit_changed_in_runs_csv_is_damage_for_every_reader(tiny, store, capsys):
    suite, _ = tiny
    text = (store / "runs.csv").read_text()
    (store / "runs.csv").write_text(change_number(text, row=3))
    for command in (["table"], ["plot", "--no-trajectories"]):
        assert main([command[0], str(store), *command[1:]]) == 2
        one_error_line(capsys, "runs.csv", "damaged", "checksum")
    summary, _ = resumed(suite, store, capsys)  # rewrites it from the run files
    assert "(0 new, 4 already in" in summary
    assert (store / "runs.csv").read_text() == text
    assert main(["table", str(store)]) == 0


def test_runs_csv_without_its_checksum_is_damage(store, capsys):
    (store / SUMS_NAME).unlink()
    assert main(["table", str(store)]) == 2
    one_error_line(capsys, "runs.csv", "damaged", SUMS_NAME)


def test_a_run_file_of_another_suite_is_not_taken(tiny, store, tmp_path, capsys):
    """Run files are named by their run's labels and seed; copied into a store of a suite
    with the same labels but another option they are refused, not taken for its runs."""
    other = tmp_path / "other.toml"
    other.write_text(SUITE.replace('name = "greedy"', 'name = "greedy"\noptions = { gradient = "exact" }'))
    out = tmp_path / "o"
    assert main(["run", str(other), "--out", str(out)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in run_files(store)) == sorted(p.name for p in run_files(out))
    for path in run_files(store):  # the first suite's files over the second's, under the same names
        shutil.copy(path, out / "runs" / path.name)
    assert main(["run", str(other), "--out", str(out)]) == 0
    said = capsys.readouterr()
    assert "(4 new, 0 already in" in said.out, said.out
    assert "another suite" in said.err, said.err


def test_the_live_reading_leaves_out_a_changed_run_file(store, capsys):
    path = run_files(store)[0]
    path.write_text(change_number(path.read_text()))
    assert main(["report", str(store), "--no-trajectories"]) == 0
    err = capsys.readouterr().err
    assert path.name in err and "checksum" in err, err


def test_the_seal_round_trips_and_does_not_depend_on_the_columns():
    digest = store_digest({"name": "x"}, {"numpy": "1"})
    for text in ("a,b\n1,2\n", "a,b,c,d\n1,2,3,4\n5,6,7,8\n"):
        sealed = seal_run_text(text, digest)
        assert sealed.startswith(text)
        assert unsealed_run_text(sealed, digest) == (text, None)
        assert unsealed_run_text(sealed, store_digest({"name": "y"}, {"numpy": "1"}))[1] is not None
        assert unsealed_run_text(sealed.replace("1", "9", 1), digest)[1] is not None


# ---------------------------------------------------------------- numbers the loop cannot produce


@pytest.mark.parametrize("column", ["sq_err", "mse_filter", "crlb", "nees"])
def test_a_run_file_with_a_non_finite_error_is_damaged_and_run_again(tiny, store, capsys, column):
    """Sealed again after the edit, so that the check of the numbers, not the checksum,
    finds it: the loop never writes a non-finite error, so such a file is not its."""
    from compare.results import COLUMNS

    suite, _ = tiny
    digest = store_digest(json.loads((store / "suite.json").read_text())["suite"],
                          json.loads((store / "suite.json").read_text())["versions"])
    i = COLUMNS.index(column)
    for path in run_files(store):
        text, problem = unsealed_run_text(path.read_text(), digest)
        assert problem is None
        lines = text.split("\n")
        for r in range(1, len(lines) - 1):
            fields = lines[r].split(",")
            fields[i] = "inf"
            lines[r] = ",".join(fields)
        path.write_text(seal_run_text("\n".join(lines), digest))
    (store / "runs.csv").unlink()
    (store / "metrics.csv").unlink()
    summary, err = resumed(suite, store, capsys)
    assert "(4 new, 0 already in" in summary, summary
    assert f"{column} of step 0 is not finite" in err, err
    for command in (["table"], ["plot", "--no-trajectories"], ["report", "--no-trajectories"]):
        assert main([command[0], str(store), *command[1:]]) == 0, command
    capsys.readouterr()


def test_a_run_the_store_would_refuse_is_recorded_as_failed_not_written(tmp_path, monkeypatch, capsys):
    """``run`` applies the resume's check to each run as it finishes: a run with an
    infinite error (here put into its rows) is a failed run, never a run file that every
    resume would call damaged and run again."""
    from compare.results import COLUMNS
    from compare.run import executors

    real = executors.runs_csv_text

    def with_inf(runs, *args):
        lines = real(runs, *args).split("\n")
        fields = lines[1].split(",")
        fields[COLUMNS.index("sq_err")] = "inf"
        lines[1] = ",".join(fields)
        return "\n".join(lines)

    monkeypatch.setattr(executors, "runs_csv_text", with_inf)  # the serial worker is forked after this
    suite = tmp_path / "t.toml"
    suite.write_text(SUITE)
    assert main(["run", str(suite), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "UnusableRun: sq_err of step 0 is not finite" in err, err
    assert not run_files(tmp_path / "o")
    assert len((tmp_path / "o" / "failures.csv").read_text().splitlines()) == 1 + 4


def test_the_figures_leave_out_a_series_with_nothing_to_draw_on_a_log_axis(tmp_path, capsys):
    """Noise-free bearings of a stationary target from a prior at the truth: the filter
    never moves, every squared error is 0 and no MSE can be drawn on a log axis."""
    scenario = (Path(__file__).parents[1] / "models" / "scenarios" / "paper-a.toml").read_text()
    scenario = scenario.replace("ekf_state0 = [3000.0, 0.0, 0.0, 0.0]", "ekf_state0 = [5000.0, 0.0, 1000.0, 0.0]")
    (tmp_path / "exact.toml").write_text(scenario)
    suite = tmp_path / "s.toml"
    suite.write_text('name = "s"\nscenarios = ["exact.toml"]\nseeds = "0:2"\nsteps = 3\nnoise_scale = 0.0\n'
                     '[[planners]]\nname = "greedy"\n[[planners]]\nname = "straight"\n')
    out = tmp_path / "o"
    assert main(["run", str(suite), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["plot", str(out), "--no-trajectories"]) == 0
    said = capsys.readouterr()
    assert "left out" in said.err and "greedy" in said.err, said.err
    assert main(["report", str(out), "--no-trajectories"]) == 0
    assert "left out" in capsys.readouterr().err
