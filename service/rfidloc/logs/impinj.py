"""JSON logs of Impinj readers: Speedway Connect output and IoT Device Interface events.

A file holds JSON values one after another (JSON lines, pretty-printed objects or one JSON
array); every tag report becomes **one round with one read** (its antenna, its time), as in
the CSV formats. Values that report no tag (heartbeats, status events) are counted as
``not_a_tag_report``.

``speedway-connect``: Impinj Speedway Connect's JSON output. Field names from Impinj's
support article "Speedway Connect Data Integration" (inventory mode, JSON):
``{"antennaPort", "epc", "tid", "firstSeenTimestamp", "peakRssi", "isHeartBeat"}``, the
timestamp ISO 8601 UTC (a number is read as Unix time, scaled by its magnitude: s, ms or us),
``peakRssi`` in dBm. HTTP POST bodies wrap the reads as ``{"reader_name", "mac_address",
"tag_reads": [...]}`` (the field names of Impinj's SmartReader, Speedway Connect's successor,
``SmartReaderTagReadEvent``); ``reader_name`` then names the reader. Speedway Connect reports
neither phase nor channel.

``impinj-iot``: the Impinj IoT Device Interface event stream (R700, HTTP stream, MQTT or
webhook): ``{"timestamp", "hostname", "eventType": "tagInventory", "tagInventoryEvent":
{...}}`` with ``epcHex`` (or ``epc``, base64), ``antennaPort``, ``peakRssiCdbm`` (centi-dBm),
``frequency`` (kHz), ``phaseAngle`` (degrees), ``transmitPowerCdbm`` (centi-dBm) and
``lastSeenTime`` (ISO 8601). Field names from the interface's ``eventConfig.tagInventory``
switches (``epc``, ``epcHex``, ``tid``, ``tidHex``, ``antennaPort``, ``transmitPowerCdbm``,
``peakRssiCdbm``, ``frequency``, ``pc``, ``lastSeenTime``, ``phaseAngle``), the units from
the event reelyActive's ``barnowl-impinj`` simulates for an R700 (``frequency: 927250``,
``phaseAngle: 69.00``, ``peakRssiCdbm: -7000``, ``transmitPowerCdbm: 3000``); ``hostname``
names the reader.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

from rfidloc.logs.model import (
    Drops,
    LogDropReason,
    LogError,
    RawEvent,
    RawRound,
    RowDrop,
    parse_number,
)
from rfidloc.logs.sources import SourceFile
from rfidloc.logs.tabular import TWO_PI


def json_values(file: SourceFile, drops: Drops) -> Iterator[tuple[int, Any]]:
    """(line, value) of every JSON value in the file; an array's elements one by one.

    A stretch that is no JSON is counted as ``malformed_json`` and skipped to the next line.
    """
    try:
        text = file.data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LogError(f"{file.name}: not UTF-8 text ({exc})") from None
    decoder = json.JSONDecoder(parse_constant=_no_constant)
    pos, end = 0, len(text)
    while True:
        while pos < end and text[pos] in " \t\r\n":
            pos += 1
        if pos >= end:
            return
        line = text.count("\n", 0, pos) + 1
        try:
            value, pos = decoder.raw_decode(text, pos)
        except (json.JSONDecodeError, ValueError) as exc:
            drops.add(LogDropReason.MALFORMED_JSON, f"{file.name} line {line}: {exc}")
            nl = text.find("\n", pos)
            pos = end if nl < 0 else nl + 1
            continue
        if isinstance(value, list):
            for element in value:
                yield line, element
        else:
            yield line, value


def _no_constant(name: str) -> float:
    raise ValueError(f"JSON constant {name} is not allowed")


def _time(value: Any, what: str) -> float:
    """Unix seconds from ISO 8601 (UTC when no offset) or a number (s, ms or us)."""
    if isinstance(value, bool) or value is None:
        raise RowDrop(LogDropReason.MALFORMED_ROW, f"{what} missing")
    if isinstance(value, int | float):
        x = float(value)
        return x * (1e-6 if abs(x) > 1e14 else 1e-3 if abs(x) > 1e11 else 1.0)
    try:
        stamp = datetime.fromisoformat(str(value))
    except ValueError:
        raise RowDrop(LogDropReason.MALFORMED_ROW, f"{what} {value!r} is not ISO 8601") from None
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=UTC)
    return stamp.timestamp()


def _num(obj: dict[str, Any], key: str, scale: float = 1.0) -> float | None:
    value = obj.get(key)
    return None if value is None else parse_number(value, key) * scale


def _round(
    t: float,
    reader: Any,
    default_reader: str,
    antenna: Any,
    power: float | None,
    read: dict[str, Any],
) -> RawRound:
    if isinstance(antenna, bool) or not isinstance(antenna, int | float | str):
        raise RowDrop(LogDropReason.MALFORMED_ROW, f"antennaPort {antenna!r} is not a number")
    try:
        port = int(antenna)
    except ValueError:
        raise RowDrop(LogDropReason.MALFORMED_ROW, f"antennaPort {antenna!r}") from None
    doc = {
        "reader_id": reader if isinstance(reader, str) else default_reader,
        "seq": 0,
        "t": t,
        "antenna": port,
        "tx_power_dbm": power,
        "reads": [{k: v for k, v in read.items() if v is not None}],
    }
    return RawRound(t, doc, 0)


class _JsonReader:
    """Shared loop: values of a file to raw rounds, each refusal counted with its line."""

    name = ""
    suffixes: tuple[str, ...] = (".json", ".jsonl", ".ndjson")

    def __init__(self, reader_id: str = "reader") -> None:
        self.reader_id = reader_id

    def read(self, file: SourceFile, index: int, drops: Drops) -> tuple[list[RawEvent], int]:
        """The raw rounds of one file and the number of values (reports) it held."""
        events: list[RawEvent] = []
        n = 0
        for line, value in json_values(file, drops):
            for report in self._reports(value):
                n += 1
                try:
                    rnd = self._parse(report)
                    rnd.line = line
                    events.append(rnd)
                except RowDrop as exc:
                    drops.add(exc.reason, f"{file.name} line {line}: {exc.detail}")
        events.sort(key=lambda e: e.t)
        return events, n

    def _reports(self, value: Any) -> Iterator[Any]:
        yield value

    def _parse(self, report: Any) -> RawRound:
        raise NotImplementedError


class SpeedwayConnectReader(_JsonReader):
    """Impinj Speedway Connect JSON (module docstring)."""

    name = "speedway-connect"

    def _reports(self, value: Any) -> Iterator[Any]:
        return speedway_reports(value)

    def _parse(self, report: Any) -> RawRound:
        return speedway_round(report, self.reader_id)


def speedway_reports(value: Any) -> Iterator[Any]:
    """The tag reads of one Speedway Connect JSON value: an HTTP POST body's ``tag_reads``
    (each tagged with the body's ``reader_name``), else the value itself."""
    if isinstance(value, dict) and isinstance(value.get("tag_reads"), list):
        reader = value.get("reader_name")
        for read in value["tag_reads"]:
            yield {"_reader": reader, **read} if isinstance(read, dict) else read
    else:
        yield value


def speedway_round(report: Any, default_reader: str) -> RawRound:
    """One Speedway Connect tag read -> a raw round with one read (module docstring); the
    one parser of log replay and of ``rfidloc bridge speedway-connect``."""
    if not isinstance(report, dict) or report.get("isHeartBeat") is True or "epc" not in report:
        raise RowDrop(LogDropReason.NOT_A_TAG_REPORT, "a heartbeat or status, no tag read")
    stamp = report.get("firstSeenTimestamp", report.get("lastSeenTimestamp"))
    t = _time(stamp, "firstSeenTimestamp")
    read = {"epc": str(report["epc"]), "rssi_dbm": _num(report, "peakRssi")}
    reader = report.get("_reader")
    return _round(t, reader, default_reader, report.get("antennaPort"), None, read)


class ImpinjIotReader(_JsonReader):
    """Impinj IoT Device Interface ``tagInventoryEvent`` JSON lines (module docstring)."""

    name = "impinj-iot"

    def _parse(self, report: Any) -> RawRound:
        return iot_event_round(report, self.reader_id)


def iot_event_round(report: Any, default_reader: str) -> RawRound:
    """One IoT Device Interface event -> a raw round with one read (module docstring).

    The one parser of ``tagInventoryEvent``: log replay (:class:`ImpinjIotReader`) and the
    live HTTP-stream bridge (``rfidloc bridge impinj-iot``) both call it. An event that is
    no tag report raises :class:`RowDrop` with its reason.
    """
    event = None
    if isinstance(report, dict):
        event = report.get("tagInventoryEvent", report.get("TagInventoryEvent"))
    if not isinstance(event, dict):
        raise RowDrop(LogDropReason.NOT_A_TAG_REPORT, "no tagInventoryEvent")
    epc = event.get("epcHex")
    if epc is None and isinstance(event.get("epc"), str):
        try:
            epc = base64.b64decode(event["epc"], validate=True).hex()
        except (binascii.Error, ValueError):
            raise RowDrop(LogDropReason.INVALID_FIELD, "epc is not base64") from None
    if epc is None:
        raise RowDrop(LogDropReason.MALFORMED_ROW, "no epcHex or epc")
    phase = _num(event, "phaseAngle", math.pi / 180.0)
    freq = _num(event, "frequency", 1e-3)
    t = _time(event.get("lastSeenTime", report.get("timestamp")), "lastSeenTime")
    read = {
        "epc": str(epc),
        "rssi_dbm": _num(event, "peakRssiCdbm", 0.01),
        "phase_rad": None if phase is None else phase % TWO_PI,
        "channel_mhz": freq,
    }
    power = _num(event, "transmitPowerCdbm", 0.01)
    reader = report.get("hostname")
    return _round(t, reader, default_reader, event.get("antennaPort"), power, read)
