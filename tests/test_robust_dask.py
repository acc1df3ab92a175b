"""ajcli robust on a real Dask cluster: `dask scheduler` and `dask worker` processes on 127.0.0.1.

The cluster is started for this module and shut down after it; one worker is killed in the
middle of a run, which must still give the complete and identical result.
"""

import io
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from ajcli.cli import main
from ajcli.jsonout import dumps
from ajcli.robust import robust
from ajcli.vehicle import load_vehicle

from references import ROOT

distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")

COUPE = ROOT / "tests" / "data" / "robust-coupe.toml"
ARGS = dict(samples=8, seed=2, gears=[1], strategies=["p_feedback"])
DASK = str(Path(sys.executable).with_name("dask"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([DASK, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


@pytest.fixture(scope="module")
def cluster():
    """A scheduler and two single-threaded workers (no nanny: a killed worker stays dead)."""
    if not Path(DASK).exists():
        pytest.skip(f"the dask command is not installed next to {sys.executable}")
    address = f"tcp://127.0.0.1:{_free_port()}"
    processes = [_start("scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                        "--no-dashboard")]
    workers = []
    try:
        for _ in range(2):
            workers.append(_start("worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                  "--host", "127.0.0.1"))
        processes += workers
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
            pids = list(client.run(os.getpid).values())
        yield address, pids
    finally:
        for p in reversed(processes):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in processes:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)    # reaped, or Popen.__del__ warns that it still runs


@pytest.fixture(scope="module")
def local():
    rows = io.StringIO()
    result = robust(load_vehicle(COUPE), jobs=1, csv_out=rows, **ARGS)
    return dumps(result.to_dict()) + "\n", rows.getvalue()


def test_cli_on_a_dask_scheduler_gives_the_local_rows(cluster, local):
    address, _ = cluster
    result = CliRunner().invoke(main, ["robust", str(COUPE), "--samples", "8", "--seed", "2", "--gear", "1",
                                       "--strategy", "p_feedback", "--scheduler", address, "--format", "csv"])
    assert result.exit_code == 0, result.output
    assert result.output == local[1]


def test_a_worker_killed_mid_run_changes_nothing(cluster, local):
    """Dask reschedules the killed worker's tasks on the other one; the result is complete and identical."""
    address, pids = cluster
    killed = []

    def kill_after_first(done: int) -> None:
        if not killed:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(time.monotonic())

    rows = io.StringIO()
    result = robust(load_vehicle(COUPE), scheduler=address, csv_out=rows, progress=kill_after_first, **ARGS)
    assert killed
    assert (dumps(result.to_dict()) + "\n", rows.getvalue()) == local
