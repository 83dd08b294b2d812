"""The FastAPI app: ``create_app(settings)``; the lifespan owns Zenoh, SQLite and the engine."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import sqlite3
import threading
import time
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_args

from fastapi import FastAPI, HTTPException, Request, status
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from pydantic import TypeAdapter
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rfidloc import __version__, wire
from rfidloc.api_models import InitialPose, Problem
from rfidloc.busauth import RevokedKey, Unauthenticated
from rfidloc.service import heap
from rfidloc.service.api import entities, health, reads, sites, ws
from rfidloc.service.api import events as events_api
from rfidloc.service.api.deps import ServiceState
from rfidloc.service.api.guards import RequestGuard, WriteGate, routed_methods
from rfidloc.service.facade import Facade, FacadeError
from rfidloc.service.metrics import Metrics
from rfidloc.service.settings import ServiceSettings, open_surfaces

if TYPE_CHECKING:
    from rfidloc.busauth import BusAuth
    from rfidloc.floorplan import FloorPlanImage
    from rfidloc.service.bus import ForwardedSource
    from rfidloc.service.engine import Engine
    from rfidloc.sites import Site

log = logging.getLogger(__name__)

API_PREFIX = "/api/v1"
FAVICON_URL = "/favicon.ico"

#: Error answers any operation may give (unparsable body, token, unknown path id, body size,
#: invalid parameters); all carry a ``Problem`` body, never a stack trace.
COMMON_ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": Problem, "description": what}
    for code, what in [
        (400, "Bad request: a body that does not parse, or a Host not answered here"),
        (401, "Missing or wrong bearer token"),
        (403, "A browser Origin that may not change state here (RFIDLOC_CORS_ORIGINS)"),
        (404, "Unknown site, entity or path"),
        (413, "Request body too large"),
        (422, "Invalid parameters or body"),
        (503, "Not ready, or SQLite unavailable (full or locked); retry later"),
    ]
}


def floor_plans(paths: Sequence[str | Path], sites: Sequence[Site]) -> dict[str, FloorPlanImage]:
    """Each site file's floor plan image, read beside the file; ``DocumentError`` names the
    file and the field of one that cannot be read."""
    from rfidloc.floorplan import FloorPlanError, load_floor_plan
    from rfidloc.yamldoc import DocumentError

    out = {}
    for path, site in zip(paths, sites, strict=True):
        if site.floor_plan is not None:
            try:
                out[site.name] = load_floor_plan(site.floor_plan, Path(path).parent)
            except FloorPlanError as exc:
                raise DocumentError(f"{path}: {exc}") from None
    return out


class RevokedKeyReport:
    """Counts each message signed with a revoked key (``rfidloc_revoked_key_used_total``, by
    source and generation) and warns at most once per source every ``every_s``: the key of a
    stolen reader or robot is in use. Never logs key material."""

    def __init__(self, metrics: Metrics, every_s: float = 60.0) -> None:
        self._metrics = metrics
        self._every_s = every_s
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def __call__(self, exc: RevokedKey, key: str) -> None:
        self._metrics.revoked_key_used.labels(
            source=exc.source, generation=str(exc.generation)
        ).inc()
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(exc.source, -math.inf) < self._every_s:
                return
            self._last[exc.source] = now
        log.warning(
            "a revoked key is in use: %s on %s (dropped, counted revoked_key; at most one "
            "warning a minute per source)",
            exc,
            key,
        )


def _start(state: ServiceState, loop: asyncio.AbstractEventLoop, app: FastAPI) -> None:
    """Open store, engine and bus (blocking; runs in a thread)."""
    from rfidloc.busauth import BusAuth
    from rfidloc.estimation import resolve_site
    from rfidloc.service.bus import Bus
    from rfidloc.service.engine import Engine
    from rfidloc.service.events import Events
    from rfidloc.service.keygenerations import GenerationsFile
    from rfidloc.service.storage import Store
    from rfidloc.sites import load_site
    from rfidloc.zenoh_config import session_config

    s = state.settings
    for warning in open_surfaces(s):  # loud, once, before anything opens
        log.warning("%s", warning)
    extra = [load_site(path) for path in s.site_files]  # bad files fail before anything opens
    for site in extra:
        resolve_site(site)
    state.floor_plans = floor_plans(s.site_files, extra)
    state.store = Store(s.db_path)
    engine = Engine(s, state.store, state.metrics, instance=s.instance)  # s is EngineSettings
    state.engine = engine
    hub = ws.Hub(state, loop)
    app.state.hub = hub
    engine.add_listener(hub.publish)
    events = Events(
        lambda name: runtime.site if (runtime := engine.site(name)) is not None else None,
        state.store,
        state.metrics,
        retention_s=s.events_retention_s,
        prune_interval_s=s.history_prune_interval_s,
        foreign=(
            lambda name, entity, estimator: (
                (rt := engine.site(name)) is not None and rt.is_foreign(entity, estimator)
            )
        )
        if s.mirror_poses
        else None,
    )
    state.events = events
    engine.add_listener(events.on_poses)  # a subscriber of the published poses
    events.add_listener(hub.publish_events)
    if s.zenoh_enabled:
        conf = session_config(
            mode=s.zenoh_mode,
            listen=s.zenoh_listen,
            connect=s.zenoh_connect,
            config_file=s.zenoh_config,
            json5=s.zenoh_json5,
        )
        if s.zenoh_config is None and s.zenoh_json5 is None and not s.zenoh_shared_memory:
            conf.insert_json5("transport/shared_memory/enabled", "false")

        def count_drop(channel: str, reason: str) -> None:
            state.metrics.dropped.labels(channel=channel, reason=reason).inc()

        def on_truth(key: str, payload: bytes) -> None:
            """Ground truth to the WebSocket clients that asked (setting ``ws_truth``)."""
            try:
                msg = wire.decode_truth(payload, max_bytes=s.max_payload_bytes)
                site = wire.check_chunk(key.split("/")[2], "site")
            except wire.WireError as exc:
                count_drop("truth", exc.reason.value)
                return
            hub.publish_truth(site, msg.model_dump(mode="json"))

        generations = s.source_key_generations
        if s.source_key_generations_file is not None:
            state.key_generations = GenerationsFile(
                s.source_key_generations_file,
                s.source_key_generations,
                lambda generations: _take_generations(auth, engine, generations),
                state.metrics,
                poll_s=s.source_key_generations_poll_s,
            )
            generations = state.key_generations.load()
        auth = BusAuth.from_settings(
            s.instance,
            *(
                t.get_secret_value() if t is not None else None
                for t in (s.bus_key, s.api_token, s.read_token)
            ),
            generations=generations,
        )
        if generations:
            log.info(
                "source key generations in force (others at 1): %s",
                ", ".join(f"{k}={v}" for k, v in sorted(generations.items())),
            )
        bus = Bus(
            conf,
            engine.submit,
            engine.latest_matching,
            on_drop=count_drop,
            accepts=engine.accepts if engine.settings.sharded else None,
            mirror_poses=s.mirror_poses,
            forwarded=_forwarded_answer(engine, auth, count_drop)
            if engine.settings.sharded
            else None,
            truth=on_truth if s.ws_truth else None,
            auth=auth,
            sink_many=engine.submit_many,
            query_rate_per_s=s.zenoh_query_rate_per_s,
            signed_inputs=s.require_signed_inputs,
            signers=engine.signers,
            on_revoked=RevokedKeyReport(state.metrics),
        )
        state.bus = bus

        def on_site(name: str, present: bool) -> None:
            keys = [wire.alive_service_key(name, s.instance)]
            if bus.is_open:  # the session that answers the site's pose queries
                keys.append(wire.alive_service_id_key(name, s.instance, bus.session_id))
            for key in keys:
                if present:
                    bus.declare_token(key)
                else:
                    bus.undeclare_token(key)
            bus.ros2_site(name, engine.publication.ros2(name) if present else None)

        engine.set_publisher(bus.publish, own_thread=True)  # the workers never wait on a put
        events.set_publisher(bus.publish)
        engine.on_site_change = on_site
        bus.open()
        engine.publication.set_ros2_publisher(bus.publish_ros2, bus.session_id)
    engine.start(extra)
    if state.bus is not None and state.bus.auth is not None:
        _warn_unknown_sources(engine, state.bus.auth.generations)
    if state.key_generations is not None:
        state.key_generations.start()
    heap.freeze()  # the start-up heap out of full collections (service/heap.py)


def _take_generations(auth: BusAuth, engine: Engine, generations: dict[str, int]) -> None:
    """Put ``generations`` in force (read again from their file while running)."""
    auth.generations = generations  # one reference swapped: each check sees old or new
    _warn_unknown_sources(engine, generations)


def _warn_unknown_sources(engine: Engine, generations: dict[str, int]) -> None:
    for source in unknown_sources(engine, generations):
        log.warning(
            "RFIDLOC_SOURCE_KEY_GENERATIONS names %s, which no loaded site has: check the "
            "spelling (a misspelt source leaves the real one's keys in force)",
            source,
        )


def unknown_sources(engine: Engine, generations: dict[str, int]) -> list[str]:
    """The sources of ``generations`` that are no reader or robot of a loaded site."""
    known = set()
    for name in engine.site_names():
        runtime = engine.site(name)
        if runtime is not None:
            known |= {f"{name}/reader/{r.id}" for r in runtime.site.readers}
            known |= {f"{name}/robot/{r.id}" for r in runtime.site.robots}
    return sorted(set(generations) - known)


def _forwarded_answer(
    engine: Engine, auth: BusAuth, count_drop: Callable[[str, str], None]
) -> ForwardedSource:
    """A shard's Zenoh answer to ``rfid/v1/{site}/{particles|actions}/{entity}``, for its own
    estimators only (else no reply): what its REST would answer to a caller the asking
    instance authenticated. The request must carry a stamp that verifies (an instance of
    this deployment asked; no client token is on the bus), and the reply is signed
    (:mod:`rfidloc.busauth`); a request that does not verify gets a 401, counted."""

    facade = Facade(engine)

    def answer(
        channel: str, key: str, params: dict[str, str], body: bytes | None, stamp: bytes | None
    ) -> tuple[bool, bytes, bytes | None] | None:
        parts = key.split("/", 4)
        runtime = engine.site(parts[2]) if len(parts) == 5 else None
        estimator = params.get("estimator") or None
        if runtime is None or not facade.runs(runtime, parts[4], estimator):
            return None
        nonce = ""

        def error(status_code: int, detail: str) -> tuple[bool, bytes, bytes | None]:
            doc = json.dumps({"status": status_code, "detail": detail}).encode()
            sig = auth.sign_reply(nonce, False, doc).decode()
            return False, json.dumps({"body": doc.decode(), "stamp": sig}).encode(), None

        try:
            nonce = auth.verify_request(key, params, body, stamp)
        except Unauthenticated as exc:
            count_drop("forwarded", wire.DropReason.UNAUTHENTICATED.value)
            return error(401, f"unauthenticated bus request: {exc}")
        try:
            if channel == "particles":
                max_n = max(1, min(int(params.get("max", "500")), 100_000))
                doc = facade.particles(runtime, parts[4], max_n, estimator).model_dump_json()
                out = doc.encode()
            else:
                pose = None if body is None else InitialPose.model_validate_json(body)
                name = params.get("action", "")
                out = entities.POSES.dump_json(facade.act(runtime, parts[4], estimator, name, pose))
            return True, out, auth.sign_reply(nonce, True, out)
        except HTTPException as exc:
            return error(exc.status_code, str(exc.detail))
        except FacadeError as exc:
            return error(exc.status, exc.detail)
        except ValueError as exc:  # a bad max, or a body that is no InitialPose
            return error(422, str(exc))

    return answer


def _stop(state: ServiceState) -> None:
    """Stop ingress, drain and stop the engine (final snapshots), close Zenoh, then SQLite."""
    heap.unfreeze()
    if state.key_generations is not None:
        state.key_generations.stop()
    try:
        if state.bus is not None:
            state.bus.stop_ingress()
        if state.engine is not None:
            state.engine.stop()
    finally:
        try:
            if state.bus is not None:
                state.bus.close()
        finally:
            if state.store is not None:
                state.store.close()


class BodyLimit:
    """ASGI middleware: 413 for a request body over ``max_bytes``, whether declared by
    Content-Length or streamed (chunked; buffered up to the limit, then replayed)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None:
            if length.isdigit() and int(length) > self.max_bytes:
                await self._refuse(scope, receive, send, int(length))
            else:
                await self.app(scope, receive, send)
            return
        chunks: list[bytes] = []
        size, more = 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                break
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > self.max_bytes:
                await self._refuse(scope, receive, send, size)
                return
            more = message.get("more_body", False)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, size: int) -> None:
        answer = JSONResponse(
            {"detail": f"body of {size}+ bytes exceeds {self.max_bytes}"},
            status_code=status.HTTP_413_CONTENT_TOO_LARGE,
        )
        await answer(scope, receive, send)


def blas_threads() -> dict[str, int]:
    """The threads each BLAS library loaded in this process may use, by library file."""
    from threadpoolctl import threadpool_info

    return {
        Path(p["filepath"]).name: p["num_threads"]
        for p in threadpool_info()
        if p["user_api"] == "blas"
    }


def limit_blas(threads: int) -> Callable[[], None]:
    """Limit every BLAS pool of this process to ``threads`` (0: leave them), logged; returns
    what puts the limits before back."""
    from threadpoolctl import threadpool_limits

    if not threads:
        log.info("BLAS threads left as the libraries set them: %s", blas_threads())
        return lambda: None
    before = blas_threads()
    limiter = threadpool_limits(limits=threads, user_api="blas")
    log.info(
        "BLAS threads limited to %d (RFIDLOC_BLAS_THREADS): %s, %s before",
        threads,
        blas_threads(),
        before,
    )

    def restore() -> None:
        limiter.restore_original_limits()

    return restore


def create_app(settings: ServiceSettings | None = None) -> FastAPI:
    """The service app; nothing opens until the lifespan starts."""
    settings = settings or ServiceSettings()
    state = ServiceState(settings=settings, metrics=Metrics())

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loop = asyncio.get_running_loop()
        from rfidloc.service.memtrace import from_environment

        trace = from_environment()  # memory diagnostic, off unless RFIDLOC_TRACEMALLOC_PATH
        if trace is not None:
            trace.start()
        restore_blas = limit_blas(settings.blas_threads)  # process-wide, before any estimator
        try:
            await asyncio.to_thread(_start, state, loop, app)
            yield
        finally:
            try:
                await asyncio.to_thread(_stop, state)
            finally:
                restore_blas()
                if trace is not None:
                    trace.stop()

    # /docs (Swagger UI) and /redoc with their assets served by the service itself
    # (fastapi-offline's packaged copies), so the API docs render without a network
    app = FastAPIOffline(
        favicon_url=FAVICON_URL,
        title="rfidloc",
        version=__version__,
        summary="Networked RFID localisation service (wire contract v1)",
        lifespan=lifespan,
        responses=COMMON_ERRORS,
    )
    app.state.service = state
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
        )

    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(
        WriteGate, settings=settings, metrics=state.metrics, prefix=API_PREFIX, router=app.router
    )
    app.add_middleware(  # a refused WebSocket costs its handshake and the Host/Origin checks
        ws.WsCap,
        path=f"{API_PREFIX}/ws",
        max_clients=settings.ws_max_clients,
        metrics=state.metrics,
    )
    app.add_middleware(RequestGuard, settings=settings, metrics=state.metrics)  # outermost

    @app.exception_handler(sqlite3.Error)
    async def storage_failed(request: Request, exc: sqlite3.Error) -> JSONResponse:
        """SQLite full, locked or broken: 503 (retry later), never a 500 with a trace."""
        log.warning("request %s %s: SQLite failed: %s", request.method, request.url.path, exc)
        return JSONResponse(
            {"detail": f"storage unavailable: {exc}"},
            status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
            headers={"Retry-After": "5"},
        )

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        """FastAPI's own answer, except that a 405's ``Allow`` lists the methods of every
        route on the path (Starlette names only the first route's, RFC 9110 15.5.6)."""
        if exc.status_code == status.HTTP_405_METHOD_NOT_ALLOWED:
            allowed = routed_methods(app.router, request.scope)
            exc = StarletteHTTPException(405, exc.detail, headers={"Allow": ", ".join(allowed)})
        return await http_exception_handler(request, exc)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        """422 naming the fields; the offending input is not echoed (it may not even be text:
        FastAPI's own handler fails on a non-UTF-8 body)."""
        errors = [
            {"loc": [str(part) for part in e.get("loc", ())], "msg": str(e.get("msg", ""))}
            for e in exc.errors()
        ]
        return JSONResponse({"detail": errors}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)

    app.include_router(health.router, prefix=API_PREFIX)
    app.include_router(sites.router, prefix=API_PREFIX)
    app.include_router(entities.router, prefix=API_PREFIX)
    app.include_router(reads.router, prefix=API_PREFIX)
    app.include_router(events_api.router, prefix=API_PREFIX)
    app.include_router(ws.router, prefix=API_PREFIX)
    app.include_router(health.metrics_router)

    # The live dashboard: static files, index.html at "/" (not in the OpenAPI doc).
    static_dir = Path(__file__).resolve().parent / "static"
    app.mount("/static", StaticFiles(directory=static_dir), name="static")

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(static_dir / "index.html")

    @app.get("/dashboard/vocabulary.json", include_in_schema=False)
    def vocabulary() -> dict[str, Any]:
        """What the dashboard draws: the status values (core ``Status``, in its order), the
        entity kinds, and whether ground truth is forwarded (``ws_truth``)."""
        from rfidloc.core.types import Status

        return {
            "statuses": [s.value for s in Status],
            "kinds": list(get_args(wire.EntityKind)),
            "truth": settings.ws_truth,
        }

    @app.get(FAVICON_URL, include_in_schema=False)
    def favicon() -> FileResponse:
        return FileResponse(static_dir / "favicon.svg", media_type="image/svg+xml")

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = get_openapi(
                title=app.title,
                version=app.version,
                summary=app.summary,
                routes=app.routes,
            )
            schema = TypeAdapter(wire.ReadRound).json_schema(
                ref_template="#/components/schemas/{model}"
            )
            comps = doc.setdefault("components", {}).setdefault("schemas", {})
            comps.update(schema.pop("$defs", {}))
            comps["ReadRound"] = schema
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def openapi_document(settings: ServiceSettings | None = None) -> dict[str, Any]:
    """The app's OpenAPI document (what ``rfidloc openapi`` writes)."""
    return create_app(settings).openapi()
