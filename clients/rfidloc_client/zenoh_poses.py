"""Poses straight from the Zenoh bus: subscribe to ``rfid/v1/{site}/poses/**``, query the latest.

Follows the project's Zenoh rules: multicast scouting off,
explicit endpoints (never a bare ``zenoh.Config()``), callbacks only hand the sample to a
queue, and everything declared is undeclared before the session closes (in ``finally``).

:meth:`ZenohPoses.latest` takes a reply only from a service session it trusts (Zenoh's
``replier_id`` of the reply): one the caller names (``trusted``: e.g. ``zenoh_id`` from the
service's ``/api/v1/ready``), else one holding the liveliness token
``rfid/v1/{site}/alive/service/{instance}/{zid}`` of the pose's site. On the open bus any
process may declare such a token too, so a token proves nothing there.

Given the deployment's bus key (``bus_key``: the service's ``RFIDLOC_BUS_KEY``), the client
trusts what verifies instead (:mod:`rfidloc.busauth`): :meth:`ZenohPoses.latest`
stamps its query (the service answers it in a lane of its own, whatever unauthenticated
queriers do) and takes only replies signed for that query, :meth:`ZenohPoses.subscribe`
only poses signed at most 30 s ago and newer than the last one on their key; the others are
counted in ``refused``. Without a key, the open bus trusts every process that reaches it;
the secure router's access control keeps other processes from answering at all
(docs/deployment.md).

>>> with ZenohPoses(connect=["tcp/127.0.0.1:7447"]) as bus:     # doctest: +SKIP
...     latest = bus.latest("warehouse")                        # the service's queryable
...     for pose in bus.subscribe("warehouse", timeout_s=5):   # live
...         print(pose.entity_id, pose.x, pose.y)
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import Any, Literal, Self

import zenoh

from rfidloc import wire, zenoh_config
from rfidloc.busauth import BusAuth, Freshness
from rfidloc.busauth import bus_key as _bus_key

log = logging.getLogger(__name__)

Mode = Literal["client", "peer"]


def client_config(
    connect: list[str], *, mode: Mode = "client", listen: list[str] | None = None
) -> zenoh.Config:
    """A Zenoh config that only talks to ``connect`` (waits for it; scouting off).

    :func:`rfidloc.zenoh_config.client_config`, refusing an empty ``connect`` (``ValueError``).
    """
    if not connect:
        raise ValueError("connect: give at least one endpoint, e.g. tcp/127.0.0.1:7447")
    return zenoh_config.client_config(connect, mode=mode, listen=listen)


def poses_selector(site: str = "*", entity: str = "**") -> str:
    """``rfid/v1/{site}/poses/{entity}``; ``entity`` may be ``r1/tags/*`` or ``**``."""
    return f"{wire.PREFIX}/{site}/poses/{entity}"


class ZenohPoses:
    """One Zenoh session for reading poses; use as a context manager (closes cleanly)."""

    def __init__(
        self,
        connect: list[str] | None = None,
        *,
        mode: Mode = "client",
        config: zenoh.Config | None = None,
        queue_max: int = 10_000,
        bus_key: str | None = None,
        name: str = "consumer",
    ) -> None:
        """``bus_key``: the deployment's ``RFIDLOC_BUS_KEY`` (then only what verifies is
        taken); ``name``: what this client's stamped queries say it is (its lane)."""
        self._auth = None if not bus_key else BusAuth(_bus_key(bus_key), name)
        self._config = config if config is not None else client_config(connect or [], mode=mode)
        self._queue_max = queue_max
        self._session: zenoh.Session | None = None
        self._subscribers: list[Any] = []
        self.dropped = 0
        self.invalid = 0
        self.refused = 0
        """Pose query replies refused (not from a trusted session, or not verifying with the
        bus key: :meth:`latest`) and live poses refused (not verifying, or replayed:
        :meth:`subscribe`)."""
        self._source: zenoh.SourceInfo | None = None
        self._sn = 0

    def open(self) -> Self:
        """Open the session (idempotent)."""
        if self._session is None:
            self._session = zenoh.open(self._config)
        return self

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare every subscriber, then close the session. Safe to call twice."""
        subs, self._subscribers = self._subscribers, []
        for sub in subs:
            try:
                sub.undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        session, self._session = self._session, None
        self._source = None
        if session is not None:
            session.close()

    def _require(self) -> zenoh.Session:
        if self._session is None:
            self.open()
        assert self._session is not None
        return self._session

    def _decode(self, payload: bytes) -> wire.PoseMessage | None:
        try:
            return wire.decode_pose(payload)
        except wire.WireError:
            self.invalid += 1
            return None

    def service_sessions(
        self, site: str = "*", instances: Iterable[str] | None = None, *, timeout_s: float = 2.0
    ) -> dict[str, set[str]]:
        """``{site: Zenoh ids}`` of the sessions that hold a site's service token
        ``rfid/v1/{site}/alive/service/{instance}/{zid}`` (of ``instances`` if given; the
        instances of a sharded deployment each hold their own)."""
        names = None if instances is None else set(instances)
        out: dict[str, set[str]] = {}
        replies = (
            self._require()
            .liveliness()
            .get(f"{wire.PREFIX}/{site}/alive/service/*/*", timeout=timeout_s)
        )
        for reply in replies:
            if reply.ok is None:
                continue
            parsed = wire.parse_alive_service_id(str(reply.ok.key_expr))
            if parsed is not None and (names is None or parsed[1] in names):
                out.setdefault(parsed[0], set()).add(parsed[2])
        return out

    def latest(
        self,
        site: str = "*",
        entity: str = "**",
        *,
        timeout_s: float = 2.0,
        trusted: Iterable[str] | None = None,
        instances: Iterable[str] | None = None,
    ) -> list[wire.PoseMessage]:
        """Query the service's poses queryable: the latest pose of every matching entity.

        With the bus key, a reply counts only if it is signed for this query (and, if
        ``trusted`` is given, comes from one of those sessions). Without it, a reply counts
        only if the session that sent it (``replier_id``) is in ``trusted`` (Zenoh ids), or,
        without ``trusted``, holds the service token of the pose's site
        (:meth:`service_sessions`, of ``instances`` if given). The others are counted in
        :attr:`refused`. Of several trusted replies for one key the newest pose is kept."""
        session = self._require()
        auth = self._auth
        anyone = None if trusted is None else {str(z) for z in trusted}
        owners = (
            self.service_sessions(site, instances, timeout_s=timeout_s)
            if anyone is None and auth is None
            else {}
        )
        if self._source is None:
            self._source = zenoh_config.source_info(session, 0)
        self._sn += 1
        selector = str(zenoh.KeyExpr.autocanonize(poses_selector(site, entity)))
        nonce, stamp = ("", None) if auth is None else auth.sign_query(selector)
        replies = session.get(
            selector,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,  # a rogue's reply must not hide ours
            timeout=timeout_s,
            source_info=zenoh.SourceInfo(self._source.source_id, self._sn),
            attachment=stamp,
        )
        newest: dict[str, wire.PoseMessage] = {}
        for reply in replies:
            ok = reply.ok
            if ok is None:
                continue
            replier = reply.replier_id
            zid = None if replier is None else str(replier.zid)
            key = str(ok.key_expr)
            parts = key.split("/")
            site_of_key = parts[2] if len(parts) > 4 else ""
            payload = ok.payload.to_bytes()
            if auth is not None:
                extra = ok.attachment
                good = auth.verify_pose_reply(
                    nonce, key, payload, None if extra is None else extra.to_bytes()
                ) and (anyone is None or zid in anyone)
            else:
                allowed = anyone if anyone is not None else owners.get(site_of_key, set())
                good = zid is not None and zid in allowed
            if not good:
                self.refused += 1
                continue
            pose = self._decode(payload)
            if pose is None:
                continue
            if pose.site != site_of_key:
                self.refused += 1
                continue
            held = newest.get(key)
            if held is None or held.t_update < pose.t_update:
                newest[key] = pose
        return list(newest.values())

    def subscribe(
        self, site: str = "*", entity: str = "**", *, timeout_s: float | None = None
    ) -> Iterator[wire.PoseMessage]:
        """Live poses; the iterator ends after ``timeout_s`` without one (None: never)."""
        samples: queue.Queue[bytes] = queue.Queue(self._queue_max)
        auth = self._auth
        fresh = Freshness(auth.max_skew_s if auth else 0.0)  # per subscription: each sees all

        def on_sample(sample: zenoh.Sample) -> None:  # a Zenoh thread: hand on, never block
            if sample.kind != zenoh.SampleKind.PUT:
                return
            payload = sample.payload.to_bytes()
            if auth is not None:
                key, extra = str(sample.key_expr), sample.attachment
                t = auth.pose_time(key, payload, None if extra is None else extra.to_bytes())
                if t is None or not fresh.take(key, t):
                    self.refused += 1
                    return
            try:
                samples.put_nowait(payload)
            except queue.Full:
                self.dropped += 1

        sub = self._require().declare_subscriber(poses_selector(site, entity), on_sample)
        self._subscribers.append(sub)
        try:
            while True:
                try:
                    payload = samples.get(timeout=timeout_s)
                except queue.Empty:
                    return
                pose = self._decode(payload)
                if pose is not None:
                    yield pose
        finally:
            if sub in self._subscribers:
                self._subscribers.remove(sub)
                sub.undeclare()


__all__ = ["ZenohPoses", "client_config", "poses_selector"]
