"""Service settings (pydantic-settings, environment prefix ``RFIDLOC_``).

Defaults are the embedded case: Zenoh peer listening on tcp/127.0.0.1:7447 with multicast
scouting off, HTTP on 127.0.0.1:8000, SQLite under ./var/. List-valued settings are JSON in
the environment, e.g. ``RFIDLOC_ZENOH_LISTEN='["tcp/127.0.0.1:7448"]'``.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Any, Self
from urllib.parse import urlsplit

from pydantic import (
    Field,
    SecretStr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from rfidloc import wire
from rfidloc.busauth import is_source_key, parse_generations, read_generations_file
from rfidloc.service.engine import EngineSettings


class ServiceSettings(BaseSettings, EngineSettings):
    """Everything ``rfidloc serve`` can be told: the engine's settings
    (:class:`EngineSettings`, inherited) and the HTTP, Zenoh and API ones."""

    model_config = SettingsConfigDict(env_prefix="RFIDLOC_", extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    db_path: Path = Path("var/rfidloc.sqlite3")
    instance: str = Field("rfidloc", pattern=wire.ID_PATTERN, description="liveliness id")
    site_files: list[Path] = Field(default_factory=list, description="site YAMLs to load")

    zenoh_enabled: bool = True
    zenoh_mode: str = "peer"
    zenoh_listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_config: Path | None = Field(None, description="Zenoh JSON5 config file (wins)")
    zenoh_json5: str | None = Field(None, description="inline Zenoh JSON5 config (wins too)")
    zenoh_shared_memory: bool = Field(
        False,
        description="let peers on this host hand payloads over in Zenoh shared memory (their "
        "16 MiB pool stays mapped here after they leave: +16 MiB RSS per peer session seen); "
        "only for the configuration built from the other zenoh_* settings",
    )
    zenoh_query_rate_per_s: float = Field(
        20.0,
        ge=0,
        description="pose queries a second one lane may have answered (a bus-key holder, an "
        "admitted source its queries name, or the shared lane of the others), bursts of twice "
        "that; the excess is dropped unanswered, counted rate_limited (0: off)",
    )

    blas_threads: int = Field(
        1,
        ge=0,
        description="threads OpenBLAS (NumPy's and SciPy's linear algebra) may use, set with "
        "threadpoolctl when the service starts: the estimators' matrices (2x2, 3x3) are too "
        "small for a pool to share out, so its threads only compete with the estimators' "
        "(docs/performance.md, BLAS threads); "
        "0: leave the library's own (OPENBLAS_NUM_THREADS, else one thread a core)",
    )

    api_token: SecretStr | None = Field(None, description="bearer token for every write")
    read_token: SecretStr | None = Field(None, description="bearer token for reads and the WS")
    bus_key: SecretStr | None = Field(
        None,
        description="pre-shared key (at least 16 characters) with which the service signs "
        "the poses it publishes and its answers to pose queries, and checks those it mirrors; "
        "give it to the consumers that verify poses (ZenohPoses(bus_key=...)); unset: derived "
        "from the two tokens (the instances alone can verify), or none (nothing signed)",
    )
    require_signed_inputs: bool = Field(
        False,
        description="take only reads, odometry and ROS 2 inputs from the bus signed with "
        "their source's key (HKDF of RFIDLOC_BUS_KEY, required then, per reader and robot: "
        "rfidloc keys derive); the emulators, bridges and replay sign when they have "
        "RFIDLOC_SOURCE_KEY or RFIDLOC_BUS_KEY; the others are dropped, counted "
        "unauthenticated, or wrong_signer when signed for another source, on their channel",
    )
    source_key_generations: Annotated[dict[str, int], NoDecode] = Field(
        default_factory=dict,
        description="the key generation in force of each source not at 1, as "
        "SITE/reader/ID=N or SITE/robot/ID=N separated by commas, or a JSON object: bump a "
        "stolen or retired reader's or robot's key to N and issue the new one with rfidloc "
        "keys derive SOURCE --generation N; 0 revokes the source (no key taken); a message "
        "signed with an earlier generation is dropped, counted revoked_key and in "
        "rfidloc_revoked_key_used_total{source}; needs RFIDLOC_REQUIRE_SIGNED_INPUTS",
    )
    source_key_generations_file: Path | None = Field(
        None,
        description="a file of generations in RFIDLOC_SOURCE_KEY_GENERATIONS's syntax (one or "
        "more entries a line, # comments, or a JSON object), merged over that setting and "
        "read again within source_key_generations_poll_s of each change, so a key is revoked "
        "without a restart; a file that does not parse keeps the generations in force "
        "(warned, counted in rfidloc_source_key_generations_reloads_total{result=rejected}); "
        "it must parse at start-up; needs RFIDLOC_REQUIRE_SIGNED_INPUTS",
    )
    source_key_generations_poll_s: float = Field(
        2.0, gt=0, le=3600, description="how often the generations file is checked for a change"
    )
    cors_origins: list[str] = Field(default_factory=list)
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="Host header names answered (fnmatch globs, e.g. *.example.com); []: "
        "the loopback names when HOST is loopback (a DNS-rebinding page is refused), any otherwise",
    )
    allow_open_network: bool = Field(
        False,
        description="listen beyond loopback (HOST) without RFIDLOC_API_TOKEN, i.e. with "
        "writes open to the network; refused at start-up unless true",
    )

    max_body_bytes: int = Field(1024 * 1024, ge=1, description="HTTP request body limit")
    history_limit_max: int = Field(
        10_000, ge=1, description="largest limit of one history request (more: page by time)"
    )
    events_retention_s: float = Field(
        30 * 24 * 3600.0, gt=0, description="zone events older than this are deleted"
    )
    forward_timeout_s: float = Field(
        2.0,
        gt=0,
        description="sharded: how long a forwarded particles or action request waits for "
        "the instance estimating the entity",
    )
    ws_keepalive_s: float = Field(15.0, gt=0)
    ws_batch_s: float = Field(0.05, ge=0, description="WebSocket batching window")
    ws_queue_max: int = Field(
        1000, ge=1, description="pose batches buffered per WebSocket client (then counted missed)"
    )
    ws_send_timeout_s: float = Field(
        30.0, gt=0, description="a WebSocket client whose send stays blocked this long is dropped"
    )
    ws_max_clients: int = Field(
        256, ge=1, description="open WebSocket connections at most (the next: closed 1013, counted)"
    )
    ws_control_rate_per_s: float = Field(
        2.0, gt=0, description="messages a WebSocket client may send per second (then closed 1008)"
    )
    ws_control_burst: int = Field(
        20, ge=1, description="messages a WebSocket client may send at once, above that rate"
    )
    ws_max_message_bytes: int = Field(
        64 * 1024, ge=256, description="largest message a WebSocket client may send (else 1009)"
    )
    ws_truth: bool = Field(
        False,
        description="forward the emulators' ground truth (rfid/v1/{site}/truth/**) to WebSocket "
        "clients that ask (?truth=1), for the dashboard's truth ghosts; demos and evaluation only",
    )

    @field_validator("api_token", "read_token")
    @classmethod
    def _token_not_empty(cls, value: SecretStr | None, info: ValidationInfo) -> SecretStr | None:
        """A token variable that is set but empty (``RFIDLOC_API_TOKEN=``) would lock everyone
        out of writes and let ``?token=`` (empty) read: refuse it at start-up."""
        if value is not None and not value.get_secret_value().strip():
            name = f"RFIDLOC_{(info.field_name or '').upper()}"
            raise ValueError(f"{name} is set but empty: unset it or give it a token")
        return value

    @field_validator("source_key_generations", mode="before")
    @classmethod
    def _generations(cls, value: Any) -> dict[str, int]:
        if value is not None and not isinstance(value, str | dict):
            raise ValueError(
                "RFIDLOC_SOURCE_KEY_GENERATIONS: give SOURCE=N entries or a JSON object"
            )
        return parse_generations(value)

    @field_validator("bus_key")
    @classmethod
    def _bus_key_long_enough(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and len(value.get_secret_value().strip()) < 16:
            raise ValueError(
                "RFIDLOC_BUS_KEY must be at least 16 characters (e.g. openssl rand -base64 32)"
            )
        if value is not None and is_source_key(value.get_secret_value()):
            raise ValueError(
                "RFIDLOC_BUS_KEY is a reader's or robot's source key (rfidloc-sk1:...): the "
                "service needs the bus key itself"
            )
        return value

    @model_validator(mode="after")
    def _signed_inputs_need_the_bus_key(self) -> Self:
        if self.require_signed_inputs and self.bus_key is None:
            raise ValueError(
                "RFIDLOC_REQUIRE_SIGNED_INPUTS=true needs RFIDLOC_BUS_KEY (the key the readers, "
                "bridges and emulators sign with)"
            )
        return self

    @model_validator(mode="after")
    def _generations_need_signed_inputs(self) -> Self:
        told = [
            name
            for name, value in (
                ("RFIDLOC_SOURCE_KEY_GENERATIONS", self.source_key_generations),
                ("RFIDLOC_SOURCE_KEY_GENERATIONS_FILE", self.source_key_generations_file),
            )
            if value
        ]
        if told and not self.require_signed_inputs:
            raise ValueError(
                f"{told[0]} needs RFIDLOC_REQUIRE_SIGNED_INPUTS=true: "
                "without it unsigned reads and odometry are taken, so a revoked key keeps "
                "nobody out"
            )
        if self.source_key_generations_file is not None:
            read_generations_file(self.source_key_generations_file)  # fails start-up, naming it
        return self

    @model_validator(mode="after")
    def _no_open_writes_beyond_loopback(self) -> Self:
        if self.api_token is None and not is_loopback(self.host) and not self.allow_open_network:
            raise ValueError(
                f"RFIDLOC_HOST={self.host} listens beyond loopback while RFIDLOC_API_TOKEN is "
                "unset (anyone who reaches it could change sites and post reads): set a write "
                "token, or RFIDLOC_ALLOW_OPEN_NETWORK=true to serve open writes on purpose"
            )
        return self


LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
"""Host names that are loopback without a lookup (any 127.0.0.0/8 address is, too)."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``, brackets allowed) is loopback only."""
    name = host.strip().strip("[]").lower()
    if name in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False  # a host name, or 0.0.0.0 / :: (every interface)


def open_surfaces(settings: ServiceSettings) -> list[str]:
    """What this configuration leaves open to anyone who reaches it, one sentence each."""
    where = f"http://{settings.host}:{settings.port}"
    out = []
    if settings.api_token is None:
        out.append(
            f"WRITES ARE OPEN: RFIDLOC_API_TOKEN is unset, so anyone who reaches {where} can "
            "replace or delete sites, post reads and run estimator actions"
        )
    if settings.read_token is None:
        out.append(f"reads are open: RFIDLOC_READ_TOKEN is unset ({where} serves every pose)")
    if settings.zenoh_enabled and settings.bus_key is None:
        out.append(
            "the Zenoh bus trusts every process that reaches it: RFIDLOC_BUS_KEY is unset, so a "
            "consumer cannot tell the poses this service publishes and answers from another "
            "process's (docs/deployment.md, Bus key)"
        )
    if settings.zenoh_enabled and settings.zenoh_config is None and settings.zenoh_json5 is None:
        wide = [e for e in settings.zenoh_listen if not is_loopback(_endpoint_host(e))]
        if wide:
            out.append(
                f"the Zenoh session listens on {', '.join(wide)} without authentication: any "
                "process that reaches it can publish reads and poses (docs/deployment.md, "
                "Securing it)"
            )
    return out


def _endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint ``proto/host:port`` (brackets kept off)."""
    _, _, address = endpoint.partition("/")
    return urlsplit(f"//{address}").hostname or address


def settings_error(exc: ValidationError) -> str:
    """One line naming every setting ``exc`` refuses (environment variable and reason)."""
    prefix = ServiceSettings.model_config.get("env_prefix", "")
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err.get("loc", ()))
        name = f"{prefix}{loc}".upper()
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        parts.append(msg if not loc or msg.startswith(name) else f"{name}: {msg}")
    return "; ".join(parts)
