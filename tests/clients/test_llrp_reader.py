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

import httpx
import pytest

pytest.importorskip("sllurp")
pytest.importorskip("llrpkit")

import zenoh
from llrp_reader import ThreadedReader
from llrpkit.emulator.core import EmulatedTag
from support import live_service, rounds_received, two_reader_site

from rfidloc import wire
from rfidloc.procs import ChildProcess, wait_for
from rfidloc_client.llrp_bridge import (
    REGION_CHANNELS_MHZ,
    PowerSweep,
    RoundMapper,
    capabilities_channels_mhz,
    power_index,
)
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


def _report(epc: str, antenna: int) -> dict[str, object]:
    return {"EPC": epc.encode(), "AntennaID": antenna, "PeakRSSI": -60}


def test_power_sweep_files_reports_under_the_running_level() -> None:
    """Reports go to the level whose ROSpec runs; the pass comes out when the first level
    starts again, one round per antenna and level (empty ones too) with the level's power;
    a start nobody asked for (a reconnect) throws the partial pass away."""
    sweep = PowerSweep(RoundMapper("scout", antennas=[1, 2], clock=lambda: 5.0), [15.0, 25.0])
    assert sweep.started() is None  # the first ROSpec: level 0
    sweep.add([_report("AA01", 1)])
    sweep.request(sweep.next_level())
    sweep.add([_report("AA01", 2)])  # still at 15 dBm: reports before the new ROSpec ran
    assert sweep.started({1: 25.0, 2: 25.5}) is None
    sweep.add([_report("AA02", 1), _report("AA01", 1)])
    sweep.request(sweep.next_level())
    rounds = sweep.started()
    assert rounds is not None
    got = [(r.tx_power_dbm, r.antenna, sorted(t.epc for t in r.reads)) for r in rounds]
    assert got == [
        (15.0, 1, ["AA01"]),
        (15.0, 2, ["AA01"]),
        (25.0, 1, ["AA01", "AA02"]),
        (25.5, 2, []),
    ]
    assert [r.seq for r in rounds] == [0, 1, 2, 3]
    sweep.add([_report("AA01", 1)])
    assert sweep.started() is None and sweep.discarded == 1  # unasked: a reconnect
    with pytest.raises(ValueError, match="repeat"):
        PowerSweep(RoundMapper("scout"), [15.0, 15.0])
    table = [0.0, *(10.0 + i for i in range(21))]  # LLRP index 1..21: 10..30 dBm
    assert [power_index(table, d) for d in (30.0, 10.0, 24.4, 99.0)] == [21, 1, 15, 21]
    assert power_index([], 20.0) is None


def test_bridge_sweeps_the_transmit_power_and_the_tag_filter_gets_full_sweeps(
    tmp_path: Path,
) -> None:
    """``--sweep-dbm``: the bridge steps the emulated reader's ROSpec through four power
    levels; each pass arrives as one batch of 4 levels x 2 antennas, stamped with the power;
    a weak tag (powered only from 22 dBm in the emulator) is read only at 25 and 30 dBm, and
    the service's UHF tag filter turns the sweeps into a pose of each tracked tag."""
    strong, weak = "E28011606000020500CC0001", "E28011606000020500CC0002"
    tags = [
        EmulatedTag(epc=bytes.fromhex(strong), antennas=(1, 2), rssi_dbm=-45.0),
        EmulatedTag(epc=bytes.fromhex(weak), antennas=(1,), rssi_dbm=-64.0),
    ]
    site = tmp_path / "sweep.yaml"
    site.write_text(
        f"""v: 1
name: yard
readers:
  - id: scout-reader
    band: uhf
    robot: scout
    power_levels_dbm: [15, 20, 25, 30]
    antennas:
      - {{port: 1, pose: {{z: 1.0}}}}
      - {{port: 2, pose: {{z: 1.0, theta: 3.14159}}}}
robots:
  - id: scout
    estimators: [{{kind: uhf_tag_pf}}]
    tracked_tags: [{strong}, {weak}]
"""
    )
    reader = ThreadedReader(tags, reads_per_sec=40).start()
    batches: list[list[wire.ReadRound]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            batches.append(wire.decode_reads(sample.payload.to_bytes()))

    def n_batches() -> int:
        with lock:
            return len(batches)

    try:
        with live_service(tmp_path, site) as svc:
            session = zenoh.open(client_config([svc.zenoh_endpoint]))
            sub = session.declare_subscriber("rfid/v1/yard/reads/**", on_sample)
            bridge = ChildProcess(
                [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp",
                 f"127.0.0.1:{reader.port}", "--site", "yard", "--reader-id", "scout-reader",
                 "--antennas", "1,2", "--sweep-dbm", "15,20,25,30", "--dwell", "0.3",
                 "--zenoh-connect", svc.zenoh_endpoint],
                log=tmp_path / "bridge.log",
            ).start()  # fmt: skip
            try:
                wait_for(lambda: n_batches() >= 4, 60.0, what="four sweeps")

                def tag_poses() -> set[str]:
                    got = httpx.get(f"{svc.url}/api/v1/sites/yard/poses?kinds=tag", timeout=5)
                    return {p["entity_id"] for p in got.json()}

                wait_for(lambda: len(tag_poses()) == 2, 30.0, what="both tags' poses")
            finally:
                exit_code = bridge.stop()
                sub.undeclare()
                session.close()
    finally:
        reader.stop()
    log = (tmp_path / "bridge.log").read_text()
    assert exit_code == 0 and "Traceback" not in log, log[-2000:]
    with lock:
        passes = list(batches)
    for rounds in passes:
        attempts = sorted((r.tx_power_dbm, r.antenna) for r in rounds)
        assert attempts == [(p, a) for p in (15.0, 20.0, 25.0, 30.0) for a in (1, 2)]
        seqs = [r.seq for r in rounds]
        assert seqs == sorted(set(seqs))
    reads = [(r.tx_power_dbm, read.epc) for rounds in passes for r in rounds for read in r.reads]
    assert {p for p, epc in reads if epc == weak} <= {25.0, 30.0}
    assert any(epc == weak for _, epc in reads) and any(epc == strong for _, epc in reads)


def test_antennas_the_reader_lacks_stop_the_bridge_with_one_line() -> None:
    """sllurp refuses the configuration (the reader has 4 antennas, the bridge asks for 6):
    the bridge exits 1 with one line naming the reader and the reason, not a traceback, and
    does not go on running with nothing to read."""
    import subprocess

    reader = ThreadedReader(_tags("E28011606000020500DD"), reads_per_sec=5).start()
    try:
        out = subprocess.run(
            [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp", f"127.0.0.1:{reader.port}",
             "--site", "yard", "--reader-id", "gate", "--antennas", "1,6",
             "--url", "http://127.0.0.1:9", "--duration", "60"],
            capture_output=True, text=True, timeout=90,
        )  # fmt: skip
    finally:
        reader.stop()
    assert out.returncode == 1, out.stderr[-2000:]
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("rfidloc bridge llrp:")]
    assert len(lines) == 1 and f"127.0.0.1:{reader.port}" in lines[0], out.stderr[-2000:]
    assert "antenna" in lines[0].lower(), lines[0]
