"""Faults of a store's readers and writers:
every file read from a store is a regular file of bounded size, every value read back
from suite.json gets the checks ``run`` applies, every file written is checked first,
and a store never makes ``report`` or ``plot`` import code."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from compare.cli import main
from compare.store import Store
from compare.store.files import read_manifest
from compare.suite import load_suite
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


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The suite file and a finished store of it (2 seeds, 3 steps, greedy and straight)."""
    folder = tmp_path_factory.mktemp("faults")
    suite = folder / "t.toml"
    suite.write_text(SUITE)
    assert main(["run", str(suite), "--out", str(folder / "store")]) == 0
    return suite, folder / "store"


@pytest.fixture
def store(tiny, tmp_path):
    """A copy of the finished store, to damage."""
    return Path(shutil.copytree(tiny[1], tmp_path / "s", symlinks=True))



def aoa(*args, cwd=None, timeout=30, limit_as=None):
    """``python -m compare ARGS`` in a subprocess (for what could hang or eat memory)."""
    def limits():
        if limit_as:
            import resource
            resource.setrlimit(resource.RLIMIT_AS, (limit_as, limit_as))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-m", "compare", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env, preexec_fn=limits)


def main_unless_it_hangs(argv, fifo: Path, seconds: float = 20.0):
    """``main(argv)`` in a thread; if it is still blocked on ``fifo`` after ``seconds``, the
    FIFO is opened for writing (which frees a reader blocked on it) and the test fails."""
    import threading

    outcome = {}
    thread = threading.Thread(target=lambda: outcome.update(status=main(argv)), daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # a reader is waiting: this never blocks
        os.close(fd)
        thread.join()
        pytest.fail(f"aoa-compare {' '.join(argv[:1])} hung on the FIFO {fifo.name}")
    return outcome.get("status")


def run_files(root):
    return sorted(p for p in (root / "runs").iterdir() if p.name.endswith(".csv"))


# ---------------------------------------------------------------- row 1: two runs on a new folder


def _hold_lock(path: Path):
    """Another process that takes ``path``'s lock (as a second aoa-compare run would) and holds it."""
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import fcntl, sys
        fh = open({str(path)!r}, "a+")
        fcntl.lockf(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        print("locked", flush=True)
        sys.stdin.read()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def test_row1_a_run_that_loses_the_race_for_a_new_folder_leaves_it_alone(tiny, tmp_path, monkeypatch, capsys):
    out = tmp_path / "c"
    real_open = Store.open
    holders = []

    def open_after_the_other(self, resolved, versions):  # the other run locks the new folder first
        holders.append(_hold_lock(self.root / ".lock"))
        return real_open(self, resolved, versions)

    monkeypatch.setattr(Store, "open", open_after_the_other)
    try:
        assert main(["run", str(tiny[0]), "--out", str(out)]) == 2
        one_error_line(capsys, "another aoa-compare run is using this folder")
        assert (out / ".lock").is_file()  # the other's folder and lock are left to it
    finally:
        for h in holders:
            h.communicate("")


def test_row1_the_writability_probe_is_the_process_own(tiny, tmp_path, capsys):
    out = tmp_path / "c"
    (out / ".aoa-write-test.tmp").mkdir(parents=True)  # as another process's probe would stand there
    assert main(["run", str(tiny[0]), "--out", str(out)]) == 0, capsys.readouterr().err


# ---------------------------------------------------------------- rows 2-4: report --out


def test_row2_report_out_onto_the_lock_is_refused(store, capsys):
    before = (store / ".lock").stat()
    assert main(["report", str(store), "--no-trajectories", "--out", str(store / ".lock")]) == 2
    one_error_line(capsys, ".lock")
    assert (store / ".lock").stat().st_ino == before.st_ino


@pytest.mark.parametrize("kind", ["fifo", "symlink", "device-link"])
def test_row3_report_out_onto_a_special_file_is_refused(store, tmp_path, capsys, kind):
    target = tmp_path / "target"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "symlink":
        (tmp_path / "elsewhere.html").write_text("keep")
        target.symlink_to(tmp_path / "elsewhere.html")
    else:
        target.symlink_to("/dev/null")
    assert main(["report", str(store), "--no-trajectories", "--out", str(target)]) == 2
    one_error_line(capsys, str(target))
    assert target.is_symlink() if kind != "fifo" else target.is_fifo()
    if kind == "symlink":
        assert (tmp_path / "elsewhere.html").read_text() == "keep"


def test_row4_report_html_a_folder_is_one_line(store, capsys):
    (store / "report.html").mkdir()
    assert main(["report", str(store), "--no-trajectories"]) == 2
    one_error_line(capsys, "report.html")


def test_row4_a_failed_write_of_the_report_is_one_line_status_1(store, capsys):
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (10 * 1024, hard))  # `ulimit -f 10` (Python ignores SIGXFSZ)
    try:
        status = main(["report", str(store), "--no-trajectories"])
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert status == 1
    one_error_line(capsys, "cannot write", "report.html")
    assert not (store / "report.html").exists() and not list(store.glob(".report.html.*"))


# ---------------------------------------------------------------- row 5: store files that are not regular files


def test_row5_a_run_file_that_is_a_fifo_is_damaged_and_run_again(store, tiny, capsys):
    victim = run_files(store)[0]
    victim.unlink()
    os.mkfifo(victim)
    assert main_unless_it_hangs(["run", str(tiny[0]), "--out", str(store)], victim) == 0
    err = capsys.readouterr().err
    assert "damaged" in err and victim.name in err
    assert victim.is_file() and not victim.is_fifo()


def test_row5_report_of_a_store_with_a_fifo_run_file_does_not_hang(store, capsys):
    victim = run_files(store)[0]
    victim.unlink()
    os.mkfifo(victim)
    assert main_unless_it_hangs(["report", str(store), "--no-trajectories"], victim) == 0
    assert "damaged" in capsys.readouterr().err


def test_row5_a_huge_run_file_is_damaged_without_reading_it(store, tiny):
    victim = run_files(store)[0]
    with open(victim, "r+b") as fh:  # sparse: 6 GB that take no disk
        fh.truncate(6 * 2**30)
    done = aoa("run", tiny[0], "--out", store, timeout=30, limit_as=3 * 2**30)
    assert done.returncode == 0, done.stderr
    assert "damaged" in done.stderr and victim.stat().st_size < 10_000


def test_row5_a_run_file_linked_elsewhere_is_damaged(store, tiny, tmp_path):
    victim = run_files(store)[0]
    outside = tmp_path / "outside.csv"
    original = victim.read_bytes()
    outside.write_bytes(original)
    victim.unlink()
    victim.symlink_to(outside)
    assert main(["run", str(tiny[0]), "--out", str(store)]) == 0
    assert not victim.is_symlink() and outside.read_bytes() == original


@pytest.mark.parametrize("kind", ["fifo", "symlink"])
def test_row5_suite_json_that_is_not_a_regular_file_is_refused(store, tiny, tmp_path, capsys, kind):
    manifest = store / "suite.json"
    if kind == "fifo":
        manifest.unlink()
        os.mkfifo(manifest)
    else:
        shutil.move(manifest, tmp_path / "real.json")
        manifest.symlink_to(tmp_path / "real.json")
    for command in (["run", str(tiny[0]), "--out", str(store)], ["table", str(store)]):
        assert main_unless_it_hangs(command, manifest) == 2
        one_error_line(capsys, "suite.json")


# ---------------------------------------------------------------- rows 6-7: suite.json's values re-checked


def _damage(store, change):
    manifest = store / "suite.json"
    data = json.loads(manifest.read_text())
    change(data["suite"])
    manifest.write_text(json.dumps(data))


def test_row6_a_label_that_is_a_path_is_refused(store, tmp_path, capsys):
    def escape(suite):
        suite["scenarios"][0]["label"] = "a/../../../ESCAPED"
    _damage(store, escape)
    (store / "figures" / "mse__a").mkdir(parents=True)
    assert main(["plot", str(store), "--no-trajectories"]) == 2
    one_error_line(capsys, "suite.json: damaged", "label")
    assert not list(tmp_path.rglob("ESCAPED*"))


DAMAGE = {
    "noise_scale": lambda s: s.update(noise_scale=float("nan")),
    "seeds": lambda s: s.update(seeds=[]),
    "steps": lambda s: s.update(steps=-3),
    "scenarios": lambda s: s["scenarios"].append(s["scenarios"][0]),  # a label twice
    "planners": lambda s: s["planners"][1].update(name="no-such-planner"),
    "horizons": lambda s: s["planners"][1].update(horizons=[0]),
    "options": lambda s: s["planners"][0]["options"].update(objective="no-such-objective"),  # greedy's
    "estimators": lambda s: s["estimators"][0].update(name="no-such-filter"),
    "divergence_m": lambda s: s.update(divergence_m=-1.0),
}


@pytest.mark.parametrize("field", DAMAGE)
def test_row7_suite_json_values_are_checked_as_run_checks_them(store, capsys, field):
    _damage(store, DAMAGE[field])
    for command in (["table"], ["plot", "--no-trajectories"], ["report", "--no-trajectories"]):
        assert main([command[0], str(store), *command[1:]]) == 2, command
        one_error_line(capsys, "suite.json: damaged", field)
    assert not (store / "figures").exists() and not (store / "report.html").exists()


# ---------------------------------------------------------------- row 8: runs.csv cut short


@pytest.mark.parametrize("cut", ["inside a number", "at a line break"])
def test_row8_a_runs_csv_cut_short_is_damaged(store, capsys, cut):
    text = (store / "runs.csv").read_text()
    last = text.rindex("\n", 0, len(text) - 1) + 1  # the start of the last row
    (store / "runs.csv").write_text(text[:last + 28] if cut == "inside a number" else text[:last])
    for command in ("table", "plot"):
        assert main([command, str(store), "--steps", "1", *(["--no-trajectories"] if command == "plot" else [])]) == 2
        one_error_line(capsys, "runs.csv", "damaged")


# ---------------------------------------------------------------- also: a store carries no code


EVIL = "import pathlib\npathlib.Path('IMPORTED').write_text('yes')\nfrom planners.baselines import StraightPlanner as P\n"


def _evil_store(store):
    (store / "evil.py").write_text(EVIL)
    _damage(store, lambda s: s["planners"][1].update(name="evil:P"))


def test_also_report_never_imports_a_planner_from_the_store(store, monkeypatch, capsys):
    _evil_store(store)
    monkeypatch.chdir(store)
    monkeypatch.delitem(sys.modules, "evil", raising=False)
    path = list(sys.path)
    assert main(["report", "."]) == 0
    assert not (store / "IMPORTED").exists()
    assert "--trust-planners" in capsys.readouterr().err
    assert sys.path == path


def test_also_trust_planners_imports_it(store, monkeypatch, capsys):
    _evil_store(store)
    monkeypatch.chdir(store)
    monkeypatch.delitem(sys.modules, "evil", raising=False)
    assert main(["plot", ".", "--trust-planners"]) == 0
    assert (store / "IMPORTED").exists()
    sys.modules.pop("evil", None)


def test_also_the_working_folder_is_not_first_on_the_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", os.getcwd())])
    before = list(sys.path)
    assert main(["scenarios"]) == 0
    assert sys.path == before


def test_also_module_class_is_still_found_in_the_working_folder(tmp_path, monkeypatch, capsys):
    (tmp_path / "mine24.py").write_text("from planners.baselines import StraightPlanner as P\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", os.getcwd())])
    assert main(["simulate", "paper-a", "--planner", "mine24:P", "--steps", "2"]) == 0
    sys.modules.pop("mine24", None)


# ---------------------------------------------------------------- also: symlinks in a store


@pytest.mark.parametrize("name", ["runs", ".lock"])
def test_also_a_store_with_a_linked_runs_or_lock_is_refused(store, tiny, tmp_path, capsys, name):
    other = tmp_path / "other"
    shutil.move(store / name, other)
    (store / name).symlink_to(other)
    run_files(store)[0].unlink() if name == "runs" else None
    assert main(["run", str(tiny[0]), "--out", str(store)]) == 2
    one_error_line(capsys, name, "symbolic link")


def test_also_plot_into_a_linked_figures_is_refused(store, tmp_path, capsys):
    (tmp_path / "elsewhere").mkdir()
    (store / "figures").symlink_to(tmp_path / "elsewhere")
    assert main(["plot", str(store), "--no-trajectories"]) == 2
    one_error_line(capsys, "figures", "symbolic link")
    assert not list((tmp_path / "elsewhere").iterdir())


def test_the_store_is_still_read_as_before(tiny):
    """The checks refuse damage only: a sound store reads as it did."""
    read_manifest(tiny[1])
    assert main(["table", str(tiny[1])]) == 0
    assert load_suite(tiny[0]).resolved()["planners"][0]["name"] == "greedy"
