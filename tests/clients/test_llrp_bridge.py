"""The sllurp tag-report -> wire-contract mapping, on recorded report dictionaries."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from support import live_service, object_rssi, poses_now

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc_client.llrp_bridge import (
    REGION_CHANNELS_MHZ,
    BridgeConfig,
    RoundMapper,
    make_sender,
    reports_to_rounds,
    sllurp_config,
)

# RO_ACCESS_REPORT["TagReportData"] as sllurp 3 hands it to add_tag_report_callback callbacks
# (TVE values unwrapped, EPC hexlified bytes, Impinj custom parameters as plain numbers).
SLLURP3_REPORT = [
    {
        "EPC-96": b"e28011606000020c1b2a3c4d",
        "EPC": b"e28011606000020c1b2a3c4d",
        "AntennaID": 1,
        "PeakRSSI": -52,
        "ChannelIndex": 3,
        "FirstSeenTimestampUTC": 1765000000100000,
        "LastSeenTimestampUTC": 1765000000250000,
        "TagSeenCount": 4,
        "ImpinjRFPhaseAngle": 1024,
        "ImpinjPeakRSSI": -5150,
    },
    {
        "EPC-96": b"300833b2ddd9014000000001",
        "EPC": b"300833b2ddd9014000000001",
        "AntennaID": 2,
        "PeakRSSI": -61,
        "ChannelIndex": 1,
        "FirstSeenTimestampUTC": 1765000000120000,
        "LastSeenTimestampUTC": 1765000000180000,
        "TagSeenCount": 1,
    },
    {  # the first tag again on antenna 1, weaker
        "EPC": b"e28011606000020c1b2a3c4d",
        "AntennaID": 1,
        "PeakRSSI": -58,
        "ChannelIndex": 5,
        "LastSeenTimestampUTC": 1765000000300000,
        "TagSeenCount": 2,
    },
]

# The same first read as older sllurp (0.x/1.x) delivered it: 1-tuples and ImpinjPhase.
SLLURP1_REPORT = [
    {
        "EPC-96": b"e28011606000020c1b2a3c4d",
        "AntennaID": (1,),
        "PeakRSSI": (-52,),
        "ChannelIndex": (3,),
        "FirstSeenTimestampUTC": (1765000000100000,),
        "LastSeenTimestampUTC": (1765000000250000,),
        "TagSeenCount": (4,),
        "ImpinjPhase": (1024,),
    }
]


def test_sllurp3_report_maps_to_one_round_per_antenna() -> None:
    rounds = reports_to_rounds(
        SLLURP3_REPORT,
        reader_id="dock-1",
        first_seq=10,
        now=1765000009.0,
        antennas=[1, 2, 3],
        tx_power_dbm={1: 30.0, 2: 27.5, 3: 30.0},
        channels_mhz=REGION_CHANNELS_MHZ["fcc"],
    )
    assert [r.antenna for r in rounds] == [1, 2, 3]
    assert [r.seq for r in rounds] == [10, 11, 12]
    assert [r.tx_power_dbm for r in rounds] == [30.0, 27.5, 30.0]
    one, two, three = rounds
    assert three.reads == [] and three.t == 1765000009.0  # nothing seen is news
    assert len(one.reads) == 1
    read = one.reads[0]
    assert read.epc == "E28011606000020C1B2A3C4D"
    assert read.count == 6  # 4 + 2 merged
    assert read.rssi_dbm == pytest.approx(-51.5)  # ImpinjPeakRSSI of the strongest read
    assert read.phase_rad == pytest.approx(math.pi / 2)
    assert read.channel_mhz == pytest.approx(903.75)  # ChannelIndex 3 (1-based)
    assert one.t == pytest.approx(1765000000.3)  # newest LastSeenTimestampUTC
    assert two.reads[0].rssi_dbm == -61.0 and two.reads[0].phase_rad is None
    assert two.reads[0].channel_mhz == pytest.approx(902.75)
    # what goes on the wire decodes with the service's own decoder
    assert wire.decode_reads(wire.encode(rounds), reader_id="dock-1") == rounds


def test_old_sllurp_tuples_give_the_same_read() -> None:
    new = reports_to_rounds(SLLURP3_REPORT[:1], reader_id="r", first_seq=0, now=0.0)[0]
    old = reports_to_rounds(SLLURP1_REPORT, reader_id="r", first_seq=0, now=0.0)[0]
    assert old.reads[0].epc == new.reads[0].epc and old.t == new.t
    assert old.reads[0].phase_rad == new.reads[0].phase_rad
    assert old.reads[0].rssi_dbm == -52.0  # no ImpinjPeakRSSI: LLRP PeakRSSI
    assert old.tx_power_dbm is None and old.reads[0].channel_mhz is None


def test_mapper_keeps_seq_increasing_and_rejects_bad_reports() -> None:
    mapper = RoundMapper("dock-1", antennas=[1, 2], tx_power_dbm=25.0, clock=lambda: 5.0)
    first = mapper(SLLURP3_REPORT)
    second = mapper([])
    assert [r.seq for r in first + second] == [0, 1, 2, 3]
    assert all(r.tx_power_dbm == 25.0 for r in first + second)
    with pytest.raises(ValueError, match="EPC"):
        mapper([{"AntennaID": 1, "PeakRSSI": -40}])
    with pytest.raises(wire.WireError):
        RoundMapper("not/a/chunk")


@given(
    st.lists(
        st.fixed_dictionaries(
            {
                "EPC": st.binary(min_size=2, max_size=12).map(lambda b: b.hex().encode()),
                "AntennaID": st.integers(1, 4),
                "PeakRSSI": st.integers(-90, -20),
                "TagSeenCount": st.integers(1, 50),
            }
        ),
        max_size=30,
    )
)
def test_counts_are_conserved(reports: list[dict]) -> None:  # type: ignore[type-arg]
    rounds = reports_to_rounds(reports, reader_id="r", first_seq=0, now=1.0, antennas=[1])
    assert sum(read.count for r in rounds for read in r.reads) == sum(
        rep["TagSeenCount"] for rep in reports
    )
    for r in rounds:
        assert len({read.epc for read in r.reads}) == len(r.reads)
        for read in r.reads:
            same = [
                rep["PeakRSSI"]
                for rep in reports
                if rep["AntennaID"] == r.antenna and rep["EPC"].decode().upper() == read.epc
            ]
            assert read.rssi_dbm == max(same)


def test_sllurp_config_enables_every_mapped_field() -> None:
    pytest.importorskip("sllurp")
    conf = sllurp_config(BridgeConfig(host="h", site="s", reader_id="r", antennas=[1, 2]))
    sel = conf.tag_content_selector
    for name in ("AntennaID", "PeakRSSI", "ChannelIndex", "TagSeenCount"):
        assert sel[f"Enable{name}"] is True
    assert sel["EnableFirstSeenTimestamp"] and sel["EnableLastSeenTimestamp"]
    assert conf.impinj_tag_content_selector["EnableRFPhaseAngle"] is True
    assert conf.antennas == [1, 2]


def _report_for(site, object_id: str, antenna: int, t_us: int) -> list[dict]:  # type: ignore[no-untyped-def]
    """A tag report as sllurp would deliver it for the object's tags at a known pose."""
    rssi = object_rssi(site, object_id, (1.9, 0.1, 0.0))
    return [
        {
            "EPC": epc.lower().encode(),
            "AntennaID": antenna,
            "PeakRSSI": round(v),
            "ImpinjPeakRSSI": round(v * 100),
            "LastSeenTimestampUTC": t_us,
            "TagSeenCount": 2,
        }
        for epc, v in rssi.items()
    ]


def _zenoh_config_file(path: Path, endpoint: str) -> Path:
    """A Zenoh JSON5 client file like docker/zenoh-client-emulator.json5, minus TLS/auth."""
    path.write_text(
        "// the bridge's session, as an operator would write it\n"
        + json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": [endpoint], "timeout_ms": -1, "exit_on_failure": False},
                "listen": {"endpoints": []},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    return path


@pytest.mark.parametrize("transport", ["zenoh", "zenoh-config", "rest"])
def test_bridge_output_localises_an_object_in_the_real_service(tmp_path, transport: str) -> None:
    """Mapped reports sent the bridge's way (Zenoh put, configured by ``--zenoh-connect`` or by
    a ``--zenoh-config`` file, or POST /reads) reach the estimator."""
    with live_service(tmp_path) as svc:
        config = BridgeConfig(
            host="unused",
            site="yard",
            reader_id="gate",
            zenoh_connect=[svc.zenoh_endpoint] if transport == "zenoh" else [],
            zenoh_config=(
                str(_zenoh_config_file(tmp_path / "bridge.json5", svc.zenoh_endpoint))
                if transport == "zenoh-config"
                else None
            ),
            # nothing listens on the Zenoh runs' URL: only the bus can deliver there
            url=svc.url if transport == "rest" else f"http://127.0.0.1:{free_port()}",
        )
        mapper = RoundMapper("gate", antennas=[1], tx_power_dbm=30.0, first_seq=1)
        send, close = make_sender(config)
        try:
            for _ in range(3):
                send(mapper(_report_for(svc.site, "crate", 1, int(time.time() * 1e6))))
                time.sleep(0.2)
            crate = wait_for(
                lambda: poses_now(svc.url, "yard").get("crate"), 15.0, what="a crate pose"
            )
        finally:
            close()
        assert crate["quality"]["last_valid"] == 1.0 and crate["status"] != "lost"
        assert crate["source_seq"] >= 1
        assert abs(crate["x"] - 1.9) < 1.0 and abs(crate["y"] - 0.1) < 1.0


def test_bridge_refuses_a_bad_zenoh_config_naming_it(tmp_path: Path) -> None:
    """A missing or malformed ``--zenoh-config`` stops ``rfidloc bridge llrp`` with exit code 2
    and the file's name, before it connects to the reader or opens a session."""
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: client")  # unterminated, and client unquoted
    for path in (tmp_path / "missing.json5", bad):
        out = subprocess.run(
            [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp", "127.0.0.1", "--site", "yard",
             "--reader-id", "gate", "--zenoh-config", str(path)],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert out.returncode == 2, out.stderr
        assert f"rfidloc bridge llrp: zenoh config {path}" in out.stderr
        assert "Traceback" not in out.stderr
    with pytest.raises(ValueError, match=f"zenoh config {bad}"):
        make_sender(
            BridgeConfig(host="unused", site="yard", reader_id="gate", zenoh_config=str(bad))
        )


def test_bridge_without_its_reader_exits_1_naming_it() -> None:
    """No LLRP reader at HOST:PORT: a one-line error naming it, exit code 1, no traceback."""
    pytest.importorskip("sllurp")
    port = free_port()
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp", "127.0.0.1", "--port", str(port),
         "--site", "yard", "--reader-id", "gate", "--url", f"http://127.0.0.1:{free_port()}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr
    assert f"rfidloc bridge llrp: reader 127.0.0.1:{port}: " in out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize(
    ("option", "value", "says"),
    [
        ("--antennas", "1,x", "not a comma-separated list of AntennaIDs"),
        ("--antennas", "0,2", "every AntennaID must be positive"),
        ("--channels-mhz", "902.75,abc", "not a comma-separated list of frequencies"),
    ],
)
def test_bridge_refuses_bad_lists_naming_the_option(option: str, value: str, says: str) -> None:
    """A bad ``--antennas`` or ``--channels-mhz`` is a usage error (exit 2), not a traceback."""
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp", "127.0.0.1", "--site", "yard",
         "--reader-id", "gate", option, value],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert f"argument {option}" in out.stderr and says in out.stderr
    assert "Traceback" not in out.stderr


def test_several_hosts_pair_with_their_reader_ids() -> None:
    """``HOST`` takes ``--port``, ``HOST:PORT`` its own; a count unlike the ids is refused."""
    from rfidloc_client.cli_verbs import _llrp_readers
    from rfidloc_client.llrp_bridge import LlrpReader

    assert _llrp_readers(
        ["10.0.0.5", "10.0.0.6:5085", "[fe80::1]:5086"], ["a", "b", "c"], 5084
    ) == [
        LlrpReader("10.0.0.5", 5084, "a"),
        LlrpReader("10.0.0.6", 5085, "b"),
        LlrpReader("fe80::1", 5086, "c"),
    ]
    assert _llrp_readers(["fe80::1"], ["a"], 5084) == [LlrpReader("fe80::1", 5084, "a")]
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "bridge", "llrp", "127.0.0.1", "127.0.0.2",
         "--site", "yard", "--reader-id", "gate"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "rfidloc bridge llrp: 2 HOSTs but 1 --reader-id" in out.stderr
    assert "Traceback" not in out.stderr
