"""Zenoh sessions of the emulators and the evaluation client: loopback, explicit endpoints.

Follows /work/shared/notes/zenoh.md: configuration through ``insert_json5`` only, multicast
scouting off, explicit connect endpoints with ``timeout_ms: -1`` and retry so a process
started before the service waits for it and reconnects when the service restarts.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def client_config(
    connect: list[str], *, mode: str = "client", config_file: str | Path | None = None
) -> zenoh.Config:
    """A session that connects to ``connect`` (waiting and retrying forever) and listens nowhere.

    ``config_file`` (Zenoh JSON5, e.g. with TLS and user/password, docs/deployment.md) is
    taken as written instead; ``ValueError`` names the file when it cannot be read or parsed.
    """
    if config_file is not None:
        try:
            return zenoh.Config.from_file(str(config_file))
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config {config_file}: {exc}") from exc
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5("connect/retry", '{"period_init_ms": 200, "period_max_ms": 1000}')
    return conf
