"""The Zenoh configurations every session of the project opens with: the service's bus, the
emulators, the LLRP bridge, the clients and the Python router standing in for ``zenohd``.

Facts of zenoh-python it follows: configuration through ``insert_json5`` only (values are
JSON5 strings), multicast scouting off and explicit endpoints (never a bare ``zenoh.Config()``);
a session with connect endpoints waits for them (``timeout_ms: -1``, no exit on failure) and
retries every 200 ms to 1 s, so it may start before its peer and survives the peer restarting.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the emulators connect unless told otherwise: the service's default listen endpoint."""


def explicit_endpoints(
    conf: zenoh.Config, *, mode: str, listen: Sequence[str], connect: Sequence[str]
) -> zenoh.Config:
    """Set ``mode``, multicast scouting off and exactly these endpoints on ``conf``.

    Connect endpoints, when there are any, are waited for and retried (200 ms to 1 s).
    """
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if connect:
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
        conf.insert_json5("connect/retry", '{"period_init_ms": 200, "period_max_ms": 1000}')
    return conf


def session_config(
    *,
    mode: str = "peer",
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    json5: str | None = None,
) -> zenoh.Config:
    """A file or inline JSON5 if given (taken as written; a bad one raises ``zenoh.ZError``),
    else :func:`explicit_endpoints` with ``listen`` and ``connect``. The service's bus uses it."""
    if config_file is not None:
        return zenoh.Config.from_file(str(config_file))
    if json5 is not None:
        return zenoh.Config.from_json5(json5)
    return explicit_endpoints(zenoh.Config(), mode=mode, listen=listen or [], connect=connect or [])


def config_from_file(path: str | Path) -> zenoh.Config:
    """Zenoh JSON5 ``path`` as written; ``ValueError`` names the file it cannot read or parse."""
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh config {path}: {exc}") from exc


def client_config(
    connect: Sequence[str],
    *,
    mode: str = "client",
    listen: Sequence[str] | None = None,
    config_file: str | Path | None = None,
) -> zenoh.Config:
    """A session that connects to ``connect`` (waiting and retrying forever) and listens on
    ``listen`` (nowhere by default): the emulators, the bridge and the evaluation client.

    ``config_file`` (Zenoh JSON5, e.g. with TLS and user/password, docs/deployment.md) is
    taken as written instead (:func:`config_from_file`).
    """
    if config_file is not None:
        return config_from_file(config_file)
    return session_config(mode=mode, listen=listen, connect=connect)


def router_config(listen: Sequence[str], config_file: str | Path | None = None) -> zenoh.Config:
    """Router-mode config listening on ``listen`` only, connecting nowhere, scouting off.

    ``config_file`` (e.g. ``docker/zenoh-router.json5``) is the starting point when given;
    mode, scouting and endpoints are then forced as above.
    """
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    return explicit_endpoints(conf, mode="router", listen=listen, connect=[])


def source_info(session: zenoh.Session, sn: int) -> zenoh.SourceInfo:
    """What a query of ``session`` names as its source (``source_info``): the session's id and
    ``sn``. The service's queryable serves queries in turn by the source they name and limits
    each source's rate (``rfidloc.service.bus``); a query without one shares one lane with
    every other such query."""
    querier = session.declare_querier("rfid/v1/*/poses/**")  # only for its EntityGlobalId
    try:
        return zenoh.SourceInfo(querier.id, sn)
    finally:
        querier.undeclare()
