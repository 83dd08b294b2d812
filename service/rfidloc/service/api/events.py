"""Zones and their events: the zones as GeoJSON, the event history as JSON or CSV."""

from __future__ import annotations

import csv
import io
from typing import Annotated, Any, Literal, get_args

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import JSONResponse, Response

from rfidloc import wire
from rfidloc.api_models import Problem, ZoneCollection
from rfidloc.service.api.deps import Reader, ServiceState, SiteDep, State
from rfidloc.service.api.entities import check_history_limit, parse_time
from rfidloc.service.events import Events

router = APIRouter(prefix="/sites/{site}", tags=["events"])

ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": Problem}, 401: {"model": Problem}}
CSV_FIELDS = ["t", "type", "entity", "kind", "zone", "zone_kind", "probability", "x", "y", "id"]
"""Columns of the CSV export (``x``, ``y``: the mean of the pose that caused the event)."""


def _events(state: ServiceState) -> Events:
    if state.events is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "events not running")
    return state.events


@router.get("/zones", response_model=ZoneCollection, responses=ERRORS, dependencies=[Reader])
def zones(runtime: SiteDep, state: State) -> dict[str, Any]:
    """The site's zones as a GeoJSON FeatureCollection (coordinates in site metres, ``crs:
    local``), each with its settings and the entities inside it now."""
    return _events(state).feature_collection(runtime.site)


@router.get(
    "/events",
    response_model=list[wire.EventMessage],
    responses=ERRORS | {200: {"content": {"text/csv": {}}}},
    dependencies=[Reader],
)
def events(
    runtime: SiteDep,
    state: State,
    request: Request,
    start: Annotated[str | None, Query(description="unix s or ISO 8601")] = None,
    end: Annotated[str | None, Query(description="unix s or ISO 8601")] = None,
    type: Annotated[
        str | None, Query(description="comma-separated event types (default: every type)")
    ] = None,
    entity: Annotated[str | None, Query(min_length=1, max_length=300)] = None,
    zone: Annotated[str | None, Query(min_length=1, max_length=128)] = None,
    limit: Annotated[
        int,
        Query(
            ge=1,
            description="the newest this many of [start, end]; at most RFIDLOC_HISTORY_LIMIT_MAX",
        ),
    ] = 1000,
    format: Annotated[
        Literal["json", "csv"] | None,
        Query(description="csv: one event a row (also with Accept: text/csv)"),
    ] = None,
) -> Any:
    """Events of the site with ``t`` in [start, end], oldest first (the newest ``limit``):
    each with ``type``, ``entity``, ``zone``, ``t``, ``probability`` and the pose that caused
    it. ``?format=csv`` or ``Accept: text/csv``: the columns ``t, type, entity, kind, zone,
    zone_kind, probability, x, y, id``."""
    check_history_limit(limit, state, "events", "start and end")
    types = [v for v in (type or "").split(",") if v]
    valid = get_args(wire.EventType)
    unknown = sorted(set(types) - set(valid))
    if unknown:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"type: unknown event type {unknown[0]!r}; choose from {', '.join(valid)}",
        )
    docs = _events(state).history(
        runtime.site.name,
        t_from=parse_time(start, "start"),
        t_to=parse_time(end, "end"),
        types=types,
        entity=entity,
        zone=zone,
        limit=limit,
    )
    wants_csv = format == "csv" or (
        format is None and "text/csv" in request.headers.get("accept", "")
    )
    if wants_csv:
        return Response(csv_text(docs), media_type="text/csv")
    return JSONResponse(docs)


def csv_text(docs: list[dict[str, Any]]) -> str:
    """The events as CSV (:data:`CSV_FIELDS`)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(d | {"x": d["pose"]["x"], "y": d["pose"]["y"]} for d in docs)
    return buf.getvalue()
