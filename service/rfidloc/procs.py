"""Processes this process starts and stops: one definition for the service, tools and clients.

``rfidloc serve``, ``rfidloc demo``, ``rfidloc emulate``, ``rfidloc eval``, the reliability
runs, the local deployment of ``rfidloc_client.local`` and the tests share it. It imports
nothing of the service or the core (the client package uses it): the standard library,
:mod:`rfidloc.ports`, and httpx when it polls a service.

- :class:`StopSignals`: SIGINT, SIGTERM and SIGHUP become a :class:`Stopped` exception in the
  main thread, so every ``finally`` runs and stops what was started; :meth:`StopSignals.held`
  defers it over a section that must not be cut (starting a child, a server that handles the
  signals itself).
- :class:`ChildProcess`: one child, its output in a log file, stopped by its own PID
  (SIGTERM, then SIGKILL after a grace period); :func:`stop_all` stops several at once.
- :class:`Supervisor`: the children of a command (``demo``, ``emulate``, ``eval``), stopped
  when its ``with`` block ends: normally, on an exception or on a stop signal.
- :class:`ServeProcess`: ``rfidloc serve`` on free loopback ports with its own database;
  :func:`wait_ready` polls a service's ``/api/v1/ready``; :func:`wait_for` polls anything.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any, Self, TypeVar

from rfidloc.ports import free_port

#: The signals that ask a process to stop: Ctrl-C, a supervisor's stop, the terminal closing.
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Stopped(BaseException):
    """A stop signal arrived; not an ``Exception``, so ``except Exception`` lets it through."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(self.name)

    @property
    def name(self) -> str:
        """The signal's name, e.g. ``SIGTERM``."""
        return signal.Signals(self.signum).name


class StopSignals:
    """While entered, a stop signal raises :class:`Stopped` in the main thread.

    ``on_signal`` (optional) is called with the signal number first, e.g. to tell a server
    to shut down. Entering from another thread installs nothing (signals reach only the
    main thread). The previous handlers are restored on exit.
    """

    def __init__(self, on_signal: Callable[[int], None] | None = None) -> None:
        self.on_signal = on_signal
        self.received: int | None = None
        self._held = 0
        self._pending = False
        self._previous: dict[signal.Signals, Any] = {}

    def __enter__(self) -> Self:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.on_signal is not None:
            self.on_signal(signum)
        if self.received is not None:
            return  # a second signal: the first one's stop is under way
        self.received = signum
        if self._held:
            self._pending = True
        else:
            raise Stopped(signum)

    @contextmanager
    def held(self) -> Iterator[None]:
        """Record a stop signal without raising until the section ends, then raise it."""
        self._held += 1
        try:
            yield
        finally:
            self._held -= 1
        if self._held == 0 and self._pending:
            self._pending = False
            raise Stopped(self.received or signal.SIGTERM)


STOP_GRACE_S = 10.0
"""Seconds a child has between SIGTERM and SIGKILL."""

SERVE_GRACE_S = 30.0
"""The same for ``rfidloc serve``: its graceful shutdown drains queues and writes every
estimator's final snapshot, which a SIGKILL would lose."""

_T = TypeVar("_T")


def wait_for(
    predicate: Callable[[], _T], timeout: float = 10.0, interval: float = 0.05, what: str = ""
) -> _T:
    """Poll until ``predicate()`` is truthy and return that value; TimeoutError naming
    ``what`` when ``timeout`` seconds pass first."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise TimeoutError(f"{what or 'the condition'} not met within {timeout:g} s")
        time.sleep(interval)


@dataclass
class ChildProcess:
    """A child process, stopped by its own PID: SIGTERM, then SIGKILL after a grace period.

    Its stdout and stderr go to ``log`` (appended), to nowhere (``quiet``), or else to this
    process's. ``env`` is laid over this process's environment. It runs in a session of its
    own, so a Ctrl-C at the terminal reaches only its supervisor, which stops it in order.
    """

    argv: list[str] = field(default_factory=list)
    log: Path | None = None
    env: Mapping[str, str] = field(default_factory=dict)
    cwd: Path | None = None
    quiet: bool = False
    grace_s: float = STOP_GRACE_S
    proc: subprocess.Popen[Any] | None = None  # bytes, or text for one adopted from a caller

    def start(self) -> Self:
        """Start it (again, after a stop: same command, same log)."""
        if self.log is not None:
            self.log.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as stack:
            out: IO[bytes] | int | None = subprocess.DEVNULL if self.quiet else None
            if self.log is not None:
                out = stack.enter_context(self.log.open("ab"))
            self.proc = subprocess.Popen(
                self.command(),
                stdout=out,
                stderr=subprocess.STDOUT if self.log is not None else out,
                env={**os.environ, **self.environment()},
                cwd=self.cwd,
                start_new_session=True,
            )
        return self

    def command(self) -> list[str]:
        """The command line it starts."""
        return list(self.argv)

    def environment(self) -> dict[str, str]:
        """What it gets on top of this process's environment."""
        return dict(self.env)

    @property
    def running(self) -> bool:
        """Started and not exited."""
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int:
        """Its process id (started only)."""
        assert self.proc is not None, "not started"
        return self.proc.pid

    def poll(self) -> int | None:
        """Its exit status, or None while it runs (or was never started)."""
        return None if self.proc is None else self.proc.poll()

    def wait(self, timeout: float | None = None) -> int:
        """Its exit status; ``subprocess.TimeoutExpired`` if it runs on past ``timeout``."""
        assert self.proc is not None, "not started"
        return self.proc.wait(timeout)

    def stop(self) -> int | None:
        """SIGTERM, wait up to ``grace_s``, then SIGKILL; its exit status (None if never
        started)."""
        stop_all([self])
        return self.poll()

    def kill9(self) -> None:
        """SIGKILL (no clean-up of any kind, the crash of a fault test) and reap."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def output(self) -> str:
        """What it wrote to ``log`` so far."""
        if self.log is None or not self.log.exists():
            return ""
        return self.log.read_text(errors="replace")

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def pid_running(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie waiting for its parent to reap it does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (its children, theirs, ...), from Linux's /proc."""
    out: set[int] = set()
    todo = [pid]
    while todo:
        for task in Path(f"/proc/{todo.pop()}/task").glob("*/children"):
            with contextlib.suppress(OSError):
                kids = {int(c) for c in task.read_text().split()}
                todo += sorted(kids - out)
                out |= kids
    return out


def stop_all(children: Iterable[ChildProcess]) -> None:
    """SIGTERM every running child at once (in the given order), wait for them together,
    each up to its ``grace_s``, then SIGKILL and reap the ones still running."""
    running = [c for c in children if c.running]
    for child in running:
        assert child.proc is not None
        with contextlib.suppress(ProcessLookupError):
            child.proc.send_signal(signal.SIGTERM)
    start = time.monotonic()
    for child in running:
        assert child.proc is not None
        try:
            child.proc.wait(timeout=max(0.0, start + child.grace_s - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.proc.kill()
            child.proc.wait()


class Supervisor:
    """The children of a command that runs them until a stop: started in order, stopped
    (:func:`stop_all`, the last started first) when the ``with`` block ends for any reason:
    normally, by an exception, or by a stop signal, which raises :class:`Stopped` in it."""

    def __init__(self) -> None:
        self.children: list[ChildProcess] = []
        self.signals = StopSignals()

    def start(self, child: ChildProcess) -> ChildProcess:
        """Start ``child`` and own it; a stop signal during the start waits until it is owned."""
        with self.signals.held():
            self.children.append(child)
            child.start()
        return child

    def __enter__(self) -> Self:
        self.signals.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            with self.signals.held():  # a signal while stopping does not cut the stop short
                stop_all(reversed(self.children))
        finally:
            self.signals.__exit__()


class NotReady(RuntimeError):
    """A service did not become ready: its process exited, or time ran out."""


class NotOurs(NotReady):
    """The service answering is another one (its ``/api/v1/ready`` names another instance)."""


def wait_ready(
    url: str,
    timeout: float = 60.0,
    child: ChildProcess | None = None,
    instance: str | None = None,
) -> float:
    """Poll ``{url}/api/v1/ready`` until it answers 200; the seconds it took.

    :class:`NotReady` when ``child`` exits first or ``timeout`` passes, with the last answer
    and the tail of the child's log; :class:`NotOurs` at once when ``instance`` is given and
    the answer names another instance (another process holds the port).
    """
    import httpx

    start = time.monotonic()
    last = ""
    while time.monotonic() - start < timeout:
        if child is not None and not child.running:
            raise NotReady(
                f"{' '.join(child.command()[:4])} exited with {child.poll()} before it was "
                f"ready:\n{child.output()[-3000:]}"
            )
        try:
            r = httpx.get(f"{url.rstrip('/')}/api/v1/ready", timeout=2.0)
            if instance is not None and r.status_code in (200, 503):
                theirs = _instance_of(r)
                if theirs != instance:
                    raise NotOurs(
                        f"another service answers at {url} (instance {theirs or 'unknown'}, "
                        f"not the {instance} this process started): is another rfidloc demo "
                        "or serve running? Stop it or choose other ports"
                    )
            if r.status_code == 200:
                return time.monotonic() - start
            last = r.text
        except httpx.HTTPError as exc:
            last = str(exc) or type(exc).__name__
        time.sleep(0.1)
    tail = child.output()[-3000:] if child is not None else ""
    raise NotReady(f"{url} not ready after {timeout:g} s: {last}\n{tail}")


def _instance_of(response: Any) -> str | None:
    """The ``instance`` a ``/api/v1/ready`` answer names (None if none)."""
    try:
        doc = response.json()
    except ValueError:
        return None
    value = doc.get("instance") if isinstance(doc, dict) else None
    return value if isinstance(value, str) else None


def unique_instance(prefix: str) -> str:
    """An instance id (``RFIDLOC_INSTANCE``) no other process has: ``{prefix}-{pid}-{hex}``."""
    import secrets

    return f"{prefix}-{os.getpid()}-{secrets.token_hex(4)}"


@dataclass(kw_only=True)
class ServeProcess(ChildProcess):
    """``rfidloc serve`` as a child: HTTP and Zenoh on free loopback ports, its own SQLite
    file, the ``sites`` files loaded at start-up. ``env`` holds more ``RFIDLOC_*`` settings;
    they win over the Zenoh ones derived from the fields. With ``instance`` it runs as that
    ``RFIDLOC_INSTANCE`` and :meth:`wait_ready` refuses a service that names another one
    (:class:`NotOurs`). :meth:`start` returns at once; :meth:`wait_ready` waits until it
    serves."""

    db: Path
    sites: list[Path] = field(default_factory=list)
    http_port: int = field(default_factory=free_port)
    zenoh_port: int = field(default_factory=free_port)
    zenoh_connect: list[str] = field(default_factory=list)
    zenoh_mode: str = "peer"
    instance: str | None = None
    grace_s: float = SERVE_GRACE_S

    @property
    def url(self) -> str:
        """``http://127.0.0.1:{http_port}``."""
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def zenoh_endpoint(self) -> str:
        """``tcp/127.0.0.1:{zenoh_port}``, where it listens."""
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "rfidloc.cli", "serve", "--port", str(self.http_port)]
        cmd += ["--db", str(self.db)]
        for site in self.sites:
            cmd += ["--site", str(site)]
        return cmd

    def environment(self) -> dict[str, str]:
        return {
            "RFIDLOC_ZENOH_LISTEN": json.dumps([self.zenoh_endpoint]),
            "RFIDLOC_ZENOH_CONNECT": json.dumps(self.zenoh_connect),
            "RFIDLOC_ZENOH_MODE": self.zenoh_mode,
            **({"RFIDLOC_INSTANCE": self.instance} if self.instance else {}),
            **self.env,
        }

    def wait_ready(self, timeout: float = 60.0) -> float:
        """Seconds until ``/api/v1/ready`` answered 200 (raises as :func:`wait_ready`)."""
        return wait_ready(self.url, timeout, self, self.environment().get("RFIDLOC_INSTANCE"))
