"""The configuration reference of docs/deployment.md, generated from ``ServiceSettings``.

``python -m rfidloc_client.deploy_docs docs/deployment.md`` rewrites the table between the
``<!-- settings:begin -->`` and ``<!-- settings:end -->`` markers; a test fails when the
document and the model disagree, so the table cannot drift.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pydantic import SecretStr
from pydantic_core import PydanticUndefined

from rfidloc.service.settings import ServiceSettings

BEGIN, END = "<!-- settings:begin -->", "<!-- settings:end -->"

#: Meaning of the settings whose field has no ``description`` (the model's text wins).
NOTES: dict[str, str] = {
    "host": "HTTP bind address (0.0.0.0 in a container)",
    "port": "HTTP port: REST /api/v1, WebSocket /api/v1/ws, dashboard /, /metrics",
    "db_path": "SQLite file (WAL): sites, pose history, estimator snapshots",
    "zenoh_enabled": "false: REST-only service, no bus",
    "zenoh_mode": "peer (embedded, listens itself) or client (behind a router)",
    "zenoh_listen": "endpoints this session listens on (JSON list)",
    "zenoh_connect": "endpoints to connect to, e.g. the router (JSON list)",
    "cors_origins": "origins allowed to call the API from a browser (JSON list)",
    "max_payload_bytes": "largest accepted Zenoh payload",
    "history_retention_s": "pose history older than this is pruned",
    "ws_keepalive_s": "keepalive message period on an idle WebSocket",
    "seed": "seed of every estimator's random generator (deterministic runs)",
}


def _type_name(annotation: Any) -> str:
    text = str(annotation).replace("typing.", "").replace("pathlib.", "")
    text = text.replace("pydantic.types.", "")
    return text.replace("<class '", "").replace("'>", "")


def _default(field: Any) -> str:
    if field.default_factory is not None:
        value = field.default_factory()
    elif field.default is PydanticUndefined:
        return "(required)"
    else:
        value = field.default
    if value is None:
        return "unset"
    if isinstance(value, SecretStr):
        return "(secret)"
    if isinstance(value, list):
        return "`" + json.dumps([str(v) for v in value]) + "`"
    return f"`{value}`"


def settings_table() -> str:
    """Markdown table: environment variable, type, default, meaning, for every setting."""
    prefix = ServiceSettings.model_config.get("env_prefix", "")
    rows = ["| environment variable | type | default | meaning |", "|---|---|---|---|"]
    for name, field in ServiceSettings.model_fields.items():
        env = f"{prefix}{name}".upper()
        desc = (field.description or NOTES.get(name, "")).replace("|", "\\|")
        kind = _type_name(field.annotation).replace("|", "\\|")
        rows.append(f"| `{env}` | {kind} | {_default(field)} | {desc} |")
    return "\n".join(rows)


def update(path: Path) -> bool:
    """Rewrite the table in ``path``; True when the file changed."""
    text = path.read_text(encoding="utf-8")
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    new = f"{head}{BEGIN}\n{settings_table()}\n{END}{tail}"
    if new != text:
        path.write_text(new, encoding="utf-8")
    return new != text


if __name__ == "__main__":
    changed = update(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/deployment.md"))
    print("updated" if changed else "up to date")
