"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from rfidloc import __version__
from rfidloc.api_models import Health, Ready
from rfidloc.service.api.deps import State
from rfidloc.service.metrics import CONTENT_TYPE

router = APIRouter(tags=["health"])
metrics_router = APIRouter(tags=["metrics"])


@router.get("/health", response_model=Health)
def health() -> Health:
    """The process answers."""
    return Health(version=__version__)


@router.get("/ready", response_model=Ready, responses={503: {"model": Ready}})
def ready(state: State, response: Response) -> Ready:
    """Engine running and (when enabled) the Zenoh session open; ``storage`` is false while
    SQLite writes fail (ingestion goes on in memory, so readiness does not depend on it)."""
    engine_ok = state.engine is not None and state.engine.running
    zenoh_ok = None if not state.settings.zenoh_enabled else bool(state.bus and state.bus.is_open)
    ok = engine_ok and zenoh_ok is not False
    if not ok:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    sites = state.engine.site_names() if state.engine else []
    error = state.engine.storage_error if state.engine else None
    mode = state.store.mode if state.store else "read-write"
    return Ready(
        ready=ok,
        engine=engine_ok,
        zenoh=zenoh_ok,
        storage=error is None and mode == "read-write",
        storage_error=(state.store.open_error if state.store else None) or error,
        storage_mode=mode,
        sites=sites,
        instance=state.settings.instance,
        zenoh_id=state.bus.session_id if state.bus is not None and state.bus.is_open else None,
    )


@metrics_router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE: {}}, "description": "Prometheus text format"}},
)
def metrics(state: State) -> Response:
    """Prometheus text exposition of this instance's registry."""
    return Response(state.metrics.render(), media_type=CONTENT_TYPE)
