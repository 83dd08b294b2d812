"""openapi.yaml at the repository root is the app's OpenAPI document (`make openapi`)."""

from __future__ import annotations

from pathlib import Path

import yaml

from rfidloc.cli import main
from rfidloc.service.app import openapi_document

ROOT = Path(__file__).resolve().parents[2]


def test_openapi_yaml_matches_the_app() -> None:
    committed = yaml.safe_load((ROOT / "openapi.yaml").read_text(encoding="utf-8"))
    assert committed == openapi_document(), "openapi.yaml is stale: run `make openapi`"


def test_document_covers_the_issue_routes_and_the_read_round_schema() -> None:
    doc = openapi_document()
    paths = doc["paths"]
    for path in [
        "/api/v1/health",
        "/api/v1/ready",
        "/api/v1/sites",
        "/api/v1/sites/{site}",
        "/api/v1/sites/{site}/entities",
        "/api/v1/sites/{site}/poses",
        "/api/v1/sites/{site}/entities/{entity_id}/history",
        "/api/v1/sites/{site}/entities/{entity_id}/particles",
        "/api/v1/sites/{site}/entities/{entity_id}/initial_pose",
        "/api/v1/sites/{site}/robots/{robot_id}/tags/{epc}",
        "/api/v1/sites/{site}/reads",
        "/metrics",
    ]:
        assert path in paths, path
    body = paths["/api/v1/sites/{site}/reads"]["post"]["requestBody"]["content"]
    assert body["application/json"]["schema"]["oneOf"][0]["$ref"].endswith("/ReadRound")
    assert "TagRead" in doc["components"]["schemas"]


def test_cli_writes_the_same_document(tmp_path: Path) -> None:
    out = tmp_path / "openapi.yaml"
    assert main(["openapi", "--output", str(out)]) == 0
    assert yaml.safe_load(out.read_text()) == openapi_document()
