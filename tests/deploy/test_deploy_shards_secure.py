"""docker/docker-compose.shards.secure.yml: the sharded deployment behind the TLS +
user/password router. The four compose files merged (base, secure, shards, shards.secure)
are validated by docker-compose (no engine), then run as local processes with the merged
file's own settings and client files: a Python router with docker/zenoh-router-secure-auth.json5
(openssl certificates and random passwords made here), both shards and the API instance
each with its own Zenoh user, and two emulator units (one robot for shard-robots, the dock
reader for shard-dock) as user ``emulator``. The router listens on TLS only, so nothing
reaches it without TLS and a known user and password."""

from __future__ import annotations

import json
import secrets
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh
from test_deploy import (
    COMPOSE_FILE,
    DOCKER,
    compose_config,
    compose_settings,
    export_warehouse,
    local_service,
)
from test_deploy_shards import API, INSTANCES, POSES, SHARDS, SHARDS_FILE
from test_router_auth import AUTH_ROUTER, MTLS_ROUTER, sample_users
from zenoh_secure import client_config, make_certs

from rfidloc.emulate.supervisor import unit_command
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.reliability.procs import metric_samples
from rfidloc_client.local import ChildProcess, router_process, wait_ready

pytestmark = pytest.mark.timeout(120)

SECURE_FILE = DOCKER / "docker-compose.secure.yml"
SHARDS_SECURE_FILE = DOCKER / "docker-compose.shards.secure.yml"
#: the documented order: each overlay after the files whose services it changes
FILES = (COMPOSE_FILE, SECURE_FILE, SHARDS_FILE, SHARDS_SECURE_FILE)
SCENARIO, SITE = "warehouse-demo", "warehouse"
#: one emulator unit per shard: agv-a's readers and odometry, and the fixed dock reader
UNITS = ("robot-agv-a", "reader-dock-reader")
ENTITIES = "/api/v1/sites/warehouse/entities"


def _json(path: Path, key: str) -> Any:
    """One key of a Zenoh JSON5 config file, as zenoh parses it."""
    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


def _merge(*paths: Path) -> dict[str, Any]:
    out = compose_config(*paths)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def merged() -> dict[str, Any]:
    """The four compose files as docker-compose merges them."""
    return _merge(*FILES)


def client_template(merged: dict[str, Any], name: str, conf: str) -> Path:
    """The docker/ client file whose filled-in copy compose service ``name`` mounts as the
    secret at ``conf``: ``secrets/zenoh-X.json5`` is a copy of ``zenoh-client-X.json5``."""
    svc = merged["services"][name]
    (source,) = [s["source"] for s in svc.get("secrets", []) if s["target"] == conf]
    secret_file = Path(merged["secrets"][source]["file"])
    assert secret_file.parent == DOCKER / "secrets", secret_file  # gitignored, never committed
    template = DOCKER / secret_file.name.replace("zenoh-", "zenoh-client-", 1)
    assert template.is_file(), f"{name}: no {template.name} for {secret_file.name}"
    return template


def test_every_instance_has_tls_a_ca_and_its_own_user(
    merged: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    services = merged["services"]
    assert set(services) == {"zenoh", "emulators", *INSTANCES}
    (flag, router_conf) = services["zenoh"]["command"]
    router_mounts = {v["target"]: Path(v["source"]) for v in services["zenoh"]["volumes"]}
    assert flag == "-c" and router_mounts[router_conf] == AUTH_ROUTER
    port = _json(AUTH_ROUTER, "listen/endpoints")[0].rsplit(":", 1)[1]
    users = sample_users()
    (services_subject,) = [
        s["usernames"] for s in _json(AUTH_ROUTER, "access_control/subjects")
        if s["id"] == "services"
    ]  # fmt: skip
    seen_users: dict[str, str] = {}
    seen_secrets: dict[str, str] = {}
    instances: set[str] = set()
    for name in INSTANCES:
        svc = services[name]
        settings = compose_settings(svc["environment"], monkeypatch)  # valid, and:
        assert settings.zenoh_config is not None, f"{name} has no RFIDLOC_ZENOH_CONFIG"
        conf = str(settings.zenoh_config)
        # still the shards overlay's split: the API instance mirrors, the shards estimate
        assert settings.mirror_poses is (name == API), name
        assert bool(settings.shard_readers) is (name != API), name
        instances.add(settings.instance)
        template = client_template(merged, name, conf)
        binds = {v["target"]: Path(v["source"]) for v in svc["volumes"] if v["type"] == "bind"}
        ca = _json(template, "transport/link/tls")["root_ca_certificate"]
        assert binds.get(ca) == DOCKER / "certs" / "ca.pem", (name, binds)
        assert _json(template, "connect/endpoints") == [f"tls/zenoh:{port}"], template
        assert _json(template, "mode") == "client" and _json(template, "listen/endpoints") == []
        assert _json(template, "scouting/multicast/enabled") is False, template
        auth = _json(template, "transport/auth/usrpwd")
        assert auth["password"] == users[auth["user"]], template  # the sample's placeholder
        assert auth["user"] in services_subject, (name, auth["user"])
        seen_users[name] = auth["user"]
        (secret,) = [s["source"] for s in svc["secrets"]]
        seen_secrets[name] = secret
        # the data volume stays the instance's own (docker-compose.shards.yml)
        (data,) = [v for v in svc["volumes"] if v["type"] == "volume"]
        assert data["target"] == "/data", (name, data)
    assert len(set(seen_users.values())) == len(instances) == len(INSTANCES), seen_users
    assert len(set(seen_secrets.values())) == len(INSTANCES), seen_secrets
    assert seen_users[API] == "rfidloc-service"
    # the emulators: the secure overlay's --zenoh-config, and they wait for the shards
    cmd = services["emulators"]["command"]
    emulator_conf = cmd[cmd.index("--zenoh-config") + 1]
    assert _json(client_template(merged, "emulators", emulator_conf), "transport/auth/usrpwd")
    assert set(services["emulators"]["depends_on"]) >= {"zenoh", *INSTANCES}
    # the mTLS router knows the same services, by certificate common name
    by_cn = {s["id"]: s["cert_common_names"] for s in _json(MTLS_ROUTER, "access_control/subjects")}
    assert by_cn["services"] == services_subject


def test_the_fourth_file_is_what_secures_the_shards(
    merged: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without docker-compose.shards.secure.yml the shards (which extend the base file's
    service) get neither TLS nor a user; the secure and shards overlays may come in either
    order before it."""
    three = _merge(COMPOSE_FILE, SECURE_FILE, SHARDS_FILE)["services"]
    for name in SHARDS:
        settings = compose_settings(three[name]["environment"], monkeypatch)
        assert settings.zenoh_config is None and settings.zenoh_connect == ["tcp/zenoh:7447"]
        assert not three[name].get("secrets"), name
    swapped = _merge(COMPOSE_FILE, SHARDS_FILE, SECURE_FILE, SHARDS_SECURE_FILE)["services"]

    def key(svc: dict[str, Any]) -> Any:
        return svc["environment"], svc.get("secrets"), sorted(v["target"] for v in svc["volumes"])

    for name in INSTANCES:
        assert key(swapped[name]) == key(merged["services"][name]), name


@dataclass
class SecureShards:
    """The four merged compose files as local processes behind the TLS + user/password router."""

    endpoint: str
    certs: Path
    token: str
    passwords: dict[str, str]
    urls: dict[str, str]
    router: ChildProcess
    instances: dict[str, ChildProcess]
    emulators: list[ChildProcess]

    @property
    def procs(self) -> list[ChildProcess]:
        """Every process started, in the order they are stopped."""
        return [*self.emulators, *reversed(self.instances.values()), self.router]

    def stop(self) -> None:
        for proc in self.procs:
            proc.stop()

    def get(self, name: str, path: str, **params: Any) -> httpx.Response:
        auth = {"Authorization": f"Bearer {self.token}"}
        return httpx.get(f"{self.urls[name]}{path}", params=params, headers=auth, timeout=5)

    def metric(self, name: str, metric: str, **labels: str) -> float:
        text = httpx.get(f"{self.urls[name]}/metrics", timeout=5).text
        return metric_samples(text, metric, **labels)

    def logs(self) -> str:
        return "\n".join(f"--- {p.log.name}\n{p.output()[-1500:]}" for p in self.procs)


def _fill(template: Path, out: Path, endpoint: str, certs: Path, password: str) -> Path:
    """A docker/ client file as an operator fills it in: this router, CA and password."""
    user = _json(template, "transport/auth/usrpwd")["user"]
    mapping = {
        "tls/zenoh:7447": endpoint,
        "/etc/rfidloc/certs/": f"{certs}/",
        f'password: "{sample_users()[user]}"': f'password: "{password}"',
    }
    text = template.read_text()
    for old, new in mapping.items():
        assert old in text, f"{old!r} not in {template}"
        text = text.replace(old, new)
    out.write_text(text)
    out.chmod(0o400)
    return out


@pytest.fixture(scope="module")
def secure_shards(
    merged: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[SecureShards]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    services = merged["services"]
    tmp = tmp_path_factory.mktemp("shards-secure")
    make_certs(tmp)
    site_file = export_warehouse(tmp)
    passwords = {user: secrets.token_urlsafe(16) for user in sample_users()}
    users_file = tmp / "users.txt"
    users_file.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    users_file.chmod(0o400)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router_text = AUTH_ROUTER.read_text().replace("/etc/zenoh/certs/", f"{tmp}/")
    router_conf = tmp / "router.json5"
    router_conf.write_text(
        router_text.replace("/etc/zenoh/secrets/users.txt", str(users_file))
    )  # the listen endpoint is forced to `endpoint` by router_process

    def client_file(name: str, conf: str) -> Path:
        template = client_template(merged, name, conf)
        user = _json(template, "transport/auth/usrpwd")["user"]
        return _fill(template, tmp / f"zenoh-{name}.json5", endpoint, tmp, passwords[user])

    token, read_token = secrets.token_urlsafe(16), secrets.token_urlsafe(16)
    urls, instances = {}, {}
    for name in INSTANCES:
        svc = services[name]
        conf = svc["environment"]["RFIDLOC_ZENOH_CONFIG"]
        env = svc["environment"] | {
            "RFIDLOC_ZENOH_CONFIG": str(client_file(name, conf)),
            "RFIDLOC_API_TOKEN": token,  # compose passes the same tokens to every instance
            "RFIDLOC_READ_TOKEN": read_token,  # (the instances' bus key derives from both)
        }
        urls[name], instances[name] = local_service(
            svc | {"environment": env},
            endpoint,
            site_file,
            tmp / f"data-{name}",
            tmp / f"{name}.log",
        )
    cmd = services["emulators"]["command"]
    emulator_file = client_file("emulators", cmd[cmd.index("--zenoh-config") + 1])
    emulators = [ChildProcess([], tmp / f"{unit}.log") for unit in UNITS]
    topo = SecureShards(
        endpoint=endpoint,
        certs=tmp,
        token=token,
        passwords=passwords,
        urls=urls,
        router=router_process(endpoint, tmp / "router.log", router_conf),
        instances=instances,
        emulators=emulators,
    )
    try:
        topo.router.start()
        wait_for(lambda: "listening" in topo.router.output() or not topo.router.running, 20.0)
        assert topo.router.running, topo.router.output()
        for name in INSTANCES:
            instances[name].start()
        for name in INSTANCES:  # ready means the Zenoh session is open, through the router
            wait_ready(urls[name], 60.0, instances[name])
        epoch = time.time()
        for unit, proc in zip(UNITS, emulators, strict=True):
            proc.argv = unit_command(SCENARIO, unit, epoch=epoch, seed=1, speed=1.0,
                                     duration_s=None, connect=[],
                                     zenoh_config=str(emulator_file))  # fmt: skip
            proc.start()
        yield topo
    finally:
        topo.stop()


def test_api_instance_serves_both_shards_poses_over_tls(secure_shards: SecureShards) -> None:
    topo = secure_shards

    def entities() -> set[str]:
        answer = topo.get(API, POSES)
        assert answer.status_code == 200, answer.text
        assert all(p.running for p in topo.procs), topo.logs()
        return {p["entity_id"] for p in answer.json()}

    def both() -> bool:
        seen = entities()
        return "agv-a" in seen and bool(seen & {"pallet-a", "pallet-b", "cart-c"})

    assert wait_for(both, 40.0, 0.5), f"{entities()}\n{topo.logs()}"
    m = topo.metric
    for name in SHARDS:
        assert m(name, "rfidloc_poses_published_total", site=SITE) > 0, name
    assert m(API, "rfidloc_poses_mirrored_total", site=SITE) > 0
    assert m(API, "rfidloc_poses_published_total") == 0


def test_forwarded_particles_and_action_cross_tls(secure_shards: SecureShards) -> None:
    """The API instance asks shard-robots for agv-a's particles and shard-dock to reset
    pallet-a, over Zenoh through the router, signed with the deployment's key (never the
    caller's token)."""
    topo = secure_shards
    wait_for(lambda: topo.get(API, f"{ENTITIES}/agv-a/pose").status_code == 200, 40.0, 0.5)
    cloud = topo.get(API, f"{ENTITIES}/agv-a/particles", max=30)
    assert cloud.status_code == 200 and cloud.json()["n"] == 30, cloud.text
    assert httpx.get(f"{topo.urls[API]}{ENTITIES}/agv-a/particles", timeout=5).status_code == 401
    wait_for(
        lambda: topo.get("shard-dock", f"{ENTITIES}/pallet-a/pose").status_code == 200, 40.0, 0.5
    )
    auth = {"Authorization": f"Bearer {topo.token}"}
    reset = httpx.post(f"{topo.urls[API]}{ENTITIES}/pallet-a/reset", headers=auth, timeout=5)
    assert reset.status_code == 200, reset.text
    assert {p["entity_id"] for p in reset.json()} <= {"pallet-a"}, reset.text
    # the API instance estimates neither: both answers came from the shards
    assert topo.metric(API, "rfidloc_payloads_received_total", channel="reads") == 0


def test_a_session_without_credentials_cannot_open(secure_shards: SecureShards) -> None:
    """The router the shards use refuses a client with TLS but no user (nor a shard's user
    with a wrong password), so such a process can neither publish reads nor see poses."""
    topo = secure_shards
    for usrpwd in (None, ("rfidloc-shard-dock", "wrong-password")):
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(client_config(topo.endpoint, topo.certs, usrpwd=usrpwd)).close()


def test_secure_sharded_topology_shuts_down_cleanly(secure_shards: SecureShards) -> None:
    topo = secure_shards
    topo.stop()
    for name, proc in topo.instances.items():
        assert proc.proc is not None and proc.proc.returncode in (0, -15), name
    logs = "\n".join(p.output() for p in topo.procs)
    assert "Traceback" not in logs, topo.logs()
    assert not any(pw in logs for pw in (*topo.passwords.values(), topo.token))
