"""Service settings (pydantic-settings, environment prefix ``RFIDLOC_``).

Defaults are the embedded case: Zenoh peer listening on tcp/127.0.0.1:7447 with multicast
scouting off, HTTP on 127.0.0.1:8000, SQLite under ./var/. List-valued settings are JSON in
the environment, e.g. ``RFIDLOC_ZENOH_LISTEN='["tcp/127.0.0.1:7448"]'``.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from rfidloc import wire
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

    api_token: SecretStr | None = Field(None, description="bearer token for every write")
    read_token: SecretStr | None = Field(None, description="bearer token for reads and the WS")
    cors_origins: list[str] = Field(default_factory=list)

    max_body_bytes: int = Field(1024 * 1024, ge=1, description="HTTP request body limit")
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
    ws_truth: bool = Field(
        False,
        description="forward the emulators' ground truth (rfid/v1/{site}/truth/**) to WebSocket "
        "clients that ask (?truth=1), for the dashboard's truth ghosts; demos and evaluation only",
    )
