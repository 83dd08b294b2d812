"""``rfidloc bridge impinj-iot``: IoT Device Interface events -> rounds in a real service.

The reader is :class:`iot_reader.IotStreamServer` (real HTTP on loopback, synthetic events in
the reader's format); the bus is a real Zenoh session on the service's own endpoint.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import zenoh
from iot_reader import IotStreamServer, SyntheticTag, iot_event
from support import live_service, rounds_received, two_reader_site

from rfidloc import wire
from rfidloc.logs.impinj import ImpinjIotReader
from rfidloc.logs.model import Drops
from rfidloc.logs.sources import SourceFile
from rfidloc.ports import free_port
from rfidloc.procs import ChildProcess, wait_for
from rfidloc_client.impinj_bridge import StreamMapper, stream_url
from rfidloc_client.zenoh_poses import client_config

TAG = SyntheticTag("E2801160600002054D1B2C3D", 2, -61.5, 123.75, 915250)


def test_stream_mapper_maps_units_and_counts_every_refusal() -> None:
    mapper = StreamMapper("gate", first_seq=5)
    rnd = mapper(json.dumps(iot_event(TAG, 1_765_000_000.25)))
    assert rnd is not None and (rnd.reader_id, rnd.seq, rnd.antenna) == ("gate", 5, 2)
    assert rnd.t == 1_765_000_000.25 and rnd.tx_power_dbm == 30.0
    (read,) = rnd.reads
    assert read.epc == TAG.epc and read.rssi_dbm == -61.5 and read.channel_mhz == 915.25
    assert math.isclose(read.phase_rad or 0.0, math.radians(123.75))
    b64 = iot_event(TAG, 1_765_000_001.0)
    b64["tagInventoryEvent"].pop("epcHex")
    b64["tagInventoryEvent"]["epc"] = "4oARYGAAAgVNGyw9"  # base64 of the same 12 bytes
    again = mapper(json.dumps(b64))
    assert again is not None and again.reads[0].epc.upper() == TAG.epc and again.seq == 6
    bad_epc = iot_event(TAG, 1.0)
    bad_epc["tagInventoryEvent"]["epcHex"] = "not-hex"
    no_port = iot_event(TAG, 1.0)
    del no_port["tagInventoryEvent"]["antennaPort"]
    refused = [
        "",
        "{not json",
        json.dumps({"eventType": "inventoryStatus", "inventoryStatusEvent": {}}),
        json.dumps(bad_epc),
        json.dumps(no_port),
        '{"tagInventoryEvent": {"epcHex": "AB12", "antennaPort": 1, "peakRssiCdbm": NaN}}',
    ]
    assert [mapper(line) for line in refused] == [None] * len(refused)
    assert dict(mapper.drops) == {
        "malformed_json": 2,  # NaN is no JSON, as in log replay
        "not_a_tag_report": 1,
        "invalid_field": 1,
        "malformed_row": 1,
    }
    assert mapper.next_seq == 7 and mapper.rounds == 2


def test_the_bridge_and_log_replay_share_one_parser(tmp_path: Path) -> None:
    """The same event line read from a log file gives the same read as from the stream."""
    line = json.dumps(iot_event(TAG, 1_765_000_000.5))
    events, _ = ImpinjIotReader("gate").read(
        SourceFile("x.jsonl", (line + "\n").encode()), 0, Drops()
    )
    streamed = StreamMapper("gate")(line)
    assert streamed is not None
    assert events[0].doc["reads"] == [streamed.reads[0].model_dump(exclude_defaults=True)]
    assert stream_url("https://r700.local") == "https://r700.local/api/v1/data/stream"
    assert stream_url("http://h:1/x/stream") == "http://h:1/x/stream"


def test_two_streams_reach_the_service_and_a_dropped_stream_resumes(tmp_path: Path) -> None:
    """Two readers in one bridge process; the first stream breaks after 12 lines and the
    bridge reopens it; malformed events are counted, one line each, no traceback."""
    gate_tags = [SyntheticTag(f"C0C000{i}", 1, -50.0 - i, 10.0 * i, 902750) for i in (1, 2, 3)]
    pallet = [SyntheticTag(f"D0D000{i}", 1, -55.0 - i, 200.0 + i, 927250) for i in (1, 2)]
    status = json.dumps({"eventType": "inventoryStatus", "inventoryStatusEvent": {}})
    gate = IotStreamServer(gate_tags, drop_after=12, extra_lines=["{torn", status]).start()
    gate2 = IotStreamServer(pallet).start()
    seen: list[wire.ReadRound] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seen.extend(wire.decode_reads(sample.payload.to_bytes()))

    site = two_reader_site(tmp_path / "yard2.yaml")
    try:
        with live_service(tmp_path, site) as svc:
            session = zenoh.open(client_config([svc.zenoh_endpoint]))
            sub = session.declare_subscriber("rfid/v1/yard/reads/**", on_sample)
            bridge = ChildProcess(
                [sys.executable, "-m", "rfidloc.cli", "bridge", "impinj-iot", gate.url,
                 gate2.url + "/api/v1/data/stream", "--site", "yard", "--reader-id", "gate",
                 "--reader-id", "gate2", "--zenoh-connect", svc.zenoh_endpoint,
                 "--retry", "0.2"],
                log=tmp_path / "bridge.log",
            ).start()  # fmt: skip
            try:
                wait_for(lambda: gate.connections >= 2, 30.0, what="the stream reopened")
                with lock:
                    before = sum(r.reader_id == "gate" for r in seen)
                wait_for(
                    lambda: sum(r.reader_id == "gate" for r in seen) >= before + 5,
                    20.0,
                    what="gate's reads resumed after the drop",
                )
                wait_for(lambda: rounds_received(svc.url) >= 10, 20.0, what="service rounds")
            finally:
                exit_code = bridge.stop()
                sub.undeclare()
                session.close()
    finally:
        gate.stop()
        gate2.stop()
    log = (tmp_path / "bridge.log").read_text()
    assert exit_code == 0, log[-2000:]  # SIGTERM: a clean stop
    with lock:
        rounds = list(seen)
    by_reader = {r: [x for x in rounds if x.reader_id == r] for r in ("gate", "gate2")}
    assert by_reader["gate"] and by_reader["gate2"]
    for reader_id, tags in (("gate", gate_tags), ("gate2", pallet)):
        seqs = [r.seq for r in by_reader[reader_id]]
        assert seqs == sorted(set(seqs)), f"{reader_id}: seq not strictly increasing"
        expected = {t.epc: t for t in tags}
        for rnd in by_reader[reader_id]:
            (read,) = rnd.reads
            tag = expected[read.epc]
            assert rnd.antenna == tag.antenna and rnd.tx_power_dbm == 30.0
            assert read.rssi_dbm == tag.rssi_dbm
            assert read.channel_mhz == tag.frequency_khz / 1000
            assert math.isclose(read.phase_rad or 0.0, math.radians(tag.phase_deg))
        assert {r.reads[0].epc for r in by_reader[reader_id]} == set(expected)
    assert gate.refused == 0 and gate2.connections == 1
    assert "impinj-iot gate: event dropped (malformed_json):" in log
    assert "reconnecting in 0.2 s" in log and "Traceback" not in log
    assert re.search(r"impinj-iot gate: \d+ rounds; dropped: malformed_json 1, not_a_tag_r", log)


def test_a_url_count_unlike_the_reader_ids_is_a_usage_error() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "bridge", "impinj-iot", "http://127.0.0.1:9/a",
         "http://127.0.0.1:9/b", "--site", "yard", "--reader-id", "gate"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "rfidloc bridge impinj-iot: 2 URLs but 1 --reader-id" in out.stderr
    assert "Traceback" not in out.stderr


def test_speedway_connect_posts_reach_the_service_naming_their_reader(tmp_path: Path) -> None:
    """``rfidloc bridge speedway-connect`` receives Speedway Connect's HTTP POST JSON: each
    tag read becomes a round of the reader its ``reader_name`` maps to; a heartbeat and a bad
    EPC are counted in the answer; a body that is no JSON gets 400."""
    seen: list[wire.ReadRound] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seen.extend(wire.decode_reads(sample.payload.to_bytes()))

    port = free_port()
    url = f"http://127.0.0.1:{port}/speedway"

    def body(name: str, epcs: list[str]) -> dict:  # type: ignore[type-arg]
        now_us = int(time.time() * 1e6)  # the service refuses rounds far from its clock
        reads = [
            {"antennaPort": 1, "epc": epc, "firstSeenTimestamp": now_us + i,
             "peakRssi": -60 + i, "isHeartBeat": False}
            for i, epc in enumerate(epcs)
        ]  # fmt: skip
        return {"reader_name": name, "mac_address": "00:16:25:12:34:56", "tag_reads": reads}

    with live_service(tmp_path, two_reader_site(tmp_path / "yard2.yaml")) as svc:
        session = zenoh.open(client_config([svc.zenoh_endpoint]))
        sub = session.declare_subscriber("rfid/v1/yard/reads/**", on_sample)
        bridge = ChildProcess(
            [sys.executable, "-m", "rfidloc.cli", "bridge", "speedway-connect", "--listen",
             f"127.0.0.1:{port}", "--site", "yard", "--reader-id", "gate",
             "--reader-name", "SpeedwayR-12-34-56=gate2", "--zenoh-connect", svc.zenoh_endpoint],
            log=tmp_path / "bridge.log",
        ).start()  # fmt: skip
        try:
            wait_for(lambda: _posts(url, {"tag_reads": []}) is not None, 30.0, what="listening")
            first = _posts(url, body("SpeedwayR-12-34-56", ["C0C0001", "C0C0002"]))
            heartbeat = {"isHeartBeat": True, "firstSeenTimestamp": 1}
            second = body("other", ["D0D0001", "zz"])
            second["tag_reads"].append(heartbeat)
            answer = _posts(url, second)
            torn = httpx.post(url, content=b'{"tag_reads": [', timeout=5.0)
            wait_for(lambda: len(seen) >= 3, 15.0, what="three rounds")
            wait_for(lambda: rounds_received(svc.url) >= 3, 15.0, what="service rounds")
        finally:
            exit_code = bridge.stop()
            sub.undeclare()
            session.close()
    assert first == {"accepted": 2, "dropped": {}}
    assert answer == {"accepted": 1, "dropped": {"invalid_field": 1, "not_a_tag_report": 1}}
    assert torn.status_code == 400 and "malformed_json" in torn.json()["error"]
    with lock:
        got = {(r.reader_id, r.reads[0].epc, r.antenna, r.reads[0].rssi_dbm) for r in seen}
    assert got == {("gate2", "C0C0001", 1, -60.0), ("gate2", "C0C0002", 1, -59.0),
                   ("gate", "D0D0001", 1, -60.0)}  # fmt: skip
    log = (tmp_path / "bridge.log").read_text()
    assert exit_code == 0, log[-2000:]  # SIGTERM: a clean stop
    assert "speedway-connect gate: event dropped (invalid_field):" in log
    assert "Traceback" not in log


def test_iot_webhook_posts_reach_the_service_naming_their_reader(tmp_path: Path) -> None:
    """``rfidloc bridge impinj-iot-webhook`` receives the IoT Device Interface's webhook
    (JSON arrays of events): each tagInventoryEvent becomes a round of the reader its
    ``hostname`` maps to, with RSSI, phase and channel; a status event and an event without
    an EPC are counted by reason in the answer; a body that is no JSON gets 400."""
    seen: list[wire.ReadRound] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seen.extend(wire.decode_reads(sample.payload.to_bytes()))

    port = free_port()
    url = f"http://127.0.0.1:{port}/rfid"
    tag1 = SyntheticTag("E2801160600002050000A001", 1, -61.5, 90.0, 902_750)
    tag2 = SyntheticTag("E2801160600002050000A002", 1, -58.0, 180.0, 915_250)
    with live_service(tmp_path, two_reader_site(tmp_path / "yard2.yaml")) as svc:
        session = zenoh.open(client_config([svc.zenoh_endpoint]))
        sub = session.declare_subscriber("rfid/v1/yard/reads/**", on_sample)
        bridge = ChildProcess(
            [sys.executable, "-m", "rfidloc.cli", "bridge", "impinj-iot-webhook", "--listen",
             f"127.0.0.1:{port}", "--site", "yard", "--reader-id", "gate",
             "--reader-name", "impinj-14-0a-2b=gate2", "--zenoh-connect", svc.zenoh_endpoint],
            log=tmp_path / "bridge.log",
        ).start()  # fmt: skip
        try:
            wait_for(lambda: _posts(url, []) is not None, 30.0, what="listening")
            now = time.time()
            first = _posts(url, [iot_event(tag1, now), iot_event(tag2, now + 0.01)])
            no_epc = iot_event(tag1, now + 0.02, hostname="other")
            del no_epc["tagInventoryEvent"]["epcHex"]
            status = {"timestamp": "x", "hostname": "other", "eventType": "inventoryStatus"}
            answer = _posts(url, [iot_event(tag2, now + 0.03, hostname="other"), no_epc, status])
            torn = httpx.post(url, content=b"[{", timeout=5.0)
            wait_for(lambda: len(seen) >= 3, 15.0, what="three rounds")
            wait_for(lambda: rounds_received(svc.url) >= 3, 15.0, what="service rounds")
        finally:
            exit_code = bridge.stop()
            sub.undeclare()
            session.close()
    assert first == {"accepted": 2, "dropped": {}}
    assert answer == {"accepted": 1, "dropped": {"malformed_row": 1, "not_a_tag_report": 1}}
    assert torn.status_code == 400 and "malformed_json" in torn.json()["error"]
    with lock:
        got = {
            (r.reader_id, r.reads[0].epc, r.antenna, r.reads[0].rssi_dbm, r.reads[0].channel_mhz)
            for r in seen
        }
    assert got == {
        ("gate2", tag1.epc, 1, -61.5, 902.75),
        ("gate2", tag2.epc, 1, -58.0, 915.25),
        ("gate", tag2.epc, 1, -58.0, 915.25),
    }
    with lock:
        phases = sorted(round(r.reads[0].phase_rad or -1.0, 6) for r in seen)
    assert phases == sorted(round(p, 6) for p in (math.pi / 2, math.pi, math.pi))
    log = (tmp_path / "bridge.log").read_text()
    assert exit_code == 0, log[-2000:]
    assert "impinj-iot gate: event dropped (malformed_row):" in log
    assert "Traceback" not in log


def test_iot_mqtt_messages_reach_the_service_and_a_restarted_broker_is_rejoined(
    tmp_path: Path,
) -> None:
    """``rfidloc bridge impinj-iot-mqtt`` subscribes to the reader's MQTT output on a real
    broker (amqtt on loopback): an event and an array of events become rounds of the reader
    their hostname maps to; a message that is no JSON is counted; after the broker restarts
    the bridge subscribes again and later events arrive too."""
    pytest.importorskip("amqtt")
    import paho.mqtt.client as mqtt
    from mqtt_broker import MqttBroker
    from paho.mqtt.enums import CallbackAPIVersion

    seen: list[wire.ReadRound] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seen.extend(wire.decode_reads(sample.payload.to_bytes()))

    def n_seen() -> int:
        with lock:
            return len(seen)

    def publish(port: int, payload: bytes) -> None:
        client = mqtt.Client(CallbackAPIVersion.VERSION2)
        client.connect("127.0.0.1", port)
        client.loop_start()
        client.publish("impinj/r700/events", payload, qos=1).wait_for_publish(10.0)
        client.loop_stop()
        client.disconnect()

    tag1 = SyntheticTag("E2801160600002050000B001", 1, -60.0, 45.0, 903_250)
    tag2 = SyntheticTag("E2801160600002050000B002", 1, -57.0, 90.0, 904_750)
    broker = MqttBroker(tmp_path).start()
    try:
        with live_service(tmp_path, two_reader_site(tmp_path / "yard2.yaml")) as svc:
            session = zenoh.open(client_config([svc.zenoh_endpoint]))
            sub = session.declare_subscriber("rfid/v1/yard/reads/**", on_sample)
            bridge = ChildProcess(
                [sys.executable, "-m", "rfidloc.cli", "bridge", "impinj-iot-mqtt",
                 f"127.0.0.1:{broker.port}", "--topic", "impinj/+/events", "--site", "yard",
                 "--reader-id", "gate", "--reader-name", "impinj-14-0a-2b=gate2",
                 "--zenoh-connect", svc.zenoh_endpoint],
                log=tmp_path / "bridge.log",
            ).start()  # fmt: skip
            try:
                log_file = tmp_path / "bridge.log"
                wait_for(lambda: "subscribed" in log_file.read_text(), 30.0, what="subscribed")
                now = time.time()
                publish(broker.port, json.dumps(iot_event(tag1, now)).encode())
                other = iot_event(tag2, now + 0.01, hostname="other")
                publish(broker.port, json.dumps([iot_event(tag2, now + 0.02), other]).encode())
                publish(broker.port, b"{not json")
                wait_for(lambda: n_seen() >= 3, 15.0, what="three rounds")
                broker.stop()
                broker.start()
                wait_for(lambda: log_file.read_text().count("subscribed") >= 2, 40.0,
                         what="subscribed again")  # fmt: skip
                publish(broker.port, json.dumps(iot_event(tag1, time.time())).encode())
                wait_for(lambda: n_seen() >= 4, 15.0, what="a round after the restart")
                wait_for(lambda: rounds_received(svc.url) >= 4, 15.0, what="service rounds")
            finally:
                exit_code = bridge.stop()
                sub.undeclare()
                session.close()
    finally:
        broker.stop()
    with lock:
        got = sorted((r.reader_id, r.reads[0].epc, r.reads[0].channel_mhz) for r in seen)
    assert got == sorted([
        ("gate2", tag1.epc, 903.25), ("gate2", tag2.epc, 904.75), ("gate", tag2.epc, 904.75),
        ("gate2", tag1.epc, 903.25),
    ])  # fmt: skip
    log = (tmp_path / "bridge.log").read_text()
    assert exit_code == 0, log[-2000:]
    assert "event dropped (malformed_json)" in log and "Traceback" not in log


def _posts(url: str, body: object) -> dict | None:  # type: ignore[type-arg]
    try:
        r = httpx.post(url, json=body, timeout=5.0)
    except httpx.TransportError:
        return None
    return r.json() if r.status_code == 200 else None


def test_a_refused_login_stops_the_bridge_naming_the_reader() -> None:
    """Wrong credentials cannot get better by retrying: exit 1, one line, no traceback."""
    reader = IotStreamServer([TAG], password="secret").start()
    try:
        out = subprocess.run(
            [sys.executable, "-m", "rfidloc.cli", "bridge", "impinj-iot", reader.url,
             "--site", "yard", "--reader-id", "gate", "--url", f"http://127.0.0.1:{free_port()}",
             "--duration", "30"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        reader.stop()
    assert out.returncode == 1, out.stderr
    assert reader.refused == 1 and reader.connections == 0
    last = out.stderr.strip().splitlines()[-1]
    assert last == (
        f"rfidloc bridge impinj-iot: reader {reader.url}/api/v1/data/stream: HTTP 401: "
        "check --user and --password"
    )
    assert "Traceback" not in out.stderr
