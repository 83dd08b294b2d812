"""docker/: the compose file validated by docker-compose (no engine), the Dockerfile's
promises checked, and the compose topology run as local processes with the compose file's
own settings: a Python Zenoh router for zenohd, the service and the emulators in client mode.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import compose
import httpx
import pytest
import yaml
from support import FRAME_STATS_JS, browser_missing, chromium_page

from rfidloc.ports import free_port
from rfidloc.service.settings import ServiceSettings
from rfidloc_client.local import (
    ChildProcess,
    router_process,
    serve_process,
    wait_ready,
)
from rfidloc_client.zenoh_poses import ZenohPoses

ROOT = Path(__file__).parents[2]
DOCKER = ROOT / "docker"
COMPOSE_FILE = DOCKER / "docker-compose.yml"
DOCKERFILE = DOCKER / "Dockerfile"
ROUTER_CONFIG = DOCKER / "zenoh-router.json5"
COMPOSE_BIN = Path(compose.__file__).parent / "docker-compose"
DOCS_SCREENSHOT = ROOT / "docs" / "img" / "dashboard.png"


def compose_config(*paths: Path) -> subprocess.CompletedProcess[str]:
    """``docker-compose -f PATH ... config``: the files merged in order, as JSON."""
    files = [arg for path in paths for arg in ("-f", str(path))]
    return subprocess.run(
        [str(COMPOSE_BIN), *files, "config", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.fixture(scope="module")
def resolved() -> dict[str, Any]:
    """The compose file as docker-compose resolves it."""
    out = compose_config(COMPOSE_FILE)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)  # type: ignore[no-any-return]


def test_compose_file_is_valid_and_a_broken_one_is_not(tmp_path: Path) -> None:
    assert compose_config(COMPOSE_FILE).returncode == 0
    broken = tmp_path / "docker-compose.yml"
    broken.write_text(COMPOSE_FILE.read_text().replace("ports:", "portz:", 1))
    out = compose_config(broken)
    assert out.returncode != 0 and "portz" in out.stderr


def test_compose_publishes_its_ports_on_the_hosts_loopback_only(resolved: dict[str, Any]) -> None:
    """Without tokens the quickstart's writes are open: nothing beyond this host reaches it."""
    published = [p for svc in resolved["services"].values() for p in svc.get("ports", [])]
    assert {p["target"] for p in published} == {7447, 8000}
    assert {p.get("host_ip") for p in published} == {"127.0.0.1"}


def test_router_image_matches_the_zenoh_package(resolved: dict[str, Any]) -> None:
    image = resolved["services"]["zenoh"]["image"]
    assert image == f"eclipse/zenoh:{metadata.version('eclipse-zenoh')}"
    ports = {p["target"] for p in resolved["services"]["zenoh"]["ports"]}
    assert 7447 in ports
    router = ROUTER_CONFIG.read_text()
    assert re.search(r'mode:\s*"router"', router)
    assert re.search(r"multicast:\s*{\s*enabled:\s*false", router)


def compose_settings(
    compose_env: dict[str, str | None], monkeypatch: pytest.MonkeyPatch
) -> ServiceSettings:
    """A compose service's environment (and nothing of this shell's) as ``ServiceSettings``."""
    for key in [k for k in os.environ if k.startswith("RFIDLOC_")]:
        monkeypatch.delenv(key)
    for key, value in compose_env.items():
        if value is not None:
            monkeypatch.setenv(key, value)
    return ServiceSettings()  # raises if the compose environment is not valid


def test_every_other_process_is_a_client_with_explicit_endpoints(
    resolved: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    services = resolved["services"]
    settings = compose_settings(services["service"]["environment"], monkeypatch)
    assert settings.zenoh_mode == "client" and settings.zenoh_listen == []
    assert settings.zenoh_connect == ["tcp/zenoh:7447"]
    assert {p["target"] for p in services["service"]["ports"]} == {settings.port}
    cmd = services["emulators"]["command"]
    assert cmd[:3] == ["rfidloc", "emulate", "warehouse-demo"]
    assert cmd[cmd.index("--connect") + 1] == "tcp/zenoh:7447"
    # the SQLite file lives on the named volume
    (volume,) = services["service"]["volumes"]
    assert volume["type"] == "volume" and settings.db_path.parent == Path(volume["target"])


def test_dockerfile_is_slim_non_root_with_healthcheck_and_volume() -> None:
    text = DOCKERFILE.read_text()
    assert re.search(r"^FROM python:3\.\d+-slim", text, re.M)
    users = re.findall(r"^USER (\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0")
    assert re.search(r"^HEALTHCHECK .*\n?.*/api/v1/health", text, re.M)
    assert re.search(r'^VOLUME \["/data"\]', text, re.M)
    assert "RFIDLOC_DB_PATH=/data/" in text


def _healthcheck_argv() -> list[str]:
    """The exec-form CMD of the Dockerfile's HEALTHCHECK (continuation lines joined)."""
    text = DOCKERFILE.read_text().replace("\\\n", " ")
    line = next(ln for ln in text.splitlines() if ln.startswith("HEALTHCHECK"))
    argv = json.loads(line[line.index("CMD") + 3 :].strip())
    assert argv[0] == "python"
    return [sys.executable, *argv[1:]]


def _local_env(compose_env: dict[str, str | None], rewrite: dict[str, str]) -> dict[str, str]:
    """The compose environment with container host names and paths swapped for local ones."""
    out = {}
    for key, value in compose_env.items():
        if value is None:
            continue
        for old, new in rewrite.items():
            value = value.replace(old, new)
        out[key] = value
    return out


def export_warehouse(tmp: Path) -> Path:
    """The warehouse-demo site file, written by the script the image build runs."""
    site_file = tmp / "sites" / "warehouse.yaml"
    subprocess.run(
        [sys.executable, str(DOCKER / "export_site.py"), "warehouse-demo", str(site_file)],
        check=True,
        timeout=60,
    )
    return site_file


def local_service(
    service: dict[str, Any], local_zenoh: str, site_file: Path, data: Path, log: Path
) -> tuple[str, ChildProcess]:
    """A compose ``rfidloc serve`` service as a local process (not started) and its URL:
    the router, site and data paths swapped for local ones, on a free HTTP port."""
    rewrite = {
        "tcp/zenoh:7447": local_zenoh,
        "/app/sites/": f"{site_file.parent}/",
        "/data/": f"{data}/",
        "0.0.0.0": "127.0.0.1",
    }
    env = _local_env(service["environment"], rewrite)
    http_port = free_port()
    env["RFIDLOC_PORT"] = str(http_port)
    data.mkdir(parents=True, exist_ok=True)
    return f"http://127.0.0.1:{http_port}", serve_process(env, log, cwd=log.parent)


def local_emulators(service: dict[str, Any], local_zenoh: str, log: Path) -> ChildProcess:
    """The compose ``emulators`` service as a local process (not started)."""
    command = [a.replace("tcp/zenoh:7447", local_zenoh) for a in service["command"]]
    assert command[0] == "rfidloc"
    return ChildProcess([sys.executable, "-m", "rfidloc.cli", *command[1:]], log)


@dataclass
class Topology:
    """The compose services as local processes (started by the ``topology`` fixture)."""

    url: str
    zenoh: str
    router: ChildProcess
    service: ChildProcess
    emulators: ChildProcess

    def stop(self) -> None:
        for proc in (self.emulators, self.service, self.router):
            proc.stop()


@pytest.fixture(scope="module")
def topology(
    resolved: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Topology]:
    """Router stand-in, service and emulators with the compose file's own settings."""
    services = resolved["services"]
    tmp = tmp_path_factory.mktemp("topology")
    local_zenoh = f"tcp/127.0.0.1:{free_port()}"
    site_file = export_warehouse(tmp)
    url, service = local_service(
        services["service"], local_zenoh, site_file, tmp / "data", tmp / "service.log"
    )
    topo = Topology(
        url=url,
        zenoh=local_zenoh,
        router=router_process(local_zenoh, tmp / "router.log", ROUTER_CONFIG),
        service=service,
        emulators=local_emulators(services["emulators"], local_zenoh, tmp / "emulators.log"),
    )
    try:
        topo.router.start()
        topo.service.start()  # client mode: waits for the router
        wait_ready(topo.url, 60.0, topo.service)
        topo.emulators.start()
        yield topo
    finally:
        topo.stop()


def test_compose_topology_as_local_processes(topology: Topology) -> None:
    """Poses of every kind come out over REST, and over Zenoh through the router."""
    url = topology.url
    kinds: set[str] = set()
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and kinds != {"robot", "object", "tag"}:
        time.sleep(1.0)
        poses = httpx.get(f"{url}/api/v1/sites/warehouse/poses", timeout=5).json()
        kinds = {p["kind"] for p in poses}
        assert topology.emulators.running, topology.emulators.output()[-3000:]
    assert kinds == {"robot", "object", "tag"}, (
        f"poses of kinds {kinds}\n{topology.service.output()[-2000:]}"
        f"\n{topology.emulators.output()[-2000:]}"
    )
    with ZenohPoses(connect=[topology.zenoh]) as bus:
        latest = bus.latest("warehouse")
        assert {p.kind for p in latest} == {"robot", "object", "tag"}
        live = []
        for pose in bus.subscribe("warehouse", timeout_s=10.0):
            live.append(pose)
            if len(live) >= 10:
                break
        assert len(live) == 10
    # the image's HEALTHCHECK command passes against the running service
    port = url.rsplit(":", 1)[1]
    check = subprocess.run(_healthcheck_argv(), env={"RFIDLOC_PORT": port}, timeout=10)
    assert check.returncode == 0


def test_dashboard_on_the_emulated_warehouse(topology: Topology, tmp_path: Path) -> None:
    """The map fed by the real emulators: HF robots move, the UHF robot's tags in its inset."""
    missing = browser_missing()
    if missing and os.environ.get("CI", "").lower() != "true":
        pytest.skip(f"dashboard browser test needs {' and '.join(missing)}")
    assert not missing, f"CI must provide {missing}"
    errors: list[str] = []
    with chromium_page(tmp_path / "profile") as page:
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(f"{topology.url}/?site=warehouse&select=agv-a")
        page.wait_for_selector('body[data-connection="open"]', timeout=20_000)
        page.wait_for_selector('tr[data-entity="agv-a"][data-status="converged"]', timeout=60_000)
        row = page.locator('tr[data-entity="agv-a"]')
        x0, y0 = float(row.get_attribute("data-x")), float(row.get_attribute("data-y"))
        page.wait_for_function(
            "([x0, y0]) => { const r = document.querySelector('tr[data-entity=\"agv-a\"]');"
            " return Math.hypot(r.dataset.x - x0, r.dataset.y - y0) > 0.1; }",
            arg=[x0, y0],
            timeout=30_000,
        )
        # the scout (UHF only) has tags but no world pose: its frame is drawn in the inset
        page.wait_for_selector('tr[data-kind="tag"]', timeout=40_000)
        page.wait_for_function("() => window.rfidlocDashboard.inset === 'scout'", timeout=10_000)
        page.wait_for_function(
            "() => [...window.rfidlocDashboard.particles.keys()]"
            ".some((k) => k.startsWith('scout/tags/'))",
            timeout=15_000,
        )
        # an object's status is its own validity set's (rarely converged with one antenna)
        page.wait_for_selector('tr[data-kind="object"][data-x]')
        page.wait_for_function(
            "() => window.rfidlocDashboard.entities.get('agv-a').trail.length >= 10",
            timeout=20_000,
        )
        stats = page.evaluate(FRAME_STATS_JS)
        assert stats["messages"] > 0 and stats["draws"] <= stats["frames"] + 1
        page.wait_for_timeout(1000)
        shot = tmp_path / "warehouse.png"
        page.screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000
        if os.environ.get("RFIDLOC_UPDATE_DOCS_IMG"):  # refresh the docs' copy on request only
            DOCS_SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, DOCS_SCREENSHOT)
    assert errors == []


def test_topology_shuts_down_cleanly(topology: Topology) -> None:
    topology.stop()
    # uvicorn shuts down gracefully and then re-raises SIGTERM (exit -15)
    assert topology.service.proc is not None and topology.service.proc.returncode in (0, -15)
    logs = topology.service.output() + topology.emulators.output()
    assert "Traceback" not in logs, logs[-3000:]


def test_compose_settings_are_in_the_deployment_docs() -> None:
    """docs/deployment.md's reference table is generated from the Settings model."""
    from rfidloc_client.deploy_docs import settings_table

    doc = (ROOT / "docs" / "deployment.md").read_text()
    assert settings_table() in doc
    for name in ServiceSettings.model_fields:
        assert f"`RFIDLOC_{name.upper()}`" in doc
    for key in yaml.safe_load(COMPOSE_FILE.read_text())["services"]["service"]["environment"]:
        assert f"`{key.split('=')[0]}`" in doc


def test_secure_router_config_is_accepted_by_zenoh() -> None:
    """The hardened router example parses with Zenoh's own (strict) config parser."""
    import zenoh

    conf = zenoh.Config.from_file(str(DOCKER / "zenoh-router-secure.json5"))
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("listen/endpoints")) == ["tls/[::]:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
