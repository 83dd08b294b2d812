"""``rfidloc.procs``: children stopped on every stop signal and on failure, real processes."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rfidloc.procs import (
    ChildProcess,
    NotOurs,
    NotReady,
    ServeProcess,
    descendants,
    pid_running,
    stop_all,
    wait_for,
    wait_ready,
)

# A supervisor as the tools write one: two children (one ignores SIGTERM), their PIDs in a
# file, then it waits for a signal, or fails when told to.
SUPERVISOR = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from rfidloc.procs import ChildProcess, Stopped, Supervisor

    pids, mode = Path(sys.argv[1]), sys.argv[2]
    sleeper = [sys.executable, "-c", "import time; time.sleep(120)"]
    stubborn = [sys.executable, "-c",
        "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print('ignoring', flush=True); time.sleep(120)"]
    try:
        with Supervisor() as children:
            a = children.start(ChildProcess(sleeper))
            b = children.start(ChildProcess(stubborn, log=pids.with_suffix('.log'), grace_s=1))
            while "ignoring" not in b.output():
                time.sleep(0.02)
            pids.write_text(f"{a.pid} {b.pid}")
            if mode == "fail":
                raise RuntimeError("the supervisor's own failure")
            time.sleep(120)
    except Stopped as stopped:
        print(f"stopped by {stopped.name}", flush=True)
        sys.exit(0)
    """
)


def _supervisor(tmp_path: Path, mode: str) -> tuple[subprocess.Popen[str], list[int]]:
    pid_file = tmp_path / "pids"
    proc = subprocess.Popen(
        [sys.executable, "-c", SUPERVISOR, str(pid_file), mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: pid_file.exists() or proc.poll() is not None, 60.0, what="the children")
    except TimeoutError:
        proc.kill()
        raise
    text = pid_file.read_text() if pid_file.exists() else ""
    return proc, [int(p) for p in text.split()]


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_supervisor_stops_its_children_on_every_stop_signal(
    tmp_path: Path, stop_signal: signal.Signals
) -> None:
    proc, pids = _supervisor(tmp_path, "wait")
    try:
        assert len(pids) == 2 and all(pid_running(p) for p in pids)
        assert descendants(proc.pid) == set(pids)
        proc.send_signal(stop_signal)
        out, err = proc.communicate(timeout=30)
    finally:
        stop_all([ChildProcess(proc=proc)])
    assert proc.returncode == 0, err
    assert out.strip() == f"stopped by {stop_signal.name}" and "Traceback" not in err
    assert not any(pid_running(p) for p in pids)  # the one ignoring SIGTERM was killed after 1 s


def test_a_supervisor_stops_its_children_when_it_fails(tmp_path: Path) -> None:
    proc, pids = _supervisor(tmp_path, "fail")
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        stop_all([ChildProcess(proc=proc)])
    assert proc.returncode == 1 and "the supervisor's own failure" in err
    assert len(pids) == 2 and not any(pid_running(p) for p in pids)


def test_a_child_stops_by_sigterm_then_sigkill_and_restarts(tmp_path: Path) -> None:
    code = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"
    stubborn = ChildProcess([sys.executable, "-c", code], log=tmp_path / "log", grace_s=0.5)
    polite = ChildProcess([sys.executable, "-c", "import time; time.sleep(60)"], quiet=True)
    assert stubborn.stop() is None and polite.poll() is None  # never started
    with stubborn, polite:
        time.sleep(0.5)  # the handler is installed
        assert stubborn.running and polite.running
        stop_all([stubborn, polite])
        assert polite.poll() == -signal.SIGTERM and stubborn.poll() == -signal.SIGKILL
        first = polite.pid
        assert polite.start().running and polite.pid != first  # the same command again
    assert not polite.running


def test_wait_for_and_wait_ready_name_what_they_waited_for(tmp_path: Path) -> None:
    with pytest.raises(TimeoutError, match=r"the answer not met within 0\.1 s"):
        wait_for(lambda: None, 0.1, 0.02, what="the answer")
    assert wait_for(lambda: [1], 1.0) == [1]
    service = ServeProcess(db=tmp_path / "db.sqlite3", log=tmp_path / "log")
    service.sites = [tmp_path / "missing.yaml"]
    service.start()
    try:
        with pytest.raises(NotReady, match=r"exited with 2 before it was ready") as info:
            service.wait_ready(timeout=60)
        assert "missing.yaml" in str(info.value)  # the log's tail says why
    finally:
        service.stop()


def test_wait_ready_tells_its_own_service_from_another_on_the_same_port(tmp_path: Path) -> None:
    """A service started with an instance id names it on /api/v1/ready; waiting for another
    id there (a second demo whose port another service holds) fails at once, naming both."""
    ours = ServeProcess(db=tmp_path / "db.sqlite3", log=tmp_path / "log", instance="first-1")
    with ours:
        ours.wait_ready(timeout=60)  # its own: the id matches
        with pytest.raises(NotOurs, match=r"instance first-1, not the second-2 this process"):
            wait_ready(ours.url, 30.0, None, "second-2")  # NotOurs, not a timeout
        import httpx

        assert httpx.get(f"{ours.url}/api/v1/ready", timeout=5).json()["instance"] == "first-1"


def test_procs_imports_nothing_of_the_service_or_the_core() -> None:
    """The client package imports it: no core, scipy, service, Zenoh or pydantic."""
    code = (
        "import sys, rfidloc.procs; heavy = ('scipy', 'numpy', 'rfidloc.core', "
        "'rfidloc.service', 'zenoh', 'pydantic', 'fastapi'); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy or m.startswith(heavy)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
