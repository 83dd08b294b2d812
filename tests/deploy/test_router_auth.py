"""docker/zenoh-router-secure-auth.json5 for real: TLS, user/password and ACL by user name.

A real router process (the Python stand-in for zenohd) with the hardened config, a real
``rfidloc serve`` and a real emulator unit, both configured by the client files in docker/
(rendered with this test's certificates, endpoint and random passwords). Then intruders:
no credentials, a wrong password, an unknown user (none can open a session), a peer that
keeps retrying (opens with no transport: nothing it publishes is counted by the service, it
receives no pose while a legitimate consumer does), and an authenticated consumer whose
forged read the ACL drops. A read from an authenticated reader, which the service counts,
shows the measurement would see an intruder's.
"""

from __future__ import annotations

import json
import secrets
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh
from zenoh_secure import client_config, make_certs

from rfidloc import wire
from rfidloc.emulate.supervisor import unit_command
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.reliability.procs import metric_samples
from rfidloc.scenarios.schema import load_scenario
from rfidloc.sites import dump_site
from rfidloc_client.local import ChildProcess, router_process, serve_process, wait_ready

DOCKER = Path(__file__).parents[2] / "docker"
AUTH_ROUTER = DOCKER / "zenoh-router-secure-auth.json5"
MTLS_ROUTER = DOCKER / "zenoh-router-secure.json5"
SAMPLE_USERS = DOCKER / "zenoh-users.sample.txt"
CLIENTS = {"rfidloc-service": DOCKER / "zenoh-client-service.json5",
           "emulator": DOCKER / "zenoh-client-emulator.json5"}  # fmt: skip
SCENARIO, SITE, UNIT = "warehouse-demo", "warehouse", "reader-dock-reader"
POSES = f"{wire.PREFIX}/{SITE}/poses/**"
#: how long an intruder is given to publish and to receive, while poses flow
WINDOW_S = 3.0


def sample_users() -> dict[str, str]:
    """``user -> password`` of the sample dictionary (one ``user:password`` a line)."""
    lines = [ln for ln in SAMPLE_USERS.read_text().splitlines() if ln.strip()]
    return dict(ln.split(":", 1) for ln in lines)


def _json(path: Path, key: str) -> Any:
    """One key of a Zenoh JSON5 config file, as zenoh parses it."""
    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


def test_configs_are_consistent() -> None:
    """Same rules and policies as the mTLS router, subjects by user name instead of CN, and
    every user the ACL or a client file names is in the sample dictionary."""
    for key in ("access_control/rules", "access_control/policies"):
        assert _json(AUTH_ROUTER, key) == _json(MTLS_ROUTER, key), key
    subjects = "access_control/subjects"
    by_cn = {s["id"]: s["cert_common_names"] for s in _json(MTLS_ROUTER, subjects)}
    by_user = {s["id"]: s["usernames"] for s in _json(AUTH_ROUTER, subjects)}
    assert by_user == by_cn
    users = sample_users()
    assert {u for names in by_user.values() for u in names} == set(users)
    assert _json(AUTH_ROUTER, "scouting/multicast/enabled") is False
    assert _json(AUTH_ROUTER, "access_control/default_permission") == "deny"
    for user, path in CLIENTS.items():
        auth = _json(path, "transport/auth/usrpwd")
        assert (auth["user"], auth["password"]) == (user, users[user]), path
        assert _json(path, "mode") == "client" and _json(path, "listen/endpoints") == []
        assert _json(path, "scouting/multicast/enabled") is False


@dataclass
class Stack:
    """The router, the service and the emulator, with what the test needs to reach them."""

    endpoint: str
    certs: Path
    passwords: dict[str, str]
    url: str
    router: ChildProcess
    service: ChildProcess
    emulator: ChildProcess

    def session(
        self, user: str | None, password: str | None = None, *, mode: str = "client",
        keep_trying: bool = False,
    ) -> zenoh.Config:  # fmt: skip
        """A client config as ``user`` (its own password unless ``password``; None: none)."""
        usrpwd = None if user is None else (user, password or self.passwords[user])
        return client_config(
            self.endpoint, self.certs, usrpwd=usrpwd, mode=mode, keep_trying=keep_trying
        )

    def metric(self, name: str, **labels: str) -> float:
        return metric_samples(httpx.get(f"{self.url}/metrics", timeout=5).text, name, **labels)


def _render(template: Path, out: Path, mapping: dict[str, str]) -> Path:
    text = template.read_text()
    for old, new in mapping.items():
        assert old in text, f"{old!r} not in {template}"
        text = text.replace(old, new)
    out.write_text(text)
    return out


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    tmp = tmp_path_factory.mktemp("auth")
    make_certs(tmp)
    passwords = {user: secrets.token_urlsafe(16) for user in sample_users()}
    users_file = tmp / "users.txt"
    users_file.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    users_file.chmod(0o400)
    endpoint, http_port = f"tls/localhost:{free_port()}", free_port()
    router_conf = _render(
        AUTH_ROUTER,
        tmp / "router.json5",
        {"/etc/zenoh/certs/": f"{tmp}/", "/etc/zenoh/secrets/users.txt": str(users_file)},
    )
    client_files = {
        user: _render(
            template,
            tmp / f"{user}.json5",
            {
                "tls/zenoh:7447": endpoint,
                "/etc/rfidloc/certs/": f"{tmp}/",
                sample_users()[user]: passwords[user],
            },
        )
        for user, template in CLIENTS.items()
    }
    site_file = tmp / "warehouse.yaml"
    site_file.write_text(dump_site(load_scenario(SCENARIO).site))
    router = router_process(endpoint, tmp / "router.log", router_conf)
    service = serve_process(
        {
            "RFIDLOC_PORT": str(http_port),
            "RFIDLOC_DB_PATH": str(tmp / "db.sqlite3"),
            "RFIDLOC_SITE_FILES": f'["{site_file}"]',
            "RFIDLOC_ZENOH_CONFIG": str(client_files["rfidloc-service"]),
        },
        tmp / "service.log",
    )
    emulator = ChildProcess([], tmp / "emulator.log")
    url = f"http://127.0.0.1:{http_port}"
    try:
        router.start()
        wait_for(lambda: "listening" in router.output() or not router.running, 20.0)
        assert router.running, router.output()
        service.start()
        wait_ready(url, 60.0, service)
        emulator.argv = unit_command(SCENARIO, UNIT, epoch=time.time(), seed=1, speed=1.0,
                                     duration_s=None, connect=[],
                                     zenoh_config=str(client_files["emulator"]))  # fmt: skip
        emulator.start()
        yield Stack(endpoint, tmp, passwords, url, router, service, emulator)
    finally:
        for proc in (emulator, service, router):
            proc.stop()


def test_authenticated_emulator_feeds_the_service(stack: Stack) -> None:
    """Rounds from the emulator (user ``emulator``) keep being applied and poses come out.

    30 rounds, not 1: behind an ACL that hid the service's subscription from readers, the
    emulator's declared publisher delivered its first round and then nothing."""
    rounds = "rfidloc_rounds_received_total"
    wait_for(lambda: stack.metric(rounds, site=SITE) >= 30, 60.0, 0.2)
    poses = wait_for(
        lambda: httpx.get(f"{stack.url}/api/v1/sites/{SITE}/poses", timeout=5).json(), 60.0, 0.2
    )
    assert {p["kind"] for p in poses} >= {"object"}
    # the passwords are in the client files only: never in what the processes print
    for proc in (stack.service, stack.emulator):
        assert not any(pw in proc.output() for pw in stack.passwords.values())


@pytest.mark.parametrize(
    ("user", "password"),
    [(None, None), ("emulator", "wrong-password"), ("intruder", "whatever")],
    ids=["no-credentials", "wrong-password", "unknown-user"],
)
def test_without_valid_credentials_no_session_opens(
    stack: Stack, user: str | None, password: str | None
) -> None:
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(stack.session(user, password or "x")).close()
    # the same config with the right password opens: only the credentials differ
    if user == "emulator":
        zenoh.open(stack.session(user)).close()


def _forged_round(seq: int) -> bytes:
    read = wire.TagRead(epc="E2000017221101441890ABCD", rssi_dbm=-55.0)
    return wire.encode(wire.ReadRound(reader_id="dock-reader", seq=seq, t=time.time(),
                                      antenna=1, reads=[read]))  # fmt: skip


def test_intruders_neither_publish_nor_receive(stack: Stack) -> None:
    """During one window while poses flow: a peer without credentials that keeps retrying and
    an authenticated consumer both put reads for site ``intruded`` (a drop the service would
    count as unknown_site) and forged poses, and subscribe to poses. Another authenticated
    consumer (the observer) receives the service's poses and no forged one; the intruder
    receives nothing and has no transport; no forged read is counted. Then the controls: a
    reader's round for ``intruded`` is counted, a pose put as the service is observed."""
    wait_for(lambda: stack.metric("rfidloc_poses_published_total", site=SITE) > 0, 60.0, 0.2)
    unknown_site = {"channel": "reads", "reason": "unknown_site"}
    before = stack.metric("rfidloc_dropped_total", **unknown_site)
    got: dict[str, list[str]] = {"intruder": [], "observer": []}
    sessions = {
        "intruder": zenoh.open(stack.session(None, mode="peer", keep_trying=True)),
        "forger": zenoh.open(stack.session("consumer")),
        "observer": zenoh.open(stack.session("consumer")),
    }
    forged_read, forged_pose = wire.reads_key("intruded", "dock-reader"), wire.pose_key(SITE, "x")
    control_pose = wire.pose_key(SITE, "control")
    subs = []
    try:
        for name in got:
            subs.append(
                sessions[name].declare_subscriber(
                    POSES, lambda x, n=name: got[n].append(str(x.key_expr))
                )
            )
        deadline, seq = time.monotonic() + WINDOW_S, 0
        while time.monotonic() < deadline:
            for name in ("intruder", "forger"):
                sessions[name].put(forged_read, _forged_round(seq))
                sessions[name].put(forged_pose, b'{"forged": true}')
            seq += 1
            time.sleep(0.1)
        intruder = sessions["intruder"].info
        assert list(intruder.routers_zid()) == [] and list(intruder.peers_zid()) == []
        # a session's own puts reach its own subscribers locally: not from the bus
        from_bus = [k for k in got["intruder"] if k != forged_pose]
        figures = {"forged_each": seq, "poses_to_observer": len(got["observer"]),
                   "poses_to_intruder": len(from_bus)}  # fmt: skip
        print(json.dumps({"router_auth": figures}))  # quoted in docs/reliability.md (-s)
        assert got["observer"], "no pose reached the authenticated observer in the window"
        assert forged_pose not in got["observer"]
        assert from_bus == []
        assert stack.metric("rfidloc_dropped_total", **unknown_site) == before, (
            f"{seq} forged rounds each from the intruder and the consumer"
        )
        # controls: what the test would have seen had a forged message got through
        sessions["reader"] = zenoh.open(stack.session("reader"))
        sessions["service"] = zenoh.open(stack.session("rfidloc-service"))
        time.sleep(0.5)  # the service's subscription reaches the new sessions
        sessions["reader"].put(forged_read, _forged_round(0))
        sessions["service"].put(control_pose, b'{"control": true}')
        wait_for(lambda: stack.metric("rfidloc_dropped_total", **unknown_site) == before + 1, 10.0)
        wait_for(lambda: control_pose in got["observer"], 10.0)
        assert control_pose not in got["intruder"]
    finally:
        for sub in subs:
            sub.undeclare()
        for session in sessions.values():
            session.close()


def test_an_emulator_restart_is_seen_through_liveliness(stack: Stack) -> None:
    """A restarted emulator (seq from 0) is recognised by its liveliness token, so its rounds
    are applied again at once (behind an ACL without the service's liveliness rights the
    service never saw a reader's token)."""
    restarts = {"site": SITE, "detected_by": "liveliness"}
    rounds = "rfidloc_rounds_received_total"
    before = stack.metric("rfidloc_source_restarts_total", **restarts)
    stack.emulator.stop()
    argv = stack.emulator.argv
    argv[argv.index("--epoch") + 1] = repr(time.time())  # a new process: seq starts over
    applied = stack.metric(rounds, site=SITE)
    stack.emulator.start()
    wait_for(lambda: stack.metric("rfidloc_source_restarts_total", **restarts) > before, 30.0)
    wait_for(lambda: stack.metric(rounds, site=SITE) >= applied + 10, 60.0, 0.1)


def test_service_and_emulator_authenticate_again_after_a_router_restart(stack: Stack) -> None:
    """Rotating or revoking a password needs a router restart (the dictionary is read at
    start): the service and the emulator reconnect with their credentials by themselves."""
    rounds = "rfidloc_rounds_received_total"
    stack.router.stop()
    before = stack.metric(rounds, site=SITE)
    down = time.monotonic()
    stack.router.start()
    wait_for(lambda: stack.router.output().count("listening") == 2 or not stack.router.running)
    assert stack.router.running, stack.router.output()
    back = time.monotonic()
    wait_for(lambda: stack.metric(rounds, site=SITE) > before, 60.0, 0.05)
    resumed = time.monotonic()
    wait_for(lambda: stack.metric(rounds, site=SITE) >= before + 10, 60.0, 0.1)  # and goes on
    figures = {"down_s": round(back - down, 2), "resumed_after_s": round(resumed - back, 2)}
    print(json.dumps({"router_auth_restart": figures}))
    assert stack.service.running and stack.emulator.running


def _bridge_file(stack: Stack, out: Path, password: str | None) -> Path:
    """docker/zenoh-client-emulator.json5 as an operator adapts it for the LLRP bridge: user
    ``bridge`` with ``password``; None: no credentials and no waiting (fails at once)."""
    mapping = {"tls/zenoh:7447": stack.endpoint, "/etc/rfidloc/certs/": f"{stack.certs}/"}
    if password is None:
        mapping |= {'auth: { usrpwd: { user: "emulator", password: "CHANGE-ME-emulator" } },': "",
                    "timeout_ms: -1,": "", "exit_on_failure: false,": ""}  # fmt: skip
    else:
        mapping |= {'user: "emulator"': 'user: "bridge"', "CHANGE-ME-emulator": password}
    return _render(CLIENTS["emulator"], out, mapping)


def test_the_llrp_bridge_delivers_with_its_credentials_only(stack: Stack, tmp_path: Path) -> None:
    """The bridge's Zenoh path configured by ``--zenoh-config`` (user ``bridge``): its rounds
    reach the service through the router's ACL, counted one for one (site ``bridged`` is not
    loaded, so each is an ``unknown_site`` drop no other process makes). Without credentials
    ``rfidloc bridge llrp --zenoh-config`` cannot connect: exit 1 with zenoh's reason, before
    it tries the reader, and the service counts nothing more."""
    from rfidloc_client.llrp_bridge import BridgeConfig, make_sender

    unknown_site = {"channel": "reads", "reason": "unknown_site"}
    before = stack.metric("rfidloc_dropped_total", **unknown_site)
    good = _bridge_file(stack, tmp_path / "bridge.json5", stack.passwords["bridge"])
    config = BridgeConfig(host="unused", site="bridged", reader_id="gate", zenoh_config=str(good))
    send, close = make_sender(config)
    try:
        seq = iter(range(1_000_000))

        def one_round() -> None:
            send([wire.ReadRound(reader_id="gate", seq=next(seq), t=time.time(), antenna=1)])

        # the declared publisher delivers once the router has told it of the service's
        # subscription; from then on every round counts
        wait_for(lambda: one_round() or stack.metric("rfidloc_dropped_total", **unknown_site)
                 > before, 20.0, 0.2)  # fmt: skip
        time.sleep(0.5)  # the rounds still in flight arrive
        counted = stack.metric("rfidloc_dropped_total", **unknown_site)
        for _ in range(20):
            one_round()
        wait_for(lambda: stack.metric("rfidloc_dropped_total", **unknown_site) >= counted + 20, 10)
        time.sleep(0.5)
        assert stack.metric("rfidloc_dropped_total", **unknown_site) == counted + 20
    finally:
        close()
    counted = stack.metric("rfidloc_dropped_total", **unknown_site)
    no_creds = _bridge_file(stack, tmp_path / "no-creds.json5", None)
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp", "127.0.0.1", "--port",
         str(free_port()), "--site", "bridged", "--reader-id", "gate",
         "--zenoh-config", str(no_creds)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr
    assert "rfidloc bridge llrp: zenoh: Unable to connect" in out.stderr
    assert "Traceback" not in out.stderr
    assert stack.metric("rfidloc_dropped_total", **unknown_site) == counted


def test_emulate_refuses_a_bad_zenoh_config_naming_it(tmp_path: Path) -> None:
    """A missing or malformed ``--zenoh-config`` stops ``rfidloc emulate`` before any unit
    starts, with exit code 2 and the file's name in the message."""
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: client")  # unterminated, and client unquoted
    for path in (tmp_path / "missing.json5", bad):
        out = subprocess.run(
            [sys.executable, "-m", "rfidloc.cli", "emulate", SCENARIO, "--zenoh-config", str(path)],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert out.returncode == 2, out.stderr
        assert f"zenoh config {path}" in out.stderr and "processes" not in out.stdout


def test_compose_overlay_mounts_what_the_configs_name() -> None:
    """docker-compose.secure.yml on top of the base file is valid, and every path the router
    and client configs name is mounted where they look for it (no engine needed)."""
    from test_deploy import COMPOSE_FILE, compose_config

    out = compose_config(COMPOSE_FILE, DOCKER / "docker-compose.secure.yml")
    assert out.returncode == 0, out.stderr
    services = json.loads(out.stdout)["services"]

    def mounts(name: str) -> dict[str, str]:
        svc = services[name]
        found = {v["target"]: v["source"] for v in svc.get("volumes", [])}
        return found | {s["target"]: f"secret:{s['source']}" for s in svc.get("secrets", [])}

    router = mounts("zenoh")
    (flag, router_conf) = services["zenoh"]["command"]
    assert flag == "-c" and Path(router[router_conf]) == AUTH_ROUTER
    tls = _json(AUTH_ROUTER, "transport/link/tls")
    for path in (tls["listen_certificate"], tls["listen_private_key"]):
        assert str(Path(path).parent) in router, path
    assert _json(AUTH_ROUTER, "transport/auth/usrpwd")["dictionary_file"] in router
    port = _json(AUTH_ROUTER, "listen/endpoints")[0].rsplit(":", 1)[1]
    service_conf = services["service"]["environment"]["RFIDLOC_ZENOH_CONFIG"]
    cmd = services["emulators"]["command"]
    emulator_conf = cmd[cmd.index("--zenoh-config") + 1]
    for name, conf, template in (("service", service_conf, CLIENTS["rfidloc-service"]),
                                 ("emulators", emulator_conf, CLIENTS["emulator"])):  # fmt: skip
        assert mounts(name)[conf].startswith("secret:")  # the password file is a secret
        assert _json(template, "transport/link/tls")["root_ca_certificate"] in mounts(name)
        assert _json(template, "connect/endpoints") == [f"tls/zenoh:{port}"]
