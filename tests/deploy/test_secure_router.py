"""docker/zenoh-router-secure.json5 for real: mTLS and access control on a loopback router.

Certificates come from openssl in tmp_path (``zenoh_secure.make_certs``); the router and its
clients are real Zenoh sessions over ``tls/localhost``.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from zenoh_secure import client_config, make_certs

from rfidloc import wire
from rfidloc.ports import free_port

SECURE = Path(__file__).parents[2] / "docker" / "zenoh-router-secure.json5"


@pytest.fixture
def secure_router(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    make_certs(tmp_path)
    endpoint = f"tls/localhost:{free_port()}"
    text = SECURE.read_text().replace("/etc/zenoh/certs/", f"{tmp_path}/")
    conf = zenoh.Config.from_json5(text.replace("tls/[::]:7447", endpoint))
    router = zenoh.open(conf)
    try:
        yield endpoint, tmp_path
    finally:
        router.close()


def test_roles_are_enforced_by_the_router(secure_router: tuple[str, Path]) -> None:
    endpoint, certs = secure_router
    sessions = {
        role: zenoh.open(client_config(endpoint, certs, role))
        for role in ("service", "consumer", "reader")
    }
    service, consumer, reader = sessions["service"], sessions["consumer"], sessions["reader"]
    got: dict[str, list[str]] = {"service": [], "consumer": [], "service-poses": []}
    declared = []
    try:
        declared.append(
            service.declare_subscriber(
                "rfid/v1/*/reads/*", lambda s: got["service"].append(str(s.key_expr))
            )
        )
        declared.append(
            service.declare_queryable(
                "rfid/v1/*/poses/**", lambda q: q.reply("rfid/v1/lab/poses/r1", b"{}")
            )
        )
        declared.append(
            consumer.declare_subscriber(
                "rfid/v1/*/poses/**", lambda s: got["consumer"].append(str(s.key_expr))
            )
        )
        declared.append(
            service.declare_subscriber(
                "rfid/v1/*/poses/**", lambda s: got["service-poses"].append(str(s.key_expr))
            )
        )
        time.sleep(1.0)  # declarations propagate through the router
        reader.put("rfid/v1/lab/reads/fix0", b"{}")  # allowed: readers publish reads
        consumer.put("rfid/v1/lab/reads/forged", b"{}")  # denied: consumers only read poses
        reader.put("rfid/v1/lab/poses/fake", b"{}")  # denied: readers do not publish poses
        consumer.put("rfid/v1/lab/poses/forged", b"{}")  # denied: consumers publish nothing
        service.put("rfid/v1/lab/poses/r1", b"{}")  # allowed: the service publishes poses
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (got["service"] and got["consumer"]):
            time.sleep(0.05)
        time.sleep(0.5)  # let anything that should have been denied arrive, if it would
        assert got["service"] == ["rfid/v1/lab/reads/fix0"]
        # the consumer's own put reaches its own subscriber locally, nobody else's
        assert got["consumer"] == ["rfid/v1/lab/poses/forged", "rfid/v1/lab/poses/r1"]
        assert got["service-poses"] == ["rfid/v1/lab/poses/r1"]
        replies = [r.ok for r in consumer.get("rfid/v1/lab/poses/**", timeout=3.0)]
        assert [str(r.key_expr) for r in replies if r is not None] == ["rfid/v1/lab/poses/r1"]
    finally:
        for d in declared:
            d.undeclare()
        for s in sessions.values():
            s.close()


def test_a_client_without_a_certificate_is_refused(secure_router: tuple[str, Path]) -> None:
    endpoint, certs = secure_router
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config(endpoint, certs, None)).close()


def test_a_readers_declared_publisher_reaches_the_service(secure_router: tuple[str, Path]) -> None:
    """The emulators publish through declared publishers, which drop what they believe nobody
    subscribes to: the router must let readers see the service's input subscriptions (rule
    ``see-input-subscribers``; without it none of these 20 rounds arrived)."""
    endpoint, certs = secure_router
    service = zenoh.open(client_config(endpoint, certs, "service"))
    reader = zenoh.open(client_config(endpoint, certs, "reader"))
    got: list[bytes] = []
    # the service's own subscription key (wire.INGEST_KEY), which the rule must let readers see
    sub = service.declare_subscriber(wire.INGEST_KEY, lambda s: got.append(s.payload.to_bytes()))
    pub = reader.declare_publisher(
        "rfid/v1/lab/reads/fix0", congestion_control=zenoh.CongestionControl.BLOCK
    )
    try:
        time.sleep(1.0)  # declarations propagate through the router
        for i in range(20):
            pub.put(str(i).encode())
            time.sleep(0.02)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and len(got) < 20:
            time.sleep(0.05)
        assert got == [str(i).encode() for i in range(20)]
    finally:
        pub.undeclare()
        sub.undeclare()
        reader.close()
        service.close()


def test_the_service_sees_a_readers_liveliness_token(secure_router: tuple[str, Path]) -> None:
    """The service learns of reader restarts from ``rfid/v1/*/alive/reader/*`` tokens; its
    rule must allow ``declare_liveliness_subscriber`` (without it nothing arrived)."""
    endpoint, certs = secure_router
    service = zenoh.open(client_config(endpoint, certs, "service"))
    reader = zenoh.open(client_config(endpoint, certs, "reader"))
    got: list[tuple[str, str]] = []
    sub = service.liveliness().declare_subscriber(
        f"{wire.PREFIX}/*/alive/reader/*", lambda s: got.append((str(s.kind), str(s.key_expr)))
    )
    key = wire.alive_reader_key("lab", "fix0")
    try:
        time.sleep(0.5)  # the declaration propagates through the router
        token = reader.liveliness().declare_token(key)
        time.sleep(0.5)
        token.undeclare()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and len(got) < 2:
            time.sleep(0.05)
        assert got == [("SampleKind.PUT", key), ("SampleKind.DELETE", key)]
    finally:
        sub.undeclare()
        reader.close()
        service.close()


def test_a_consumers_latest_sees_the_service_token_and_cannot_declare_one(
    secure_router: tuple[str, Path],
) -> None:
    """ZenohPoses.latest() through the secure router: the consumer may query the service's
    token (rfid/v1/{site}/alive/service/{instance}/{zid}) and takes the service's reply; a
    token the consumer declares itself does not reach anyone."""
    from rfidloc_client.zenoh_poses import ZenohPoses

    endpoint, certs = secure_router
    service = zenoh.open(client_config(endpoint, certs, "service"))
    other = zenoh.open(client_config(endpoint, certs, "consumer"))
    pose = wire.encode(
        wire.PoseMessage(site="lab", entity_id="r1", kind="robot", frame="world", t=1.0,
                         t_update=1.0, x=1.0, y=2.0, theta=0.0,
                         cov=[[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]],
                         estimator="hf_mcl", variant="faithful", status="converged")
    )  # fmt: skip
    zid = str(service.zid())
    declared = [
        service.liveliness().declare_token(wire.alive_service_id_key("lab", "rfidloc", zid)),
        service.declare_queryable("rfid/v1/*/poses/**", lambda q: q.reply(
            "rfid/v1/lab/poses/r1", pose)),
        other.liveliness().declare_token(  # denied: consumers may not claim to serve a site
            wire.alive_service_id_key("lab", "rfidloc", str(other.zid()))
        ),
    ]  # fmt: skip
    try:
        with ZenohPoses(config=client_config(endpoint, certs, "consumer")) as zp:
            deadline = time.monotonic() + 10.0
            sessions: dict[str, set[str]] = {}
            while time.monotonic() < deadline and not sessions:
                sessions = zp.service_sessions("lab")
                time.sleep(0.1)
            time.sleep(0.5)  # a denied token would have arrived by now
            assert zp.service_sessions("lab") == {"lab": {zid}}
            assert [(p.entity_id, p.x) for p in zp.latest("lab")] == [("r1", 1.0)]
    finally:
        for d in declared:
            d.undeclare()
        service.close()
        other.close()
