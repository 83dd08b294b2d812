"""Entities of a site: latest poses, history, particles, actions, and robots' tag estimates.

Every handler asks :class:`rfidloc.service.facade.Facade`; none touches the engine's state.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from typing import Annotated, Any, Literal, TypeVar, get_args

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response, StreamingResponse
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from rfidloc import wire
from rfidloc.api_models import Entity, EntityList, InitialPose, Particles, Problem
from rfidloc.busauth import BusAuth, Unauthenticated
from rfidloc.estimation import ESTIMATORS, plugin
from rfidloc.service.api.deps import (
    EngineDep,
    Reader,
    ServiceState,
    SiteDep,
    State,
    Writer,
)
from rfidloc.service.engine import Engine, SiteRuntime
from rfidloc.service.facade import Facade, FacadeError
from rfidloc.sites import registered_kinds_schema

R = TypeVar("R")

router = APIRouter(prefix="/sites/{site}", tags=["entities"])

ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Problem},
    401: {"model": Problem},
    409: {"model": Problem},
    421: {"model": Problem, "description": "Estimated by another instance (sharded service)"},
    504: {"model": Problem, "description": "The instance estimating it did not answer"},
}


def _known_estimator(kind: str | None) -> str | None:
    if kind is not None:
        plugin(kind)  # ValueError (422) naming the registered kinds
    return kind


Estimator = Annotated[
    str | None,
    AfterValidator(_known_estimator),
    Query(
        description="which estimator of the entity (a robot may run two): a registered "
        f"estimator kind ({', '.join(ESTIMATORS)})",
        json_schema_extra=registered_kinds_schema,
    ),
]


async def get_facade(engine: EngineDep) -> Facade:
    return Facade(engine)


FacadeDep = Annotated[Facade, Depends(get_facade)]


def _answer(call: Callable[[], R]) -> R:
    """``call()``, its :class:`FacadeError` as the HTTP error it means."""
    try:
        return call()
    except FacadeError as exc:
        raise HTTPException(exc.status, exc.detail) from None


def parse_time(value: str | None, name: str) -> float | None:
    """Unix seconds or ISO 8601 (naive means UTC)."""
    if value is None or value == "":
        return None
    try:
        return float(value)
    except ValueError:
        pass
    try:
        dt = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"{name}: {value!r} is neither unix seconds nor ISO 8601",
        ) from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


@router.get("/entities", response_model=EntityList, responses=ERRORS, dependencies=[Reader])
def list_entities(runtime: SiteDep, facade: FacadeDep) -> EntityList:
    """Every estimated entity: kind, estimator, status, last update. With ``mirror_poses``
    also the other instances' entities that have published a pose (``updates`` null: they
    are counted where they are estimated)."""
    entities: list[Entity] = facade.entities(runtime)
    return EntityList(site=runtime.site.name, entities=entities)


def check_history_limit(
    limit: int, state: ServiceState, what: str = "poses", window: str = "from and to"
) -> None:
    """422 naming ``limit`` when it passes ``RFIDLOC_HISTORY_LIMIT_MAX``."""
    if limit > state.settings.history_limit_max:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"limit: at most {state.settings.history_limit_max:,} {what} per request "
            f"(RFIDLOC_HISTORY_LIMIT_MAX); page with {window}",
        )


def entity_kinds(kinds: str | None) -> set[str] | None:
    """The ``kinds`` query (comma-separated), or 422 naming one that is no entity kind."""
    wanted = set(kinds.split(",")) if kinds else None
    valid = get_args(wire.EntityKind)
    unknown = sorted((wanted or set()) - set(valid))
    if unknown:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"kinds: unknown kind {unknown[0]!r}; choose from {', '.join(valid)}",
        )
    return wanted


@router.get("/poses", response_model=list[wire.PoseMessage], dependencies=[Reader])
def latest_poses(
    runtime: SiteDep,
    facade: FacadeDep,
    kinds: Annotated[str | None, Query(description="comma-separated robot,object,tag")] = None,
) -> list[wire.PoseMessage]:
    """The latest pose of every entity that has one."""
    wanted = entity_kinds(kinds)
    return [wire.PoseMessage.model_validate(p) for p in facade.latest_poses(runtime, wanted)]


@router.get(
    "/entities/{entity_id:path}/pose",
    response_model=wire.PoseMessage,
    responses=ERRORS,
    dependencies=[Reader],
)
async def entity_pose(runtime: SiteDep, facade: FacadeDep, entity_id: str) -> Any:
    """The latest pose of one robot, object or tag (``{robot}/tags/{EPC}``)."""
    published = facade.pose_json(runtime, entity_id)
    if published is not None:  # the JSON it was published with, not encoded again
        return Response(published, media_type="application/json")
    return await run_in_threadpool(_answer, lambda: facade.pose(runtime, entity_id))


_CSV_FIELDS = ["t_update", "t", "x", "y", "theta", "status", "range_m", "bearing_rad", "source_seq"]


@router.get(
    "/entities/{entity_id:path}/history",
    response_model=list[wire.PoseMessage],
    responses=ERRORS | {200: {"content": {"text/csv": {}}}},
    dependencies=[Reader],
)
def history(
    runtime: SiteDep,
    facade: FacadeDep,
    state: State,
    entity_id: str,
    from_: Annotated[str | None, Query(alias="from", description="unix s or ISO 8601")] = None,
    to: Annotated[str | None, Query(description="unix s or ISO 8601")] = None,
    limit: Annotated[
        int,
        Query(
            ge=1,
            description="the newest this many poses of [from, to]; at most "
            "RFIDLOC_HISTORY_LIMIT_MAX (default 10,000) per request: page with from and to",
        ),
    ] = 1000,
    format: Annotated[Literal["json", "csv"], Query()] = "json",
) -> Any:
    """Poses of one entity, oldest first (``t_update`` in [from, to]), the newest ``limit``
    of those stored in SQLite and those computed but not written yet (a read writes
    nothing), streamed as they are read."""
    check_history_limit(limit, state)
    t_from, t_to = parse_time(from_, "from"), parse_time(to, "to")
    chunks = _answer(
        lambda: facade.history_json(runtime, entity_id, t_from=t_from, t_to=t_to, limit=limit)
    )
    if format == "csv":
        return StreamingResponse(_csv_lines(chunks), media_type="text/csv")
    return StreamingResponse(_json_array(chunks), media_type="application/json")


HistoryFormat = Literal["json", "csv", "geojson"]


@router.get(
    "/history",
    response_model=list[wire.PoseMessage],
    responses=ERRORS | {200: {"content": {"text/csv": {}, "application/geo+json": {}}}},
    dependencies=[Reader],
)
def site_history(
    runtime: SiteDep,
    facade: FacadeDep,
    state: State,
    from_: Annotated[str | None, Query(alias="from", description="unix s or ISO 8601")] = None,
    to: Annotated[str | None, Query(description="unix s or ISO 8601")] = None,
    limit: Annotated[
        int,
        Query(ge=1, description="the newest this many poses of [from, to] (see the entity's)"),
    ] = 10_000,
    kinds: Annotated[str | None, Query(description="comma-separated robot,object,tag")] = None,
    format: Annotated[HistoryFormat, Query()] = "json",
) -> Any:
    """Poses of every entity of the site, oldest first (``t_update`` in [from, to]): what the
    dashboard replays on its time slider. ``csv`` adds ``entity_id`` and ``kind`` to the
    entity history's columns; ``geojson`` is a FeatureCollection of Points in site metres
    (not WGS84: the collection's ``frame`` member says so), one per pose."""
    check_history_limit(limit, state)
    wanted = entity_kinds(kinds)
    t_from, t_to = parse_time(from_, "from"), parse_time(to, "to")
    chunks = facade.site_history_json(runtime, t_from=t_from, t_to=t_to, limit=limit)
    if wanted is not None:
        chunks = _of_kinds(chunks, wanted)
    if format == "csv":
        fields = ["entity_id", "kind", *_CSV_FIELDS]
        return StreamingResponse(_csv_lines(chunks, fields), media_type="text/csv")
    if format == "geojson":
        return StreamingResponse(_geojson(chunks), media_type="application/geo+json")
    return StreamingResponse(_json_array(chunks), media_type="application/json")


def _of_kinds(chunks: Iterator[list[str]], kinds: set[str]) -> Iterator[list[str]]:
    for docs in chunks:
        yield [d for d in docs if json.loads(d).get("kind") in kinds]


def _geojson(chunks: Iterator[list[str]]) -> Iterator[str]:
    """A FeatureCollection of one Point per pose, coordinates [x, y] in site metres."""
    yield '{"type":"FeatureCollection","frame":"site metres (x, y), not WGS84","features":['
    sep = ""
    for docs in chunks:
        features = []
        for doc in docs:
            pose = json.loads(doc)
            props = {k: v for k, v in pose.items() if k not in ("x", "y")}
            point = {"type": "Point", "coordinates": [pose["x"], pose["y"]]}
            features.append(json.dumps({"type": "Feature", "geometry": point, "properties": props}))
        if features:
            yield sep + ",".join(features)
            sep = ","
    yield "]}"


def _json_array(chunks: Iterator[list[str]]) -> Iterator[str]:
    """``[doc,doc,...]`` from chunks of stored pose JSON, as they come (not parsed again)."""
    yield "["
    sep = ""
    for docs in chunks:
        yield sep + ",".join(docs)
        sep = ","
    yield "]"


def _csv_lines(chunks: Iterator[list[str]], fields: list[str] = _CSV_FIELDS) -> Iterator[str]:
    """The CSV header, then one chunk of rows at a time."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    for docs in chunks:
        writer.writerows(json.loads(doc) for doc in docs)
        yield buf.getvalue()
        buf.seek(0)
        buf.truncate()
    yield buf.getvalue()


@router.get(
    "/entities/{entity_id:path}/particles",
    response_model=Particles,
    responses=ERRORS,
    dependencies=[Reader],
)
def particles(
    runtime: SiteDep,
    facade: FacadeDep,
    state: State,
    request: Request,
    entity_id: str,
    max: Annotated[int, Query(ge=1, le=100_000, description="downsample to at most this")] = 500,
    estimator: Estimator = None,
) -> Particles:
    """The particle set of a particle-filter estimator, evenly downsampled (another
    instance's, asked over Zenoh, on a sharded service)."""
    if facade.elsewhere(runtime, entity_id, estimator) and state.bus is not None:
        return _forward(
            state,
            runtime,
            "particles",
            entity_id,
            estimator,
            Particles.model_validate_json,
            max=str(max),
        )
    return _answer(lambda: facade.particles(runtime, entity_id, max, estimator))


T = TypeVar("T")


class _ForwardError(BaseModel):
    """An error reply's body: what the shard's REST would have answered."""

    model_config = ConfigDict(extra="forbid")
    status: int = Field(ge=400, le=599)
    detail: str = Field(max_length=4000)


class _ErrorEnvelope(BaseModel):
    """An error reply: its body (JSON text of :class:`_ForwardError`) and the shard's stamp."""

    model_config = ConfigDict(extra="forbid")
    body: str = Field(max_length=8000)
    stamp: str = Field(max_length=1000)


def _one_line(text: str) -> str:
    return " ".join(text.split())[:300]


def _forward(
    state: ServiceState,
    runtime: SiteRuntime,
    channel: str,
    entity_id: str,
    estimator: str | None,
    parse: Callable[[bytes], T],
    payload: bytes | None = None,
    **params: str,
) -> T:
    """The answer of the instance that estimates ``entity_id``, asked by a Zenoh query with
    the selector ``params`` and ``estimator``, signed by this instance (the caller was
    authenticated here; no client token goes on the bus). Only a reply signed by an
    instance of this deployment, for this request, that ``parse`` validates is served
    (others are skipped, counted ``unauthenticated``); its errors are raised as theirs; 502
    (one line) when only refused replies came, 504 when none."""
    assert state.bus is not None
    auth = state.bus.auth or BusAuth(None, state.settings.instance)
    if estimator:
        params["estimator"] = estimator
    key = wire.forwarded_key(runtime.site.name, channel, entity_id)
    nonce, stamp = auth.sign_request(key, params, payload)

    def check(ok: bool, raw: bytes, attachment: bytes | None) -> str | None:
        try:
            if ok:
                auth.verify_reply(nonce, True, raw, attachment)
                parse(raw)
            else:
                env = _ErrorEnvelope.model_validate_json(raw)
                auth.verify_reply(nonce, False, env.body.encode(), env.stamp.encode())
                _ForwardError.model_validate_json(env.body)
        except Unauthenticated as exc:
            return str(exc)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"]) or "reply"
            return f"malformed reply ({where}: {err['msg']})"
        except ValueError as exc:
            return f"malformed reply ({exc})"
        return None

    timeout = state.settings.forward_timeout_s
    answer, refused = state.bus.query(
        key, params, timeout=timeout, payload=payload, attachment=stamp, check=check
    )
    if answer is None:
        if refused:
            raise HTTPException(
                status.HTTP_502_BAD_GATEWAY,
                _one_line(
                    f"no valid reply from the instance estimating {entity_id!r} "
                    f"({len(refused)} refused: {refused[0]})"
                ),
            )
        raise HTTPException(
            status.HTTP_504_GATEWAY_TIMEOUT,
            f"the instance estimating {entity_id!r} did not answer in {timeout} s",
        )
    ok, raw = answer
    if not ok:
        err = _ForwardError.model_validate_json(_ErrorEnvelope.model_validate_json(raw).body)
        if err.status == status.HTTP_401_UNAUTHORIZED:  # this instance, not the caller
            raise HTTPException(
                status.HTTP_502_BAD_GATEWAY,
                _one_line(f"the instance estimating {entity_id!r} refused: {err.detail}"),
            )
        raise HTTPException(err.status, err.detail)
    return parse(raw)


async def _act(
    runtime: SiteRuntime,
    engine: Engine,
    state: ServiceState,
    request: Request,
    entity_id: str,
    estimator: str | None,
    name: str,
    body: InitialPose | None = None,
) -> list[wire.PoseMessage]:
    """Action ``name`` here, or at the instance that estimates ``entity_id`` (sharded)."""
    facade = Facade(engine)
    if facade.elsewhere(runtime, entity_id, estimator) and state.bus is not None:
        payload = None if body is None else body.model_dump_json().encode()
        return await run_in_threadpool(
            lambda: _forward(
                state,
                runtime,
                "actions",
                entity_id,
                estimator,
                POSES.validate_json,
                payload,
                action=name,
            )
        )
    return await run_in_threadpool(
        _answer, lambda: facade.act(runtime, entity_id, estimator, name, body)
    )


POSES: TypeAdapter[list[wire.PoseMessage]] = TypeAdapter(list[wire.PoseMessage])
"""An action's answer, as JSON: encoded by the shard that runs it, decoded by the caller."""


@router.post(
    "/entities/{entity_id:path}/initial_pose",
    response_model=list[wire.PoseMessage],
    responses=ERRORS,
    dependencies=[Writer],
)
async def initial_pose(
    runtime: SiteDep,
    engine: EngineDep,
    state: State,
    request: Request,
    entity_id: str,
    body: InitialPose,
    estimator: Estimator = None,
) -> list[wire.PoseMessage]:
    """Restart the estimator around a known pose (robots' MCL)."""
    return await _act(runtime, engine, state, request, entity_id, estimator, "initial_pose", body)


@router.post(
    "/entities/{entity_id:path}/relocalise",
    response_model=list[wire.PoseMessage],
    responses=ERRORS,
    dependencies=[Writer],
)
async def relocalise(
    runtime: SiteDep,
    engine: EngineDep,
    state: State,
    request: Request,
    entity_id: str,
    estimator: Estimator = None,
) -> list[wire.PoseMessage]:
    """Global relocalisation: forget the pose, spread the hypotheses over the whole map."""
    return await _act(runtime, engine, state, request, entity_id, estimator, "relocalise")


@router.post(
    "/entities/{entity_id:path}/reset",
    response_model=list[wire.PoseMessage],
    responses=ERRORS,
    dependencies=[Writer],
)
async def reset(
    runtime: SiteDep,
    engine: EngineDep,
    state: State,
    request: Request,
    entity_id: str,
    estimator: Estimator = None,
) -> list[wire.PoseMessage]:
    """Restart the estimator from its configured prior."""
    return await _act(runtime, engine, state, request, entity_id, estimator, "reset")


@router.get(
    "/robots/{robot_id}/tags",
    response_model=list[wire.PoseMessage],
    responses=ERRORS,
    dependencies=[Reader],
)
def robot_tags(runtime: SiteDep, facade: FacadeDep, robot_id: str) -> list[wire.PoseMessage]:
    """Latest estimates of the tags a robot tracks, in the robot frame."""
    docs = _answer(lambda: facade.robot_tags(runtime, robot_id))
    return [wire.PoseMessage.model_validate(p) for p in docs]


@router.get(
    "/robots/{robot_id}/tags/{epc}",
    response_model=wire.PoseMessage,
    responses=ERRORS,
    dependencies=[Reader],
)
def robot_tag(runtime: SiteDep, facade: FacadeDep, robot_id: str, epc: str) -> wire.PoseMessage:
    """Latest estimate of one tag relative to a robot."""
    return wire.PoseMessage.model_validate(
        _answer(lambda: facade.robot_tag(runtime, robot_id, epc))
    )
