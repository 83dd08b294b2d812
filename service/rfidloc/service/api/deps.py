"""Shared dependencies: the service state, authentication, site and entity lookups."""

from __future__ import annotations

import hmac
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import APIKeyQuery, HTTPAuthorizationCredentials, HTTPBearer
from pydantic import SecretStr

from rfidloc.floorplan import FloorPlanImage
from rfidloc.service.bus import Bus
from rfidloc.service.engine import Engine, SiteRuntime
from rfidloc.service.events import Events
from rfidloc.service.keygenerations import GenerationsFile
from rfidloc.service.metrics import Metrics
from rfidloc.service.settings import ServiceSettings
from rfidloc.service.storage import Store


@dataclass
class ServiceState:
    """What the lifespan opens and the routes use."""

    settings: ServiceSettings
    metrics: Metrics
    store: Store | None = None
    engine: Engine | None = None
    bus: Bus | None = None
    events: Events | None = None
    #: the generations file read again while running (RFIDLOC_SOURCE_KEY_GENERATIONS_FILE)
    key_generations: GenerationsFile | None = None
    #: floor plan images of the site files loaded at start-up, by site
    floor_plans: dict[str, FloorPlanImage] = field(default_factory=dict)


# The dependencies are coroutines: they never block, and FastAPI runs a plain function
# dependency in its thread pool (a thread hop each, per request).
async def get_state(request: Request) -> ServiceState:
    return request.app.state.service  # type: ignore[no-any-return]


State = Annotated[ServiceState, Depends(get_state)]


async def get_engine(state: State) -> Engine:
    if state.engine is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "engine not running")
    return state.engine


EngineDep = Annotated[Engine, Depends(get_engine)]


def token_matches(given: str | None, expected: SecretStr | None) -> bool:
    """Constant-time comparison; the token is never logged. An empty token matches nothing."""
    if expected is None or not given:
        return False
    return hmac.compare_digest(given.encode(), expected.get_secret_value().encode())


def bearer(header: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header."""
    if not header:
        return None
    scheme, _, token = header.partition(" ")
    return token.strip() if scheme.lower() == "bearer" and token.strip() else None


_NEEDS_TOKEN = "{what} needs Authorization: Bearer <token>"


def _unauthorised(what: str) -> HTTPException:
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED,
        _NEEDS_TOKEN.format(what=what),
        headers={"WWW-Authenticate": "Bearer"},
    )


def write_refusal(token: str | None, settings: ServiceSettings) -> str | None:
    """Why a write with ``token`` is refused (None: allowed). Writes need the API token when
    ``RFIDLOC_API_TOKEN`` is set; the one rule behind REST writes (checked before the body is
    read, and again by the route) and the Zenoh-forwarded actions."""
    if settings.api_token is not None and not token_matches(token, settings.api_token):
        return _NEEDS_TOKEN.format(what="this write")
    return None


def check_write(token: str | None, settings: ServiceSettings) -> None:
    """401 unless :func:`write_refusal` allows ``token``."""
    if write_refusal(token, settings) is not None:
        raise _unauthorised("this write")


BEARER = HTTPBearer(
    auto_error=False,
    scheme_name="bearer",
    description="`Authorization: Bearer <token>`: RFIDLOC_API_TOKEN for writes (it reads too), "
    "RFIDLOC_READ_TOKEN for reads; needed only when the service has that token set",
)
QUERY_TOKEN = APIKeyQuery(
    name="token",
    auto_error=False,
    scheme_name="query_token",
    description="the read token as `?token=`, for clients that cannot set headers (browsers' "
    "WebSockets, the dashboard); reads only",
)
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]
QueryToken = Annotated[str | None, Depends(QUERY_TOKEN)]


async def require_write(state: State, creds: Credentials) -> None:
    check_write(creds.credentials.strip() if creds else None, state.settings)


def read_allowed(token: str | None, settings: ServiceSettings) -> bool:
    """Reads need the read token (or the API token) when ``RFIDLOC_READ_TOKEN`` is set."""
    if settings.read_token is None:
        return True
    return token_matches(token, settings.read_token) or token_matches(token, settings.api_token)


def check_read(token: str | None, settings: ServiceSettings) -> None:
    """401 unless :func:`read_allowed`; the one check behind REST reads and forwarded
    particle queries."""
    if not read_allowed(token, settings):
        raise _unauthorised("this read")


async def require_read(state: State, creds: Credentials, query_token: QueryToken) -> None:
    check_read((creds.credentials.strip() if creds else None) or query_token, state.settings)


def ws_read_allowed(websocket: WebSocket, settings: ServiceSettings) -> bool:
    token = bearer(websocket.headers.get("authorization")) or websocket.query_params.get("token")
    return read_allowed(token, settings)


Writer = Depends(require_write)
Reader = Depends(require_read)


async def get_site(site: str, engine: EngineDep) -> SiteRuntime:
    runtime = engine.site(site)
    if runtime is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"unknown site {site!r}")
    return runtime


SiteDep = Annotated[SiteRuntime, Depends(get_site)]
