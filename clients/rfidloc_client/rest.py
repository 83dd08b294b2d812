"""Typed REST clients of the rfidloc service: :class:`RfidlocClient` and its async twin.

Both execute the endpoint definitions of :mod:`rfidloc_client.calls` and return the
service's own pydantic models. Non-2xx answers raise :class:`rfidloc_client.ApiError`.

>>> with RfidlocClient("http://127.0.0.1:8000") as api:   # doctest: +SKIP
...     for pose in api.poses("warehouse"):
...         print(pose.entity_id, pose.x, pose.y, pose.status)
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Self, TypeVar

import httpx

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
from rfidloc_client import calls
from rfidloc_client._common import ApiError, Endpoint, check

if TYPE_CHECKING:
    from rfidloc.sites import Site

T = TypeVar("T")

DEFAULT_TIMEOUT_S = 10.0


def _finish(call: calls.Call[T], response: httpx.Response) -> T:
    if response.status_code in call.ok_statuses:
        return call.parse(response)
    return call.parse(check(response))


def _request_kwargs(call: calls.Call[Any]) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"params": call.params}
    if call.content is not None:
        kwargs["content"] = call.content
        kwargs["headers"] = {"Content-Type": "application/json"}
    return kwargs


class RfidlocClient:
    """Blocking client. ``url``/``token`` default to ``RFIDLOC_URL``/``RFIDLOC_API_TOKEN``."""

    def __init__(
        self,
        url: str | None = None,
        token: str | None = None,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.endpoint = Endpoint.resolve(url, token)
        self._http = httpx.Client(
            base_url=self.endpoint.api,
            headers=self.endpoint.headers(),
            timeout=timeout_s,
            transport=transport,
        )

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def run(self, call: calls.Call[T]) -> T:
        """Execute one endpoint call."""
        response = self._http.request(call.method, call.path, **_request_kwargs(call))
        return _finish(call, response)

    def health(self) -> Health:
        """``GET /health``."""
        return self.run(calls.health())

    def ready(self) -> Ready:
        """``GET /ready`` (503 is returned as ``ready=False``, not raised)."""
        return self.run(calls.ready())

    def sites(self) -> SiteList:
        """``GET /sites``."""
        return self.run(calls.sites())

    def site(self, name: str) -> Site:
        """``GET /sites/{name}``: the site document."""
        return self.run(calls.site(name))

    def put_site(self, doc: Site | dict[str, Any] | str | Path) -> SitePut:
        """``PUT /sites/{name}`` from a model, a dict or a YAML/JSON file (validated first)."""
        return self.run(calls.put_site(doc))

    def delete_site(self, name: str) -> None:
        """``DELETE /sites/{name}``."""
        self.run(calls.delete_site(name))

    def close_site(self, name: str) -> SiteClosed:
        """``POST /sites/{name}/close``: close every open period and sweep (a replay's end)."""
        return self.run(calls.close_site(name))

    def entities(self, site: str) -> EntityList:
        """``GET /sites/{site}/entities``."""
        return self.run(calls.entities(site))

    def poses(self, site: str, kinds: list[str] | None = None) -> list[wire.PoseMessage]:
        """``GET /sites/{site}/poses``: latest pose of every entity (optionally by kind)."""
        return self.run(calls.poses(site, kinds))

    def pose(self, site: str, entity_id: str) -> wire.PoseMessage:
        """``GET /sites/{site}/entities/{entity}/pose``."""
        return self.run(calls.pose(site, entity_id))

    def history(
        self,
        site: str,
        entity_id: str,
        t_from: float | str | None = None,
        t_to: float | str | None = None,
        limit: int = 1000,
    ) -> list[wire.PoseMessage]:
        """Stored poses, oldest first; times are unix seconds or ISO 8601."""
        return self.run(calls.history(site, entity_id, t_from, t_to, limit))

    def history_csv(
        self,
        site: str,
        entity_id: str,
        t_from: float | str | None = None,
        t_to: float | str | None = None,
        limit: int = 1000,
    ) -> str:
        """The same history as CSV text (the service's columns)."""
        return self.run(calls.history_csv(site, entity_id, t_from, t_to, limit))

    def events(
        self,
        site: str,
        start: float | str | None = None,
        end: float | str | None = None,
        types: list[str] | None = None,
        entity: str | None = None,
        zone: str | None = None,
        limit: int = 1000,
    ) -> list[wire.EventMessage]:
        """``GET /sites/{site}/events``: zone and entity events with ``t`` in [start, end]
        (unix seconds or ISO 8601), oldest first, the newest ``limit``."""
        return self.run(calls.events(site, start, end, types, entity, zone, limit))

    def events_csv(
        self,
        site: str,
        start: float | str | None = None,
        end: float | str | None = None,
        types: list[str] | None = None,
        entity: str | None = None,
        zone: str | None = None,
        limit: int = 1000,
    ) -> str:
        """The same events as CSV text (the service's columns)."""
        return self.run(calls.events_csv(site, start, end, types, entity, zone, limit))

    def zones(self, site: str) -> ZoneCollection:
        """``GET /sites/{site}/zones``: the zones as GeoJSON, with who is inside each."""
        return self.run(calls.zones(site))

    def particles(
        self, site: str, entity_id: str, max_n: int = 500, estimator: str | None = None
    ) -> Particles:
        """A particle filter's particles, downsampled to at most ``max_n``."""
        return self.run(calls.particles(site, entity_id, max_n, estimator))

    def robot_tags(self, site: str, robot_id: str) -> list[wire.PoseMessage]:
        """Latest estimates of the tags a robot tracks (robot frame)."""
        return self.run(calls.robot_tags(site, robot_id))

    def robot_tag(self, site: str, robot_id: str, epc: str) -> wire.PoseMessage:
        """Latest estimate of one tag relative to a robot."""
        return self.run(calls.robot_tag(site, robot_id, epc))

    def post_reads(self, site: str, rounds: wire.ReadRound | list[wire.ReadRound]) -> ReadsAccepted:
        """``POST /sites/{site}/reads``: one round or one sweep, for readers without Zenoh."""
        return self.run(calls.post_reads(site, rounds))

    def initial_pose(
        self,
        site: str,
        entity_id: str,
        pose: InitialPose,
        estimator: str | None = None,
    ) -> list[wire.PoseMessage]:
        """Restart an estimator around a known pose."""
        return self.run(calls.initial_pose(site, entity_id, pose, estimator))

    def relocalise(
        self, site: str, entity_id: str, estimator: str | None = None
    ) -> list[wire.PoseMessage]:
        """Global relocalisation."""
        return self.run(calls.relocalise(site, entity_id, estimator))

    def reset(
        self, site: str, entity_id: str, estimator: str | None = None
    ) -> list[wire.PoseMessage]:
        """Restart an estimator from its configured prior."""
        return self.run(calls.reset(site, entity_id, estimator))


class AsyncRfidlocClient:
    """Asyncio client with the same methods as :class:`RfidlocClient`, awaitable."""

    def __init__(
        self,
        url: str | None = None,
        token: str | None = None,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.endpoint = Endpoint.resolve(url, token)
        self._http = httpx.AsyncClient(
            base_url=self.endpoint.api,
            headers=self.endpoint.headers(),
            timeout=timeout_s,
            transport=transport,
        )

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close the connection pool."""
        await self._http.aclose()

    async def run(self, call: calls.Call[T]) -> T:
        """Execute one endpoint call."""
        response = await self._http.request(call.method, call.path, **_request_kwargs(call))
        return _finish(call, response)

    async def health(self) -> Health:
        return await self.run(calls.health())

    async def ready(self) -> Ready:
        return await self.run(calls.ready())

    async def sites(self) -> SiteList:
        return await self.run(calls.sites())

    async def site(self, name: str) -> Site:
        return await self.run(calls.site(name))

    async def put_site(self, doc: Site | dict[str, Any] | str | Path) -> SitePut:
        return await self.run(calls.put_site(doc))

    async def delete_site(self, name: str) -> None:
        await self.run(calls.delete_site(name))

    async def close_site(self, name: str) -> SiteClosed:
        return await self.run(calls.close_site(name))

    async def entities(self, site: str) -> EntityList:
        return await self.run(calls.entities(site))

    async def poses(self, site: str, kinds: list[str] | None = None) -> list[wire.PoseMessage]:
        return await self.run(calls.poses(site, kinds))

    async def pose(self, site: str, entity_id: str) -> wire.PoseMessage:
        return await self.run(calls.pose(site, entity_id))

    async def history(
        self,
        site: str,
        entity_id: str,
        t_from: float | str | None = None,
        t_to: float | str | None = None,
        limit: int = 1000,
    ) -> list[wire.PoseMessage]:
        return await self.run(calls.history(site, entity_id, t_from, t_to, limit))

    async def history_csv(
        self,
        site: str,
        entity_id: str,
        t_from: float | str | None = None,
        t_to: float | str | None = None,
        limit: int = 1000,
    ) -> str:
        return await self.run(calls.history_csv(site, entity_id, t_from, t_to, limit))

    async def events(
        self,
        site: str,
        start: float | str | None = None,
        end: float | str | None = None,
        types: list[str] | None = None,
        entity: str | None = None,
        zone: str | None = None,
        limit: int = 1000,
    ) -> list[wire.EventMessage]:
        return await self.run(calls.events(site, start, end, types, entity, zone, limit))

    async def zones(self, site: str) -> ZoneCollection:
        """``GET /sites/{site}/zones``."""
        return await self.run(calls.zones(site))

    async def particles(
        self, site: str, entity_id: str, max_n: int = 500, estimator: str | None = None
    ) -> Particles:
        return await self.run(calls.particles(site, entity_id, max_n, estimator))

    async def robot_tags(self, site: str, robot_id: str) -> list[wire.PoseMessage]:
        return await self.run(calls.robot_tags(site, robot_id))

    async def robot_tag(self, site: str, robot_id: str, epc: str) -> wire.PoseMessage:
        return await self.run(calls.robot_tag(site, robot_id, epc))

    async def post_reads(
        self, site: str, rounds: wire.ReadRound | list[wire.ReadRound]
    ) -> ReadsAccepted:
        return await self.run(calls.post_reads(site, rounds))

    async def initial_pose(
        self,
        site: str,
        entity_id: str,
        pose: InitialPose,
        estimator: str | None = None,
    ) -> list[wire.PoseMessage]:
        return await self.run(calls.initial_pose(site, entity_id, pose, estimator))

    async def relocalise(
        self, site: str, entity_id: str, estimator: str | None = None
    ) -> list[wire.PoseMessage]:
        return await self.run(calls.relocalise(site, entity_id, estimator))

    async def reset(
        self, site: str, entity_id: str, estimator: str | None = None
    ) -> list[wire.PoseMessage]:
        return await self.run(calls.reset(site, entity_id, estimator))


__all__ = ["ApiError", "AsyncRfidlocClient", "RfidlocClient"]
