"""The source key generations in force, read again from their file while the service runs
(``RFIDLOC_SOURCE_KEY_GENERATIONS_FILE``), so a key is revoked without a restart."""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Mapping
from pathlib import Path

from rfidloc.busauth import read_generations_file
from rfidloc.service.metrics import Metrics

log = logging.getLogger(__name__)

_Signature = tuple[int, int, int] | None  # (inode, size, mtime ns) of the file; None: absent


class GenerationsFile:
    """Watches ``path`` (polled every ``poll_s``) and calls ``apply`` with ``base`` (the
    generations of ``RFIDLOC_SOURCE_KEY_GENERATIONS``) merged under the file's whenever the
    file changes and parses. A change that does not parse, or a file gone, keeps the
    generations in force: warned (once per change) and counted ``rejected``."""

    def __init__(
        self,
        path: Path,
        base: Mapping[str, int],
        apply: Callable[[dict[str, int]], None],
        metrics: Metrics,
        poll_s: float = 2.0,
    ) -> None:
        self.path = path
        self._base = dict(base)
        self._apply = apply
        self._metrics = metrics
        self._poll_s = poll_s
        self._seen: _Signature = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _signature(self) -> _Signature:
        try:
            st = os.stat(self.path)
        except OSError:
            return None
        return (st.st_ino, st.st_size, st.st_mtime_ns)

    def load(self) -> dict[str, int]:
        """The generations in force by the file now (``ValueError`` naming the file and the
        bad entry); the change it was read at is the one :meth:`check` compares with."""
        self._seen = self._signature()
        return self._base | read_generations_file(self.path)

    def check(self) -> bool:
        """Read the file again if it changed since it was last read; True if that applied
        new generations."""
        signature = self._signature()
        if signature == self._seen:
            return False
        self._seen = signature
        try:
            if signature is None:
                raise ValueError(f"{self.path}: the file is gone")
            generations = self.load()
        except ValueError as exc:
            self._metrics.generations_reloads.labels(result="rejected").inc()
            log.warning("source key generations unchanged: %s", exc)
            return False
        self._apply(generations)
        self._metrics.generations_reloads.labels(result="applied").inc()
        log.info(
            "source key generations in force (others at 1), from %s: %s",
            self.path,
            ", ".join(f"{k}={v}" for k, v in sorted(generations.items())) or "none",
        )
        return True

    def start(self) -> None:
        def run() -> None:
            while not self._stop.wait(self._poll_s):
                try:
                    self.check()
                except Exception:  # never let the watcher die silently
                    log.exception("checking %s failed", self.path)

        self._thread = threading.Thread(target=run, name="rfidloc-key-generations", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
