"""Each REST endpoint defined once: method, path, query, body and how to parse the answer.

The sync and async clients (:mod:`rfidloc_client.rest`) only execute these calls, so the
two cannot drift apart. The models are the service's own: :mod:`rfidloc.wire`,
:mod:`rfidloc.sites` and :mod:`rfidloc.api_models`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import httpx
from pydantic import BaseModel, TypeAdapter

from rfidloc import wire
from rfidloc.api_models import (
    EntityList,
    Health,
    InitialPose,
    Particles,
    ReadsAccepted,
    Ready,
    SiteClosed,
    SiteList,
    SitePut,
    ZoneCollection,
)

if TYPE_CHECKING:
    from rfidloc.sites import Site

from rfidloc_client._common import (
    POSE_LIST,
    entity_path,
    history_params,
    reads_body,
    seg,
    site_document,
    time_param,
)

T = TypeVar("T")
M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class Call(Generic[T]):
    """One HTTP request and the parser of its successful response."""

    method: str
    path: str
    parse: Callable[[httpx.Response], T]
    params: dict[str, str] = field(default_factory=dict)
    content: bytes | None = None
    ok_statuses: tuple[int, ...] = ()


def _model(model: type[M]) -> Callable[[httpx.Response], M]:
    return lambda r: model.model_validate_json(r.content)


def _poses(r: httpx.Response) -> list[wire.PoseMessage]:
    return POSE_LIST.validate_json(r.content)


def _json_body(model: BaseModel) -> bytes:
    return model.model_dump_json().encode("utf-8")


def health() -> Call[Health]:
    return Call("GET", "/health", _model(Health))


def ready() -> Call[Ready]:
    """Readiness; a 503 still carries a :class:`Ready` body, so it is parsed, not raised."""
    return Call("GET", "/ready", _model(Ready), ok_statuses=(503,))


def sites() -> Call[SiteList]:
    return Call("GET", "/sites", _model(SiteList))


def site(name: str) -> Call[Site]:
    from rfidloc.sites import Site  # the document loads the estimation core: only here

    return Call("GET", f"/sites/{seg(name)}", _model(Site))


def put_site(doc: Site | dict[str, Any] | str | Path) -> Call[SitePut]:
    document = site_document(doc)
    return Call(
        "PUT", f"/sites/{seg(document.name)}", _model(SitePut), content=_json_body(document)
    )


def delete_site(name: str) -> Call[None]:
    return Call("DELETE", f"/sites/{seg(name)}", lambda r: None)


def close_site(name: str) -> Call[SiteClosed]:
    return Call("POST", f"/sites/{seg(name)}/close", _model(SiteClosed))


def entities(site_name: str) -> Call[EntityList]:
    return Call("GET", f"/sites/{seg(site_name)}/entities", _model(EntityList))


def poses(site_name: str, kinds: list[str] | None = None) -> Call[list[wire.PoseMessage]]:
    params = {"kinds": ",".join(kinds)} if kinds else {}
    return Call("GET", f"/sites/{seg(site_name)}/poses", _poses, params=params)


def pose(site_name: str, entity_id: str) -> Call[wire.PoseMessage]:
    path = f"/sites/{seg(site_name)}/entities/{entity_path(entity_id)}/pose"
    return Call("GET", path, _model(wire.PoseMessage))


def history(
    site_name: str,
    entity_id: str,
    t_from: float | str | None = None,
    t_to: float | str | None = None,
    limit: int = 1000,
) -> Call[list[wire.PoseMessage]]:
    path = f"/sites/{seg(site_name)}/entities/{entity_path(entity_id)}/history"
    return Call("GET", path, _poses, params=history_params(t_from, t_to, limit, "json"))


def history_csv(
    site_name: str,
    entity_id: str,
    t_from: float | str | None = None,
    t_to: float | str | None = None,
    limit: int = 1000,
) -> Call[str]:
    path = f"/sites/{seg(site_name)}/entities/{entity_path(entity_id)}/history"
    return Call("GET", path, lambda r: r.text, params=history_params(t_from, t_to, limit, "csv"))


EVENT_LIST: TypeAdapter[list[wire.EventMessage]] = TypeAdapter(list[wire.EventMessage])


def _events_call(
    site_name: str,
    start: float | str | None,
    end: float | str | None,
    types: list[str] | None,
    entity: str | None,
    zone: str | None,
    limit: int,
    fmt: str,
) -> tuple[str, dict[str, str]]:
    params = {"limit": str(limit), "format": fmt}
    for key, value in (("start", time_param(start)), ("end", time_param(end))):
        if value is not None:
            params[key] = value
    for key, given in (("type", ",".join(types or ())), ("entity", entity), ("zone", zone)):
        if given:
            params[key] = given
    return f"/sites/{seg(site_name)}/events", params


def events(
    site_name: str,
    start: float | str | None = None,
    end: float | str | None = None,
    types: list[str] | None = None,
    entity: str | None = None,
    zone: str | None = None,
    limit: int = 1000,
) -> Call[list[wire.EventMessage]]:
    path, params = _events_call(site_name, start, end, types, entity, zone, limit, "json")
    return Call("GET", path, lambda r: EVENT_LIST.validate_json(r.content), params=params)


def events_csv(
    site_name: str,
    start: float | str | None = None,
    end: float | str | None = None,
    types: list[str] | None = None,
    entity: str | None = None,
    zone: str | None = None,
    limit: int = 1000,
) -> Call[str]:
    path, params = _events_call(site_name, start, end, types, entity, zone, limit, "csv")
    return Call("GET", path, lambda r: r.text, params=params)


def zones(site_name: str) -> Call[ZoneCollection]:
    """``GET /sites/{site}/zones``: the zones as GeoJSON, with who is inside."""
    return Call("GET", f"/sites/{seg(site_name)}/zones", _model(ZoneCollection))


def particles(
    site_name: str, entity_id: str, max_n: int = 500, estimator: str | None = None
) -> Call[Particles]:
    params = {"max": str(max_n)} | ({"estimator": estimator} if estimator else {})
    path = f"/sites/{seg(site_name)}/entities/{entity_path(entity_id)}/particles"
    return Call("GET", path, _model(Particles), params=params)


def robot_tags(site_name: str, robot_id: str) -> Call[list[wire.PoseMessage]]:
    return Call("GET", f"/sites/{seg(site_name)}/robots/{seg(robot_id)}/tags", _poses)


def robot_tag(site_name: str, robot_id: str, epc: str) -> Call[wire.PoseMessage]:
    path = f"/sites/{seg(site_name)}/robots/{seg(robot_id)}/tags/{seg(epc)}"
    return Call("GET", path, _model(wire.PoseMessage))


def post_reads(
    site_name: str, rounds: wire.ReadRound | list[wire.ReadRound]
) -> Call[ReadsAccepted]:
    return Call(
        "POST",
        f"/sites/{seg(site_name)}/reads",
        _model(ReadsAccepted),
        content=reads_body(rounds),
    )


def _action(
    site_name: str, entity_id: str, action: str, estimator: str | None, body: bytes | None
) -> Call[list[wire.PoseMessage]]:
    path = f"/sites/{seg(site_name)}/entities/{entity_path(entity_id)}/{action}"
    params = {"estimator": estimator} if estimator else {}
    return Call("POST", path, _poses, params=params, content=body)


def initial_pose(
    site_name: str,
    entity_id: str,
    pose_: InitialPose,
    estimator: str | None = None,
) -> Call[list[wire.PoseMessage]]:
    return _action(site_name, entity_id, "initial_pose", estimator, _json_body(pose_))


def relocalise(
    site_name: str, entity_id: str, estimator: str | None = None
) -> Call[list[wire.PoseMessage]]:
    return _action(site_name, entity_id, "relocalise", estimator, None)


def reset(
    site_name: str, entity_id: str, estimator: str | None = None
) -> Call[list[wire.PoseMessage]]:
    return _action(site_name, entity_id, "reset", estimator, None)
