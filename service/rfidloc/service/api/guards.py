"""ASGI middleware that refuses a request before any route (or body) is read.

- :class:`RequestGuard`: the ``Host`` header must be one this service answers to
  (``allowed_hosts``; by default only the loopback names while it listens on loopback, so a
  DNS-rebinding page cannot reach it), and a browser's ``Origin`` on the WebSocket and on
  every state-changing request (not GET, HEAD, OPTIONS) must be this service's own or one of
  ``cors_origins``. Requests without ``Origin`` (curl, the Python client, readers) pass: a
  browser always sends it on a cross-site POST and on a WebSocket handshake.

- :class:`WriteGate`: every state-changing request under ``/api/v1`` needs the write token
  (when one is set) before its body is read, so an unauthenticated client cannot make the
  service read, buffer or parse a large or deeply nested body (the routes check again).

Refusals answer a JSON ``Problem`` (HTTP) or close the handshake (an HTTP 403) and are
counted in ``rfidloc_requests_refused_total{reason}``.
"""

from __future__ import annotations

import json
from fnmatch import fnmatchcase
from urllib.parse import urlsplit

from starlette.routing import Match, Router
from starlette.types import ASGIApp, Receive, Scope, Send

from rfidloc.service.api.deps import bearer, write_refusal
from rfidloc.service.metrics import Metrics
from rfidloc.service.settings import ServiceSettings, is_loopback

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_ROUTABLE = ("DELETE", "GET", "HEAD", "PATCH", "POST", "PUT")


def routed_methods(router: Router, scope: Scope) -> list[str]:
    """The methods some route of ``router`` answers on ``scope``'s path, sorted (the
    ``Allow`` of a 405)."""
    return [
        method
        for method in _ROUTABLE
        if any(r.matches({**scope, "method": method})[0] == Match.FULL for r in router.routes)
    ]


def header(scope: Scope, name: bytes) -> str | None:
    """The first value of header ``name`` (lower case), decoded as Latin-1."""
    for key, value in scope.get("headers", ()):
        if key == name:
            return bytes(value).decode("latin-1")
    return None


async def refuse(scope: Scope, send: Send, status: int, detail: str, **headers: str) -> None:
    """Answer ``status`` with a ``Problem`` body, or close a WebSocket handshake (HTTP 403)."""
    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
        return
    body = json.dumps({"detail": detail}).encode()
    extra = [(k.lower().replace("_", "-").encode(), v.encode()) for k, v in headers.items()]
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                *extra,
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class RequestGuard:
    """Refuse a foreign ``Host`` (400) and a foreign browser ``Origin`` (403); see the module."""

    def __init__(self, app: ASGIApp, settings: ServiceSettings, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics
        self.hosts = [h.lower() for h in settings.allowed_hosts]
        self.loopback_only = not self.hosts and is_loopback(settings.host)
        self.origins = {o.lower().rstrip("/") for o in settings.cors_origins}

    def host_allowed(self, host: str | None) -> bool:
        """Whether a request naming ``host`` (the ``Host`` header) is answered."""
        if not self.hosts and not self.loopback_only:
            return True
        try:
            name = urlsplit(f"//{host}").hostname if host else None
        except ValueError:  # e.g. an unclosed IPv6 bracket
            return False
        if name is None:
            return False
        if self.loopback_only:
            return is_loopback(name)
        return any(fnmatchcase(name, pattern) for pattern in self.hosts)

    def origin_allowed(self, origin: str, host: str | None) -> bool:
        """This service's own origin (scheme-less match on the ``Host``), or a listed one."""
        origin = origin.lower().rstrip("/")
        if origin in self.origins:
            return True
        parts = urlsplit(origin)
        return bool(parts.scheme in ("http", "https") and host and parts.netloc == host.lower())

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        hosts: list[str | None] = [
            bytes(v).decode("latin-1") for k, v in scope.get("headers", ()) if k == b"host"
        ]
        host = hosts[0] if hosts else None
        if not all(self.host_allowed(h) for h in (hosts or [None])):
            self.metrics.refused.labels(reason="host").inc()
            await refuse(
                scope,
                send,
                400,
                f"Host {host!r} is not a name this service answers to (RFIDLOC_ALLOWED_HOSTS)",
            )
            return
        origin = header(scope, b"origin")
        guarded = scope["type"] == "websocket" or scope.get("method") not in SAFE_METHODS
        if guarded and origin is not None and not self.origin_allowed(origin, host):
            self.metrics.refused.labels(reason="origin").inc()
            await refuse(
                scope,
                send,
                403,
                f"Origin {origin!r} may not change state or open the WebSocket here "
                "(RFIDLOC_CORS_ORIGINS lists the other origins allowed)",
            )
            return
        await self.app(scope, receive, send)


class WriteGate:
    """401 for a state-changing ``/api/v1`` request without the write token, unread (a
    method the path does not have is left to the router's 405)."""

    def __init__(
        self,
        app: ASGIApp,
        settings: ServiceSettings,
        metrics: Metrics,
        prefix: str,
        router: Router,
    ) -> None:
        self.app = app
        self.settings = settings
        self.metrics = metrics
        self.prefix = prefix + "/"
        self.router = router

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] == "http"
            and scope.get("method") not in SAFE_METHODS
            and str(scope.get("path", "")).startswith(self.prefix)
        ):
            refusal = write_refusal(bearer(header(scope, b"authorization")), self.settings)
            # a method no route of the path answers goes on to its 405, token or not
            if refusal is not None and scope["method"] in routed_methods(self.router, scope):
                self.metrics.refused.labels(reason="unauthorised").inc()
                await refuse(scope, send, 401, refusal, WWW_Authenticate="Bearer")
                return
        await self.app(scope, receive, send)
