"""Memory diagnostic (off by default): ``tracemalloc`` in the service, growth dumps to a file.

Armed by ``RFIDLOC_TRACEMALLOC_PATH=/some/file.jsonl``. The first ``SIGUSR1`` starts
``tracemalloc`` (``RFIDLOC_TRACEMALLOC_FRAMES`` frames per traceback; with
``RFIDLOC_TRACEMALLOC_AT_START=true`` it starts before the sites load instead); every later
``SIGUSR1`` (and every ``RFIDLOC_TRACEMALLOC_INTERVAL_S`` seconds when that is > 0) appends
one JSON line to the file: the process's RSS, the bytes tracemalloc traces (Python objects
and NumPy buffers; not glibc arena slack, not Zenoh's Rust buffers: compare with RSS), and
the ``top`` tracebacks whose traced size grew the most since the previous line. The first
line also has the RSS after glibc's ``malloc_trim(0)``: the difference is memory freed but
kept by the allocator (fragmentation, arenas), not live data.

Started late, tracing sees only what was allocated after it started; a diff between two
later lines is exact for everything whose lifetime is shorter than the time since tracing
started (queued work, buffers) and for any new growth. Hence the soak's three signals: end of
warm-up (start), a baseline later, the end. Tracing slows allocation-heavy code several-fold:
use it to find what grows, never while measuring throughput.
"""

from __future__ import annotations

import ctypes
import json
import logging
import signal
import threading
import time
import tracemalloc
from pathlib import Path
from typing import Any

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

log = logging.getLogger(__name__)


class MemTraceSettings(BaseSettings):
    """The diagnostic's own settings, ``RFIDLOC_TRACEMALLOC_*`` (not the service's)."""

    model_config = SettingsConfigDict(env_prefix="RFIDLOC_TRACEMALLOC_", extra="forbid")

    path: Path | None = Field(None, description="trace allocations, dump growth here")
    frames: int = Field(8, ge=1, le=100, description="frames per traceback")
    top: int = Field(25, ge=1, description="tracebacks per dump")
    interval_s: float = Field(0.0, ge=0, description="also dump periodically (0: off)")
    at_start: bool = Field(False, description="trace from start-up, not the first SIGUSR1")


def from_environment() -> MemTrace | None:
    """The diagnostic the environment arms, or None (``RFIDLOC_TRACEMALLOC_PATH`` unset)."""
    s = MemTraceSettings()
    if s.path is None:
        return None
    return MemTrace(
        s.path, frames=s.frames, top=s.top, interval_s=s.interval_s, at_start=s.at_start
    )


def _rss_kib() -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


Totals = dict[tracemalloc.Traceback, tuple[int, int]]
"""Traced (size, count) by allocation traceback: what is kept between dumps (a whole
``Snapshot`` would hold every trace, hundreds of MiB under load, and show up in the RSS)."""


def _trimmed_rss_kib() -> int | None:
    """RSS after glibc's ``malloc_trim(0)`` (freed heap pages handed back to the kernel):
    what RSS drops by is memory Python freed but glibc kept. None without glibc."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        return None
    return _rss_kib()


def totals(snapshot: tracemalloc.Snapshot) -> Totals:
    """``snapshot`` grouped by traceback."""
    return {s.traceback: (s.size, s.count) for s in snapshot.statistics("traceback")}


def growth(before: Totals, after: Totals, top: int) -> list[dict[str, Any]]:
    """The ``top`` tracebacks by traced-size growth from ``before`` to ``after``."""
    rows = []
    for tb, (size, count) in after.items():
        size0, count0 = before.get(tb, (0, 0))
        rows.append((size - size0, count - count0, size, count, tb))
    rows.sort(key=lambda r: r[0], reverse=True)
    return [
        {
            "size_diff_kib": round(d_size / 1024, 1),
            "count_diff": d_count,
            "size_kib": round(size / 1024, 1),
            "count": count,
            "traceback": [f"{f.filename}:{f.lineno}" for f in tb],
        }
        for d_size, d_count, size, count, tb in rows[:top]
    ]


class MemTrace:
    """tracemalloc plus a dumper thread woken by ``SIGUSR1`` or a period."""

    def __init__(
        self,
        path: Path,
        *,
        frames: int = 8,
        top: int = 25,
        interval_s: float = 0.0,
        at_start: bool = False,
    ) -> None:
        self.path = path
        self.frames = frames
        self.top = top
        self.interval_s = interval_s
        self.at_start = at_start
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last: Totals | None = None
        self._n = 0

    def start(self) -> None:
        """Install the ``SIGUSR1`` handler (main thread only) and the dumper thread."""
        if self.at_start:
            self._begin()
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGUSR1, lambda _sig, _frame: self._wake.set())
        else:  # pragma: no cover - the app starts it on the event loop (main thread)
            log.warning("memtrace: not on the main thread; SIGUSR1 not handled")
        self._thread = threading.Thread(target=self._run, name="rfidloc-memtrace", daemon=True)
        self._thread.start()
        log.warning("memtrace armed: %d frames, SIGUSR1 writes to %s", self.frames, self.path)

    def _begin(self) -> dict[str, Any]:
        head = self._head()
        head["rss_after_malloc_trim_kib"] = _trimmed_rss_kib()
        tracemalloc.start(self.frames)
        self._last = {}
        return self._write(head | {"started": True, "top": []})

    def _head(self) -> dict[str, Any]:
        """RSS and traced totals, read before a snapshot (which itself takes memory)."""
        current, peak = tracemalloc.get_traced_memory()
        self._n += 1
        return {
            "n": self._n,
            "t": time.time(),
            "rss_kib": _rss_kib(),
            "traced_kib": round(current / 1024, 1),
            "traced_peak_kib": round(peak / 1024, 1),
            "tracemalloc_overhead_kib": round(tracemalloc.get_tracemalloc_memory() / 1024, 1),
        }

    def _write(self, line: dict[str, Any]) -> dict[str, Any]:
        with self.path.open("a") as f:
            f.write(json.dumps(line) + "\n")
        return line

    def stop(self) -> None:
        """Stop the dumper and tracing."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        if tracemalloc.is_tracing():
            tracemalloc.stop()

    def dump(self) -> dict[str, Any]:
        """Start tracing (first call) or append one line (RSS, traced totals, growth since
        the previous line); return the line."""
        if self._last is None:
            return self._begin()
        head = self._head()
        now = totals(tracemalloc.take_snapshot())
        top = growth(self._last, now, self.top)
        self._last = now
        return self._write(head | {"top": top})

    def _run(self) -> None:
        timeout = self.interval_s if self.interval_s > 0 else None
        while True:
            woke = self._wake.wait(timeout)
            self._wake.clear()
            if self._stop.is_set():
                return
            if woke or timeout is not None:
                try:
                    self.dump()
                except Exception:
                    log.exception("memtrace dump failed")
