"""A bounded queue served round-robin by key: one key's backlog never delays another's.

The ingress of :class:`rfidloc.service.engine.Engine` (one key per Zenoh key): a publisher
flooding its key fills that key's share (``per_key_max``) and waits its turn like the
others, so another key's payload waits at most one payload of every busy key.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from typing import Generic, TypeVar

_T = TypeVar("_T")


class FairQueue(Generic[_T]):
    """FIFO per key, keys served in turn; ``put_nowait`` raises :class:`queue.Full` when
    the key holds ``per_key_max`` items or all keys ``maxsize`` (with ``first_always``, a key
    holding nothing may always put one: the caller bounds the number of keys). Keys that
    start with ``first`` are served, in turn, before the others. ``get`` returns None once
    :meth:`put_stop` was called and the items before it are served."""

    def __init__(
        self,
        maxsize: int,
        per_key_max: int,
        *,
        first_always: bool = False,
        first: str | None = None,
    ) -> None:
        self._maxsize, self._per_key_max = maxsize, per_key_max
        self._first_always = first_always
        self._first = first
        self._items: dict[str, deque[_T]] = {}
        self._turns: deque[str] = deque()  # keys with items, in serving order
        self._first_turns: deque[str] = deque()  # the same, of the keys served first
        self._size = 0
        self._stopped = False
        self._cond = threading.Condition()
        self.unfinished_tasks = 0

    def qsize(self) -> int:
        return self._size

    def _turns_of(self, key: str) -> deque[str]:
        first = self._first
        return self._first_turns if first is not None and key.startswith(first) else self._turns

    def _next_turns(self) -> deque[str]:
        return self._first_turns or self._turns

    def _full(self, q: deque[_T] | None) -> bool:
        if q is None:
            return not self._first_always and self._size >= self._maxsize
        return self._size >= self._maxsize or len(q) >= self._per_key_max

    def put_nowait(self, key: str, item: _T) -> None:
        with self._cond:
            q = self._items.get(key)
            if self._full(q):
                raise queue.Full
            if q is None:
                q = self._items[key] = deque()
                self._turns_of(key).append(key)
            q.append(item)
            self._size += 1
            self.unfinished_tasks += 1
            self._cond.notify()

    def put_many(self, items: list[tuple[str, _T]]) -> list[_T]:
        """:meth:`put_nowait` of each ``(key, item)`` in order, under one lock; the items
        refused (what would raise :class:`queue.Full`), in order."""
        refused: list[_T] = []
        with self._cond:
            taken = 0
            for key, item in items:
                q = self._items.get(key)
                if self._full(q):
                    refused.append(item)
                    continue
                if q is None:
                    q = self._items[key] = deque()
                    self._turns_of(key).append(key)
                q.append(item)
                self._size += 1
                taken += 1
            self.unfinished_tasks += taken
            if taken:
                self._cond.notify()
        return refused

    def put_stop(self) -> None:
        """Make ``get`` return None once it has served everything queued."""
        with self._cond:
            self._stopped = True
            self.unfinished_tasks += 1
            self._cond.notify_all()

    def get(self) -> _T | None:
        with self._cond:
            while not self._turns and not self._first_turns and not self._stopped:
                self._cond.wait()
            turns = self._next_turns()
            if not turns:
                return None
            key = turns.popleft()
            q = self._items[key]
            item = q.popleft()
            if q:
                turns.append(key)
            else:
                del self._items[key]
            self._size -= 1
            return item

    def get_many(self, n: int) -> list[_T] | None:
        """Up to ``n`` items in the order ``n`` calls of :meth:`get` would give them, under one
        lock (waits for the first); None as :meth:`get`."""
        with self._cond:
            while not self._turns and not self._first_turns and not self._stopped:
                self._cond.wait()
            if not self._turns and not self._first_turns:
                return None
            out: list[_T] = []
            items = self._items
            while len(out) < n and (turns := self._next_turns()):
                key = turns.popleft()
                q = items[key]
                out.append(q.popleft())
                if q:
                    turns.append(key)
                else:
                    del items[key]
            self._size -= len(out)
            return out

    def task_done(self, n: int = 1) -> None:
        with self._cond:
            self.unfinished_tasks -= n
