"""Entities of a site: latest poses, history, particles, actions, and robots' tag estimates."""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse
from pydantic import TypeAdapter

from rfidloc import wire
from rfidloc.service.adapters import ActionNotSupported, Adapter
from rfidloc.service.api.deps import (
    EngineDep,
    Reader,
    ServiceState,
    SiteDep,
    State,
    Writer,
    bearer,
)
from rfidloc.service.api.models import Entity, EntityList, InitialPose, Particles, Problem
from rfidloc.service.engine import SiteRuntime, Slot

router = APIRouter(prefix="/sites/{site}", tags=["entities"])

ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Problem},
    401: {"model": Problem},
    409: {"model": Problem},
    421: {"model": Problem, "description": "Estimated by another instance (sharded service)"},
    504: {"model": Problem, "description": "The instance estimating it did not answer"},
}
FORWARD_TIMEOUT_S = 2.0
"""How long a sharded instance waits for the instance estimating an entity to answer a
forwarded particles or action request (over Zenoh)."""
Estimator = Annotated[
    Literal["hf_mcl", "uhf_tag_pf", "map_match"] | None,
    Query(description="which estimator of the entity (a robot may run two)"),
]


def _slots(runtime: SiteRuntime, entity_id: str, estimator: str | None) -> list[Slot]:
    """Slots of ``entity_id`` (a robot, object or ``robot/tags/EPC``), MCL before tags."""
    found = runtime.slots_of(entity_id, estimator)
    if not found and runtime.is_foreign(entity_id, estimator):
        raise HTTPException(
            status.HTTP_421_MISDIRECTED_REQUEST,
            f"{entity_id!r} in site {runtime.site.name!r} is estimated by another instance "
            "(RFIDLOC_SHARD_READERS); ask that one",
        )
    if not found:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"unknown entity {entity_id!r} in site {runtime.site.name!r}",
        )
    return found


def _pose_of(runtime: SiteRuntime, engine: Any, entity_id: str) -> wire.PoseMessage:
    """The latest published pose, else the estimator's current estimate (not yet published)."""
    doc = runtime.latest.get(entity_id)
    if doc is not None:
        return wire.PoseMessage.model_validate(doc)
    if engine.settings.mirror_poses and runtime.is_foreign(entity_id):
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"no pose yet for {entity_id!r} in site {runtime.site.name!r} from the instance "
            "that estimates it",
        )
    for slot in _slots(runtime, entity_id, None):
        outputs = engine.read_slot(
            runtime.site.name,
            slot.adapter.kind,
            slot.adapter.entity_id,
            lambda a: a.outputs({entity_id}),
        )
        for out in outputs:
            return out.pose_message(runtime.site.name, time.time())  # type: ignore[no-any-return]
    raise HTTPException(
        status.HTTP_404_NOT_FOUND,
        f"no pose yet for {entity_id!r} in site {runtime.site.name!r}",
    )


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
def list_entities(runtime: SiteDep, engine: EngineDep) -> EntityList:
    """Every estimated entity: kind, estimator, status, last update. With ``mirror_poses``
    also the other instances' entities that have published a pose (``updates`` null: they
    are counted where they are estimated)."""
    out: list[Entity] = []
    for slot in runtime.slots.values():
        infos = engine.read_slot(
            runtime.site.name, slot.adapter.kind, slot.adapter.entity_id, lambda a: a.entities()
        )
        out += [Entity(**info.__dict__) for info in infos]
    if engine.settings.mirror_poses:
        out += [
            Entity(
                entity_id=p["entity_id"],
                kind=p["kind"],
                estimator=p["estimator"],
                variant=p["variant"],
                status=p["status"],
                updates=None,
                last_update=p["t_update"],
            )
            for p in list(runtime.latest.values())
            if runtime.is_foreign(p["entity_id"], p["estimator"])
        ]
    return EntityList(site=runtime.site.name, entities=out)


@router.get("/poses", response_model=list[wire.PoseMessage], dependencies=[Reader])
def latest_poses(
    runtime: SiteDep,
    kinds: Annotated[str | None, Query(description="comma-separated robot,object,tag")] = None,
) -> list[wire.PoseMessage]:
    """The latest pose of every entity that has one."""
    wanted = set(kinds.split(",")) if kinds else None
    return [
        wire.PoseMessage.model_validate(p)
        for p in list(runtime.latest.values())
        if wanted is None or p["kind"] in wanted
    ]


@router.get(
    "/entities/{entity_id:path}/pose",
    response_model=wire.PoseMessage,
    responses=ERRORS,
    dependencies=[Reader],
)
def entity_pose(runtime: SiteDep, engine: EngineDep, entity_id: str) -> wire.PoseMessage:
    """The latest pose of one robot, object or tag (``{robot}/tags/{EPC}``)."""
    return _pose_of(runtime, engine, entity_id)


_CSV_FIELDS = ["t_update", "t", "x", "y", "theta", "status", "range_m", "bearing_rad", "source_seq"]


@router.get(
    "/entities/{entity_id:path}/history",
    response_model=list[wire.PoseMessage],
    responses=ERRORS | {200: {"content": {"text/csv": {}}}},
    dependencies=[Reader],
)
def history(
    runtime: SiteDep,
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
    """Stored poses of one entity, oldest first (``t_update`` in [from, to]), streamed."""
    assert state.engine is not None
    most = state.settings.history_limit_max
    if limit > most:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"limit: at most {most:,} poses per request (RFIDLOC_HISTORY_LIMIT_MAX); "
            "page with from and to",
        )
    if not (state.engine.settings.mirror_poses and runtime.is_foreign(entity_id)):
        _slots(runtime, entity_id, None)  # 404 for an unknown entity, 421 for another's
    state.engine.flush_history()
    chunks = state.engine.store.history_json(
        runtime.site.name,
        entity_id,
        t_from=parse_time(from_, "from"),
        t_to=parse_time(to, "to"),
        limit=limit,
    )
    if format == "csv":
        return StreamingResponse(_csv_lines(chunks), media_type="text/csv")
    return StreamingResponse(_json_array(chunks), media_type="application/json")


def _json_array(chunks: Iterator[list[str]]) -> Iterator[str]:
    """``[doc,doc,...]`` from chunks of stored pose JSON, as they come (not parsed again)."""
    yield "["
    sep = ""
    for docs in chunks:
        yield sep + ",".join(docs)
        sep = ","
    yield "]"


def _csv_lines(chunks: Iterator[list[str]]) -> Iterator[str]:
    """The CSV header, then one chunk of rows at a time."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=_CSV_FIELDS, extrasaction="ignore")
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
    engine: EngineDep,
    state: State,
    request: Request,
    entity_id: str,
    max: Annotated[int, Query(ge=1, le=100_000, description="downsample to at most this")] = 500,
    estimator: Estimator = None,
) -> Particles:
    """The particle set of a particle-filter estimator, evenly downsampled (another
    instance's, asked over Zenoh, on a sharded service)."""
    if _elsewhere(runtime, entity_id, estimator) and state.bus is not None:
        raw = _forward(state, request, runtime, "particles", entity_id, estimator, max=str(max))
        return Particles.model_validate_json(raw)
    return particles_of(runtime, engine, entity_id, max, estimator)


def _elsewhere(runtime: SiteRuntime, entity_id: str, estimator: str | None) -> bool:
    """Another instance runs the estimator asked for, and this one none of the entity's."""
    return not runtime.slots_of(entity_id, estimator) and runtime.is_foreign(entity_id, estimator)


def _forward(
    state: ServiceState,
    request: Request,
    runtime: SiteRuntime,
    channel: str,
    entity_id: str,
    estimator: str | None,
    payload: bytes | None = None,
    **params: str,
) -> bytes:
    """The answer of the instance that estimates ``entity_id`` (a Zenoh query with the
    selector ``params`` and ``estimator``, carrying the caller's token), its errors raised as
    theirs; 504 if none answers."""
    assert state.bus is not None
    if estimator:
        params["estimator"] = estimator
    token = bearer(request.headers.get("authorization"))
    answer = state.bus.query(
        wire.forwarded_key(runtime.site.name, channel, entity_id),
        params,
        timeout=FORWARD_TIMEOUT_S,
        payload=payload,
        attachment=None if token is None else token.encode(),
    )
    if answer is None:
        raise HTTPException(
            status.HTTP_504_GATEWAY_TIMEOUT,
            f"the instance estimating {entity_id!r} did not answer in {FORWARD_TIMEOUT_S} s",
        )
    ok, raw = answer
    if not ok:
        err = json.loads(raw)
        raise HTTPException(int(err["status"]), str(err["detail"]))
    return raw


def particles_of(
    runtime: SiteRuntime, engine: Any, entity_id: str, max: int, estimator: str | None
) -> Particles:
    """The particle set of a particle-filter estimator, evenly downsampled."""
    slot = _slots(runtime, entity_id, estimator)[0]
    try:
        xy, theta, w = engine.read_slot(
            runtime.site.name,
            slot.adapter.kind,
            slot.adapter.entity_id,
            lambda a: a.particles(entity_id, max),
        )
    except ActionNotSupported as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except KeyError:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"no particles for {entity_id!r} from {slot.adapter.kind} (address a tag as "
            f"'{{robot}}/tags/{{epc}}')",
        ) from None
    return Particles(
        entity_id=entity_id,
        n=len(w),
        xy=[[float(a), float(b)] for a, b in xy],
        theta=None if theta is None else [float(v) for v in theta],
        w=[float(v) for v in w],
    )


ACTIONS = ("initial_pose", "relocalise", "reset")


def action(name: str, body: InitialPose | None = None) -> Callable[[Adapter], Any]:
    """The estimator call of action ``name`` (:data:`ACTIONS`)."""
    if name == "initial_pose":
        if body is None:
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_CONTENT, "initial_pose: a body {x, y, theta, std}"
            )
        return lambda a: a.initial_pose(body.x, body.y, body.theta, body.std)
    if name == "relocalise":
        return lambda a: a.relocalise()
    if name == "reset":
        return lambda a: a.reset()
    raise HTTPException(
        status.HTTP_422_UNPROCESSABLE_CONTENT, f"action: {name!r} is none of {', '.join(ACTIONS)}"
    )


def act_now(
    runtime: SiteRuntime,
    engine: Any,
    entity_id: str,
    estimator: str | None,
    name: str,
    body: InitialPose | None = None,
) -> list[wire.PoseMessage]:
    """Run action ``name`` on this instance's estimator of ``entity_id`` (blocking)."""
    slot = _slots(runtime, entity_id, estimator)[0]
    call = action(name, body)

    def run(adapter: Adapter) -> list[wire.PoseMessage]:
        target = adapter.for_entity(entity_id)
        call(target)
        return [o.pose_message(runtime.site.name, time.time()) for o in target.outputs()]

    try:
        return engine.run_action(  # type: ignore[no-any-return]
            runtime.site.name, slot.adapter.kind, slot.adapter.entity_id, run, entity_id
        )
    except ActionNotSupported as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None


async def _act(
    runtime: SiteRuntime,
    engine: Any,
    state: ServiceState,
    request: Request,
    entity_id: str,
    estimator: str | None,
    name: str,
    body: InitialPose | None = None,
) -> list[wire.PoseMessage]:
    """Action ``name`` here, or at the instance that estimates ``entity_id`` (sharded)."""
    if _elsewhere(runtime, entity_id, estimator) and state.bus is not None:
        payload = None if body is None else body.model_dump_json().encode()
        raw = await run_in_threadpool(
            lambda: _forward(
                state, request, runtime, "actions", entity_id, estimator, payload, action=name
            )
        )
        return POSES.validate_json(raw)
    return await run_in_threadpool(act_now, runtime, engine, entity_id, estimator, name, body)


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
def robot_tags(runtime: SiteDep, robot_id: str) -> list[wire.PoseMessage]:
    """Latest estimates of the tags a robot tracks, in the robot frame."""
    if runtime.site.robot(robot_id) is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"unknown robot {robot_id!r} in site {runtime.site.name!r}"
        )
    prefix = f"{robot_id}/tags/"
    return [
        wire.PoseMessage.model_validate(p)
        for eid, p in list(runtime.latest.items())
        if eid.startswith(prefix)
    ]


@router.get(
    "/robots/{robot_id}/tags/{epc}",
    response_model=wire.PoseMessage,
    responses=ERRORS,
    dependencies=[Reader],
)
def robot_tag(runtime: SiteDep, robot_id: str, epc: str) -> wire.PoseMessage:
    """Latest estimate of one tag relative to a robot."""
    if runtime.site.robot(robot_id) is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"unknown robot {robot_id!r} in site {runtime.site.name!r}"
        )
    entity = wire.tag_entity_id(robot_id, epc)
    doc = runtime.latest.get(entity)
    if doc is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"robot {robot_id!r} tracks no tag {epc.upper()!r}"
        )
    return wire.PoseMessage.model_validate(doc)
