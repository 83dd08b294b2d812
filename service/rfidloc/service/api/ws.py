"""WebSocket ``/api/v1/ws``: a snapshot, then pose batches, keepalives, ``subscribe`` to refilter.

Server messages: ``{"type": "snapshot", "poses": [...]}`` first (and after every subscribe),
``{"type": "poses", "poses": [...]}`` batches, ``{"type": "keepalive", "t": ...}`` when idle,
``{"type": "error", "detail": ...}`` on a bad client message, and
``{"type": "missed", "poses": n}`` before the next batch when a slow client's bounded buffer
(``ws_queue_max`` batches) overflowed and ``n`` poses were not sent to it, and, when the
setting ``ws_truth`` is on and the client asked with ``truth=1``,
``{"type": "truth", "truth": [...]}`` with the emulators' ground truth (wire ``Truth``, world
frame; for the dashboard's ghosts, never used to estimate), and, when the client asked with
``events=1`` (or ``"events": true``), ``{"type": "events", "events": [...]}`` with the zone
and entity events (wire ``EventMessage``) of the entities and kinds it selects, of the
``zones`` it lists (empty: every zone). Client message:
``{"type": "subscribe", "site": "...", "entities": [...], "kinds": [...], "events": true,
"zones": [...]}`` (omitted keys
keep their value; empty lists mean everything), validated by ``api_models.WsSubscribe`` (the
connection's query by ``WsFilterSpec``): an invalid one is answered by an ``error`` naming the
field and changes nothing.

Limits: at most ``ws_max_clients`` connections (the next is closed with 1013 and counted in
``rfidloc_requests_refused_total{reason="ws_max_clients"}``); a client's messages at most
``ws_control_rate_per_s`` (burst ``ws_control_burst``; beyond: closed with 1008, counted as
``reason="ws_control_rate"``), each at most ``ws_max_message_bytes`` (uvicorn closes with
1009). Serving one client can never fail the others: a client whose filtering fails is closed
(1011) and counted in ``rfidloc_ws_client_errors_total``, logged once.

Isolation: the engine's worker threads hand batches to the event loop (coalesced: at most
one wake-up of the loop is pending, and it offers everything published since), where
``Hub._offer`` only ever ``put_nowait``s into each client's bounded queue (overflow is
counted, never awaited). Clients with the same filter share one filtered batch and its JSON
text. Each client has its own sender coroutine; uvicorn's ``send`` waits only for that
client's transport to drain below its write high-water mark, so a client that stops reading
stalls nobody else. uvicorn's ping timeout does not free such a client (closing a transport
waits for its buffer to flush), so a send blocked ``ws_send_timeout_s`` drops the client:
counted in ``rfidloc_ws_clients_timed_out_total``, its undelivered poses in
``rfidloc_ws_poses_dropped_total``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, get_args

from fastapi import APIRouter, WebSocket, WebSocketDisconnect, status
from pydantic import ValidationError
from starlette.types import ASGIApp, Receive, Scope, Send

from rfidloc import wire
from rfidloc.api_models import WsFilterSpec, WsSubscribe
from rfidloc.service.api.deps import ServiceState, ws_read_allowed
from rfidloc.service.facade import Facade
from rfidloc.service.metrics import Metrics, RateLimitedLog
from rfidloc.service.publication import EncodedPose, poses_filtered

router = APIRouter(tags=["ws"])
log = logging.getLogger(__name__)

CLIENT_QUEUE_MAX = 1000
"""Default buffer of one client, in pose batches (setting ``ws_queue_max``)."""


@dataclass
class WsFilter:
    """Which poses a client wants."""

    site: str | None = None
    entities: set[str] = field(default_factory=set)
    kinds: set[str] = field(default_factory=set)
    truth: bool = False
    """Also the ground truth (setting ``ws_truth``), unfiltered by entity and kind."""
    events: bool = False
    """Also the events of the selected entities (and ``zones``)."""
    zones: set[str] = field(default_factory=set)

    def update(self, spec: WsFilterSpec) -> None:
        """Take the fields ``spec`` sets (a ``subscribe`` leaves the others as they are)."""
        given = spec.model_fields_set
        if "site" in given:
            self.site = spec.site or None
        if "entities" in given:
            self.entities = set(spec.entities or ())
        if "kinds" in given:
            self.kinds = set(spec.kinds or ())
        if "events" in given:
            self.events = bool(spec.events)
        if "zones" in given:
            self.zones = set(spec.zones or ())

    def apply_events(self, site: str, events: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """The events this filter selects (none unless it asked for events)."""
        if not self.events or (self.site and site != self.site):
            return []
        return [
            e
            for e in events
            if (not self.entities or e["entity"] in self.entities)
            and (not self.kinds or e["kind"] in self.kinds)
            and (not self.zones or e["zone"] in self.zones)
        ]

    def apply(self, site: str, poses: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if self.site and site != self.site:
            return []
        return poses_filtered(poses, self.entities or None, self.kinds or None)

    def key(self) -> tuple[str | None, frozenset[str], frozenset[str]]:
        """Equal for filters that select the same poses (``subscribe`` changes it)."""
        return self.site, frozenset(self.entities), frozenset(self.kinds)


@dataclass
class Batch:
    """Poses offered together to the clients of one filter; encoded once, on first send."""

    poses: list[dict[str, Any]]
    _json: str | None = None
    truth: bool = False
    """Ground-truth messages, not poses (sent as ``{"type": "truth"}``)."""
    events: bool = False
    """Event messages, not poses (sent as ``{"type": "events"}``)."""

    def json_items(self) -> str:
        """The poses as JSON array items (no brackets), compact: a published pose's own JSON
        (:class:`EncodedPose`), not encoded again."""
        if self._json is None:
            if all(isinstance(p, EncodedPose) for p in self.poses):
                self._json = b",".join([p.json for p in self.poses]).decode()  # type: ignore[attr-defined]
            else:
                self._json = json.dumps(self.poses, separators=(",", ":"), ensure_ascii=False)[1:-1]
        return self._json


def _csv(value: str | None) -> list[str] | None:
    return [v for v in value.split(",") if v] if value else None


def _invalid(exc: ValidationError) -> str:
    """``field: message; ...`` of a refused filter (the input is not echoed)."""
    return "; ".join(
        f"{'.'.join(str(p) for p in e['loc']) or 'message'}: {e['msg']}" for e in exc.errors()
    )


@dataclass
class _Client:
    """One connection as the hub sees it."""

    filt: WsFilter
    queue: asyncio.Queue[tuple[str, Batch]]
    websocket: WebSocket


class _Stuck(Exception):
    """A send stayed blocked ``ws_send_timeout_s``; ``poses`` were then not delivered."""

    def __init__(self, poses: int) -> None:
        super().__init__(poses)
        self.poses = poses


async def _send(
    websocket: WebSocket, msg: dict[str, Any] | str, timeout: float, poses: int
) -> None:
    """``send_json`` (or ``send_text`` of encoded JSON), or raise :class:`_Stuck` (``poses``
    undelivered) after ``timeout`` s.

    Cancelling is clean: uvicorn writes a frame at once after its transport became writable,
    so a cancelled send wrote nothing.
    """
    sending = websocket.send_text(msg) if isinstance(msg, str) else websocket.send_json(msg)
    try:
        await asyncio.wait_for(sending, timeout)
    except TimeoutError:
        raise _Stuck(poses) from None


def _poses_message(batches: list[Batch], kind: str = "poses") -> str:
    """``{"type": "poses", "poses": [...]}`` (or ``truth``) from already encoded batches."""
    items = ",".join(b.json_items() for b in batches if b.poses)
    return f'{{"type":"{kind}","{kind}":[' + items + "]}"


class Hub:
    """Fans engine pose batches (worker threads) out to WebSocket clients (event loop)."""

    def __init__(self, state: ServiceState, loop: asyncio.AbstractEventLoop) -> None:
        self.state = state
        self.loop = loop
        self.clients: dict[int, _Client] = {}
        self.missed: dict[int, int] = {}
        """Poses not sent to each client since its last ``missed`` message."""
        self.connections = 0
        """Open connections, counted from the handshake (``ws_max_clients``)."""
        self._log = RateLimitedLog(log, burst=1, period_s=60.0)
        self._pending: list[tuple[str, list[dict[str, Any]]]] = []
        self._pending_truth: dict[tuple[str, str], dict[str, Any]] = {}
        self._scheduled = False
        self._lock = threading.Lock()

    def publish(self, site: str, poses: list[dict[str, Any]]) -> None:
        """Engine listener: called on a worker thread; never blocks."""
        if not self.clients:
            return
        with self._lock:
            self._pending.append((site, poses))
            if self._scheduled:
                return
            self._scheduled = True
        self.loop.call_soon_threadsafe(self._flush)

    def publish_truth(self, site: str, truth: dict[str, Any]) -> None:
        """One entity's ground truth (a Zenoh thread); only the newest per entity is kept
        until the loop offers it."""
        if not self.clients:
            return
        with self._lock:
            self._pending_truth[(site, truth["entity_id"])] = truth
            if self._scheduled:
                return
            self._scheduled = True
        self.loop.call_soon_threadsafe(self._flush)

    def publish_events(self, site: str, events: list[dict[str, Any]]) -> None:
        """Events listener (a worker thread): offered to the clients that asked, in the
        loop; never blocks."""
        if self.clients:
            self.loop.call_soon_threadsafe(self._offer_events, site, events)

    def _offer_events(self, site: str, events: list[dict[str, Any]]) -> None:
        for client in list(self.clients.values()):
            chosen = client.filt.apply_events(site, events)
            if chosen:
                with contextlib.suppress(asyncio.QueueFull):  # counted in the history
                    client.queue.put_nowait((site, Batch(chosen, events=True)))

    def _flush(self) -> None:
        with self._lock:
            pending, self._pending, self._scheduled = self._pending, [], False
            truth, self._pending_truth = self._pending_truth, {}
        by_site: dict[str, list[dict[str, Any]]] = {}
        for site, poses in pending:  # each site's poses in publication order
            by_site.setdefault(site, []).extend(poses)
        for site, poses in by_site.items():
            self._offer(site, poses)
        truth_by_site: dict[str, list[dict[str, Any]]] = {}
        for (site, _), msg in truth.items():
            truth_by_site.setdefault(site, []).append(msg)
        for site, msgs in truth_by_site.items():
            batch = Batch(msgs, truth=True)
            for client in list(self.clients.values()):
                filt = client.filt
                if filt.truth and (not filt.site or filt.site == site):
                    with contextlib.suppress(asyncio.QueueFull):  # truth is only a view aid
                        client.queue.put_nowait((site, batch))

    def _offer(self, site: str, poses: list[dict[str, Any]]) -> None:
        shared: dict[tuple[str | None, frozenset[str], frozenset[str]], Batch] = {}
        for cid, client in list(self.clients.items()):
            try:
                key = client.filt.key()
                batch = shared.get(key)
                if batch is None:
                    batch = shared[key] = Batch(client.filt.apply(site, poses))
            except Exception as exc:  # this client's failure, nobody else's
                self._fail(cid, client, exc)
                continue
            if not batch.poses:
                continue
            try:
                client.queue.put_nowait((site, batch))
            except asyncio.QueueFull:
                self.state.metrics.ws_dropped.inc(len(batch.poses))
                self.missed[cid] = self.missed.get(cid, 0) + len(batch.poses)

    def _fail(self, cid: int, client: _Client, exc: Exception) -> None:
        """Offer ``client`` nothing more and close it (1011); counted, logged once a minute."""
        self.clients.pop(cid, None)
        self.state.metrics.ws_client_errors.inc()
        self._log.warning("client", "closing a WebSocket client whose filter failed: %r", exc)
        task = self.loop.create_task(
            client.websocket.close(status.WS_1011_INTERNAL_ERROR, "serving this client failed")
        )
        task.add_done_callback(lambda t: t.cancelled() or t.exception())


def _snapshot(state: ServiceState, filt: WsFilter) -> list[dict[str, Any]]:
    engine = state.engine
    if engine is None:
        return []
    facade, out = Facade(engine), []
    for name in engine.site_names():
        runtime = engine.site(name)
        if runtime is not None:
            out += filt.apply(name, facade.latest_poses(runtime))
    return out


@router.websocket("/ws")
async def pose_stream(websocket: WebSocket) -> None:
    """Pose stream; query ``site``, ``entities``, ``kinds`` (comma-separated), ``token``."""
    state: ServiceState = websocket.app.state.service
    hub: Hub | None = getattr(websocket.app.state, "hub", None)
    if not ws_read_allowed(websocket, state.settings):
        await websocket.accept()  # closing before accept would be an HTTP 403, not a 1008
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="unauthorised")
        return
    if hub is None:
        await websocket.close(code=status.WS_1011_INTERNAL_ERROR, reason="not ready")
        return
    await _serve(websocket, state, hub)  # WsCap (outermost) counted it


class WsCap:
    """ASGI middleware just inside the Host/Origin guard: the cap on WebSocket connections
    (``ws_max_clients``) of ``path``, before the other middleware and the routing. Over it,
    the client's handshake is answered and closed with 1013 at once, counted
    ``ws_max_clients``: in a connect storm a refused client costs its handshake and the
    header checks only, not the middleware stack and the routing as well."""

    def __init__(self, app: ASGIApp, path: str, max_clients: int, metrics: Metrics) -> None:
        self.app, self.path, self.max_clients, self.metrics = app, path, max_clients, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        hub: Hub | None = None
        if scope["type"] == "websocket" and scope.get("path") == self.path:
            hub = getattr(scope["app"].state, "hub", None)  # None: the route says not ready
        if hub is None:
            await self.app(scope, receive, send)
            return
        if hub.connections >= self.max_clients:
            self.metrics.refused.labels(reason="ws_max_clients").inc()
            await receive()  # websocket.connect
            await send({"type": "websocket.accept"})
            reason = f"{self.max_clients} clients already (RFIDLOC_WS_MAX_CLIENTS)"
            await send({"type": "websocket.close", "code": 1013, "reason": reason})
            return
        hub.connections += 1
        try:
            await self.app(scope, receive, send)
        finally:
            hub.connections -= 1


async def _serve(websocket: WebSocket, state: ServiceState, hub: Hub) -> None:
    """One accepted client: its filter from the query, the snapshot, then the stream."""
    params = websocket.query_params
    valid = get_args(wire.EntityKind)
    unknown = sorted(set(_csv(params.get("kinds")) or ()) - set(valid))
    if unknown:  # as GET /poses does: refused, naming the valid kinds
        await websocket.accept()
        detail = f"kinds: unknown kind {unknown[0]!r}; choose from {', '.join(valid)}"
        await websocket.send_json({"type": "error", "detail": detail})
        await websocket.close(code=status.WS_1003_UNSUPPORTED_DATA, reason="unknown kind")
        return
    filt = WsFilter(truth=state.settings.ws_truth and params.get("truth") in ("1", "true"))
    try:
        filt.update(
            WsFilterSpec.model_validate(
                {
                    "site": params.get("site") or None,
                    "entities": _csv(params.get("entities")),
                    "kinds": _csv(params.get("kinds")),
                    "events": params.get("events") in ("1", "true"),
                    "zones": _csv(params.get("zones")),
                }
            )
        )
    except ValidationError as exc:
        await websocket.accept()
        await websocket.send_json({"type": "error", "detail": _invalid(exc)})
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="invalid filter")
        return
    settings = state.settings
    queue: asyncio.Queue[tuple[str, Batch]] = asyncio.Queue(settings.ws_queue_max)
    await websocket.accept()
    cid = id(queue)
    hub.clients[cid] = _Client(filt, queue, websocket)
    state.metrics.ws_clients.inc()
    timeout = settings.ws_send_timeout_s
    try:
        snapshot = {"type": "snapshot", "poses": _snapshot(state, filt)}
        await _send(websocket, snapshot, timeout, 0)
        receiver = asyncio.create_task(_receive(websocket, state, filt, queue))
        try:
            while not receiver.done():
                try:
                    _, first = await asyncio.wait_for(queue.get(), settings.ws_keepalive_s)
                except TimeoutError:
                    await _send(websocket, {"type": "keepalive", "t": time.time()}, timeout, 0)
                    continue
                if settings.ws_batch_s > 0:
                    await asyncio.sleep(settings.ws_batch_s)
                batches = [first]
                while not queue.empty():
                    batches.append(queue.get_nowait()[1])
                if any(b.truth for b in batches):
                    truth = [b for b in batches if b.truth]
                    batches = [b for b in batches if not b.truth]
                    await _send(websocket, _poses_message(truth, "truth"), timeout, 0)
                if any(b.events for b in batches):
                    events = [b for b in batches if b.events]
                    batches = [b for b in batches if not b.events]
                    await _send(websocket, _poses_message(events, "events"), timeout, 0)
                n = sum(len(b.poses) for b in batches)
                missed = hub.missed.pop(cid, 0)
                if missed:  # already counted when they overflowed
                    await _send(websocket, {"type": "missed", "poses": missed}, timeout, n)
                if n:
                    await _send(websocket, _poses_message(batches), timeout, n)
        finally:
            receiver.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await receiver
    except _Stuck as stuck:
        hub.clients.pop(cid, None)  # offer it nothing more, then count what it never got
        while not queue.empty():
            left = queue.get_nowait()[1]
            stuck.poses += 0 if left.truth or left.events else len(left.poses)
        state.metrics.ws_dropped.inc(stuck.poses)  # (hub.missed were counted on overflow)
        state.metrics.ws_timed_out.inc()
        with contextlib.suppress(Exception):  # only reaches a client that reads again at once
            await asyncio.wait_for(
                websocket.close(status.WS_1008_POLICY_VIOLATION, f"send blocked {timeout:g} s"),
                1.0,
            )
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        hub.clients.pop(cid, None)
        hub.missed.pop(cid, None)
        state.metrics.ws_clients.dec()


class _ControlRate:
    """A token bucket: ``rate`` messages a second, ``burst`` at once."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst = rate, float(burst)
        self.tokens, self.last = float(burst), time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


async def _receive(
    websocket: WebSocket,
    state: ServiceState,
    filt: WsFilter,
    queue: asyncio.Queue[tuple[str, Batch]],
) -> None:
    """Handle client messages until the socket closes (or sends them too fast)."""
    settings = state.settings
    bucket = _ControlRate(settings.ws_control_rate_per_s, settings.ws_control_burst)
    while True:
        text = await websocket.receive_text()
        if not bucket.take():  # before any parsing: a flood costs a counter, not snapshots
            state.metrics.refused.labels(reason="ws_control_rate").inc()
            await websocket.close(
                code=status.WS_1008_POLICY_VIOLATION,
                reason=f"over {settings.ws_control_rate_per_s:g} messages/s "
                "(RFIDLOC_WS_CONTROL_RATE_PER_S)",
            )
            return
        try:
            msg = WsSubscribe.model_validate_json(text)
        except ValidationError as exc:
            await websocket.send_json({"type": "error", "detail": _invalid(exc)})
            continue
        filt.update(msg)
        while not queue.empty():
            queue.get_nowait()
        await websocket.send_json({"type": "snapshot", "poses": _snapshot(state, filt)})
