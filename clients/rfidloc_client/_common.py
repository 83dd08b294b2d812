"""What the sync and async REST clients share: endpoint resolution, paths, errors, decoding."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar
from urllib.parse import quote

import httpx
from pydantic import BaseModel, TypeAdapter

from rfidloc import wire

if TYPE_CHECKING:  # the site document loads the estimation core: only where it is used
    from rfidloc.sites import Site

DEFAULT_URL = "http://127.0.0.1:8000"
URL_ENV = "RFIDLOC_URL"
TOKEN_ENV = "RFIDLOC_API_TOKEN"
API_PREFIX = "/api/v1"

M = TypeVar("M", bound=BaseModel)

POSE_LIST: TypeAdapter[list[wire.PoseMessage]] = TypeAdapter(list[wire.PoseMessage])


class ApiError(RuntimeError):
    """A non-2xx answer of the service; ``status`` is the HTTP code, ``detail`` its body."""

    def __init__(self, status: int, detail: Any, method: str, url: str) -> None:
        super().__init__(f"{method} {url} -> {status}: {detail}")
        self.status = status
        self.detail = detail


@dataclass(frozen=True)
class Endpoint:
    """Where the service is and how to authenticate (explicit arguments beat the environment)."""

    base_url: str
    token: str | None

    @classmethod
    def resolve(cls, url: str | None = None, token: str | None = None) -> Endpoint:
        """``url``/``token`` or ``RFIDLOC_URL``/``RFIDLOC_API_TOKEN`` or the local default."""
        base = (url or os.environ.get(URL_ENV) or DEFAULT_URL).rstrip("/")
        if base.endswith(API_PREFIX):
            base = base[: -len(API_PREFIX)]
        return cls(base, token if token is not None else os.environ.get(TOKEN_ENV) or None)

    @property
    def api(self) -> str:
        """The REST root, ``{base_url}/api/v1``."""
        return self.base_url + API_PREFIX

    def headers(self) -> dict[str, str]:
        """The Authorization header when a token is set."""
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def ws_url(
        self,
        site: str | None = None,
        entities: list[str] | None = None,
        kinds: list[str] | None = None,
    ) -> str:
        """The WebSocket URL ``ws(s)://.../api/v1/ws`` with its filter query."""
        scheme = "wss" if self.base_url.startswith("https") else "ws"
        root = scheme + self.base_url[self.base_url.index(":") :] + API_PREFIX + "/ws"
        params = httpx.QueryParams(
            {
                k: v
                for k, v in {
                    "site": site or "",
                    "entities": ",".join(entities or []),
                    "kinds": ",".join(kinds or []),
                }.items()
                if v
            }
        )
        return f"{root}?{params}" if params else root


#: MQTT's registered port, for a broker given without one
MQTT_PORT = 1883


def host_port(text: str, default_port: int | None = None) -> tuple[str, int] | None:
    """``HOST:PORT`` (``[v6]:PORT``), or a bare ``HOST`` with ``default_port``; None when it
    is neither (no host, a port that is no number, no port and no default)."""
    name, sep, tail = text.rpartition(":")
    if sep and not (text.count(":") > 1 and not text.startswith("[")):  # not a bare IPv6
        return (name.strip("[]"), int(tail)) if name and tail.isdigit() else None
    if not text or default_port is None:
        return None
    return text.strip("[]"), default_port


def seg(value: str) -> str:
    """One URL path segment (slashes escaped)."""
    return quote(value, safe="")


def entity_path(entity_id: str) -> str:
    """Path of an entity; tag ids ``{robot}/tags/{epc}`` keep their slashes."""
    return "/".join(seg(part) for part in entity_id.split("/"))


def check(response: httpx.Response) -> httpx.Response:
    """Raise :class:`ApiError` on a non-2xx response."""
    if response.is_success:
        return response
    try:
        detail: Any = response.json().get("detail", response.text)
    except ValueError:
        detail = response.text
    raise ApiError(response.status_code, detail, response.request.method, str(response.url))


def site_document(site: Site | dict[str, Any] | str | Path) -> Site:
    """A validated site: a model, a dict, or a YAML/JSON file path."""
    from rfidloc.sites import Site, load_site

    if isinstance(site, Site):
        return site
    if isinstance(site, dict):
        return Site.model_validate(site)
    return load_site(site)


def reads_body(rounds: wire.ReadRound | list[wire.ReadRound]) -> bytes:
    """The wire-contract JSON of one round or a sweep (batch)."""
    return wire.encode(rounds)


def time_param(value: float | str | None) -> str | None:
    """``from``/``to`` query value: unix seconds or an ISO 8601 string."""
    if value is None:
        return None
    return repr(float(value)) if isinstance(value, int | float) else str(value)


def history_params(
    t_from: float | str | None, t_to: float | str | None, limit: int, fmt: str
) -> dict[str, str]:
    """Query of the history endpoint."""
    params = {"limit": str(limit), "format": fmt}
    if (f := time_param(t_from)) is not None:
        params["from"] = f
    if (t := time_param(t_to)) is not None:
        params["to"] = t
    return params
