"""docker/docker-compose.shards.yml: the sharded deployment (two shards split by reader, an
API instance mirroring their poses) validated merged on the base compose file, and run as
local processes with the merged file's own settings, as test_deploy.py runs the base one."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any

import httpx
import pytest
from test_deploy import (
    COMPOSE_FILE,
    DOCKER,
    ROUTER_CONFIG,
    compose_config,
    compose_settings,
    export_warehouse,
    local_emulators,
    local_service,
)

from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.reliability.procs import metric_samples
from rfidloc.sites import load_site
from rfidloc_client.local import ChildProcess, router_process, wait_ready

pytestmark = pytest.mark.timeout(300)

SHARDS_FILE = DOCKER / "docker-compose.shards.yml"
API = "service"  # the base file's service becomes the API instance
SHARDS = ("shard-robots", "shard-dock")
INSTANCES = (*SHARDS, API)  # started in this order: the API instance mirrors the shards
POSES = "/api/v1/sites/warehouse/poses"


@pytest.fixture(scope="module")
def merged() -> dict[str, Any]:
    """The base compose file with the shards override, as docker-compose merges them."""
    out = compose_config(COMPOSE_FILE, SHARDS_FILE)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def site_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_warehouse(tmp_path_factory.mktemp("shards-site"))


def test_override_merges_and_a_broken_one_does_not(merged: dict[str, Any], tmp_path: Path) -> None:
    assert set(merged["services"]) == {"zenoh", "emulators", *INSTANCES}
    assert set(merged["services"]["emulators"]["depends_on"]) >= {"zenoh", *INSTANCES}
    broken = tmp_path / "docker-compose.shards.yml"
    broken.write_text(SHARDS_FILE.read_text().replace("service: service", "service: nope", 1))
    out = compose_config(COMPOSE_FILE, broken)
    assert out.returncode != 0 and "nope" in out.stderr


def test_every_instance_is_a_router_client_on_its_own_volume(
    merged: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    services = merged["services"]
    base = services[API]
    instances, volumes = set(), set()
    for name in INSTANCES:
        svc = services[name]
        settings = compose_settings(svc["environment"], monkeypatch)
        assert settings.zenoh_mode == "client" and settings.zenoh_listen == [], name
        assert settings.zenoh_connect == ["tcp/zenoh:7447"], name
        assert svc["image"] == base["image"] and settings.site_files == [
            Path("/app/sites/warehouse.yaml")
        ]
        (volume,) = svc["volumes"]
        assert volume["type"] == "volume" and settings.db_path.parent == Path(volume["target"])
        instances.add(settings.instance)
        volumes.add(volume["source"])
        if name == API:
            assert settings.shard_readers == [] and settings.mirror_poses
            assert {p["target"] for p in svc["ports"]} == {settings.port}
        else:
            assert settings.shard_readers and not settings.mirror_poses, name
            assert not svc.get("ports"), f"{name} publishes a host port"
    assert len(instances) == len(volumes) == len(INSTANCES), (instances, volumes)


def test_shard_globs_partition_the_warehouse_readers(
    merged: dict[str, Any], site_file: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    site = load_site(site_file)
    globs = {
        name: compose_settings(merged["services"][name]["environment"], monkeypatch).shard_readers
        for name in INSTANCES
    }
    owners = {
        reader.id: [n for n, gs in globs.items() if any(fnmatchcase(reader.id, g) for g in gs)]
        for reader in site.readers
    }
    assert all(len(names) == 1 for names in owners.values()), owners
    assert {r for r, (n,) in owners.items() if n == "shard-robots"} == {
        "hf-a-readers",
        "hf-b-readers",
        "uhf-c-reader",
    }
    assert {r for r, (n,) in owners.items() if n == "shard-dock"} == {"dock-reader"}


@dataclass
class Sharded:
    """The merged compose services as local processes (the ``sharded`` fixture)."""

    router: ChildProcess
    urls: dict[str, str]
    instances: dict[str, ChildProcess]
    emulators: ChildProcess

    def stop(self) -> None:
        for proc in (self.emulators, *reversed(self.instances.values()), self.router):
            proc.stop()

    def metric(self, name: str, metric: str, **labels: str) -> float:
        text = httpx.get(f"{self.urls[name]}/metrics", timeout=5).text
        return metric_samples(text, metric, **labels)

    def logs(self) -> str:
        procs = [self.emulators, *self.instances.values()]
        return "\n".join(f"--- {p.log.name}\n{p.output()[-1500:]}" for p in procs)


@pytest.fixture(scope="module")
def sharded(
    merged: dict[str, Any], site_file: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Sharded]:
    """Router stand-in, both shards, the API instance and the emulators, each with its own
    HTTP port and data folder and otherwise the merged compose file's settings."""
    services = merged["services"]
    tmp = tmp_path_factory.mktemp("shards")
    local_zenoh = f"tcp/127.0.0.1:{free_port()}"
    urls, instances = {}, {}
    for name in INSTANCES:
        urls[name], instances[name] = local_service(
            services[name], local_zenoh, site_file, tmp / f"data-{name}", tmp / f"{name}.log"
        )
    topo = Sharded(
        router=router_process(local_zenoh, tmp / "router.log", ROUTER_CONFIG),
        urls=urls,
        instances=instances,
        emulators=local_emulators(services["emulators"], local_zenoh, tmp / "emulators.log"),
    )
    try:
        topo.router.start()
        for name in INSTANCES:
            instances[name].start()
        for name in INSTANCES:
            wait_ready(urls[name], 90.0, instances[name])
        topo.emulators.start()
        yield topo
    finally:
        topo.stop()


def _poses(url: str) -> list[dict[str, Any]]:
    answer = httpx.get(f"{url}{POSES}", timeout=5)
    assert answer.status_code == 200, answer.text
    return answer.json()  # type: ignore[no-any-return]


def test_api_instance_serves_the_whole_warehouse(sharded: Sharded) -> None:
    kinds: set[str] = set()
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline and kinds != {"robot", "object", "tag"}:
        time.sleep(1.0)
        kinds = {p["kind"] for p in _poses(sharded.urls[API])}
        assert sharded.emulators.running, sharded.logs()
    assert kinds == {"robot", "object", "tag"}, f"poses of kinds {kinds}\n{sharded.logs()}"


def test_each_shard_serves_only_its_own_entities(sharded: Sharded) -> None:
    robots = wait_for(lambda: {p["entity_id"] for p in _poses(sharded.urls["shard-robots"])})
    dock = wait_for(lambda: {p["entity_id"] for p in _poses(sharded.urls["shard-dock"])})
    assert robots and dock and not robots & dock
    assert all(e in {"agv-a", "agv-b"} or e.startswith("scout/tags/") for e in robots), robots
    assert dock <= {"pallet-a", "pallet-b", "cart-c"}, dock
    tag = next(e for e in robots if e.startswith("scout/tags/"))
    entity = "/api/v1/sites/warehouse/entities"
    for name, own, other in (
        ("shard-robots", ["agv-a", tag], ["pallet-a", "cart-c"]),
        ("shard-dock", ["pallet-a", "cart-c"], ["agv-a", tag]),
    ):
        url = sharded.urls[name]
        for e in own:
            assert httpx.get(f"{url}{entity}/{e}/pose", timeout=5).status_code == 200, (name, e)
        for e in other:
            answer = httpx.get(f"{url}{entity}/{e}/pose", timeout=5)
            assert answer.status_code == 421, (name, e, answer.text)
            assert "another instance" in answer.json()["detail"]
    # the API instance serves every pose, and the particles the robots shard answers for it
    # over Zenoh through the router
    api = sharded.urls[API]
    assert httpx.get(f"{api}{entity}/agv-a/pose", timeout=5).status_code == 200
    cloud = httpx.get(f"{api}{entity}/agv-a/particles", params={"max": 30}, timeout=5)
    assert cloud.status_code == 200 and cloud.json()["n"] == 30, cloud.text
    robots_url = sharded.urls["shard-robots"]
    assert httpx.get(f"{robots_url}{entity}/agv-a/particles", timeout=5).status_code == 200


def test_api_instance_mirrors_and_the_shards_ingest_only_their_keys(sharded: Sharded) -> None:
    m = sharded.metric
    wait_for(lambda: m("shard-dock", "rfidloc_payloads_received_total", channel="reads") > 0)
    assert m(API, "rfidloc_poses_mirrored_total", site="warehouse") > 0
    assert m(API, "rfidloc_poses_published_total") == 0
    assert m(API, "rfidloc_dropped_total") == 0
    for channel in ("reads", "odom"):  # every key left unread: it estimates nothing
        assert m(API, "rfidloc_payloads_received_total", channel=channel) == 0
    assert m("shard-dock", "rfidloc_payloads_received_total", channel="odom") == 0
    assert m("shard-robots", "rfidloc_payloads_received_total", channel="odom") > 0
    for name in SHARDS:
        assert m(name, "rfidloc_poses_published_total", site="warehouse") > 0, name
        assert m(name, "rfidloc_dropped_total", reason="other_instance") == 0, name


def test_mirrored_poses_add_up_once_the_emulators_stop(sharded: Sharded) -> None:
    """Every pose a shard published reached the API instance through the router."""
    sharded.emulators.stop()

    def settled() -> bool:
        published = sum(sharded.metric(n, "rfidloc_poses_published_total") for n in SHARDS)
        return sharded.metric(API, "rfidloc_poses_mirrored_total") == published

    assert wait_for(settled, timeout=20.0, interval=0.5), sharded.logs()


def test_sharded_topology_shuts_down_cleanly(sharded: Sharded) -> None:
    sharded.stop()
    for name, proc in sharded.instances.items():
        assert proc.proc is not None and proc.proc.returncode in (0, -15), name
    assert "Traceback" not in sharded.logs(), sharded.logs()
