"""The reader section of docs/deployment.md, run as written against emulated readers.

Its first shell block is the one a user copies: every ``rfidloc bridge`` command in it runs
with the documented reader addresses and router replaced by an LLRP emulator
(:mod:`llrp_reader`), an IoT Device Interface stream (:mod:`iot_reader`) and the Zenoh
endpoint of a real ``rfidloc serve`` of the warehouse site; the service must count rounds
from each command.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sllurp")
pytest.importorskip("llrpkit")

from iot_reader import IotStreamServer, SyntheticTag
from llrp_reader import ThreadedReader
from llrpkit.emulator.core import EmulatedTag
from support import live_service, rounds_received

from rfidloc.procs import wait_for

ROOT = Path(__file__).parents[2]
DOC = ROOT / "docs" / "deployment.md"
WAREHOUSE = ROOT / "examples" / "sites" / "warehouse.yaml"
LLRP_HOST, IOT_URL, ROUTER = "192.168.1.50", "https://192.168.1.51", "tcp/router-host:7447"


def bridge_commands() -> list[list[str]]:
    """The ``rfidloc bridge`` commands of the reader section's first shell block."""
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index("## Real readers") :]
    body = re.search(r"```sh\n(.*?)```", section, re.S)
    assert body is not None, "the reader section has no shell block"
    lines = body.group(1).replace("\\\n", " ").splitlines()
    return [shlex.split(line, comments=True) for line in lines if line.startswith("rfidloc bridge")]


@pytest.mark.slow  # about 30 s; the default suite parses these commands (tests/docs)
def test_the_documented_bridge_commands_deliver_rounds(tmp_path: Path) -> None:
    commands = bridge_commands()
    assert [c[:3] for c in commands] == [
        ["rfidloc", "bridge", "llrp"],
        ["rfidloc", "bridge", "impinj-iot"],
    ]
    llrp = ThreadedReader(
        [EmulatedTag(epc=bytes.fromhex(f"E2000B00{i:04X}"), rssi_dbm=-50.0) for i in range(3)],
        reads_per_sec=10,
    ).start()
    iot_tags = [SyntheticTag(f"E2000B10{i:04X}", 1, -52.0, 45.0, 866300) for i in range(3)]
    iot = IotStreamServer(iot_tags)
    iot.start()
    try:
        with live_service(tmp_path, WAREHOUSE) as svc:
            for argv in commands:
                swap = {LLRP_HOST: f"127.0.0.1:{llrp.port}", IOT_URL: iot.url}
                swap[ROUTER] = svc.zenoh_endpoint
                argv = [swap.get(word, word) for word in argv]
                assert svc.zenoh_endpoint in argv, f"{argv}: no documented router to replace"
                before = rounds_received(svc.url, "warehouse")
                out = subprocess.run(
                    [sys.executable, "-m", "rfidloc.cli", *argv[1:], "--duration", "4"],
                    capture_output=True, text=True, timeout=90,
                )  # fmt: skip
                assert out.returncode == 0, out.stderr[-2000:]
                assert "Traceback" not in out.stderr, out.stderr[-2000:]
                wait_for(
                    lambda b=before: rounds_received(svc.url, "warehouse") >= b + 5,
                    20.0,
                    what=f"rounds from {argv[2]}",
                )
    finally:
        llrp.stop()
        iot.stop()


def section_commands() -> list[tuple[dict[str, str], list[str]]]:
    """Every ``rfidloc bridge`` command of the reader section (all its shell blocks), each
    with the environment assignments before it."""
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index("## Real readers") : text.index("## Configuration reference")]
    out = []
    for body in re.findall(r"```sh\n(.*?)```", section, re.S):
        for line in body.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            env = {}
            while words and "=" in words[0] and not words[0].startswith("-"):
                key, _, value = words.pop(0).partition("=")
                env[key] = value
            if words[:2] == ["rfidloc", "bridge"]:
                out.append((env, words))
    return out


@pytest.mark.slow  # about 40 s; the default suite parses these commands (tests/docs)
def test_the_documented_sweep_webhook_mqtt_and_speedway_commands_deliver_rounds(
    tmp_path: Path,
) -> None:
    """The power sweep against an emulated LLRP reader, the IoT webhook and Speedway Connect
    receivers fed with posts in their formats, the MQTT subscriber fed through a real broker:
    each documented command, with the documented addresses swapped for loopback ones, makes
    the service count rounds."""
    import contextlib
    import json
    import time

    import httpx
    import paho.mqtt.client as mqtt
    from iot_reader import iot_event
    from mqtt_broker import MqttBroker
    from paho.mqtt.enums import CallbackAPIVersion

    from rfidloc.ports import free_port
    from rfidloc.procs import ChildProcess

    wanted = {"--sweep-dbm", "impinj-iot-webhook", "impinj-iot-mqtt", "speedway-connect"}
    commands = [(env, argv) for env, argv in section_commands() if wanted & set(argv)]
    assert len(commands) == 4, [argv[:3] for _, argv in commands]
    tags = [EmulatedTag(epc=bytes.fromhex(f"E2000B20{i:04X}"), antennas=(1, 2, 3, 4, 5, 6),
                        rssi_dbm=-50.0) for i in range(2)]  # fmt: skip
    llrp = ThreadedReader(tags, reads_per_sec=40, antenna_count=6).start()
    broker = MqttBroker(tmp_path).start()
    tag = SyntheticTag("E2000B300001", 1, -55.0, 90.0, 866300)

    def push(argv: list[str], address: str) -> None:
        """What the reader would send to a receiver or the broker, a few times."""
        for _ in range(10):
            now = time.time()
            if "impinj-iot-mqtt" in argv:
                client = mqtt.Client(CallbackAPIVersion.VERSION2)
                client.connect("127.0.0.1", broker.port)
                client.loop_start()
                payload = json.dumps([iot_event(tag, now)]).encode()
                client.publish("impinj/r700/events", payload, qos=1).wait_for_publish(5.0)
                client.loop_stop()
                client.disconnect()
            else:
                body: object = [iot_event(tag, now)]
                if "speedway-connect" in argv:
                    body = {"reader_name": "SpeedwayR-12-34-56", "tag_reads": [
                        {"antennaPort": 1, "epc": tag.epc, "peakRssi": -60,
                         "firstSeenTimestamp": int(now * 1e6)}]}  # fmt: skip
                with contextlib.suppress(httpx.TransportError):  # not listening yet
                    httpx.post(f"http://{address}/", json=body, timeout=2.0)
            time.sleep(0.3)

    try:
        with live_service(tmp_path, WAREHOUSE) as svc:
            for env, argv in commands:
                listen = f"127.0.0.1:{free_port()}"
                swap = {
                    "192.168.1.53": f"127.0.0.1:{llrp.port}",
                    "0.0.0.0:8082": listen,
                    "0.0.0.0:8081": listen,
                    "mqtt-host:1883": f"127.0.0.1:{broker.port}",
                    ROUTER: svc.zenoh_endpoint,
                }
                argv = [swap.get(word, word) for word in argv]
                assert svc.zenoh_endpoint in argv, f"{argv}: no documented router to replace"
                before = rounds_received(svc.url, "warehouse")
                proc = ChildProcess(
                    [sys.executable, "-m", "rfidloc.cli", *argv[1:]],
                    log=tmp_path / f"{argv[2]}.log",
                    env={k: "secret" for k in env},
                ).start()
                try:
                    if "--sweep-dbm" not in argv:
                        time.sleep(2.0)  # subscribed or listening
                        push(argv, listen)
                    wait_for(
                        lambda b=before: rounds_received(svc.url, "warehouse") >= b + 5,
                        30.0,
                        what=f"rounds from {' '.join(argv[2:4])}",
                    )
                finally:
                    code = proc.stop()
                log = (tmp_path / f"{argv[2]}.log").read_text()
                assert code == 0 and "Traceback" not in log, log[-2000:]
    finally:
        llrp.stop()
        broker.stop()
