"""`rfidloc zenoh-acl` for real: one Zenoh user per reader and robot, each writing only its
own keys.

A real router process (the Python stand-in for zenohd) with the config the command
generates from docker/zenoh-router-secure-auth.json5 and the service tests' lab site, a
real ``rfidloc serve`` behind it as ``rfidloc-service``, and sessions authenticated as the
lab's readers and robot. Each identity's rounds on its own key are counted; the same
rounds put by another identity on that key are not (the router drops them), nor is
odometry put by a reader.
"""

from __future__ import annotations

import json
import secrets
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zenoh
from zenoh_secure import client_config, make_certs

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.reliability.procs import metric_samples
from rfidloc_client.local import ChildProcess, router_process, serve_process, wait_ready

DOCKER = Path(__file__).parents[2] / "docker"
TEMPLATE = DOCKER / "zenoh-router-secure-auth.json5"
LAB = Path(__file__).parents[1] / "service" / "data" / "lab.yaml"
USERS = ("lab/reader/fix0", "lab/reader/hf0", "lab/robot/r1", "rfidloc-service")

pytestmark = pytest.mark.timeout(180)


def _round(reader: str, seq: int) -> bytes:
    reads = [wire.TagRead(epc="B0B0001", rssi_dbm=-46.0)]
    return wire.encode(
        wire.ReadRound(reader_id=reader, seq=seq, t=time.time(), antenna=1, reads=reads)
    )


def _odom(seq: int) -> bytes:
    return wire.encode(
        wire.Odometry(robot_id="r1", seq=seq, t=time.time(), dx=0.01, dy=0.0, dtheta=0.0)
    )


def test_generated_acl_has_one_identity_per_source_and_no_role_publisher() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "zenoh-acl", str(LAB), "--template", str(TEMPLATE)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    acl = json.loads(out.stdout)["access_control"]
    users = {u for s in acl["subjects"] for u in s["usernames"]}
    assert {"lab/reader/uhf0", "lab/reader/hf0", "lab/reader/fix0", "lab/robot/r1"} <= users
    assert not users & {"reader", "bridge", "emulator"}, "role-wide publishers stay out"
    rules = {r["id"]: r for r in acl["rules"]}
    by_user = {
        u: [k for p in acl["policies"] if s["id"] in p["subjects"] for r in p["rules"]
            if "put" in rules[r]["messages"] and "ingress" in rules[r]["flows"]
            for k in rules[r]["key_exprs"]]
        for s in acl["subjects"] for u in s["usernames"]
    }  # fmt: skip
    assert by_user["lab/reader/fix0"] == ["rfid/v1/lab/reads/fix0", "rfid/v1/lab/alive/reader/fix0"]
    assert "rfid/v1/lab/odom/r1" in by_user["lab/robot/r1"]
    assert "rfid/v1/lab/reads/uhf0" in by_user["lab/robot/r1"]  # the reader it carries
    assert "rfid/v1/lab/reads/fix0" not in by_user["lab/robot/r1"]


@pytest.fixture(scope="module")
def stack(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[str, str, Path, dict[str, str]]]:
    """(HTTP url, router endpoint, certificate dir, user -> password)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    from rfidloc.sites import load_site
    from rfidloc.zenoh_acl import router_config

    tmp = tmp_path_factory.mktemp("acl")
    make_certs(tmp)
    passwords = {u: secrets.token_urlsafe(16) for u in USERS}
    users_file = tmp / "users.txt"
    users_file.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    endpoint, http_port = f"tls/localhost:{free_port()}", free_port()
    conf = router_config(TEMPLATE, [load_site(LAB)])
    conf["listen"]["endpoints"] = [endpoint]
    conf["transport"]["link"]["tls"] |= {"listen_private_key": str(tmp / "router-key.pem"),
                                         "listen_certificate": str(tmp / "router.pem")}  # fmt: skip
    conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(users_file)
    (tmp / "router.json5").write_text(json.dumps(conf))
    service_conf = tmp / "service.json5"
    service_conf.write_text(
        (DOCKER / "zenoh-client-service.json5").read_text()
        .replace("tls/zenoh:7447", endpoint)
        .replace("/etc/rfidloc/certs/", f"{tmp}/")
        .replace("CHANGE-ME-service", passwords["rfidloc-service"])
    )  # fmt: skip
    router = router_process(endpoint, tmp / "router.log", tmp / "router.json5")
    service = serve_process(
        {"RFIDLOC_PORT": str(http_port), "RFIDLOC_DB_PATH": str(tmp / "db.sqlite3"),
         "RFIDLOC_SITE_FILES": f'["{LAB}"]', "RFIDLOC_ZENOH_CONFIG": str(service_conf)},
        tmp / "service.log",
    )  # fmt: skip
    procs: list[ChildProcess] = [router, service]
    url = f"http://127.0.0.1:{http_port}"
    try:
        router.start()
        wait_for(lambda: "listening" in router.output() or not router.running, 20.0)
        assert router.running, router.output()
        service.start()
        wait_ready(url, 60.0, service)
        yield url, endpoint, tmp, passwords
    finally:
        for proc in reversed(procs):
            proc.stop()


def test_one_credential_cannot_write_another_sources_keys(
    stack: tuple[str, str, Path, dict[str, str]],
) -> None:
    """hf0's credential puts rounds on fix0's key and odometry on r1's, fix0's odometry on
    r1's (seqs 0-19), then each owner its own (seqs 20-39, which would continue the
    forgeries' seqs had they got through): exactly the owners' messages are counted."""
    base, endpoint, certs, passwords = stack
    sessions: dict[str, zenoh.Session] = {}

    def count(name: str) -> float:
        text = httpx.get(f"{base}/metrics", timeout=5).text
        return metric_samples(text, name, site="lab")

    try:
        for user in ("lab/reader/fix0", "lab/reader/hf0", "lab/robot/r1"):
            sessions[user] = zenoh.open(
                client_config(endpoint, certs, usrpwd=(user, passwords[user]))
            )
        time.sleep(0.5)  # the service's subscription reaches the new sessions
        rounds0, odom0 = (
            count("rfidloc_rounds_received_total"),
            count("rfidloc_odometry_received_total"),
        )
        n = 20
        for i in range(n):  # forgeries: hf0's credential on fix0's key and on r1's odometry
            sessions["lab/reader/hf0"].put(wire.reads_key("lab", "fix0"), _round("fix0", i))
            sessions["lab/reader/hf0"].put(wire.odom_key("lab", "r1"), _odom(i))
            sessions["lab/reader/fix0"].put(wire.odom_key("lab", "r1"), _odom(i))
        for i in range(n):  # controls: each credential on its own key
            sessions["lab/reader/fix0"].put(wire.reads_key("lab", "fix0"), _round("fix0", n + i))
            sessions["lab/robot/r1"].put(wire.odom_key("lab", "r1"), _odom(n + i))
        wait_for(lambda: count("rfidloc_rounds_received_total") >= rounds0 + n, 20.0)
        wait_for(lambda: count("rfidloc_odometry_received_total") >= odom0 + n, 20.0)
        time.sleep(1.0)  # anything forged still in flight arrives
        got = {
            "rounds": count("rfidloc_rounds_received_total") - rounds0,
            "odometry": count("rfidloc_odometry_received_total") - odom0,
        }
        print(json.dumps({"acl_per_source": {"forged_each": n, "counted": got}}))
        assert got == {"rounds": n, "odometry": n}, "only the owners' messages are counted"
    finally:
        for s in sessions.values():
            s.close()
