"""Processes this process starts and stops: one definition for the service, tools and clients.

Imports nothing of the service or the core (the client package uses it), only the standard
library: ``rfidloc serve``, ``rfidloc demo``, ``rfidloc emulate``, ``rfidloc eval``, the
reliability runs, the local deployment of ``rfidloc_client.local`` and the tests share it.

- :class:`StopSignals`: SIGINT, SIGTERM and SIGHUP become a :class:`Stopped` exception in the
  main thread, so every ``finally`` runs and stops what was started; :meth:`StopSignals.held`
  defers it over a section that must not be cut (starting a child, a server that handles the
  signals itself).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Self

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
        self._previous: dict[signal.Signals, object] = {}

    def __enter__(self) -> Self:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)  # type: ignore[arg-type]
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
