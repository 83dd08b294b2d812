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
0..2 pi, ChannelIndex is 1-based into the reader's frequency table (``channels_mhz``: the
reader's own from its capabilities, :func:`capabilities_channels_mhz`, unless given by hand).

One report becomes one ``ReadRound`` per antenna (configured antennas that saw nothing get an
empty round: "nothing seen is news" in the wire contract). The transmit power is the ROSpec's
(sllurp ``LLRPClient.get_tx_power``), per antenna or one value for all.

A power sweep (``BridgeConfig.sweep_dbm``, Deyle et al. Sec. IV: every antenna tried at each
transmit power level) steps the ROSpec's power through the levels, one dwell each, and
:class:`PowerSweep` turns each full pass into one batch (a JSON array on the bus: one sweep
for the UHF tag filter) of one round per antenna and level, stamped with the level's power.

:func:`run_bridge` is the thin network part: one sllurp client per reader -> mapping ->
Zenoh put (client mode, explicit endpoints, multicast off; or a Zenoh JSON5 file with TLS
and user/password, docs/deployment.md) or ``POST /reads``. sllurp is GPL-3.0 and only imported there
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


def capabilities_channels_mhz(
    capabilities: Mapping[str, Any], hop_table_id: int = 1
) -> list[float] | None:
    """The reader's channel table (MHz) from its GET_READER_CAPABILITIES_RESPONSE (sllurp's
    dictionary): the ``FrequencyHopTable`` with ``hop_table_id`` (sllurp's ROSpec uses 1)
    in the reader's hopping order, which need not be ascending, or the
    ``FixedFrequencyTable`` of a non-hopping reader. ChannelIndex is 1-based into it
    (LLRP 1.0.1, section 16.2.7.2.1). None when the reader reports neither."""
    try:
        band = capabilities["RegulatoryCapabilities"]["UHFBandCapabilities"]
        info = band["FrequencyInformation"]
    except (KeyError, TypeError):
        return None
    if not isinstance(info, Mapping):
        return None
    tables = info.get("FrequencyHopTable")
    if isinstance(tables, Mapping):
        tables = [tables]
    chosen: Any = None
    if isinstance(tables, list) and tables:
        chosen = next(
            (t for t in tables if isinstance(t, Mapping) and t.get("HopTableId") == hop_table_id),
            tables[0],
        )
    elif isinstance(info.get("FixedFrequencyTable"), Mapping):
        chosen = info["FixedFrequencyTable"]
    frequencies = chosen.get("Frequency") if isinstance(chosen, Mapping) else None
    if isinstance(frequencies, int):
        frequencies = [frequencies]
    if not isinstance(frequencies, list) or not frequencies:
        return None
    return [float(khz) / 1000.0 for khz in frequencies]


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


class PowerSweep:
    """The reports of one reader's power sweep, level by level.

    The bridge asks for a level (:meth:`request`), sets the ROSpec's power, and sllurp calls
    :meth:`started` when the new ROSpec runs. Reports arrive in TCP order, so every report
    before that call was read at the previous level and every one after it at the new one:
    :meth:`add` files each report under the level running. When the level after the last
    has started, the whole pass comes out of :meth:`started` as one list of rounds, one per
    antenna and level (empty rounds included), ``tx_power_dbm`` the level's power. A ROSpec
    that starts unasked (sllurp reconnected) discards the partial pass, counted in
    ``discarded``.
    """

    def __init__(self, mapper: RoundMapper, levels_dbm: Sequence[float]) -> None:
        if len(levels_dbm) < 2:
            raise ValueError("a power sweep needs at least two levels")
        if len(set(levels_dbm)) != len(levels_dbm):
            raise ValueError(f"power sweep levels repeat: {list(levels_dbm)}")
        self.mapper = mapper
        self.levels_dbm = list(levels_dbm)
        self.discarded = 0
        self.running = threading.Event()
        self._lock = threading.Lock()
        self._pending: int | None = 0  # the first ROSpec is set up at the first level
        self._last = 0
        self._current: int | None = None
        self._reports: dict[int, list[TagReport]] = {}
        self._power: dict[int, float | Mapping[int, float] | None] = {}

    def request(self, level: int) -> None:
        """The bridge is about to set the ROSpec to ``level`` (an index of ``levels_dbm``)."""
        with self._lock:
            self._pending = self._last = level
            self.running.clear()

    def started(self, power: Mapping[int, float] | None = None) -> list[wire.ReadRound] | None:
        """A ROSpec runs (sllurp's thread), at ``power`` per antenna when known (else the
        level's nominal power): the full pass when this start completed one."""
        with self._lock:
            if self._pending is None:  # not asked for: a reconnect
                self.discarded += bool(self._reports)
                self._reports.clear()
                level = self._last
            else:
                level = self._pending
            self._pending = None
            self._current = level
            done: list[wire.ReadRound] | None = None
            if level in self._reports:  # back at a level: the pass is over
                if len(self._reports) == len(self.levels_dbm):
                    done = []
                    for i in sorted(self._reports):
                        self.mapper.tx_power_dbm = self._power[i]
                        done += self.mapper(self._reports[i])
                self._reports = {}
            self._reports[level] = []
            self._power[level] = power or self.levels_dbm[level]
            self.running.set()
            return done

    def add(self, reports: Sequence[TagReport]) -> None:
        """Reports of the level running."""
        with self._lock:
            if self._current is not None:
                self._reports[self._current].extend(reports)

    def next_level(self) -> int:
        """The level after the one running."""
        with self._lock:
            current = self._last if self._current is None else self._current
            return (current + 1) % len(self.levels_dbm)


# ---------------------------------------------------------------- the network part


@dataclass(frozen=True)
class LlrpReader:
    """One reader of a bridge: where it listens and its id in the site document."""

    host: str
    port: int
    reader_id: str


@dataclass
class BridgeConfig:
    """What ``rfidloc bridge llrp`` is told: the first reader, and ``more_readers``."""

    host: str
    site: str
    reader_id: str
    port: int = 5084
    antennas: list[int] = field(default_factory=lambda: [1])
    tx_power_dbm: float | None = None
    #: transmit power levels to sweep through (dBm, at least two), one dwell each
    sweep_dbm: list[float] | None = None
    dwell_s: float = 0.25
    #: given by hand: wins over the reader's own table
    channels_mhz: list[float] | None = None
    #: used when neither ``channels_mhz`` is given nor the reader reports a table
    fallback_channels_mhz: list[float] | None = None
    more_readers: list[LlrpReader] = field(default_factory=list)
    zenoh_connect: list[str] = field(default_factory=list)
    #: Zenoh JSON5 config file (TLS, user/password); wins over ``zenoh_connect``
    zenoh_config: str | None = None
    url: str | None = None
    token: str | None = None
    duration_s: float | None = None
    impinj: bool = True

    @property
    def readers(self) -> list[LlrpReader]:
        return [LlrpReader(self.host, self.port, self.reader_id), *self.more_readers]


class ReaderUnreachable(OSError):
    """A reader of the bridge refused the connection or cannot be reached (names it)."""


class ReaderRefusedConfig(OSError):
    """A reader refused the bridge's configuration (sllurp's ReaderConfigurationError, e.g.
    antennas it does not have); retrying cannot help. Names the reader and the reason."""


class _ConfigErrors(logging.Handler):
    """sllurp's configuration errors, kept (one line each) instead of printed as
    tracebacks; other sllurp records above WARNING are passed on as one line."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.errors: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        exc = record.exc_info[1] if record.exc_info else None
        if exc is not None and type(exc).__name__ == "ReaderConfigurationError":
            self.errors.append(str(exc).strip())
        elif record.levelno >= logging.WARNING and exc is None:
            log.warning("sllurp: %s", record.getMessage().strip())


def _quiet_sllurp() -> _ConfigErrors:
    """Route sllurp's log records through :class:`_ConfigErrors`."""
    handler = _ConfigErrors()
    logger = logging.getLogger("sllurp")
    logger.handlers = [handler]
    logger.propagate = False
    return handler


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
    power = config.sweep_dbm[0] if config.sweep_dbm else config.tx_power_dbm
    if power is not None:
        settings["tx_power_dbm"] = float(power)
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


def run_bridge(config: BridgeConfig, stop: threading.Event | None = None) -> int:
    """Connect to every reader and forward their tag reports until SIGINT/SIGTERM.

    One sllurp client per reader (sllurp reconnects a dropped connection and sets its
    ROSpec up again); each reader's rounds are numbered and published under its own id.
    """
    from sllurp.llrp import LLRPReaderClient, LLRPReaderState

    outbox: queue.Queue[list[wire.ReadRound]] = queue.Queue(10_000)
    first_seq = int(time.time() * 1000)
    clients = []
    for spec in config.readers:
        mapper = RoundMapper(
            spec.reader_id,
            antennas=config.antennas,
            tx_power_dbm=config.tx_power_dbm,
            channels_mhz=config.channels_mhz,
            first_seq=first_seq,
        )
        client = LLRPReaderClient(spec.host, spec.port, sllurp_config(config))
        sweep = None if not config.sweep_dbm else PowerSweep(mapper, config.sweep_dbm)
        client.add_tag_report_callback(_report_callback(config, mapper, outbox, sweep))
        if sweep is not None:
            client.add_state_callback(
                LLRPReaderState.STATE_INVENTORYING, _sweep_started(config, sweep, outbox)
            )
        clients.append((spec, client, sweep))
    stop = stop_on_signals(stop)
    sllurp_errors = _quiet_sllurp()
    deadline = None if config.duration_s is None else time.monotonic() + config.duration_s
    send, close = open_sender(
        config.site,
        [spec.reader_id for spec in config.readers],
        zenoh_connect=config.zenoh_connect,
        zenoh_config=config.zenoh_config,
        url=config.url,
        token=config.token,
    )  # before the readers connect
    connected = []
    try:
        for spec, client, sweep in clients:
            try:
                client.connect()
            except OSError as exc:
                raise ReaderUnreachable(f"reader {spec.host}:{spec.port}: {exc}") from exc
            connected.append(client)
            if sweep is not None:
                threading.Thread(
                    target=_drive_sweep,
                    args=(client, sweep, config, stop),
                    name=f"sweep-{spec.reader_id}",
                    daemon=True,
                ).start()
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            if sllurp_errors.errors:  # sllurp gave up on that reader: say so and stop
                gone = next((c for c in connected if not c.is_alive()), connected[0])
                host, port = client_addr(gone)
                raise ReaderRefusedConfig(f"reader {host}:{port}: {sllurp_errors.errors[0]}")
            try:
                rounds = outbox.get(timeout=0.5)
            except queue.Empty:
                continue
            send(rounds)
    finally:
        try:
            for client in connected:
                client.disconnect()  # polite: stops and deletes the ROSpec first
            for client in connected:
                client.join(5.0)
                if client.is_alive():  # the reader never answered the polite stop
                    log.warning(
                        "reader %s:%s: no answer to the stop; closing", *client_addr(client)
                    )
                    client.hard_disconnect()
                    client.join(5.0)
        finally:
            close()
    return 0


def client_addr(client: Any) -> tuple[str, int]:
    """Host and port of a sllurp ``LLRPReaderClient``."""
    return str(getattr(client, "_host", "?")), int(getattr(client, "_port", 0))


def _report_callback(
    config: BridgeConfig,
    mapper: RoundMapper,
    outbox: queue.Queue[list[wire.ReadRound]],
    sweep: PowerSweep | None = None,
) -> Callable[[Any, list[dict[str, Any]]], None]:
    def on_report(client: Any, reports: list[dict[str, Any]]) -> None:  # sllurp's thread
        if config.tx_power_dbm is None and sweep is None:
            mapper.tx_power_dbm = rospec_tx_power(client, config.antennas)
        if config.channels_mhz is None:
            table = capabilities_channels_mhz(getattr(client.llrp, "capabilities", None) or {})
            mapper.channels_mhz = table or config.fallback_channels_mhz
        if sweep is not None:
            sweep.add(reports)
            return
        _put(outbox, mapper, lambda: mapper(reports))

    return on_report


def _put(
    outbox: queue.Queue[list[wire.ReadRound]],
    mapper: RoundMapper,
    rounds: Callable[[], list[wire.ReadRound] | None],
) -> None:
    """Map and queue; a full backlog or an unmappable report is logged, never raised."""
    try:
        batch = rounds()
        if batch:
            outbox.put_nowait(batch)
    except queue.Full:
        log.warning("bridge backlog full; a report of %s was dropped", mapper.reader_id)
    except ValueError:
        log.exception("unmappable tag report of %s", mapper.reader_id)


def _sweep_started(
    config: BridgeConfig, sweep: PowerSweep, outbox: queue.Queue[list[wire.ReadRound]]
) -> Callable[[Any, Any], None]:
    def on_inventorying(client: Any, _state: Any) -> None:  # sllurp's thread
        power = rospec_tx_power(client, config.antennas)
        _put(outbox, sweep.mapper, lambda: sweep.started(power))

    return on_inventorying


def restart_at_power(llrp: Any, tx_power: Mapping[int, int]) -> None:
    """Run the inventory at ``tx_power`` (LLRP power-table index per antenna): stop the
    running ROSpec politely and start it again, as sllurp's ``setTxPower`` does, but with
    the state and the completion callback set *before* DELETE_ACCESSSPEC goes out. sllurp
    sends first and sets them after, so called from another thread than its own, a reader
    that answers at once (one on loopback) has its answer dropped as "unexpected while
    inventorying" and the ROSpec never starts again. The later steps run in sllurp's thread.
    Not inventorying (connecting, reconnecting): only the configuration changes, and the
    next start uses it."""
    from sllurp.llrp import LLRPReaderState

    llrp.config.tx_power.update(tx_power)
    if llrp.state != LLRPReaderState.STATE_INVENTORYING:
        return

    def restart(_state: Any, ok: bool, *_: Any) -> None:
        if ok:
            llrp.setState(LLRPReaderState.STATE_CONNECTED)
            llrp.startInventory(force_regen_rospec=True)

    def access_specs_deleted(_state: Any, ok: bool, *_: Any) -> None:
        if ok:
            llrp.stopAllROSpecs(onCompletion=restart)
        else:
            llrp.panic(None, "DELETE_ACCESSSPEC failed")

    llrp.setState(LLRPReaderState.STATE_SENT_DELETE_ACCESSSPEC)
    llrp._deferreds["DELETE_ACCESSSPEC_RESPONSE"].append(access_specs_deleted)
    llrp.sendMessage({"DELETE_ACCESSSPEC": {"AccessSpecID": 0}})


def power_index(table: Sequence[float], dbm: float) -> int | None:
    """The index of the reader's power table entry nearest ``dbm`` (sllurp's table: dBm by
    LLRP index, entry 0 unused), or None for an empty table. sllurp's own ``find_closest``
    never returns the table's last entry for an exact match of it, so 30 dBm became 29."""
    if len(table) < 2:
        return None
    return min(range(1, len(table)), key=lambda i: (abs(table[i] - dbm), i))


def _drive_sweep(client: Any, sweep: PowerSweep, config: BridgeConfig, stop: Any) -> None:
    """Step the ROSpec's power through the sweep: one dwell at each level, then the next
    (sllurp stops the ROSpec politely and starts it again at the new power)."""
    while not stop.is_set():
        if not sweep.running.wait(0.5):
            continue  # connecting, or reconnecting
        if stop.wait(config.dwell_s):
            return
        level = sweep.next_level()
        dbm = sweep.levels_dbm[level]
        sweep.request(level)
        index = power_index(getattr(client.llrp, "tx_power_table", None) or [], dbm)
        if index is None:  # no power table yet: sllurp picks the level (if it can)
            client.llrp.setTxPowerDbm({a: dbm for a in config.antennas})
        else:
            restart_at_power(client.llrp, {a: index for a in config.antennas})
        if not sweep.running.wait(10.0) and not stop.is_set():
            log.warning(
                "reader %s:%s has not restarted at %.2f dBm after 10 s", *client_addr(client), dbm
            )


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


def stop_on_signals(stop: threading.Event | None = None) -> threading.Event:
    """``stop`` (or a new event), set by SIGTERM and SIGINT when called on the main thread."""
    event = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: event.set())
        signal.signal(signal.SIGINT, lambda *_: event.set())
    return event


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
    ``zenoh_connect`` with multicast scouting off that waits for the router. With
    ``RFIDLOC_BUS_KEY`` or the readers' keys (``RFIDLOC_SOURCE_KEY``) in the environment every
    message is signed with its reader's key (:class:`rfidloc.busauth.InputSigner`; the
    service may require it).
    """
    for reader_id in reader_ids:
        wire.check_chunk(reader_id, "reader_id")
    if zenoh_config is not None or zenoh_connect:
        import zenoh

        from rfidloc.busauth import InputSigner
        from rfidloc.zenoh_config import client_config

        signer = InputSigner.from_env(f"bridge-{site}")  # the readers' keys: signed rounds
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
                payload = wire.encode(group)
                key = wire.reads_key(site, reader_id)
                publishers[reader_id].put(payload, attachment=signer.sign(key, payload))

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
    "LlrpReader",
    "PowerSweep",
    "ReaderRefusedConfig",
    "ReaderUnreachable",
    "RoundMapper",
    "capabilities_channels_mhz",
    "make_sender",
    "open_sender",
    "reports_to_rounds",
    "run_bridge",
]
