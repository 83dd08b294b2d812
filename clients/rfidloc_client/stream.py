"""The live pose stream over the service's WebSocket ``/api/v1/ws``, reconnecting with backoff.

The server sends ``{"type": "snapshot", "poses": [...]}`` on connect (and after every
``subscribe``), then ``{"type": "poses", "poses": [...]}`` batches and keepalives. This module
turns that into :class:`rfidloc.wire.PoseMessage` models. When the connection drops it
reconnects (delays ``initial_s``, doubling up to ``max_s``) and the fresh snapshot fills in
what was missed; an authorisation refusal (close code 1008) is raised, not retried.

>>> async for pose in PoseStream("http://127.0.0.1:8000", site="lab"):   # doctest: +SKIP
...     print(pose.entity_id, pose.x, pose.y)
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import websockets
from websockets.asyncio.client import connect as async_connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus
from websockets.sync.client import connect as sync_connect

from rfidloc import wire
from rfidloc_client._common import POSE_LIST, Endpoint

POLICY_VIOLATION = 1008

ConnectionState = Literal["connecting", "connected", "disconnected"]


class StreamUnauthorised(PermissionError):
    """The service refused the stream (missing or wrong read token)."""


@dataclass(frozen=True)
class PoseBatch:
    """One server message with poses: the ``snapshot`` after (re)connecting, or ``poses``."""

    type: Literal["snapshot", "poses"]
    poses: list[wire.PoseMessage]


@dataclass
class Backoff:
    """Reconnect delays: ``initial_s``, doubling, capped at ``max_s``; reset on success."""

    initial_s: float = 0.2
    max_s: float = 5.0
    _next: float = field(default=0.0, init=False)

    def reset(self) -> None:
        """After a successful connection, the next failure waits ``initial_s`` again."""
        self._next = 0.0

    def next_delay(self) -> float:
        """The delay before the next attempt."""
        self._next = self.initial_s if self._next == 0.0 else min(self._next * 2.0, self.max_s)
        return self._next


def decode_server_message(text: str | bytes) -> PoseBatch | None:
    """A pose batch, or None for keepalives and unknown message types (forward compatible)."""
    msg: Any = json.loads(text)
    if not isinstance(msg, dict):
        return None
    kind = msg.get("type")
    if kind in ("snapshot", "poses"):
        return PoseBatch(kind, POSE_LIST.validate_python(msg.get("poses") or []))
    if kind == "error":
        raise ValueError(f"service rejected a stream message: {msg.get('detail')}")
    return None


def subscribe_message(site: str | None, entities: list[str] | None, kinds: list[str] | None) -> str:
    """The client's ``subscribe`` message (re-filters the stream, answered by a snapshot)."""
    return json.dumps(
        {"type": "subscribe", "site": site, "entities": entities or [], "kinds": kinds or []}
    )


def _refused(exc: BaseException) -> bool:
    if isinstance(exc, ConnectionClosed):
        frame = exc.rcvd
        return frame is not None and frame.code == POLICY_VIOLATION
    return isinstance(exc, InvalidStatus) and exc.response.status_code in (401, 403)


class _StreamBase:
    def __init__(
        self,
        url: str | None = None,
        token: str | None = None,
        *,
        site: str | None = None,
        entities: list[str] | None = None,
        kinds: list[str] | None = None,
        backoff: Backoff | None = None,
        max_attempts: int | None = None,
        on_state: Callable[[ConnectionState], None] | None = None,
        on_retry: Callable[[int, float, BaseException], None] | None = None,
    ) -> None:
        self.endpoint = Endpoint.resolve(url, token)
        self.site, self.entities, self.kinds = site, entities, kinds
        self.backoff = backoff or Backoff()
        self.max_attempts = max_attempts
        self.on_state = on_state
        self.on_retry = on_retry
        """Called before each reconnect: (failures in a row, delay s, what failed)."""
        self.connects = 0
        self.state: ConnectionState = "disconnected"

    def _set_state(self, state: ConnectionState) -> None:
        self.state = state
        if self.on_state is not None:
            self.on_state(state)

    def _url(self) -> str:
        return self.endpoint.ws_url(self.site, self.entities, self.kinds)

    def _give_up(self, failures: int, exc: BaseException) -> float:
        """Raise if this failure is final, else the delay before the next attempt."""
        if _refused(exc):
            raise StreamUnauthorised(f"{self._url()}: {exc}") from exc
        if self.max_attempts is not None and failures >= self.max_attempts:
            raise ConnectionError(f"{self._url()}: gave up after {failures} attempts") from exc
        delay = self.backoff.next_delay()
        if self.on_retry is not None:
            self.on_retry(failures, delay, exc)
        return delay


_RETRYABLE = (
    OSError,
    ConnectionClosed,
    InvalidHandshake,
    TimeoutError,
    websockets.WebSocketException,
)


class PoseStream(_StreamBase):
    """Async pose stream: ``async for pose in stream``, or ``stream.batches()`` for batches."""

    _ws: Any = None

    async def batches(self) -> AsyncIterator[PoseBatch]:
        """Server pose batches, forever, reconnecting after failures."""
        failures = 0
        delay = 0.0
        while True:
            self._set_state("connecting")
            try:
                async with async_connect(
                    self._url(), additional_headers=self.endpoint.headers(), open_timeout=10
                ) as ws:
                    self._ws = ws
                    self.connects += 1
                    self._set_state("connected")
                    async for text in ws:
                        batch = decode_server_message(text)
                        if batch is not None:
                            failures = 0
                            self.backoff.reset()
                            yield batch
            except _RETRYABLE as exc:
                failures += 1
                delay = self._give_up(failures, exc)
            else:
                delay = self.backoff.next_delay()
            finally:
                self._ws = None
                self._set_state("disconnected")
            await asyncio.sleep(delay)

    async def __aiter__(self) -> AsyncIterator[wire.PoseMessage]:
        async for batch in self.batches():
            for pose in batch.poses:
                yield pose

    async def subscribe(
        self,
        site: str | None = None,
        entities: list[str] | None = None,
        kinds: list[str] | None = None,
    ) -> None:
        """Change the filter (kept across reconnects); the server answers with a snapshot."""
        self.site, self.entities, self.kinds = site, entities, kinds
        if self._ws is not None:
            await self._ws.send(subscribe_message(site, entities, kinds))


class SyncPoseStream(_StreamBase):
    """Blocking pose stream (for scripts and the CLI): ``for batch in stream.batches()``."""

    def batches(self, *, idle_timeout_s: float | None = None) -> Iterator[PoseBatch]:
        """Server pose batches; stops (returns) after ``idle_timeout_s`` without a message."""
        failures = 0
        delay = 0.0
        while True:
            self._set_state("connecting")
            try:
                with sync_connect(
                    self._url(), additional_headers=self.endpoint.headers(), open_timeout=10
                ) as ws:
                    self.connects += 1
                    self._set_state("connected")
                    while True:
                        try:
                            text = ws.recv(timeout=idle_timeout_s)
                        except TimeoutError:
                            return
                        batch = decode_server_message(text)
                        if batch is not None:
                            failures = 0
                            self.backoff.reset()
                            yield batch
            except _RETRYABLE as exc:
                failures += 1
                delay = self._give_up(failures, exc)
            else:
                delay = self.backoff.next_delay()
            finally:
                self._set_state("disconnected")
            time.sleep(delay)

    def __iter__(self) -> Iterator[wire.PoseMessage]:
        for batch in self.batches():
            yield from batch.poses


__all__ = [
    "Backoff",
    "PoseBatch",
    "PoseStream",
    "StreamUnauthorised",
    "SyncPoseStream",
    "decode_server_message",
    "subscribe_message",
]
