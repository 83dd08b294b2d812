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
