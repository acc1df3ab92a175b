"""Ctrl-C and SIGTERM: one line, exit 128 + signal, no worker left, previous outputs intact (issue 10)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ajcli import interrupts

from references import SEDAN


def _children(pid: int) -> set[int]:
    """Direct children of ``pid`` (Linux /proc)."""
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start(tmp_path: Path, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "ajcli", *args], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_for_workers(proc: subprocess.Popen, count: int, timeout: float = 90.0) -> set[int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        kids = {k for k in _children(proc.pid) if _alive(k)}
        if len(kids) >= count:
            return kids
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"the run never had {count} workers (exit {proc.poll()})")


linux_only = pytest.mark.skipif(not Path("/proc/self/task").is_dir(),
                                reason="counts worker processes through Linux /proc")


@linux_only
@pytest.mark.parametrize("signum, code, line", [(signal.SIGTERM, 143, "Error: terminated"),
                                                (signal.SIGINT, 130, "Error: interrupted")])
def test_a_signal_in_the_parallel_phase_stops_every_worker(tmp_path, signum, code, line):
    out = tmp_path / "out"
    previous = out / SEDAN.stem / "results.json"
    previous.parent.mkdir(parents=True)
    previous.write_text('{"previous": "complete"}\n')
    proc = _start(tmp_path, "design", str(SEDAN), "--format", "json", "--jobs", "2", "--out", str(out))
    workers = _wait_for_workers(proc, 2)
    os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert err.strip() == line                                   # one line, no traceback
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)], "a worker survived"
    assert previous.read_text() == '{"previous": "complete"}\n'   # the previous complete output is intact
    assert sorted(p.name for p in previous.parent.iterdir()) == ["results.json"]


@linux_only
def test_workers_die_with_a_killed_parent(tmp_path):
    """SIGKILL leaves the parent no chance to clean up: the workers still end (PR_SET_PDEATHSIG)."""
    proc = _start(tmp_path, "design", str(SEDAN), "--format", "json", "--jobs", "2", "--out", "out")
    workers = _wait_for_workers(proc, 2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)]


def _wait_until_handled(proc: subprocess.Popen, signum: int, timeout: float = 30.0) -> None:
    """Until ``proc`` catches ``signum`` (SigCgt in /proc; Python itself never catches SIGTERM)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            for row in Path(f"/proc/{proc.pid}/status").read_text().splitlines():
                if row.startswith("SigCgt:") and int(row.split()[1], 16) >> (signum - 1) & 1:
                    return
        except OSError:
            pass
        time.sleep(0.002)
    pytest.fail("the handlers were never installed")


@linux_only
def test_ctrl_c_at_start_up_is_one_line(tmp_path):
    proc = _start(tmp_path, "design", str(SEDAN), "--format", "json", "--out", "out")
    _wait_until_handled(proc, signal.SIGTERM)   # our handlers are in; numpy, scipy, matplotlib load next
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip() == "Error: interrupted"
    assert not (tmp_path / "out").exists()


def test_a_swallowed_interrupt_is_raised_again():
    """A library that drops an exception raised in its C callback (WeasyPrint) cannot hide Ctrl-C."""
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        interrupts.install()
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        except interrupts.Interrupted:
            pass                                  # what a callback wrapper would swallow
        with pytest.raises(interrupts.Interrupted) as info:
            interrupts.check()
        assert info.value.exit_code == 130 and str(info.value) == "interrupted"
    finally:
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])
        interrupts._received = None


def test_installing_again_keeps_a_swallowed_interrupt():
    """ajcli.__main__ installs the handlers, imports the command (an importlib callback may print and drop the
    Interrupted of a Ctrl-C: seen in CI), and cli.run installs them again: the signal still ends the run."""
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        interrupts.install()
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        except interrupts.Interrupted:
            pass                                  # what importlib's callback swallowed
        interrupts.install()
        with pytest.raises(interrupts.Interrupted) as info:
            interrupts.check()
        assert info.value.exit_code == 130
    finally:
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])
        interrupts._received = None


def test_ctrl_c_between_the_handlers_and_the_command_is_one_line():
    """A signal right after interrupts.install() (while the BLAS limits are set) is one line too, not a traceback:
    the environment's setdefault is made to raise KeyboardInterrupt, as the handler would at that instant."""
    code = ("import os, sys\nimport ajcli.__main__ as entry\n"
            "def interrupted(*args):\n    raise KeyboardInterrupt\n"
            "type(os.environ).setdefault = interrupted\nentry.main()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 130 and done.stderr.strip() == "Error: interrupted", done.stderr


@linux_only
def test_a_worker_arms_its_death_signal_without_searching_for_the_c_library(monkeypatch):
    """worker_init takes prctl from the process's own symbols: ctypes.util.find_library, which runs ldconfig in a
    subprocess (5-6 ms of every worker's start), is not called, and the death signal is SIGTERM."""
    import ctypes
    import ctypes.util

    from ajcli.interrupts import worker_init

    def no_search(name):
        raise AssertionError("find_library called")

    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.close(read)
            monkeypatch.setattr(ctypes.util, "find_library", no_search)
            worker_init(os.getppid())
            value = ctypes.c_int(0)
            ctypes.CDLL(None).prctl(2, ctypes.byref(value), 0, 0, 0)        # PR_GET_PDEATHSIG
            os.write(write, str(value.value).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read) as pipe:
        got = pipe.read()
    _, status = os.waitpid(pid, 0)
    assert status == 0 and got == str(int(signal.SIGTERM))
