"""Revoking one source's key (``RFIDLOC_SOURCE_KEY_GENERATIONS``, ``keys derive --generation``).

Real parts: `rfidloc serve` (the lab site) in a subprocess requiring signed inputs with reader
fix0 bumped to generation 2, reader hf0 revoked (generation 0) and a misspelt source
(warned of), our own Zenoh peer on
loopback publishing with issued keys of each generation, and `rfidloc keys derive` run as a
process.
"""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
import zenoh
from pydantic import SecretStr, ValidationError
from service_support import LAB, READ, Server, box_round, hf_round, metric, odom

from rfidloc import wire
from rfidloc.busauth import (
    SOURCE_INFO,
    SOURCE_SALT,
    BusAuth,
    InputSigner,
    RevokedKey,
    Unauthenticated,
    bus_key,
    format_source_key,
    generations_from_env,
    hkdf_sha256,
    parse_generations,
    parse_source_key,
    source_key,
)
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.service.settings import ServiceSettings
from rfidloc.zenoh_config import session_config

pytestmark = pytest.mark.timeout(120)

KEY = "revocation-bus-key-of-the-test"
GENERATIONS = "lab/reader/fix0=2, lab/reader/hf0=0"
FIX0, HF0, R1 = "lab/reader/fix0", "lab/reader/hf0", "lab/robot/r1"


def _issued(source: str, generation: int) -> InputSigner:
    """The signer holding only ``source``'s issued key of ``generation``."""
    text = format_source_key(source, source_key(bus_key(KEY), source, generation), generation)
    return InputSigner.of_issued(f"{source}-{generation}", [text])


@pytest.fixture(scope="module")
def revoking(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, zenoh.Session]]:
    tmp = tmp_path_factory.mktemp("revoking")
    env = {
        "RFIDLOC_BUS_KEY": KEY,
        "RFIDLOC_REQUIRE_SIGNED_INPUTS": "true",
        "RFIDLOC_SOURCE_KEY_GENERATIONS": f"{GENERATIONS}, lab/reader/fix9=2",  # misspelt
    }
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
    def dropped(channel: str, reason: str) -> float:
        return metric(http, "rfidloc_dropped_total", channel=channel, reason=reason)

    return {
        "rounds": metric(http, "rfidloc_rounds_received_total", site="lab"),
        "odom": metric(http, "rfidloc_odometry_received_total", site="lab"),
        "reads_revoked": dropped("reads", "revoked_key"),
        "reads_unauth": dropped("reads", "unauthenticated"),
        "odom_revoked": dropped("odom", "revoked_key"),
        "fix0_gen1": metric(http, "rfidloc_revoked_key_used_total", source=FIX0, generation="1"),
        "hf0_gen1": metric(http, "rfidloc_revoked_key_used_total", source=HF0, generation="1"),
    }


def test_a_revoked_generation_is_dropped_counted_and_the_new_one_applied(
    revoking: tuple[Server, zenoh.Session],
) -> None:
    """fix0 at generation 2, hf0 revoked: n rounds of fix0 signed with its generation-1
    key and n of hf0 with its only key are dropped ``revoked_key`` (and counted per source
    and generation); fix0's generation-1 key with a stamp claiming generation 2, and one
    claiming generation 3, are ``unauthenticated`` (no key of those generations); nothing
    moves. Then fix0's generation-2 key (issued by ``rfidloc keys derive --generation 2``),
    and robot r1's unchanged key on its odometry and on the rounds of hf0 it carries, are all
    applied. The service warned of the revoked keys in use, once per source, and of the
    misspelt source it was given (fix9), and its log holds no key material."""
    srv, bus = revoking
    n = 4
    env = {k: v for k, v in os.environ.items() if k != "RFIDLOC_SOURCE_KEY_GENERATIONS"}
    derived = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "keys", "derive", FIX0, "--generation", "2"],
        env=env | {"RFIDLOC_BUS_KEY": KEY},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    new_key = parse_source_key(derived.stdout.strip())
    assert new_key.generation == 2 and new_key.key != source_key(bus_key(KEY), FIX0)
    fix_new = InputSigner.of_issued("fix0-new", [derived.stdout.strip()])
    fix_old, hf_old, r1 = _issued(FIX0, 1), _issued(HF0, 1), _issued(R1, 1)
    fix_key, hf_key, odom_key = (
        wire.reads_key("lab", "fix0"),
        wire.reads_key("lab", "hf0"),
        wire.odom_key("lab", "r1"),
    )

    def claiming(generation: int, payload: bytes) -> bytes:
        """fix0's generation-1 signature, its stamp edited to claim ``generation``."""
        stamp = json.loads(fix_old.sign(fix_key, payload) or b"")
        return json.dumps(stamp | {"generation": generation}).encode()

    with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
        start = _counts(http)
        for _ in range(n):
            t = time.time()
            box, hf = wire.encode(box_round(t)), wire.encode(hf_round(t))
            bus.put(fix_key, box, attachment=fix_old.sign(fix_key, box))
            bus.put(hf_key, hf, attachment=hf_old.sign(hf_key, hf))
            bus.put(fix_key, box, attachment=claiming(2, box))
            bus.put(fix_key, box, attachment=claiming(3, box))
            time.sleep(0.02)
        wait_for(lambda: _counts(http)["reads_revoked"] - start["reads_revoked"] >= 2 * n, 20)
        wait_for(lambda: _counts(http)["reads_unauth"] - start["reads_unauth"] >= 2 * n, 20)
        time.sleep(0.3)
        mid = _counts(http)
        for _ in range(n):
            t = time.time()
            box, hf, od = (wire.encode(m) for m in (box_round(t), hf_round(t), odom(t)))
            bus.put(fix_key, box, attachment=fix_new.sign(fix_key, box))
            bus.put(hf_key, hf, attachment=r1.sign(hf_key, hf))
            bus.put(odom_key, od, attachment=r1.sign(odom_key, od))
            time.sleep(0.02)
        wait_for(lambda: _counts(http)["rounds"] - mid["rounds"] >= 2 * n, 20)
        wait_for(lambda: _counts(http)["odom"] - mid["odom"] >= n, 20)
        time.sleep(0.3)
        end = _counts(http)
    dropped = {k: mid[k] - start[k] for k in start}
    applied = {k: end[k] - mid[k] for k in start}
    print({"dropped": dropped, "applied": applied})
    zero = dict.fromkeys(start, 0.0)
    assert dropped == zero | {
        "reads_revoked": 2 * n,
        "reads_unauth": 2 * n,
        "fix0_gen1": n,
        "hf0_gen1": n,
    }
    assert applied == zero | {"rounds": 2 * n, "odom": n}
    log = srv.log.read_text(encoding="utf-8")
    warnings = [line for line in log.splitlines() if "a revoked key is in use" in line]
    assert len(warnings) == 2, warnings  # once per source, not per message
    assert any(FIX0 in w and "generation 1" in w for w in warnings)
    assert "source key generations in force" in log
    misspelt = [line for line in log.splitlines() if "which no loaded site has" in line]
    assert len(misspelt) == 1 and "lab/reader/fix9" in misspelt[0], misspelt
    master = bus_key(KEY)
    material = [KEY, master.hex(), base64.b64encode(master).decode()]
    for signer in (fix_old, fix_new, hf_old, r1):
        for key in signer.keys.values():
            material += [key.hex(), base64.urlsafe_b64encode(key).decode().rstrip("=")]
    assert not [m for m in material if m in log]


def test_generation_one_is_the_key_issued_before_generations_and_others_differ() -> None:
    """Generation 1 keeps the HKDF info of before (every issued key stays valid); each
    generation's key differs; the text form carries the generation and round-trips."""
    master = bus_key(KEY)
    before = hkdf_sha256(master, SOURCE_SALT, SOURCE_INFO + FIX0.encode())
    keys = [source_key(master, FIX0, g) for g in (1, 2, 3)]
    assert keys[0] == before == source_key(master, FIX0) and len(set(keys)) == 3
    text = format_source_key(FIX0, keys[1], 2)
    assert text.startswith(f"rfidloc-sk2:{FIX0}:2:") and parse_source_key(text) == (
        FIX0,
        2,
        keys[1],
    )
    for bad in (f"rfidloc-sk2:{FIX0}:0:{text.rpartition(':')[2]}", f"rfidloc-sk2:{FIX0}:x:a"):
        with pytest.raises(ValueError, match="generation"):
            parse_source_key(bad)
    with pytest.raises(ValueError):
        source_key(master, FIX0, 0)


def test_the_verifier_tells_a_revoked_key_from_a_forgery() -> None:
    """In-process: with fix0 at 2 and hf0 at 0, fix0's generation-1 signature is
    ``RevokedKey`` (naming the source and generation), generation 2 verifies, a stamp
    claiming generation 2 over a generation-1 MAC is ``Unauthenticated`` (not revoked), any
    key of hf0 is revoked (50 forged stamps naming other generations keep no derived key),
    an unlisted source's generation 1 verifies; a bus-key holder told
    the generations signs with the one in force and nothing for a revoked source."""
    master = bus_key(KEY)
    auth = BusAuth(master, "svc", generations=parse_generations(GENERATIONS))
    fix_key, hf_key, payload = wire.reads_key("lab", "fix0"), wire.reads_key("lab", "hf0"), b"x"
    with pytest.raises(RevokedKey) as exc:
        auth.input_time(fix_key, payload, _issued(FIX0, 1).sign(fix_key, payload), [FIX0])
    assert (exc.value.source, exc.value.generation, exc.value.current) == (FIX0, 1, 2)
    assert auth.input_time(fix_key, payload, _issued(FIX0, 2).sign(fix_key, payload), [FIX0])
    stamp = json.loads(_issued(FIX0, 1).sign(fix_key, payload) or b"")
    forged = json.dumps(stamp | {"generation": 2}).encode()
    with pytest.raises(Unauthenticated) as caught:
        auth.input_time(fix_key, payload, forged, [FIX0])
    assert not isinstance(caught.value, RevokedKey)
    for generation in (1, 5):
        with pytest.raises(RevokedKey, match="revoked entirely"):
            auth.input_time(hf_key, payload, _issued(HF0, generation).sign(hf_key, payload), [HF0])
    hf_stamp = json.loads(_issued(HF0, 1).sign(hf_key, payload) or b"")
    for generation in range(2, 52):  # stamps naming many generations grow no key cache
        with pytest.raises(Unauthenticated, match="does not verify"):
            auth.input_time(
                hf_key, payload, json.dumps(hf_stamp | {"generation": generation}).encode(), [HF0]
            )
    assert len(auth._sources) <= 4  # fix0 at 1 and 2, hf0 at 1 (and nothing else)
    uhf_key = wire.reads_key("lab", "uhf0")
    uhf = _issued("lab/reader/uhf0", 1).sign(uhf_key, payload)
    assert auth.input_time(uhf_key, payload, uhf, ["lab/reader/uhf0"]) > 0
    holder = InputSigner("emulator", master=master, generations=auth.generations)
    assert auth.input_time(fix_key, payload, holder.sign(fix_key, payload), [FIX0]) > 0
    assert holder.sign(hf_key, payload) is None


@pytest.mark.parametrize(
    ("value", "named"),
    [
        ("lab/reader/fix0=two", "'lab/reader/fix0=two'"),
        ("lab/reader/fix0=2,lab/antenna/1=3", "'lab/antenna/1=3'"),
        ("lab/reader/fix0", "'lab/reader/fix0'"),
        ("lab/robot/r1=-1", "'lab/robot/r1=-1'"),
        ("lab/robot/r1=2000000", "'lab/robot/r1=2000000'"),
        ('{"lab/robot/r1": 2.5}', "'lab/robot/r1=2.5'"),
        ('{"lab/robot/r1": 2', "not a JSON object"),
        ("lab/robot/r1=2 lab/robot/r1=3", "'lab/robot/r1' is given two generations"),
    ],
)
def test_a_bad_generations_entry_is_a_configuration_error_naming_it(value: str, named: str) -> None:
    with pytest.raises(ValidationError, match="RFIDLOC_SOURCE_KEY_GENERATIONS") as exc:
        ServiceSettings(
            require_signed_inputs=True, bus_key=SecretStr(KEY), source_key_generations=value
        )
    assert named in str(exc.value)


def test_generations_parse_both_forms_and_need_signed_inputs() -> None:
    both = {FIX0: 2, HF0: 0}
    json_form = json.dumps(both)
    for value in (GENERATIONS, json_form, "lab/reader/fix0=2 lab/reader/hf0=0"):
        settings = ServiceSettings(
            require_signed_inputs=True, bus_key=SecretStr(KEY), source_key_generations=value
        )
        assert settings.source_key_generations == both
    with pytest.raises(ValidationError, match="RFIDLOC_REQUIRE_SIGNED_INPUTS"):
        ServiceSettings(bus_key=SecretStr(KEY), source_key_generations=GENERATIONS)


def test_keys_derive_issues_the_generation_in_force_and_refuses_a_revoked_source() -> None:
    """Without ``--generation`` it issues each source's generation of
    ``RFIDLOC_SOURCE_KEY_GENERATIONS`` (1 for the others); a revoked source is exit 2
    naming it; ``--generation 0`` is a usage error."""
    env = os.environ | {"RFIDLOC_BUS_KEY": KEY, "RFIDLOC_SOURCE_KEY_GENERATIONS": GENERATIONS}
    cmd = [sys.executable, "-m", "rfidloc.cli", "keys", "derive"]

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*cmd, *args], env=env, capture_output=True, text=True, timeout=60)

    done = run(FIX0, R1)
    assert done.returncode == 0, done.stderr
    issued = [parse_source_key(line) for line in done.stdout.split()]
    assert [(k.source, k.generation) for k in issued] == [(FIX0, 2), (R1, 1)]
    assert issued[0].key == source_key(bus_key(KEY), FIX0, 2)
    refused = run(HF0)
    assert refused.returncode == 2 and HF0 in refused.stderr and not refused.stdout
    assert run(FIX0, "--generation", "0").returncode == 2
    assert KEY not in done.stdout + done.stderr + refused.stderr


def test_a_bus_key_holder_signs_with_the_generations_of_its_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``InputSigner.from_env`` with ``RFIDLOC_BUS_KEY`` (an emulator, a replay) signs each
    source with its generation of ``RFIDLOC_SOURCE_KEY_GENERATIONS`` (its stamp says so) and
    nothing for a revoked one; a malformed value names the variable."""
    monkeypatch.delenv("RFIDLOC_SOURCE_KEY", raising=False)
    monkeypatch.setenv("RFIDLOC_BUS_KEY", KEY)
    monkeypatch.setenv("RFIDLOC_SOURCE_KEY_GENERATIONS", GENERATIONS)
    signer = InputSigner.from_env("emulator")
    fix_key, payload = wire.reads_key("lab", "fix0"), b"x"
    stamp = signer.sign(fix_key, payload)
    assert stamp is not None and json.loads(stamp)["generation"] == 2
    auth = BusAuth(bus_key(KEY), "svc", generations=parse_generations(GENERATIONS))
    assert auth.input_time(fix_key, payload, stamp, [FIX0]) > 0
    assert signer.sign(wire.reads_key("lab", "hf0"), payload) is None
    plain = signer.sign(wire.odom_key("lab", "r1"), payload)
    assert plain is not None and "generation" not in json.loads(plain)  # as before generations
    monkeypatch.setenv("RFIDLOC_SOURCE_KEY_GENERATIONS", "lab/reader/fix0=")
    with pytest.raises(ValueError, match="RFIDLOC_SOURCE_KEY_GENERATIONS"):
        InputSigner.from_env("emulator")


def _write(path: Path, text: str) -> None:
    """Replace ``path`` as an editor does (a new file renamed over it)."""
    new = path.with_suffix(".new")
    new.write_text(text, encoding="utf-8")
    os.replace(new, path)


def test_the_generations_file_revokes_a_key_without_a_restart(tmp_path: Path) -> None:
    """A service started with ``RFIDLOC_SOURCE_KEY_GENERATIONS_FILE`` (fix0 at 2, with a
    comment) takes fix0's generation 2; the file rewritten to fix0=3 is read while it runs:
    generation 2 is then dropped ``revoked_key`` (counted as generation 2) and generation 3
    applied. A rewrite that does not parse is counted ``rejected`` and keeps generation 3 in
    force; hf0, which neither names, keeps its generation 1 throughout."""
    generations = tmp_path / "generations.txt"
    _write(generations, "# reader fix0's first key was stolen\nlab/reader/fix0=2  # bumped\n")
    env = {
        "RFIDLOC_BUS_KEY": KEY,
        "RFIDLOC_REQUIRE_SIGNED_INPUTS": "true",
        "RFIDLOC_SOURCE_KEY_GENERATIONS_FILE": str(generations),
        "RFIDLOC_SOURCE_KEY_GENERATIONS_POLL_S": "0.2",
    }
    srv = Server(db=tmp_path / "db.sqlite3", log=tmp_path / "server.log", sites=[LAB], env=env)
    srv.start()
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[srv.zenoh_endpoint])
    bus = zenoh.open(conf)
    fix_key, hf_key = wire.reads_key("lab", "fix0"), wire.reads_key("lab", "hf0")
    hf = _issued(HF0, 1)
    try:
        wait_for(lambda: bool(list(bus.info.peers_zid())), timeout=10)
        time.sleep(0.3)
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:

            def counts() -> dict[str, float]:
                return {
                    "rounds": metric(http, "rfidloc_rounds_received_total", site="lab"),
                    "revoked": metric(
                        http, "rfidloc_dropped_total", channel="reads", reason="revoked_key"
                    ),
                    "gen2": metric(
                        http, "rfidloc_revoked_key_used_total", source=FIX0, generation="2"
                    ),
                    "applied": metric(
                        http, "rfidloc_source_key_generations_reloads_total", result="applied"
                    ),
                    "rejected": metric(
                        http, "rfidloc_source_key_generations_reloads_total", result="rejected"
                    ),
                }

            def send(generation: int, n: int = 3) -> None:
                fix = _issued(FIX0, generation)
                for _ in range(n):
                    t = time.time()
                    box, hfr = wire.encode(box_round(t)), wire.encode(hf_round(t))
                    bus.put(fix_key, box, attachment=fix.sign(fix_key, box))
                    bus.put(hf_key, hfr, attachment=hf.sign(hf_key, hfr))
                    time.sleep(0.02)

            def settle(start: dict[str, float], **expect: float) -> dict[str, float]:
                for name, n in expect.items():
                    wait_for(lambda name=name, n=n: counts()[name] - start[name] >= n, 20)
                time.sleep(0.3)
                now = counts()
                return {k: now[k] - start[k] for k in now}

            def step(action: Callable[[], None], **expect: float) -> None:
                """``action``, then exactly the ``expect`` changes of the counts."""
                start = counts()
                action()
                zero = dict.fromkeys(start, 0.0)
                changed = settle(start, **{k: v for k, v in expect.items() if k != "gen2"})
                assert changed == zero | expect

            def old_and_new() -> None:
                send(2)
                send(3)

            step(lambda: send(2), rounds=6)
            step(lambda: _write(generations, "lab/reader/fix0=3\n"), applied=1)
            step(old_and_new, rounds=9, revoked=3, gen2=3)
            step(lambda: _write(generations, "lab/reader/fix0=three\n"), rejected=1)
            step(old_and_new, rounds=9, revoked=3, gen2=3)
    finally:
        bus.close()
        srv.stop()
    log = srv.log.read_text(encoding="utf-8")
    assert f"from {generations}: {FIX0}=3" in log
    unchanged = [line for line in log.splitlines() if "generations unchanged" in line]
    assert len(unchanged) == 1 and "'lab/reader/fix0=three'" in unchanged[0], unchanged


def test_a_generations_file_that_does_not_parse_stops_start_up_naming_it(tmp_path: Path) -> None:
    """At start-up the file must exist and parse: the error names the variable, the file and
    the entry; it needs signed inputs, like the variable."""
    bad = tmp_path / "generations.txt"
    bad.write_text("lab/reader/fix0=2\nlab/robot/r1=two\n", encoding="utf-8")
    signed = {"require_signed_inputs": True, "bus_key": SecretStr(KEY)}
    with pytest.raises(ValidationError, match="RFIDLOC_SOURCE_KEY_GENERATIONS_FILE") as exc:
        ServiceSettings(**signed, source_key_generations_file=bad)
    assert str(bad) in str(exc.value) and "'lab/robot/r1=two'" in str(exc.value)
    with pytest.raises(ValidationError, match="cannot be read"):
        ServiceSettings(**signed, source_key_generations_file=tmp_path / "missing.txt")
    bad.write_text("lab/reader/fix0=2\n", encoding="utf-8")
    with pytest.raises(ValidationError, match="needs RFIDLOC_REQUIRE_SIGNED_INPUTS"):
        ServiceSettings(source_key_generations_file=bad)
    settings = ServiceSettings(**signed, source_key_generations_file=bad)
    assert settings.source_key_generations_file == bad


def test_the_file_is_merged_over_the_variable_for_signers_too(tmp_path: Path) -> None:
    """``generations_from_env`` (what a bus-key holder and ``rfidloc keys derive`` take):
    the file's entries win over the variable's, the others stay; comments are ignored."""
    path = tmp_path / "g.txt"
    path.write_text("lab/reader/fix0=3 # moved on\n\nlab/robot/r1=0\n", encoding="utf-8")
    env = {
        "RFIDLOC_SOURCE_KEY_GENERATIONS": "lab/reader/fix0=2, lab/reader/hf0=4",
        "RFIDLOC_SOURCE_KEY_GENERATIONS_FILE": str(path),
    }
    assert generations_from_env(env) == {FIX0: 3, HF0: 4, R1: 0}
    path.write_text('{"lab/reader/hf0": 5}', encoding="utf-8")
    assert generations_from_env(env) == {FIX0: 2, HF0: 5}
    assert generations_from_env({}) == {}
