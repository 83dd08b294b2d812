"""SQLite storage (stdlib ``sqlite3``, WAL): sites, pose history, estimator snapshots.

One connection shared by the service's threads behind a lock; every method is a short
transaction. Retention of pose history is enforced by :meth:`Store.prune_history`.

A database that cannot be opened for writing (a full disk, a read-only volume) is opened
read-only instead (``Store.open_error`` says why), or kept in memory when it cannot be read
either: the service starts, serves what is stored, and counts every write that fails.
:class:`DataDirLock` keeps a second service off the same database.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import os
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

log = logging.getLogger(__name__)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sites (
    name TEXT PRIMARY KEY,
    doc TEXT NOT NULL,
    updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS poses (
    site TEXT NOT NULL,
    entity_id TEXT NOT NULL,
    t_update REAL NOT NULL,
    t REAL,
    doc TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS poses_by_entity ON poses (site, entity_id, t_update);
DROP INDEX IF EXISTS poses_by_time;
CREATE TABLE IF NOT EXISTS snapshots (
    site TEXT NOT NULL,
    entity_key TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    doc TEXT NOT NULL,
    updated REAL NOT NULL,
    PRIMARY KEY (site, entity_key)
);
CREATE TABLE IF NOT EXISTS events (
    id TEXT PRIMARY KEY,
    site TEXT NOT NULL,
    t REAL NOT NULL,
    type TEXT NOT NULL,
    entity TEXT NOT NULL,
    zone TEXT,
    doc TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_by_time ON events (site, t);
CREATE TABLE IF NOT EXISTS latest_poses (
    site TEXT NOT NULL,
    entity_id TEXT NOT NULL,
    t_update REAL NOT NULL,
    doc TEXT NOT NULL,
    PRIMARY KEY (site, entity_id)
);
"""

HISTORY_CHUNK = 1000
"""Rows of history read under the store's lock at a time (:meth:`Store.history_json`)."""

_SCHEMA_VERSION = 1
"""``PRAGMA user_version``: 1 since ``latest_poses`` (filled from the history once, when a
database of an older version is opened)."""

_LATEST_OF_HISTORY = (
    "SELECT site, entity_id, t_update, doc FROM poses WHERE rowid IN "
    "(SELECT MAX(rowid) FROM poses {where} GROUP BY site, entity_id)"
)
"""The newest stored pose of every entity, from the history itself: one pass over the
index (a correlated subquery per row, as before ``latest_poses``, grew with the square of
the history: 71,093 rows took 245 s)."""


class Store:
    """The service's database at ``path`` (``:memory:`` for a throwaway one)."""

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self._lock = threading.Lock()
        self.open_error: str | None = None
        """Why the database is read-only or in memory (None: open for writing)."""
        self.mode: Literal["read-write", "read-only", "memory"] = "read-write"
        try:
            if self.path != ":memory:":
                Path(path).parent.mkdir(parents=True, exist_ok=True)
            self._db = self._open(self.path)
        except (OSError, sqlite3.Error) as exc:
            self._db = self._fallback(exc)

    @staticmethod
    def _open(target: str, *, uri: bool = False, schema: bool = True) -> sqlite3.Connection:
        db = sqlite3.connect(target, check_same_thread=False, isolation_level=None, uri=uri)
        try:
            if schema:
                db.execute("PRAGMA journal_mode=WAL")
                db.execute("PRAGMA synchronous=NORMAL")
            db.execute("PRAGMA busy_timeout=5000")
            if schema:
                db.executescript(_SCHEMA)
                _migrate(db)
            else:
                db.execute("SELECT count(*) FROM sites").fetchone()  # readable at all?
        except sqlite3.Error:
            db.close()
            raise
        return db

    def _fallback(self, exc: Exception) -> sqlite3.Connection:
        """Read-only (``immutable``: no ``-shm``/``-wal`` files are made), else in memory."""
        if Path(self.path).is_file():
            try:
                db = self._open(
                    f"{Path(self.path).resolve().as_uri()}?immutable=1", uri=True, schema=False
                )
                self.open_error = f"{self.path} is read-only here ({exc}): nothing is stored"
                self.mode = "read-only"
                log.warning("SQLite %s not writable (%s): opened read-only", self.path, exc)
                return db
            except sqlite3.Error as ro_exc:
                exc = ro_exc
        self.open_error = f"{self.path} unusable ({exc}): running in memory, nothing is stored"
        self.mode = "memory"
        log.warning("SQLite %s unusable (%s): running in memory", self.path, exc)
        return self._open(":memory:")

    def close(self) -> None:
        """Checkpoint and close."""
        with self._lock:
            self._db.close()

    def journal_mode(self) -> str:
        """The journal mode in force ('wal')."""
        with self._lock:
            return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    # ------------------------------------------------------------ sites

    def put_site(self, name: str, doc: dict[str, Any]) -> None:
        """Insert or replace a site document."""
        with self._lock:
            self._db.execute(
                "INSERT INTO sites (name, doc, updated) VALUES (?, ?, ?) "
                "ON CONFLICT(name) DO UPDATE SET doc=excluded.doc, updated=excluded.updated",
                (name, json.dumps(doc), time.time()),
            )

    def delete_site(self, name: str) -> bool:
        """Delete a site with its history and snapshots; True if it existed."""
        with self._lock, self._db:
            self._db.execute("BEGIN")
            cur = self._db.execute("DELETE FROM sites WHERE name = ?", (name,))
            self._db.execute("DELETE FROM poses WHERE site = ?", (name,))
            self._db.execute("DELETE FROM latest_poses WHERE site = ?", (name,))
            self._db.execute("DELETE FROM snapshots WHERE site = ?", (name,))
            self._db.execute("DELETE FROM events WHERE site = ?", (name,))
            return cur.rowcount > 0

    def sites(self) -> dict[str, dict[str, Any]]:
        """Every stored site document by name."""
        with self._lock:
            rows = self._db.execute("SELECT name, doc FROM sites ORDER BY name").fetchall()
        return {name: json.loads(doc) for name, doc in rows}

    # ------------------------------------------------------------ pose history

    def append_poses(
        self, poses: Sequence[dict[str, Any]], *, encoded: Sequence[bytes] | None = None
    ) -> int:
        """Append pose messages (wire PoseMessage dicts) to the history; ``encoded``, their
        JSON as published (``wire.encode_json``), saves encoding them again."""
        texts = [json.dumps(p) for p in poses] if encoded is None else [j.decode() for j in encoded]
        rows = [
            (p["site"], p["entity_id"], p["t_update"], p.get("t"), text)
            for p, text in zip(poses, texts, strict=True)
        ]
        latest = {(r[0], r[1]): (r[0], r[1], r[2], r[4]) for r in rows}  # the last of each
        if rows:
            with self._lock, self._db:
                self._db.execute("BEGIN")
                self._db.executemany(
                    "INSERT INTO poses (site, entity_id, t_update, t, doc) VALUES (?, ?, ?, ?, ?)",
                    rows,
                )
                self._db.executemany(
                    "INSERT INTO latest_poses (site, entity_id, t_update, doc) VALUES (?, ?, ?, ?) "
                    "ON CONFLICT(site, entity_id) DO UPDATE SET "
                    "t_update=excluded.t_update, doc=excluded.doc",
                    latest.values(),
                )
        return len(rows)

    def history(self, site: str, entity_id: str, **window: Any) -> list[dict[str, Any]]:
        """Poses of one entity with ``t_from <= t_update <= t_to``, oldest first (the newest
        ``limit`` of them; the window arguments of :meth:`history_json`), parsed."""
        chunks = self.history_json(site, entity_id, **window)
        return [json.loads(doc) for chunk in chunks for doc in chunk]

    def history_json(
        self,
        site: str,
        entity_id: str | None,
        *,
        t_from: float | None = None,
        t_to: float | None = None,
        limit: int = 1000,
        chunk: int = HISTORY_CHUNK,
    ) -> Iterator[list[str]]:
        """:meth:`history` as the stored JSON texts (of every entity of the site when
        ``entity_id`` is None), ``chunk`` rows at a time, each chunk
        one short query under the lock: a long answer streams without holding the database
        from the writers, and rows appended meanwhile are not in it. The window is read at
        the call (a failing database raises here, not while the answer streams)."""
        where = "site = ?"
        args: list[Any] = [site]
        if entity_id is not None:  # None: every entity of the site
            where += " AND entity_id = ?"
            args.append(entity_id)
        if t_from is not None:
            where += " AND t_update >= ?"
            args.append(t_from)
        if t_to is not None:
            where += " AND t_update <= ?"
            args.append(t_to)
        newest_first = f"SELECT t_update, rowid FROM poses WHERE {where} " + (
            "ORDER BY t_update DESC, rowid DESC LIMIT 1 OFFSET ?"
        )
        with self._lock:  # the window, now: from the limit-th newest row to the newest one
            last = self._db.execute(newest_first, [*args, 0]).fetchone()
            first = self._db.execute(newest_first, [*args, limit - 1]).fetchone()
        if last is None:
            return iter(())
        after = (-math.inf, -1) if first is None else (first[0], first[1] - 1)
        return self._pages(where, args, after, (last[0], last[1]), chunk)

    def _pages(
        self,
        where: str,
        args: list[Any],
        after: tuple[float, int],
        last: tuple[float, int],
        chunk: int,
    ) -> Iterator[list[str]]:
        """The docs with ``after < (t_update, rowid) <= last``, in that order, by chunks."""
        page = (
            f"SELECT t_update, rowid, doc FROM poses WHERE {where} AND t_update >= ? "
            "AND (t_update > ? OR rowid > ?) AND (t_update < ? OR (t_update = ? AND rowid <= ?)) "
            "ORDER BY t_update, rowid LIMIT ?"
        )
        while True:
            bound = [after[0], after[0], after[1], last[0], last[0], last[1], chunk]
            with self._lock:
                rows = self._db.execute(page, [*args, *bound]).fetchall()
            if not rows:
                return
            yield [doc for _, _, doc in rows]
            after = (rows[-1][0], rows[-1][1])

    def latest_poses(self, site: str) -> list[dict[str, Any]]:
        """The newest stored pose of every entity of a site: O(entities), whatever the length
        of the history (from the history itself on a read-only database of an older
        version, which has no ``latest_poses``)."""
        with self._lock:
            try:
                rows = self._db.execute(
                    "SELECT doc FROM latest_poses WHERE site = ?", (site,)
                ).fetchall()
            except sqlite3.OperationalError:  # no such table, and it cannot be made
                sql = _LATEST_OF_HISTORY.format(where="WHERE site = ?")
                rows = [(r[3],) for r in self._db.execute(sql, (site,)).fetchall()]
        return [json.loads(doc) for (doc,) in rows]

    def prune_history(self, older_than: float) -> int:
        """Delete poses with ``t_update < older_than``; returns how many went.

        One range of ``poses_by_entity`` per entity of ``latest_poses`` (an entity with
        history keeps its row there: it goes only with the entity's last pose). A time index
        for this alone cost 6-8 % of the insert CPU and made this 2.5x slower (200,000 rows
        of 1,000 entities, half of them deleted: docs/performance.md)."""
        with self._lock, self._db:
            self._db.execute("BEGIN")
            entities = self._db.execute("SELECT site, entity_id FROM latest_poses").fetchall()
            cur = self._db.executemany(
                "DELETE FROM poses WHERE site = ? AND entity_id = ? AND t_update < ?",
                [(site, entity, older_than) for site, entity in entities],
            )
            self._db.execute(
                "DELETE FROM latest_poses WHERE t_update < ? AND NOT EXISTS (SELECT 1 FROM poses p "
                "WHERE p.site = latest_poses.site AND p.entity_id = latest_poses.entity_id)",
                (older_than,),
            )
            return max(cur.rowcount, 0)

    # ------------------------------------------------------------ events

    def append_events(self, events: Sequence[dict[str, Any]]) -> int:
        """Append event messages (wire EventMessage dicts); an id already stored is kept."""
        rows = [
            (e["id"], e["site"], e["t"], e["type"], e["entity"], e["zone"], json.dumps(e))
            for e in events
        ]
        if rows:
            with self._lock, self._db:
                self._db.execute("BEGIN")
                self._db.executemany(
                    "INSERT OR IGNORE INTO events (id, site, t, type, entity, zone, doc) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    rows,
                )
        return len(rows)

    def events(
        self,
        site: str,
        *,
        t_from: float | None = None,
        t_to: float | None = None,
        types: Sequence[str] = (),
        entity: str | None = None,
        zone: str | None = None,
        limit: int = 1000,
    ) -> list[dict[str, Any]]:
        """Events of a site with ``t_from <= t <= t_to`` (and of the types, entity and zone
        given), oldest first: the newest ``limit`` of them."""
        where = "site = ?"
        args: list[Any] = [site]
        conditions = (
            ("t >= ?", t_from),
            ("t <= ?", t_to),
            ("entity = ?", entity),
            ("zone = ?", zone),
        )
        for condition, value in conditions:
            if value is not None:
                where += f" AND {condition}"
                args.append(value)
        if types:
            where += f" AND type IN ({','.join('?' * len(types))})"
            args += list(types)
        sql = f"SELECT doc FROM events WHERE {where} ORDER BY t DESC, rowid DESC LIMIT ?"
        with self._lock:
            rows = self._db.execute(sql, [*args, limit]).fetchall()
        return [json.loads(doc) for (doc,) in reversed(rows)]

    def prune_events(self, older_than: float) -> int:
        """Delete events with ``t < older_than``; returns how many went."""
        with self._lock:
            return self._db.execute("DELETE FROM events WHERE t < ?", (older_than,)).rowcount

    # ------------------------------------------------------------ snapshots

    def put_snapshots(self, site: str, snaps: Iterable[tuple[str, str, dict[str, Any]]]) -> int:
        """Store (entity_key, config_hash, snapshot) triples of one site."""
        now = time.time()
        rows = [(site, key, h, json.dumps(doc), now) for key, h, doc in snaps]
        if rows:
            with self._lock, self._db:
                self._db.execute("BEGIN")
                self._db.executemany(
                    "INSERT INTO snapshots (site, entity_key, config_hash, doc, updated) "
                    "VALUES (?, ?, ?, ?, ?) ON CONFLICT(site, entity_key) DO UPDATE SET "
                    "config_hash=excluded.config_hash, doc=excluded.doc, updated=excluded.updated",
                    rows,
                )
        return len(rows)

    def snapshots(self, site: str) -> dict[str, tuple[str, dict[str, Any]]]:
        """entity_key -> (config_hash, snapshot) of one site."""
        with self._lock:
            rows = self._db.execute(
                "SELECT entity_key, config_hash, doc FROM snapshots WHERE site = ?", (site,)
            ).fetchall()
        return {key: (h, json.loads(doc)) for key, h, doc in rows}

    def delete_snapshots(self, site: str, entity_key: str | None = None) -> None:
        """Forget the snapshots of a site (or of one entity)."""
        with self._lock:
            if entity_key is None:
                self._db.execute("DELETE FROM snapshots WHERE site = ?", (site,))
            else:
                self._db.execute(
                    "DELETE FROM snapshots WHERE site = ? AND entity_key = ?", (site, entity_key)
                )


def _migrate(db: sqlite3.Connection) -> None:
    """Bring a database of an older version up to :data:`_SCHEMA_VERSION` (one pass over the
    history for ``latest_poses``), in one transaction."""
    if db.execute("PRAGMA user_version").fetchone()[0] >= _SCHEMA_VERSION:
        return
    with db:
        db.execute("BEGIN")
        db.execute(
            "INSERT OR REPLACE INTO latest_poses (site, entity_id, t_update, doc) "
            + _LATEST_OF_HISTORY.format(where="")
        )
        db.execute(f"PRAGMA user_version = {_SCHEMA_VERSION}")


class DataDirInUse(RuntimeError):
    """Another process holds the database's lock (:class:`DataDirLock`)."""


class DataDirLock:
    """An exclusive ``flock`` on ``{db_path}.lock`` next to the database, for as long as the
    service runs: a second service on the same data directory is refused, so two processes
    never write one history. The lock file holds the owner's PID; the kernel releases the
    lock when the process ends, however it ends."""

    def __init__(self, db_path: str | Path) -> None:
        self.path = Path(f"{db_path}.lock")
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`DataDirInUse` naming the holder. A data directory
        where no lock file can be made (read-only) is used unlocked, with a warning."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            log.warning("no lock on %s (%s): a second service would not be refused", self.path, exc)
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise DataDirInUse(
                f"{self.path.parent}/ is in use by another rfidloc serve (pid {holder}, lock "
                f"{self.path}): stop it, or give this one its own RFIDLOC_DB_PATH"
            ) from None
        with contextlib.suppress(OSError):  # a full disk still locks
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        """Give the lock up (the file stays; a stale one locks nothing)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
