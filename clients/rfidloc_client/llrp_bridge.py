"""LLRP reader -> wire contract: sllurp tag reports become ``ReadRound`` messages.

:func:`reports_to_rounds` is the pure mapping, tested on recorded report dictionaries of the
shape sllurp delivers to ``LLRPReaderClient.add_tag_report_callback`` callbacks, i.e. the list
``RO_ACCESS_REPORT["TagReportData"]`` whose items look like (sllurp 3)::

    {"EPC-96": b"e2801160...", "EPC": b"e2801160...", "AntennaID": 1, "PeakRSSI": -52,
     "ChannelIndex": 7, "FirstSeenTimestampUTC": 1765000000123456,
     "LastSeenTimestampUTC": 1765000000223456, "TagSeenCount": 3,
     "ImpinjRFPhaseAngle": 1024, "ImpinjPeakRSSI": -5150}

Older sllurp releases wrapped every scalar in a 1-tuple (``"AntennaID": (1,)``) and called the
Impinj phase ``ImpinjPhase``; both shapes are accepted. Units: LLRP timestamps are microseconds
since the epoch, PeakRSSI is dBm, ImpinjPeakRSSI is dBm x 100, the Impinj phase is 0..4095 for
0..2 pi, ChannelIndex is 1-based into the reader's frequency table (``channels_mhz``).

One report becomes one ``ReadRound`` per antenna (configured antennas that saw nothing get an
empty round: "nothing seen is news" in the wire contract). The transmit power is the ROSpec's
(sllurp ``LLRPClient.get_tx_power``), per antenna or one value for all.

:func:`run_bridge` is the thin network part: sllurp client -> mapping -> Zenoh put (client
mode, explicit endpoints, multicast off; or a Zenoh JSON5 file with TLS and user/password,
docs/deployment.md) or ``POST /reads``. sllurp is GPL-3.0 and only imported there
(``pip install 'rfidloc[llrp]'``).
"""

from __future__ import annotations

import logging
import math
import queue
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rfidloc import wire

log = logging.getLogger(__name__)

IMPINJ_PHASE_STEPS = 4096
#: Channel plans (MHz) for ChannelIndex 1..N when the reader's table is not given.
REGION_CHANNELS_MHZ: dict[str, list[float]] = {
    "fcc": [round(902.75 + 0.5 * i, 3) for i in range(50)],
    "etsi": [865.7, 866.3, 866.9, 867.5],
}

TagReport = Mapping[str, Any]


def _scalar(value: Any) -> Any:
    """sllurp < 2 wrapped scalars in 1-tuples; unwrap them."""
    while isinstance(value, tuple | list) and len(value) == 1:
        value = value[0]
    return value


def _field(report: TagReport, *names: str) -> Any:
    for name in names:
        if name in report and report[name] is not None:
            return _scalar(report[name])
    return None


def report_epc(report: TagReport) -> str:
    """The EPC as upper-case hex: ``EPC`` / ``EPC-96`` (hexlified bytes or str) / ``EPCData``."""
    value = _field(report, "EPC", "EPC-96", "EPCData")
    if isinstance(value, Mapping):
        value = _scalar(value.get("EPC"))
    if isinstance(value, bytes | bytearray):
        value = value.decode("ascii")
    if not isinstance(value, str) or not value:
        raise ValueError(f"tag report without an EPC: {dict(report)!r}")
    return value.upper()


def report_rssi_dbm(report: TagReport) -> float | None:
    """ImpinjPeakRSSI (0.01 dBm) when present, else LLRP PeakRSSI (dBm)."""
    impinj = _field(report, "ImpinjPeakRSSI")
    if impinj is not None:
        return float(impinj) / 100.0
    peak = _field(report, "PeakRSSI")
    return None if peak is None else float(peak)


def report_phase_rad(report: TagReport) -> float | None:
    """Impinj RF phase angle (0..4095) in radians [0, 2 pi)."""
    phase = _field(report, "ImpinjRFPhaseAngle", "ImpinjPhase")
    return None if phase is None else 2.0 * math.pi * float(phase) / IMPINJ_PHASE_STEPS


def report_channel_mhz(report: TagReport, channels_mhz: Sequence[float] | None) -> float | None:
    """Carrier frequency of the 1-based ChannelIndex in ``channels_mhz``."""
    index = _field(report, "ChannelIndex")
    if index is None or not channels_mhz or not 1 <= int(index) <= len(channels_mhz):
        return None
    return float(channels_mhz[int(index) - 1])


def report_time_s(report: TagReport) -> float | None:
    """Last (else first) seen time, LLRP microseconds -> unix seconds."""
    micros = _field(report, "LastSeenTimestampUTC", "FirstSeenTimestampUTC")
    return None if micros is None else float(micros) / 1e6


def _power_of(tx_power_dbm: float | Mapping[int, float] | None, antenna: int) -> float | None:
    if tx_power_dbm is None or isinstance(tx_power_dbm, int | float):
        return None if tx_power_dbm is None else float(tx_power_dbm)
    value = tx_power_dbm.get(antenna)
    return None if value is None else float(value)


def reports_to_rounds(
    reports: Sequence[TagReport],
    *,
    reader_id: str,
    first_seq: int,
    now: float,
    antennas: Sequence[int] = (),
    tx_power_dbm: float | Mapping[int, float] | None = None,
    channels_mhz: Sequence[float] | None = None,
) -> list[wire.ReadRound]:
    """One sllurp tag report -> one ``ReadRound`` per antenna, ``seq`` from ``first_seq``.

    Reads of the same EPC on one antenna merge: counts add up, the strongest read gives
    RSSI, phase and channel. A round's ``t`` is its newest read's timestamp (``now`` when
    the reader sent none, or for an empty round). Antennas in ``antennas`` that saw nothing
    get an empty round; rounds are ordered by antenna.
    """
    by_antenna: dict[int, dict[str, wire.TagRead]] = {a: {} for a in antennas}
    times: dict[int, float] = {}
    for report in reports:
        antenna = int(_field(report, "AntennaID") or 1)
        read = wire.TagRead(
            epc=report_epc(report),
            rssi_dbm=report_rssi_dbm(report),
            phase_rad=report_phase_rad(report),
            channel_mhz=report_channel_mhz(report, channels_mhz),
            count=max(1, int(_field(report, "TagSeenCount") or 1)),
        )
        reads = by_antenna.setdefault(antenna, {})
        previous = reads.get(read.epc)
        if previous is not None:
            stronger = (read.rssi_dbm or -math.inf) > (previous.rssi_dbm or -math.inf)
            keep = read if stronger else previous
            read = keep.model_copy(update={"count": previous.count + read.count})
        reads[read.epc] = read
        t = report_time_s(report)
        if t is not None:
            times[antenna] = max(t, times.get(antenna, -math.inf))
    rounds = []
    for i, antenna in enumerate(sorted(by_antenna)):
        rounds.append(
            wire.ReadRound(
                reader_id=reader_id,
                seq=first_seq + i,
                t=times.get(antenna, now),
                antenna=antenna,
                tx_power_dbm=_power_of(tx_power_dbm, antenna),
                reads=list(by_antenna[antenna].values()),
            )
        )
    return rounds


class RoundMapper:
    """Stateful wrapper of :func:`reports_to_rounds`: keeps the reader's ``seq`` increasing."""

    def __init__(
        self,
        reader_id: str,
        *,
        antennas: Sequence[int] = (),
        tx_power_dbm: float | Mapping[int, float] | None = None,
        channels_mhz: Sequence[float] | None = None,
        first_seq: int = 0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        wire.check_chunk(reader_id, "reader_id")
        self.reader_id = reader_id
        self.antennas = list(antennas)
        self.tx_power_dbm = tx_power_dbm
        self.channels_mhz = channels_mhz
        self.next_seq = first_seq
        self.clock = clock

    def __call__(self, reports: Sequence[TagReport]) -> list[wire.ReadRound]:
        rounds = reports_to_rounds(
            reports,
            reader_id=self.reader_id,
            first_seq=self.next_seq,
            now=self.clock(),
            antennas=self.antennas,
            tx_power_dbm=self.tx_power_dbm,
            channels_mhz=self.channels_mhz,
        )
        self.next_seq += len(rounds)
        return rounds


# ---------------------------------------------------------------- the network part


@dataclass
class BridgeConfig:
    """What ``rfidloc bridge llrp`` is told."""

    host: str
    site: str
    reader_id: str
    port: int = 5084
    antennas: list[int] = field(default_factory=lambda: [1])
    tx_power_dbm: float | None = None
    channels_mhz: list[float] | None = None
    zenoh_connect: list[str] = field(default_factory=list)
    #: Zenoh JSON5 config file (TLS, user/password); wins over ``zenoh_connect``
    zenoh_config: str | None = None
    url: str | None = None
    token: str | None = None
    duration_s: float | None = None
    impinj: bool = True


def sllurp_config(config: BridgeConfig) -> Any:
    """The sllurp ``LLRPReaderConfig``: every field the mapping uses switched on."""
    from sllurp.llrp import LLRPReaderConfig

    settings: dict[str, Any] = {
        "antennas": config.antennas,
        "tag_content_selector": {
            "EnableROSpecID": False,
            "EnableSpecIndex": False,
            "EnableInventoryParameterSpecID": False,
            "EnableAntennaID": True,
            "EnableChannelIndex": True,
            "EnablePeakRSSI": True,
            "EnableFirstSeenTimestamp": True,
            "EnableLastSeenTimestamp": True,
            "EnableTagSeenCount": True,
            "EnableAccessSpecID": False,
        },
        "reconnect": True,
    }
    if config.tx_power_dbm is not None:
        settings["tx_power_dbm"] = config.tx_power_dbm
    if config.impinj:
        settings["impinj_reports"] = True
        settings["impinj_tag_content_selector"] = {
            "EnableRFPhaseAngle": True,
            "EnablePeakRSSI": True,
            "EnableRFDopplerFrequency": False,
        }
    return LLRPReaderConfig(settings)


def rospec_tx_power(reader: Any, antennas: Sequence[int]) -> dict[int, float] | None:
    """Per-antenna dBm of the ROSpec, from sllurp's power table (None if not known yet)."""
    try:
        table = reader.llrp.get_tx_power(reader.config.tx_power)
    except Exception:
        return None
    if not isinstance(table, Mapping):
        return None
    out = {int(a): float(v[1]) for a, v in table.items() if isinstance(v, tuple | list)}
    if 0 in out and antennas:  # antenna 0 means "all antennas" in sllurp
        return {a: out[0] for a in antennas}
    return out or None


def run_bridge(config: BridgeConfig) -> int:
    """Connect to the reader and forward every tag report until SIGINT/SIGTERM."""
    from sllurp.llrp import LLRPReaderClient

    mapper = RoundMapper(
        config.reader_id,
        antennas=config.antennas,
        tx_power_dbm=config.tx_power_dbm,
        channels_mhz=config.channels_mhz,
        first_seq=int(time.time() * 1000),
    )
    outbox: queue.Queue[list[wire.ReadRound]] = queue.Queue(10_000)
    reader = LLRPReaderClient(config.host, config.port, sllurp_config(config))

    def on_report(client: Any, reports: list[dict[str, Any]]) -> None:  # sllurp's thread
        if config.tx_power_dbm is None:
            mapper.tx_power_dbm = rospec_tx_power(client, config.antennas)
        try:
            outbox.put_nowait(mapper(reports))
        except queue.Full:
            log.warning("bridge backlog full; a report was dropped")
        except ValueError:
            log.exception("unmappable tag report")

    reader.add_tag_report_callback(on_report)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    deadline = None if config.duration_s is None else time.monotonic() + config.duration_s
    send, close = make_sender(config)  # before the reader connects
    try:
        reader.connect()
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            try:
                rounds = outbox.get(timeout=0.5)
            except queue.Empty:
                continue
            send(rounds)
    finally:
        try:
            reader.disconnect()
            reader.join(5.0)
        finally:
            close()
    return 0


def make_sender(
    config: BridgeConfig,
) -> tuple[Callable[[list[wire.ReadRound]], None], Callable[[], None]]:
    """:func:`open_sender` for the one reader of ``config``."""
    return open_sender(
        config.site,
        [config.reader_id],
        zenoh_connect=config.zenoh_connect,
        zenoh_config=config.zenoh_config,
        url=config.url,
        token=config.token,
    )


def open_sender(
    site: str,
    reader_ids: Sequence[str],
    *,
    zenoh_connect: Sequence[str] = (),
    zenoh_config: str | None = None,
    url: str | None = None,
    token: str | None = None,
) -> tuple[Callable[[list[wire.ReadRound]], None], Callable[[], None]]:
    """Zenoh put when ``zenoh_config`` or ``zenoh_connect`` is set, else ``POST /reads``.

    Every reader of ``reader_ids`` gets its publisher on its own key and its liveliness
    token; a list of rounds is sent grouped by the reader each round names. The Zenoh
    session is the emulators' (:func:`rfidloc.zenoh_config.client_config`): ``zenoh_config``
    taken as written (``ValueError`` names a missing or malformed file), else a client of
    ``zenoh_connect`` with multicast scouting off that waits for the router.
    """
    for reader_id in reader_ids:
        wire.check_chunk(reader_id, "reader_id")
    if zenoh_config is not None or zenoh_connect:
        import zenoh

        from rfidloc.zenoh_config import client_config

        conf = client_config(list(zenoh_connect), config_file=zenoh_config)
        session = zenoh.open(conf)
        tokens = []
        publishers = {}
        for reader_id in reader_ids:
            tokens.append(
                session.liveliness().declare_token(wire.alive_reader_key(site, reader_id))
            )
            publishers[reader_id] = session.declare_publisher(
                wire.reads_key(site, reader_id),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )

        def close_zenoh() -> None:
            try:
                for publisher in publishers.values():
                    publisher.undeclare()
                for token in tokens:
                    token.undeclare()
            finally:
                session.close()

        def put(rounds: list[wire.ReadRound]) -> None:
            for reader_id, group in _by_reader(rounds).items():
                publishers[reader_id].put(wire.encode(group))

        return put, close_zenoh
    from rfidloc_client import RfidlocClient

    api = RfidlocClient(url, token)

    def post(rounds: list[wire.ReadRound]) -> None:
        api.post_reads(site, rounds)

    return post, api.close


def _by_reader(rounds: Sequence[wire.ReadRound]) -> dict[str, list[wire.ReadRound]]:
    out: dict[str, list[wire.ReadRound]] = {}
    for rnd in rounds:
        out.setdefault(rnd.reader_id, []).append(rnd)
    return out


__all__ = [
    "REGION_CHANNELS_MHZ",
    "BridgeConfig",
    "RoundMapper",
    "make_sender",
    "open_sender",
    "reports_to_rounds",
    "run_bridge",
]
