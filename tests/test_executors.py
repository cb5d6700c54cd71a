"""The executors under faults: --jobs capped by the work, workers that never outlive
their driver, schedulers that are not Dask's (on loopback addresses only)."""

import http.server
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from compare.run import cluster, executors
from compare.cli import main
from cli_errors import one_error_line

TESTS = Path(__file__).parent
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}


def small_suite(folder: Path, seeds="0:4", steps=4, planner="greedy") -> Path:
    path = folder / "small.toml"
    path.write_text(f'name = "small"\nscenarios = ["paper-a"]\nseeds = "{seeds}"\nsteps = {steps}\n'
                    f'[[planners]]\nname = "{planner}"\n')
    return path



def test_jobs_are_capped_by_the_work_and_the_cpus(tmp_path, monkeypatch, capsys):
    assert executors.local_workers(1000, 4) <= 4
    assert executors.local_workers(1000, 10**6) == executors.available_cpus()
    assert executors.local_workers(1, 10) == 1
    sizes = []
    real = executors.ProcessPoolExecutor

    def recording(max_workers, **kw):
        sizes.append(max_workers)
        return real(max_workers=max_workers, **kw)

    monkeypatch.setattr(executors, "ProcessPoolExecutor", recording)
    assert main(["run", str(small_suite(tmp_path)), "--out", str(tmp_path / "out"), "--jobs", "1000"]) == 0
    assert all(n <= min(4, executors.available_cpus()) for n in sizes), sizes


def processes_of(out: Path) -> list[int]:
    """Live processes whose command line names ``out`` (a driver and its workers)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().split(b"\0")
            state = next(ln for ln in (proc / "status").read_text().splitlines() if ln.startswith("State:"))
        except (OSError, StopIteration):
            continue
        if str(out).encode() in cmdline and "zombie" not in state:
            pids.append(int(proc.name))
    return pids


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
@pytest.mark.parametrize("how, jobs", [(signal.SIGKILL, "1"), (signal.SIGKILL, "2"), (signal.SIGTERM, "2")],
                         ids=["kill-serial", "kill-jobs2", "term-jobs2"])
def test_workers_never_outlive_their_driver(how, jobs, tmp_path):
    suite = small_suite(tmp_path, seeds="0:4", steps=150, planner="suite_toys:SlowToy")
    out = tmp_path / "out"
    driver = subprocess.Popen([sys.executable, "-m", "compare", "run", str(suite), "--out", str(out), "--jobs", jobs],
                              env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(processes_of(out)) < 2:  # the driver and its workers
        time.sleep(0.05)
    assert len(processes_of(out)) >= 2, "the workers did not start"
    driver.send_signal(how)
    driver.wait(timeout=30)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and processes_of(out):
        time.sleep(0.05)
    left = processes_of(out)
    for pid in left:  # never leave them behind, even when the test fails
        os.kill(pid, signal.SIGKILL)
    assert not left, "workers outlived their driver"
    proc = subprocess.run([sys.executable, "-m", "compare", "run", str(suite), "--out", str(out), "--jobs", "2"],
                          env=ENV, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr  # the folder is not held by anyone


@pytest.fixture
def short_timeout(monkeypatch):
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def http_server():
    server = http.server.HTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


@pytest.fixture
def silent_socket():
    """A loopback socket that accepts connections and never says a word."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    accepted = []
    stop = threading.Event()

    def accept():
        listener.settimeout(0.1)
        while not stop.is_set():
            try:
                accepted.append(listener.accept()[0])
            except (socket.timeout, OSError):
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    stop.set()
    thread.join(timeout=5)
    for conn in accepted:
        conn.close()
    listener.close()


@pytest.mark.parametrize("kind", ["closed port", "http server", "silent socket"])
def test_a_scheduler_that_is_not_dasks_is_one_line(kind, tmp_path, capsys, short_timeout, request):
    pytest.importorskip("distributed")
    address = {"closed port": lambda: f"tcp://127.0.0.1:{free_port()}",
               "http server": lambda: request.getfixturevalue("http_server"),
               "silent socket": lambda: request.getfixturevalue("silent_socket")}[kind]()
    out = tmp_path / "out"
    assert main(["run", str(small_suite(tmp_path)), "--out", str(out), "--scheduler", address]) == 2
    err = one_error_line(capsys)
    assert f"--scheduler {address}" in err, err
    assert not out.exists()
