"""Running a suite's tasks on a Dask cluster (``run --scheduler``): the client, a check
that the address answers as a scheduler, and the executor, which hands each task to
``executors.execute`` on a worker and runs again one run a task a batch whose
worker died."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from models import InputError

from .executors import Outcome, Task, available_cpus, execute, failure_outcome

CONNECT_TIMEOUT_S = 10.0  # to reach a Dask scheduler and hear its handshake


@contextmanager
def dask_client(scheduler: str, jobs: int | None):
    """A Dask client: ``scheduler`` is an address (tcp://host:port) or ``local`` for a
    ``distributed.LocalCluster`` on the loopback interface with ``jobs`` single-threaded
    worker processes.  The workers need this package (and the suite's planners)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'aoa-pathopt[dask]'") from None
    if scheduler == "local":
        with LocalCluster(n_workers=min(jobs or available_cpus(), available_cpus()), threads_per_worker=1,
                          processes=True, host="127.0.0.1", dashboard_address=None) as cluster, \
                Client(cluster) as client:
            yield client
        return
    probe_scheduler(scheduler)
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except Exception as exc:  # noqa: BLE001 - whatever a failed connection raises is one line
        raise InputError(f"--scheduler {scheduler}: cannot connect ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    try:
        yield client
    finally:
        client.close()


def probe_scheduler(address: str, timeout_s: float | None = None) -> None:
    """Check that a ``tcp://host:port`` address is a Dask scheduler before a client is
    made: it must accept a connection and send Dask's handshake (its length, a frame
    count, the frames' lengths, then a msgpack table) within ``CONNECT_TIMEOUT_S``.  Anything else (a
    closed port, an HTTP server, a socket that stays silent) is an ``InputError`` of one
    line, so a client never reads foreign bytes as a frame length or waits forever.
    Other protocols (tls://, ...) are left to Dask."""
    import socket
    import struct
    import time

    if not address.startswith("tcp://"):
        return
    timeout = CONNECT_TIMEOUT_S if timeout_s is None else timeout_s
    host, _, port = address[len("tcp://"):].rstrip("/").rpartition(":")
    where = f"--scheduler {address}"
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"{where}: not an address of the form tcp://host:port (port 1-65535)")
    deadline = time.monotonic() + timeout
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as sock:
            data = b""
            while len(data) < 24 and time.monotonic() < deadline:
                sock.settimeout(max(0.01, deadline - time.monotonic()))
                chunk = sock.recv(24 - len(data))
                if not chunk:
                    break
                data += chunk
    except socket.timeout:
        raise InputError(f"{where}: no Dask handshake within {timeout:g} s (not a Dask scheduler, "
                         "or not answering)") from None
    except OSError as exc:
        raise InputError(f"{where}: cannot connect ({exc.strerror or exc})") from None
    if len(data) < 24:
        raise InputError(f"{where}: no Dask handshake within {timeout:g} s (not a Dask scheduler, "
                         "or not answering)")
    total, count, _first = struct.unpack("<QQQ", data)  # bytes that follow, frames, first frame's length
    if not (1 <= count <= 64 and 8 * (count + 1) <= total < 2**20):
        raise InputError(f"{where}: answers, but not as a Dask scheduler (it sent {data[:12]!r})")


def run_dask(tasks, client) -> Iterator[Outcome]:
    """On a Dask cluster; outcomes in the order their batches finish.  A batch that
    kills its worker every time (Dask gives up: ``KilledWorker``) is run again one run
    a task; a run that then kills its worker is tried once more alone (Dask also gives
    up on a task that merely waited on a worker that another task killed), and recorded
    as failed if it does again."""
    from distributed import as_completed

    tasks = {f"aoa-{t.specs[0].key}-{len(t.specs)}": t for t in tasks}
    futures = [client.submit(execute, task, key=key, pure=False) for key, task in tasks.items()]
    pending = as_completed(futures)

    def again(key, task):
        tasks[key] = task
        futures.append(client.submit(execute, task, key=key, pure=False))
        pending.add(futures[-1])

    try:
        for future in pending:
            task = tasks[future.key]
            try:
                outcomes = future.result()
            except Exception as exc:  # noqa: BLE001 - the worker died on this batch
                if len(task.specs) > 1:  # which run killed it: each alone
                    for spec in task.specs:
                        again(f"aoa-{spec.key}-alone", Task((spec,), task.scenario))
                    continue
                if not future.key.endswith("-again"):
                    again(f"{future.key}-again", task)
                    continue
                error = f"{type(exc).__name__}: {exc}"
                outcomes = [failure_outcome(s.key, error, "") for s in task.specs]
            yield from outcomes
    finally:
        client.cancel(futures)
