"""``rfidloc bridge llrp`` against an LLRP reader speaking the real protocol over TCP.

The readers are llrpkit's emulator with three spec fixes (:mod:`llrp_reader`); the bridge is
a real ``rfidloc bridge llrp`` process (sllurp), the service a real ``rfidloc serve``, the bus
a real Zenoh session on the service's endpoint.
"""

from __future__ import annotations

import math
import random
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("sllurp")
pytest.importorskip("llrpkit")

import zenoh
from llrp_reader import ThreadedReader
from llrpkit.emulator.core import EmulatedTag
from support import live_service, rounds_received, two_reader_site

from rfidloc import wire
from rfidloc.procs import ChildProcess, wait_for
from rfidloc_client.llrp_bridge import REGION_CHANNELS_MHZ, capabilities_channels_mhz
from rfidloc_client.zenoh_poses import client_config

#: 50 FCC channels in a hopping order (a seeded shuffle): ChannelIndex is 1-based into this.
HOP_TABLE_MHZ = random.Random(7).sample(REGION_CHANNELS_MHZ["fcc"], 50)


def test_channel_table_is_the_readers_hop_table_in_its_order() -> None:
    """sllurp's capabilities dictionary: the hop table of HopTableId 1, as the reader lists it;
    a fixed-frequency reader's table; None when the reader reports no table."""
    khz = [round(f * 1000) for f in HOP_TABLE_MHZ]
    caps = {
        "RegulatoryCapabilities": {
            "UHFBandCapabilities": {
                "FrequencyInformation": {
                    "Hopping": True,
                    "FrequencyHopTable": [
                        {"HopTableId": 2, "Frequency": [866_300]},
                        {"HopTableId": 1, "NumHops": 50, "Frequency": khz},
                    ],
                }
            }
        }
    }
    assert capabilities_channels_mhz(caps) == HOP_TABLE_MHZ != sorted(HOP_TABLE_MHZ)
    fixed = {"Hopping": False, "FixedFrequencyTable": {"Frequency": [865_700, 866_300]}}
    caps["RegulatoryCapabilities"]["UHFBandCapabilities"]["FrequencyInformation"] = fixed
    assert capabilities_channels_mhz(caps) == [865.7, 866.3]
    assert capabilities_channels_mhz({}) is None


def _tags(prefix: str) -> list[EmulatedTag]:
    return [
        EmulatedTag(epc=bytes.fromhex(f"{prefix}{i:04X}"), antennas=(1,), rssi_dbm=-48.0 - 2 * i)
        for i in (1, 2, 3)
    ]


def test_two_readers_from_connect_to_rounds_and_a_dropped_connection_resumes(
    tmp_path: Path,
) -> None:
    """Both readers' reports arrive as rounds naming their reader, with the EPC, antenna,
    Impinj peak RSSI, phase, seen count and the channel of the reader's own hop table;
    after the first reader drops its TCP connection, sllurp reconnects and reads resume."""
    gate = ThreadedReader(
        _tags("E28011606000020500AA"), hop_table_mhz=HOP_TABLE_MHZ, reads_per_sec=15
    ).start()
    gate2 = ThreadedReader(
        _tags("E28011606000020500BB"), hop_table_mhz=HOP_TABLE_MHZ, reads_per_sec=15
    ).start()
    seen: list[wire.ReadRound] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seen.extend(wire.decode_reads(sample.payload.to_bytes()))

    def reads_of(reader_id: str) -> int:
        with lock:
            return sum(len(r.reads) for r in seen if r.reader_id == reader_id)

    try:
        with live_service(tmp_path, two_reader_site(tmp_path / "yard2.yaml")) as svc:
            session = zenoh.open(client_config([svc.zenoh_endpoint]))
            sub = session.declare_subscriber("rfid/v1/yard/reads/**", on_sample)
            bridge = ChildProcess(
                [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp",
                 f"127.0.0.1:{gate.port}", f"127.0.0.1:{gate2.port}", "--site", "yard",
                 "--reader-id", "gate", "--reader-id", "gate2", "--antennas", "1",
                 "--zenoh-connect", svc.zenoh_endpoint],
                log=tmp_path / "bridge.log",
            ).start()  # fmt: skip
            try:
                wait_for(lambda: reads_of("gate") >= 5 and reads_of("gate2") >= 5, 40.0,
                         what="reads of both readers")  # fmt: skip
                gate.drop()
                wait_for(lambda: gate.emulator.connections >= 2, 30.0, what="a reconnect")
                before = reads_of("gate")
                wait_for(lambda: reads_of("gate") >= before + 5, 30.0, what="reads resumed")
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
    assert "Traceback" not in log, log[-2000:]
    with lock:
        rounds = list(seen)
    for reader_id, emulator in (("gate", gate.emulator), ("gate2", gate2.emulator)):
        mine = [r for r in rounds if r.reader_id == reader_id]
        seqs = [r.seq for r in mine]
        assert seqs == sorted(set(seqs)), f"{reader_id}: seq not strictly increasing"
        reads = [(r, read) for r in mine for read in r.reads]
        assert reads
        for rnd, read in reads:
            t_us = round(rnd.t * 1e6)  # float seconds: within a microsecond or so
            (sent,) = [emulator.sent[k] for k in ((read.epc, t_us + d) for d in (-1, 0, 1))
                       if k in emulator.sent]  # fmt: skip
            assert rnd.antenna == sent.antenna == 1
            assert read.count == sent.seen_count
            assert read.rssi_dbm == (sent.impinj_rssi_cdbm or 0) / 100
            assert math.isclose(read.phase_rad or -1.0, 2 * math.pi * (sent.phase or 0) / 4096)
            assert read.channel_mhz == HOP_TABLE_MHZ[sent.channel_index - 1]
        assert {read.epc for _, read in reads} == {t.epc.hex().upper() for t in emulator.tags}
