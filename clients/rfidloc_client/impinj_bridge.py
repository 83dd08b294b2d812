"""Impinj IoT Device Interface HTTP event stream -> wire contract (``rfidloc bridge impinj-iot``).

An R700/R720 on IoT Device Interface firmware streams newline-delimited JSON events on
``GET /api/v1/data/stream`` (HTTP basic auth, ``root``/``impinj`` by default, HTTPS with the
reader's self-signed certificate) while an inventory preset runs. Each ``tagInventoryEvent``
becomes one :class:`wire.ReadRound` with one read, parsed by the same function as log replay
(:func:`rfidloc.logs.impinj.iot_event_round`): EPC (``epcHex`` or base64 ``epc``), antenna
(``antennaPort``), RSSI (``peakRssiCdbm``), phase (``phaseAngle``, degrees), channel
(``frequency``, kHz), transmit power (``transmitPowerCdbm``), time (``lastSeenTime``).

The round names the reader the bridge was told (``--reader-id``, one per URL), not the
event's ``hostname``: the id must be the site document's. Blank lines are the reader's
keepalives (CR-LF after 30 s without data); a stream silent for ``idle_timeout_s`` is reopened. An
event that is no tag report or that the wire contract refuses is counted by reason
(:class:`StreamMapper`) and logged on one line. A dropped or refused stream is reopened
after ``retry_s``; ``seq`` keeps increasing across reconnects.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx
from pydantic import ValidationError

from rfidloc import wire
from rfidloc.logs.impinj import iot_event_round, speedway_reports, speedway_round
from rfidloc.logs.model import LogDropReason, RawRound, RowDrop

log = logging.getLogger(__name__)

#: The reader's event stream path (IoT Device Interface REST API).
STREAM_PATH = "/api/v1/data/stream"


def _no_constant(name: str) -> float:
    raise ValueError(f"JSON constant {name} is not allowed")


class StreamMapper:
    """One reader's events -> read rounds; every refused event counted by reason.

    ``parse`` is the log reader's parser of one event (:func:`iot_event_round` for the IoT
    Device Interface, :func:`speedway_round` for Speedway Connect).
    """

    def __init__(
        self,
        reader_id: str,
        *,
        first_seq: int = 0,
        parse: Callable[[Any, str], RawRound] = iot_event_round,
        kind: str = "impinj-iot",
    ) -> None:
        wire.check_chunk(reader_id, "reader_id")
        self.reader_id = reader_id
        self.next_seq = first_seq
        self.parse = parse
        self.kind = kind
        self.drops: Counter[str] = Counter()
        #: the reason of the latest dropped event
        self.last_drop: str | None = None
        self.rounds = 0

    def __call__(self, line: str | bytes) -> wire.ReadRound | None:
        """The round of one stream line; None for a keepalive or a dropped event."""
        text = line.decode("utf-8", "replace") if isinstance(line, bytes) else line
        if not text.strip():
            return None
        try:
            value = json.loads(text, parse_constant=_no_constant)
        except ValueError as exc:  # json.JSONDecodeError, a NaN
            self._drop(LogDropReason.MALFORMED_JSON, str(exc))
            return None
        return self.map_value(value)

    def map_value(self, value: Any) -> wire.ReadRound | None:
        """The round of one decoded event; None when it is dropped (counted, logged)."""
        try:
            doc = self.parse(value, self.reader_id).doc
            rnd = wire.ReadRound.model_validate(
                {**doc, "reader_id": self.reader_id, "seq": self.next_seq}
            )
        except RowDrop as exc:
            self._drop(exc.reason, exc.detail)
            return None
        except ValidationError as exc:
            self._drop(LogDropReason.INVALID_FIELD, _first_error(exc))
            return None
        self.next_seq += 1
        self.rounds += 1
        return rnd

    def _drop(self, reason: str, detail: str) -> None:
        self.drops[reason] += 1
        self.last_drop = reason
        if reason != LogDropReason.NOT_A_TAG_REPORT:  # status events are normal traffic
            log.warning("%s %s: event dropped (%s): %s", self.kind, self.reader_id, reason, detail)


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    return f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}"


@dataclass
class IotReader:
    """One reader of the bridge: its stream URL and its id in the site document."""

    url: str
    reader_id: str


@dataclass
class IotBridgeConfig:
    """What ``rfidloc bridge impinj-iot`` is told."""

    site: str
    readers: list[IotReader]
    username: str | None = None
    password: str | None = None
    verify_tls: bool = True
    retry_s: float = 1.0
    #: a stream silent this long is reopened: the reader sends a CR-LF keepalive after 30 s
    #: without data (the interface's API description of ``/data/stream``), so 3 were missed
    idle_timeout_s: float = 90.0
    zenoh_connect: list[str] = field(default_factory=list)
    zenoh_config: str | None = None
    url: str | None = None
    token: str | None = None
    duration_s: float | None = None


def stream_url(url: str) -> str:
    """A bare reader address (``https://r700.local``) gets the stream path."""
    parsed = httpx.URL(url)
    return str(parsed.copy_with(path=STREAM_PATH)) if parsed.path in ("", "/") else url


def follow_stream(
    reader: IotReader,
    mapper: StreamMapper,
    emit: Callable[[wire.ReadRound], None],
    stop: threading.Event,
    config: IotBridgeConfig,
    failures: list[str],
) -> None:
    """Read ``reader``'s stream until ``stop``; reopen it after every drop or refusal, except
    a refused login (401, 403): that is appended to ``failures`` and stops every stream."""
    auth = None
    if config.username is not None:
        auth = httpx.BasicAuth(config.username, config.password or "")
    timeout = httpx.Timeout(10.0, read=config.idle_timeout_s)
    url = stream_url(reader.url)
    with httpx.Client(auth=auth, verify=config.verify_tls, timeout=timeout) as http:
        while not stop.is_set():
            try:
                with http.stream("GET", url) as response:
                    response.raise_for_status()
                    log.info("impinj-iot %s: streaming %s", reader.reader_id, url)
                    for line in response.iter_lines():
                        rnd = mapper(line)
                        if rnd is not None:
                            emit(rnd)
                        if stop.is_set():
                            return
                reason = "stream ended"
            except httpx.HTTPStatusError as exc:
                code = exc.response.status_code
                if code in (401, 403):  # retrying cannot help: stop the bridge, name it
                    failures.append(f"reader {url}: HTTP {code}: check --user and --password")
                    stop.set()
                    return
                reason = f"HTTP {code}"
            except httpx.HTTPError as exc:
                reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            log.warning(
                "impinj-iot %s: %s: %s; reconnecting in %.1f s",
                reader.reader_id,
                url,
                reason,
                config.retry_s,
            )
            stop.wait(config.retry_s)


def run_bridge(config: IotBridgeConfig, stop: threading.Event | None = None) -> int:
    """Forward every reader's events until SIGINT/SIGTERM (or ``stop``, or the duration)."""
    from rfidloc_client.llrp_bridge import open_sender, stop_on_signals

    stop = stop_on_signals(stop)
    send, close = open_sender(
        config.site,
        [r.reader_id for r in config.readers],
        zenoh_connect=config.zenoh_connect,
        zenoh_config=config.zenoh_config,
        url=config.url,
        token=config.token,
    )
    outbox: queue.Queue[wire.ReadRound] = queue.Queue(10_000)

    def emit(rnd: wire.ReadRound) -> None:
        try:
            outbox.put_nowait(rnd)
        except queue.Full:
            log.warning("impinj-iot %s: bridge backlog full; a round was dropped", rnd.reader_id)

    first_seq = int(time.time() * 1000)
    mappers = [StreamMapper(r.reader_id, first_seq=first_seq) for r in config.readers]
    failures: list[str] = []
    threads = [
        threading.Thread(
            target=follow_stream,
            args=(reader, mapper, emit, stop, config, failures),
            name=f"impinj-iot-{reader.reader_id}",
            daemon=True,  # a stream blocked in a read must not hold the exit
        )
        for reader, mapper in zip(config.readers, mappers, strict=True)
    ]
    for thread in threads:
        thread.start()
    deadline = None if config.duration_s is None else time.monotonic() + config.duration_s
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            try:
                batch = [outbox.get(timeout=0.2)]
            except queue.Empty:
                continue
            while len(batch) < 500:
                try:
                    batch.append(outbox.get_nowait())
                except queue.Empty:
                    break
            for rnd in batch:  # one round per message: a list would read as a power sweep
                send([rnd])
    finally:
        stop.set()
        close()
        for mapper in mappers:
            drops = ", ".join(f"{k} {v}" for k, v in sorted(mapper.drops.items())) or "none"
            log.info(
                "impinj-iot %s: %d rounds; dropped: %s", mapper.reader_id, mapper.rounds, drops
            )
    if failures:
        raise ReaderRefused(failures[0])
    return 0


class ReaderRefused(Exception):
    """A reader refused the bridge's login; retrying cannot help."""


#: A receiver's body formats: the parser of one report and the split of a decoded body
#: into (reader name or None, report) pairs.
_Reports = Callable[[Any], Iterable[tuple[Any, Any]]]


def _speedway_named(value: Any) -> Iterable[tuple[Any, Any]]:
    for report in speedway_reports(value):
        yield (report.get("_reader") if isinstance(report, dict) else None), report


def _iot_named(value: Any) -> Iterable[tuple[Any, Any]]:
    yield (value.get("hostname") if isinstance(value, dict) else None), value


RECEIVER_FORMATS: dict[str, tuple[Callable[[Any, str], RawRound], _Reports]] = {
    "speedway-connect": (speedway_round, _speedway_named),
    "impinj-iot": (iot_event_round, _iot_named),
}


@dataclass
class PushedConfig:
    """What a bridge that readers push to is told (its readers, where rounds go)."""

    site: str
    #: reader id of a report whose reader name is not in ``names`` (or that has none)
    reader_id: str
    #: reader name (Speedway Connect ``reader_name``, IoT ``hostname``) -> reader id
    names: dict[str, str] = field(default_factory=dict)
    zenoh_connect: list[str] = field(default_factory=list)
    zenoh_config: str | None = None
    url: str | None = None
    token: str | None = None
    duration_s: float | None = None


@dataclass
class ReceiverConfig(PushedConfig):
    """What ``rfidloc bridge speedway-connect`` / ``impinj-iot-webhook`` is told."""

    #: ``speedway-connect`` (its HTTP POST JSON) or ``impinj-iot`` (the IoT Device
    #: Interface's webhook: JSON arrays of events)
    kind: str = "speedway-connect"
    listen_host: str = "127.0.0.1"
    listen_port: int = 8081


class _Pushed:
    """A pushed-to bridge's readers: one :class:`StreamMapper` per reader id, the sender,
    and what becomes of one body (an HTTP POST, an MQTT message)."""

    def __init__(self, config: PushedConfig, kind: str) -> None:
        from rfidloc_client.llrp_bridge import open_sender

        parse, self.named_reports = RECEIVER_FORMATS[kind]
        self.config, self.kind = config, kind
        reader_ids = list(dict.fromkeys([config.reader_id, *config.names.values()]))
        first_seq = int(time.time() * 1000)
        self.mappers = {
            r: StreamMapper(r, first_seq=first_seq, parse=parse, kind=kind) for r in reader_ids
        }
        self.send, self._close = open_sender(
            config.site,
            reader_ids,
            zenoh_connect=config.zenoh_connect,
            zenoh_config=config.zenoh_config,
            url=config.url,
            token=config.token,
        )

    def drop(self, reason: str, detail: str) -> None:
        """Count a body refused whole under the default reader."""
        self.mappers[self.config.reader_id]._drop(reason, detail)

    def decode(self, raw: bytes) -> tuple[Any, str | None]:
        """The body's JSON, or (None, why) with the drop counted (``malformed_json``)."""
        try:
            return json.loads(raw.decode("utf-8"), parse_constant=_no_constant), None
        except (UnicodeDecodeError, ValueError) as exc:
            self.drop(LogDropReason.MALFORMED_JSON, str(exc))
            return None, str(exc)

    def forward(self, value: Any) -> tuple[int, Counter[str]]:
        """Every report of a decoded body (a value or a list) sent as a round of the reader
        its name maps to; how many went and the others' reasons."""
        accepted, dropped = 0, Counter[str]()
        for item in value if isinstance(value, list) else [value]:
            for name, report in self.named_reports(item):
                mapper = self.mappers[self.config.names.get(str(name), self.config.reader_id)]
                rnd = mapper.map_value(report)
                if rnd is None:
                    dropped[mapper.last_drop or ""] += 1
                    continue
                self.send([rnd])
                accepted += 1
        return accepted, dropped

    def close(self) -> None:
        self._close()
        _log_counts(self.kind, self.mappers.values())


def run_receiver(config: ReceiverConfig, stop: threading.Event | None = None) -> int:
    """Receive a reader's HTTP POST JSON on ``listen_host:listen_port`` (any path) and
    forward every tag read as a round until SIGINT/SIGTERM (or ``stop``, or the duration).

    Speedway Connect posts ``{"reader_name", "mac_address", "tag_reads": [...]}`` or one read
    or a list of reads, each parsed by :func:`speedway_round`; the IoT Device Interface's
    webhook posts a JSON array of events, each parsed by :func:`iot_event_round` (the log
    replay's parsers). The answer is ``200 {"accepted": N, "dropped": {reason: n}}``; a body
    that is no JSON gets 400.
    """
    from http.server import BaseHTTPRequestHandler, HTTPServer

    from rfidloc_client.llrp_bridge import stop_on_signals

    stop = stop_on_signals(stop)
    pushed = _Pushed(config, config.kind)

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args: object) -> None:
            pass

        def _answer(self, status: int, body: dict[str, Any]) -> None:
            data = json.dumps(body).encode()
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_POST(self) -> None:
            length = int(self.headers.get("Content-Length") or 0)
            value, error = pushed.decode(self.rfile.read(length))
            if error is not None:
                self._answer(400, {"error": f"{LogDropReason.MALFORMED_JSON}: {error}"})
                return
            accepted, dropped = pushed.forward(value)
            self._answer(200, {"accepted": accepted, "dropped": dict(dropped)})

    server = HTTPServer((config.listen_host, config.listen_port), Handler)
    server.timeout = 0.2
    log.info("%s: listening on http://%s:%d/", config.kind, *server.server_address[:2])
    deadline = None if config.duration_s is None else time.monotonic() + config.duration_s
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            server.handle_request()
    finally:
        server.server_close()
        pushed.close()
    return 0


def _log_counts(kind: str, mappers: Iterable[StreamMapper]) -> None:
    """Each reader's rounds and drops by reason, when a bridge stops."""
    for mapper in mappers:
        drops = ", ".join(f"{k} {v}" for k, v in sorted(mapper.drops.items())) or "none"
        log.info("%s %s: %d rounds; dropped: %s", kind, mapper.reader_id, mapper.rounds, drops)


@dataclass
class MqttConfig(PushedConfig):
    """What ``rfidloc bridge impinj-iot-mqtt`` is told."""

    broker_host: str = "127.0.0.1"
    broker_port: int = 1883
    topic: str = "#"
    username: str | None = None
    password: str | None = None


def run_mqtt_subscriber(config: MqttConfig, stop: threading.Event | None = None) -> int:
    """Subscribe to the IoT Device Interface's MQTT output (``topic`` on the broker, QoS 1)
    and forward every ``tagInventoryEvent`` as a round until SIGINT/SIGTERM (or ``stop``, or
    the duration). A message is one event or a JSON array of events, parsed as the webhook's
    (:data:`RECEIVER_FORMATS`); a message that is no JSON is counted as ``malformed_json``.
    paho-mqtt reconnects a lost broker and subscribes again."""
    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from rfidloc_client.llrp_bridge import stop_on_signals

    stop = stop_on_signals(stop)
    pushed = _Pushed(config, "impinj-iot")
    inbox: queue.Queue[bytes] = queue.Queue(10_000)

    def on_connect(client: Any, _userdata: Any, _flags: Any, reason: Any, _props: Any) -> None:
        if reason.is_failure:
            log.warning("impinj-iot-mqtt: broker refused: %s", reason)
            return
        client.subscribe(config.topic, qos=1)
        log.info("impinj-iot-mqtt: subscribed to %r", config.topic)

    def on_message(_client: Any, _userdata: Any, message: Any) -> None:  # paho's thread
        try:
            inbox.put_nowait(bytes(message.payload))
        except queue.Full:
            pushed.drop("backlog_full", "the bridge cannot keep up")

    client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"rfidloc-{config.site}")
    if config.username is not None:
        client.username_pw_set(config.username, config.password)
    client.on_connect = on_connect
    client.on_message = on_message
    client.reconnect_delay_set(min_delay=1, max_delay=10)
    deadline = None if config.duration_s is None else time.monotonic() + config.duration_s
    try:
        client.connect(config.broker_host, config.broker_port)
        client.loop_start()
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            try:
                payload = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            value, error = pushed.decode(payload)
            if error is None:
                pushed.forward(value)
    finally:
        client.loop_stop()
        client.disconnect()
        pushed.close()
    return 0


def readers_from(urls: Sequence[str], reader_ids: Sequence[str]) -> list[IotReader]:
    """Pair URLs with reader ids; ``ValueError`` when the counts differ."""
    if len(urls) != len(reader_ids):
        raise ValueError(f"{len(urls)} URLs but {len(reader_ids)} --reader-id: give one per URL")
    return [IotReader(u, r) for u, r in zip(urls, reader_ids, strict=True)]


__all__ = [
    "RECEIVER_FORMATS",
    "IotBridgeConfig",
    "IotReader",
    "MqttConfig",
    "ReaderRefused",
    "ReceiverConfig",
    "StreamMapper",
    "follow_stream",
    "readers_from",
    "run_bridge",
    "run_mqtt_subscriber",
    "run_receiver",
    "stream_url",
]
