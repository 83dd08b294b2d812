"""Signed reads and odometry (``RFIDLOC_REQUIRE_SIGNED_INPUTS``): a rogue's round is dropped.

Real parts: `rfidloc serve` (the lab site) in a subprocess with the bus key and the setting
on, our own Zenoh peer on loopback publishing unsigned, wrongly signed and signed rounds and
odometry, and the LLRP/IoT bridges' sender (``open_sender``) given the key.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zenoh
from pydantic import SecretStr, ValidationError
from service_support import LAB, READ, Server, box_round, hf_round, metric, odom

from rfidloc import wire
from rfidloc.busauth import (
    BusAuth,
    InputSigner,
    Unauthenticated,
    WrongSigner,
    bus_key,
    format_source_key,
    hkdf_sha256,
    parse_source_key,
    source_key,
)
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.service.settings import ServiceSettings
from rfidloc.zenoh_config import session_config
from rfidloc_client.llrp_bridge import open_sender

pytestmark = pytest.mark.timeout(120)

KEY = "signed-inputs-key-of-the-test"
"""``RFIDLOC_BUS_KEY`` of the service and of the honest publishers."""


@pytest.fixture(scope="module")
def signed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, zenoh.Session]]:
    """The lab service requiring signed inputs, and a Zenoh peer of ours connected to it."""
    tmp = tmp_path_factory.mktemp("signed")
    env = {"RFIDLOC_BUS_KEY": KEY, "RFIDLOC_REQUIRE_SIGNED_INPUTS": "true"}
    srv = Server(db=tmp / "db.sqlite3", log=tmp / "server.log", sites=[LAB], env=env)
    srv.start()
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[srv.zenoh_endpoint])
    session = zenoh.open(conf)
    try:
        wait_for(lambda: bool(list(session.info.peers_zid())), timeout=10)
        time.sleep(0.3)
        yield srv, session
    finally:
        session.close()
        srv.stop()


def _counts(http: httpx.Client) -> dict[str, float]:
    return {
        "rounds": metric(http, "rfidloc_rounds_received_total", site="lab"),
        "odom": metric(http, "rfidloc_odometry_received_total", site="lab"),
        "reads_unauth": metric(
            http, "rfidloc_dropped_total", channel="reads", reason="unauthenticated"
        ),
        "odom_unauth": metric(
            http, "rfidloc_dropped_total", channel="odom", reason="unauthenticated"
        ),
    }


def test_unsigned_and_wrongly_signed_inputs_are_dropped_and_counted_signed_ones_applied(
    signed: tuple[Server, zenoh.Session],
) -> None:
    """n unsigned and n wrongly signed rounds and odometry messages (another key, and the
    right key over another payload) are dropped, counted ``unauthenticated`` on their
    channel, and move nothing; n signed with the bus key are all applied."""
    srv, bus = signed
    n = 5
    honest = InputSigner("test-reader", master=bus_key(KEY))
    rogue = InputSigner("rogue", master=bus_key("another-key-of-a-rogue"))
    reads_key, odom_key = wire.reads_key("lab", "fix0"), wire.odom_key("lab", "r1")
    with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
        start = _counts(http)
        for _ in range(n):
            for key, payload in (
                (reads_key, wire.encode(box_round(time.time()))),
                (odom_key, wire.encode(odom(time.time()))),
            ):
                bus.put(key, payload)  # unsigned
                bus.put(key, payload, attachment=rogue.sign(key, payload))
                other = honest.sign(key, payload + b" ")  # a signature of another body
                bus.put(key, payload, attachment=other)
            time.sleep(0.02)
        rogues = 3 * n
        wait_for(lambda: _counts(http)["reads_unauth"] - start["reads_unauth"] >= rogues, 20)
        wait_for(lambda: _counts(http)["odom_unauth"] - start["odom_unauth"] >= rogues, 20)
        time.sleep(0.3)  # anything else in flight has arrived
        mid = _counts(http)
        assert http.get("/api/v1/sites/lab/entities/box/pose").status_code == 404
        for _ in range(n):
            for key, payload in (
                (reads_key, wire.encode(box_round(time.time()))),
                (odom_key, wire.encode(odom(time.time()))),
            ):
                bus.put(key, payload, attachment=honest.sign(key, payload))
            time.sleep(0.02)
        wait_for(lambda: _counts(http)["rounds"] - mid["rounds"] >= n, 20)
        wait_for(lambda: _counts(http)["odom"] - mid["odom"] >= n, 20)
        time.sleep(0.3)
        end = _counts(http)
        assert wait_for(
            lambda: http.get("/api/v1/sites/lab/entities/box/pose").status_code == 200, 20
        )
    dropped = {k: mid[k] - start[k] for k in start}
    applied = {k: end[k] - mid[k] for k in start}
    assert dropped == {"rounds": 0, "odom": 0, "reads_unauth": rogues, "odom_unauth": rogues}
    assert applied == {"rounds": n, "odom": n, "reads_unauth": 0, "odom_unauth": 0}


def _issued(source: str) -> InputSigner:
    """The signer of one source holding only its issued key (``rfidloc keys derive``)."""
    key = format_source_key(source, source_key(bus_key(KEY), source))
    return InputSigner.of_issued(source, [key])


def test_one_sources_key_cannot_write_another_sources_stream(
    signed: tuple[Server, zenoh.Session],
) -> None:
    """Over real Zenoh, holders of issued keys: reader fix0's key signing (as fix0) hf0's
    rounds and r1's odometry, and robot r1's key signing fix0's rounds, are dropped, counted
    ``wrong_signer`` on their channel; fix0's key passed off as hf0's (the stamp names hf0)
    is ``unauthenticated``; none is applied. Then fix0's own rounds, and r1's odometry and
    the rounds of hf0, which r1 carries, are all applied."""
    srv, bus = signed
    n = 4
    a, r1 = _issued("lab/reader/fix0"), _issued("lab/robot/r1")
    posing = InputSigner("a-as-hf0", {"lab/reader/hf0": a.keys["lab/reader/fix0"]})
    fix_key, hf_key, odom_key = (
        wire.reads_key("lab", "fix0"),
        wire.reads_key("lab", "hf0"),
        wire.odom_key("lab", "r1"),
    )

    def counts(http: httpx.Client) -> dict[str, float]:
        got = _counts(http)
        for channel in ("reads", "odom"):
            got[f"{channel}_wrong"] = metric(
                http, "rfidloc_dropped_total", channel=channel, reason="wrong_signer"
            )
        return got

    with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
        start = counts(http)
        for _ in range(n):
            t = time.time()
            hf, od, box = (wire.encode(m) for m in (hf_round(t), odom(t), box_round(t)))
            bus.put(hf_key, hf, attachment=a.sign(hf_key, hf, source="lab/reader/fix0"))
            bus.put(odom_key, od, attachment=a.sign(odom_key, od, source="lab/reader/fix0"))
            bus.put(fix_key, box, attachment=r1.sign(fix_key, box, source="lab/robot/r1"))
            bus.put(hf_key, hf, attachment=posing.sign(hf_key, hf))
            time.sleep(0.02)
        wait_for(lambda: counts(http)["reads_wrong"] - start["reads_wrong"] >= 2 * n, 20)
        wait_for(lambda: counts(http)["reads_unauth"] - start["reads_unauth"] >= n, 20)
        wait_for(lambda: counts(http)["odom_wrong"] - start["odom_wrong"] >= n, 20)
        time.sleep(0.3)
        mid = counts(http)
        for _ in range(n):
            t = time.time()
            hf, od, box = (wire.encode(m) for m in (hf_round(t), odom(t), box_round(t)))
            bus.put(fix_key, box, attachment=a.sign(fix_key, box))
            bus.put(hf_key, hf, attachment=r1.sign(hf_key, hf))
            bus.put(odom_key, od, attachment=r1.sign(odom_key, od))
            time.sleep(0.02)
        wait_for(lambda: counts(http)["rounds"] - mid["rounds"] >= 2 * n, 20)
        wait_for(lambda: counts(http)["odom"] - mid["odom"] >= n, 20)
        time.sleep(0.3)
        end = counts(http)
    dropped = {k: mid[k] - start[k] for k in start}
    applied = {k: end[k] - mid[k] for k in start}
    print({"dropped": dropped, "applied": applied})
    zero = {"reads_unauth": 0, "odom_unauth": 0, "reads_wrong": 0, "odom_wrong": 0}
    assert dropped == zero | {"rounds": 0, "odom": 0, "reads_unauth": n} | {
        "reads_wrong": 2 * n,
        "odom_wrong": n,
    }
    assert applied == zero | {"rounds": 2 * n, "odom": n}


def test_a_captured_signed_round_put_again_is_dropped_even_after_a_forged_restart(
    signed: tuple[Server, zenoh.Session],
) -> None:
    """A rogue without the key captures a signed round of fix0, declares fix0's liveliness
    token (the service then forgets fix0's last seq, as for a restarted reader) and puts
    the captured round again, payload and stamp as they were: dropped before decoding,
    counted ``duplicate``; the reader's next signed round is applied."""
    srv, bus = signed
    honest = InputSigner("test-reader", master=bus_key(KEY))
    key = wire.reads_key("lab", "fix0")
    with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:

        def dup() -> float:
            return metric(http, "rfidloc_dropped_total", channel="reads", reason="duplicate")

        start, dup0 = _counts(http), dup()
        payload = wire.encode(box_round(time.time()))
        stamp = honest.sign(key, payload)
        bus.put(key, payload, attachment=stamp)
        wait_for(lambda: _counts(http)["rounds"] - start["rounds"] >= 1, 20)
        restarts = metric(http, "rfidloc_source_restarts_total", detected_by="liveliness")
        token = bus.liveliness().declare_token(wire.alive_reader_key("lab", "fix0"))
        try:
            wait_for(
                lambda: (
                    metric(http, "rfidloc_source_restarts_total", detected_by="liveliness")
                    > restarts
                ),
                20,
            )
            bus.put(key, payload, attachment=stamp)  # the capture, put again
            wait_for(lambda: dup() - dup0 >= 1, 20)
            fresh = wire.encode(box_round(time.time()))
            bus.put(key, fresh, attachment=honest.sign(key, fresh))
            wait_for(lambda: _counts(http)["rounds"] - start["rounds"] >= 2, 20)
            time.sleep(0.3)
            got = (_counts(http)["rounds"] - start["rounds"], dup() - dup0)
        finally:
            token.undeclare()
    assert got == (2, 1)


def test_the_bridges_sender_signs_with_the_key_from_its_environment(
    signed: tuple[Server, zenoh.Session], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``open_sender`` (the LLRP and IoT bridges' Zenoh output) signs with its reader's key:
    given no key its rounds are dropped; given the bus key (``RFIDLOC_BUS_KEY``, derived
    for fix0) or fix0's issued key (``RFIDLOC_SOURCE_KEY``) they are applied; given another
    reader's key it cannot sign them (dropped). Nothing on the bus meanwhile (payloads and
    attachments, seen by a subscriber to ``**``) nor in the service's log holds the bus key
    or its HMAC key, and every stamp names fix0."""
    srv, bus = signed
    seen: list[tuple[str, bytes, bytes]] = []

    def spy_on(sample: zenoh.Sample) -> None:
        extra = sample.attachment
        seen.append(
            (
                str(sample.key_expr),
                sample.payload.to_bytes(),
                b"" if extra is None else extra.to_bytes(),
            )
        )

    fix0, hf0 = (
        format_source_key(s, source_key(bus_key(KEY), s))
        for s in ("lab/reader/fix0", "lab/reader/hf0")
    )
    runs: tuple[tuple[dict[str, str], int], ...] = (
        ({}, 3),
        ({"RFIDLOC_BUS_KEY": KEY}, 4),
        ({"RFIDLOC_SOURCE_KEY": fix0}, 5),
        ({"RFIDLOC_SOURCE_KEY": hf0}, 2),
    )
    spy = bus.declare_subscriber("**", spy_on)
    try:
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
            start = _counts(http)
            for env, n in runs:
                for name in ("RFIDLOC_BUS_KEY", "RFIDLOC_SOURCE_KEY"):
                    monkeypatch.delenv(name, raising=False)
                for name, value in env.items():
                    monkeypatch.setenv(name, value)
                send, close = open_sender("lab", ["fix0"], zenoh_connect=[srv.zenoh_endpoint])
                try:
                    time.sleep(0.5)  # the client session reaches the service
                    for _ in range(n):
                        send([box_round(time.time())])
                        time.sleep(0.02)
                    time.sleep(0.5)
                finally:
                    close()
            wait_for(lambda: _counts(http)["rounds"] - start["rounds"] >= 9, 20)
            wait_for(lambda: _counts(http)["reads_unauth"] - start["reads_unauth"] >= 5, 20)
            time.sleep(0.3)
            got = {k: v - start[k] for k, v in _counts(http).items()}
    finally:
        spy.undeclare()
    assert (got["rounds"], got["reads_unauth"]) == (9, 5)
    master = bus_key(KEY)
    secrets_ = [KEY.encode(), master, master.hex().encode(), base64.b64encode(master)]
    secrets_.append(base64.urlsafe_b64encode(master).rstrip(b"="))
    rounds = [(k, p, a) for k, p, a in seen if k == wire.reads_key("lab", "fix0")]
    assert len(rounds) >= 14
    assert not [k for k, p, a in seen for x in secrets_ if x in p or x in a]
    signers = {json.loads(a)["signer"] for _, _, a in rounds if a}
    assert signers == {"lab/reader/fix0"}
    assert KEY not in srv.log.read_text(encoding="utf-8")


def test_requiring_signed_inputs_without_a_bus_key_is_a_configuration_error() -> None:
    with pytest.raises(ValidationError, match="RFIDLOC_BUS_KEY"):
        ServiceSettings(require_signed_inputs=True, bus_key=None)
    settings = ServiceSettings(require_signed_inputs=True, bus_key=SecretStr(KEY))
    assert settings.require_signed_inputs


def test_an_input_signature_is_not_a_pose_signature() -> None:
    """The domains are apart: a signed pose does not verify as an input, nor the reverse;
    open (no key) verifies everything and signs nothing."""
    auth = BusAuth(bus_key(KEY), "x")
    signer = InputSigner("x", master=bus_key(KEY))
    key, payload, own = wire.reads_key("lab", "fix0"), b"{}", ["lab/reader/fix0"]
    assert auth.input_time(key, payload, signer.sign(key, payload), own) > 0
    with pytest.raises(Unauthenticated):
        auth.input_time(key, payload, auth.sign_pose(key, payload), own)
    assert not auth.verify_pose(key, payload, signer.sign(key, payload))
    with pytest.raises(Unauthenticated):  # signed for another key of the same source
        auth.input_time(key, payload, signer.sign(key, payload), ["lab/reader/hf0"])
    with pytest.raises(Unauthenticated):
        auth.input_time(key, payload, None, own)
    open_auth = BusAuth(None, "x")
    assert InputSigner("x").sign(key, payload) is None
    assert open_auth.input_time(key, payload, None, own) == 0.0


def test_source_keys_are_hkdf_of_the_bus_key_and_bind_the_signer() -> None:
    """HKDF-SHA256 gives RFC 5869's test case 1; each source's key differs and does not
    contain the bus key; an issued key round-trips through its text form; a holder of
    fix0's key signs fix0's rounds (verified as fix0), cannot sign hf0's (it names fix0:
    ``WrongSigner``; a stamp claiming hf0 made with fix0's key: ``Unauthenticated``), and a
    holder of robot r1's key signs the rounds of the readers it carries."""
    okm = hkdf_sha256(bytes([0x0B] * 22), bytes(range(13)), bytes(range(0xF0, 0xFA)), 42)
    assert okm.hex() == (
        "3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007208d5b887185865"
    )
    master = bus_key(KEY)
    fix0, hf0 = source_key(master, "lab/reader/fix0"), source_key(master, "lab/reader/hf0")
    assert len({fix0, hf0, master}) == 3 and master not in fix0 + hf0
    text = format_source_key("lab/reader/fix0", fix0)
    assert parse_source_key(text) == ("lab/reader/fix0", 1, fix0) and KEY not in text
    old_form = "rfidloc-sk1:lab/reader/fix0:" + text.rpartition(":")[2]  # before generations
    assert parse_source_key(old_form) == ("lab/reader/fix0", 1, fix0)
    with pytest.raises(ValueError, match="not a source key"):
        parse_source_key(KEY)
    auth = BusAuth(master, "service")
    a = InputSigner.of_issued("reader-a", [text])
    fix_key, hf_key, payload = wire.reads_key("lab", "fix0"), wire.reads_key("lab", "hf0"), b"x"
    assert auth.input_time(fix_key, payload, a.sign(fix_key, payload), ["lab/reader/fix0"]) > 0
    assert a.sign(hf_key, payload) is None  # it holds no key that may sign hf0's
    forged = a.sign(fix_key, payload)
    assert forged is not None
    with pytest.raises(WrongSigner):
        auth.input_time(hf_key, payload, forged, ["lab/reader/hf0", "lab/robot/r1"])
    claim = forged.replace(b'"lab/reader/fix0"', b'"lab/reader/hf0"')
    with pytest.raises(Unauthenticated):
        auth.input_time(hf_key, payload, claim, ["lab/reader/hf0"])
    robot = InputSigner.of_issued(
        "r1", [format_source_key("lab/robot/r1", source_key(master, "lab/robot/r1"))]
    )
    carried = robot.sign(hf_key, payload)
    assert auth.input_time(hf_key, payload, carried, ["lab/reader/hf0", "lab/robot/r1"]) > 0


@pytest.mark.slow
def test_the_emulators_sign_with_the_key_from_their_environment(tmp_path: Path) -> None:
    """A warehouse service requiring signed inputs and one robot's emulator process
    (``python -m rfidloc.emulate.unit``, its reads and odometry) for 4 s without
    RFIDLOC_BUS_KEY, then 4 s with it: first everything dropped ``unauthenticated`` and
    nothing applied, then rounds and odometry applied and nothing dropped (``duplicate``
    neither: the emulator's signing times increase on every key)."""
    from rfidloc.reliability.procs import Service
    from rfidloc.scenarios import load_scenario
    from rfidloc.sites import dump_site

    site = tmp_path / "warehouse.yaml"
    site.write_text(dump_site(load_scenario("warehouse-demo").site), encoding="utf-8")
    env = {"RFIDLOC_BUS_KEY": KEY, "RFIDLOC_REQUIRE_SIGNED_INPUTS": "true"}
    svc = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "service.log", sites=[site], env=env)
    svc.start(timeout=120)
    try:
        with svc.client() as http:

            def counts() -> dict[str, float]:
                return {
                    "rounds": metric(http, "rfidloc_rounds_received_total", site="warehouse"),
                    "odom": metric(http, "rfidloc_odometry_received_total", site="warehouse"),
                    "unauth": metric(http, "rfidloc_dropped_total", reason="unauthenticated"),
                    "dup": metric(http, "rfidloc_dropped_total", reason="duplicate"),
                    "wrong": metric(http, "rfidloc_dropped_total", reason="wrong_signer"),
                }

            robot = format_source_key(
                "warehouse/robot/agv-a", source_key(bus_key(KEY), "warehouse/robot/agv-a")
            )
            seen = [counts()]
            outputs = []
            for extra in ({}, {"RFIDLOC_BUS_KEY": KEY}, {"RFIDLOC_SOURCE_KEY": robot}):
                unit_env = {
                    k: v
                    for k, v in os.environ.items()
                    if k not in ("RFIDLOC_BUS_KEY", "RFIDLOC_SOURCE_KEY")
                } | extra
                cmd = [sys.executable, "-m", "rfidloc.emulate.unit", "--scenario",
                       "warehouse-demo", "--unit", "robot-agv-a", "--epoch", repr(time.time()),
                       "--duration", "4", "--connect", svc.zenoh_endpoint]  # fmt: skip
                done = subprocess.run(
                    cmd, env=unit_env, check=True, timeout=60, capture_output=True, text=True
                )
                outputs.append(done.stdout + done.stderr)
                time.sleep(1.0)  # the last messages are counted
                seen.append(counts())
    finally:
        svc.stop()
    unsigned, master, issued = ({k: b[k] - a[k] for k in a} for a, b in itertools.pairwise(seen))
    print({"unsigned": unsigned, "bus key": master, "robot's issued key": issued})
    assert unsigned["rounds"] == unsigned["odom"] == 0 and unsigned["unauth"] > 0
    for run in (master, issued):  # the robot's key also signs its readers' rounds
        assert run["rounds"] > 0 and run["odom"] > 0
        assert run["unauth"] == run["dup"] == run["wrong"] == 0  # signing times increase
    assert svc.log is not None
    assert KEY not in "".join(outputs) + svc.log.read_text(encoding="utf-8")


def test_publishers_take_the_bus_key_or_issued_keys_from_their_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``InputSigner.from_env``: ``RFIDLOC_SOURCE_KEY`` (several) wins over ``RFIDLOC_BUS_KEY``,
    which may hold the bus key (derived per source) or one issued key; a malformed issued
    key is a ``ValueError`` naming the variable and not the key; the service refuses an
    issued key as its bus key."""
    fix0 = format_source_key("lab/reader/fix0", source_key(bus_key(KEY), "lab/reader/fix0"))
    r1 = format_source_key("lab/robot/r1", source_key(bus_key(KEY), "lab/robot/r1"))
    for name in ("RFIDLOC_BUS_KEY", "RFIDLOC_SOURCE_KEY"):
        monkeypatch.delenv(name, raising=False)
    assert not InputSigner.from_env("x").enabled
    monkeypatch.setenv("RFIDLOC_BUS_KEY", KEY)
    master = InputSigner.from_env("x")
    assert master.master == bus_key(KEY) and not master.keys
    monkeypatch.setenv("RFIDLOC_SOURCE_KEY", f"{fix0}, {r1}")
    both = InputSigner.from_env("x")
    assert both.master is None and set(both.keys) == {"lab/reader/fix0", "lab/robot/r1"}
    monkeypatch.delenv("RFIDLOC_SOURCE_KEY")
    monkeypatch.setenv("RFIDLOC_BUS_KEY", fix0)
    assert set(InputSigner.from_env("x").keys) == {"lab/reader/fix0"}
    monkeypatch.setenv("RFIDLOC_SOURCE_KEY", fix0[:-8])
    with pytest.raises(ValueError, match="RFIDLOC_SOURCE_KEY") as exc:
        InputSigner.from_env("x")
    assert fix0[-20:-8] not in str(exc.value)
    with pytest.raises(ValidationError, match="source key"):
        ServiceSettings(bus_key=SecretStr(fix0))


def test_keys_derive_prints_each_sources_key_and_never_the_bus_key(tmp_path: Path) -> None:
    """``rfidloc keys derive``: one issued key per source (named, and every reader and robot
    of ``--site``), equal to :func:`source_key`; without the bus key in its environment it
    exits 2; a malformed source is exit 2 naming it."""
    env = {k: v for k, v in os.environ.items() if k != "RFIDLOC_BUS_KEY"}
    cmd = [sys.executable, "-m", "rfidloc.cli", "keys", "derive"]
    done = subprocess.run(
        [*cmd, "lab/reader/fix0", "--site", str(LAB)],
        env=env | {"RFIDLOC_BUS_KEY": KEY},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.split()
    issued = {k.source: k.key for k in map(parse_source_key, lines) if k.generation == 1}
    assert sorted(issued) == sorted(
        ["lab/reader/fix0", "lab/reader/hf0", "lab/reader/uhf0", "lab/robot/r1"]
    )
    assert len(lines) == 4 and KEY not in done.stdout + done.stderr
    assert all(key == source_key(bus_key(KEY), s) for s, key in issued.items())
    refused = subprocess.run(
        [*cmd, "lab/reader/fix0"], env=env, capture_output=True, text=True, timeout=60
    )
    assert refused.returncode == 2 and "RFIDLOC_BUS_KEY" in refused.stderr and not refused.stdout
    bad = subprocess.run(
        [*cmd, "lab/antenna/1"],
        env=env | {"RFIDLOC_BUS_KEY": KEY},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "lab/antenna/1" in bad.stderr
