"""CSV logs: one generic reader driven by a column map and unit conversions, and its presets.

A :class:`CsvFormat` says which header names hold the EPC, time, antenna, RSSI, phase,
frequency, read count, transmit power, reader and (for a robot on a track) the antenna's
position, and in which units; it is a pydantic model, so a user writes one in YAML
(``rfidloc replay LOG --format my-format.yaml``; ``preset: NAME`` starts from a preset and
overrides its fields). Columns the map does not name are ignored.

Grouping rule: **one row is one tag report, hence one round with one read** (its antenna,
its time); a row's read count is the ``count`` column or 1. Rows are sorted by time within
a file (stable: equal times keep file order) when ``sort_by_time`` is on.

Time: ``unix_s``/``unix_ms``/``unix_us``, ``iso`` (ISO 8601; without an offset the time is
taken in ``timezone``, UTC by default, since logs rarely say which zone the logging computer
used and only time differences matter to the estimators), or ``auto`` (the first value of a
file decides: a number is Unix time, scaled by its magnitude, anything else ISO 8601). A
format without a time column synthesises times: file ``k`` (in natural name order) spans
``[T0 + k * dwell_s, T0 + (k + 1) * dwell_s)`` with ``T0`` = :data:`SYNTHETIC_EPOCH`, its rows
spaced evenly inside in file order.

Phase ends in radians in [0, 2 pi) (from ``rad``, ``deg`` or Impinj's 0..4095 units);
frequency in MHz (from Hz, kHz, MHz, or a channel index looked up in ``hop_table``); RSSI and
power in dBm (from dBm or centi-dBm); EPCs as hex, a Python bytes literal ``b'...'`` (what
``sllurp log`` writes) is unwrapped.

Presets:

- ``csv``: the wire contract's names (``t``, ``reader_id``, ``antenna``, ``epc``,
  ``rssi_dbm``, ``phase_rad``, ``channel_mhz``, ``count``, ``tx_power_dbm``), each used when
  the header has it; ``epc`` and ``t`` are required.
- ``sllurp-csv``: what ``sllurp log`` writes (sllurp ``sllurp/verb/log.py``: header
  ``timestamp,reader,antenna,rssi,epc``; ``timestamp`` Unix seconds, ``reader`` ``host:port``,
  ``rssi`` PeakRSSI in dBm, ``epc`` the bytes literal); TagSeenCount is not logged.
- ``rfid-locate``: the RFID-Locate tests (``timestamp,[reader,]antenna,rssi,epc,phase_angle,
  channel_index,doppler_frequency``): time ISO local or Unix seconds, phase in Impinj units,
  channel index on the FCC hop table ``902.75 + 0.5 (i - 1)`` MHz, UTF-8 BOM tolerated,
  ``reader`` and ``doppler_frequency`` ignored; rows of a run are out of time order, so they
  are sorted.
- ``adarf``: the AdaRF experiments (columns ``epc``, ``antennaIndex``, ``frequency``,
  ``time``, ``RSSI``, ``phase``, ``dopplerShift``, ``velocity``, ``x``, ``y``, ``z``, ``angle``,
  with a BOM): frequency in Hz, phase in radians, the
  invalid ``time``, ``dopplerShift``, ``velocity``, ``y``, ``z``, ``angle`` ignored; no time, so
  each aperture file gets a synthesised window of ``dwell_s``; ``x`` is the antenna's position
  on its track: robot ``track`` moves along its own x axis (odometry ``dx`` = the change of
  ``x``, from 0 before the first file).
"""

from __future__ import annotations

import csv
import io
import math
from datetime import UTC, datetime
from typing import Any, Literal, Self
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import BaseModel, ConfigDict, Field, model_validator

from rfidloc import wire
from rfidloc.logs.model import (
    Drops,
    LogDropReason,
    NotThisFormat,
    RawEvent,
    RawPosition,
    RawRound,
    RowDrop,
    parse_number,
)
from rfidloc.logs.sources import SourceFile

SYNTHETIC_EPOCH = 1_600_000_000.0
"""``T0`` of synthesised times (2020-09-13T12:26:40Z): fixed, so a replay is reproducible,
and in the same binary exponent range as present-day Unix times, so shifting it to now by
whole seconds keeps every difference of times exact."""

TWO_PI = 2.0 * math.pi
_LENGTH_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048, "in": 0.0254}
_PHASE_RAD = {"rad": 1.0, "deg": math.pi / 180.0, "impinj4096": TWO_PI / 4096.0}
_FREQ_MHZ = {"hz": 1e-6, "khz": 1e-3, "mhz": 1.0}
_POWER_DBM = {"dbm": 1.0, "cdbm": 0.01}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class HopTable(_Strict):
    """Channel index (from 1) to carrier frequency: ``mhz`` listed, or ``first_mhz`` plus
    ``step_mhz`` per channel for ``channels`` channels."""

    mhz: list[float] | None = Field(default=None, min_length=1)
    first_mhz: float | None = Field(default=None, gt=0)
    step_mhz: float | None = None
    channels: int | None = Field(default=None, ge=1)

    @model_validator(mode="after")
    def _one_form(self) -> Self:
        rule = (self.first_mhz, self.step_mhz, self.channels)
        if (self.mhz is None) == all(v is None for v in rule) or (
            self.mhz is None and any(v is None for v in rule)
        ):
            raise ValueError("hop_table: give mhz, or first_mhz, step_mhz and channels")
        return self

    def frequency_mhz(self, index: int) -> float | None:
        """The carrier of channel ``index`` (from 1), None outside the table."""
        if self.mhz is not None:
            return self.mhz[index - 1] if 1 <= index <= len(self.mhz) else None
        assert self.first_mhz is not None and self.step_mhz is not None
        assert self.channels is not None
        return self.first_mhz + self.step_mhz * (index - 1) if 1 <= index <= self.channels else None


class CsvColumns(_Strict):
    """Header names of the columns that hold each field (None: not in this format)."""

    epc: str = "epc"
    time: str | None = None
    reader: str | None = None
    antenna: str | None = None
    rssi: str | None = None
    phase: str | None = None
    frequency: str | None = None
    count: str | None = None
    tx_power: str | None = None
    track_x: str | None = Field(
        default=None, description="position of the antenna on its track (robot `track`)"
    )


FieldName = Literal[
    "time", "reader", "antenna", "rssi", "phase", "frequency", "count", "tx_power", "track_x"
]


class CsvFormat(_Strict):
    """A CSV log format: column map, units, and what to assume when a column is absent."""

    name: str = "csv"
    preset: str | None = Field(default=None, description="start from this preset (YAML files)")
    delimiter: str = Field(default=",", min_length=1, max_length=1)
    columns: CsvColumns = Field(default_factory=CsvColumns)
    optional: list[FieldName] = Field(
        default_factory=list, description="fields whose column a file may lack (then unused)"
    )
    time_unit: Literal["auto", "unix_s", "unix_ms", "unix_us", "iso"] = "auto"
    timezone: str = Field(default="UTC", description="zone of ISO times without an offset")
    rssi_unit: Literal["dbm", "cdbm"] = "dbm"
    phase_unit: Literal["rad", "deg", "impinj4096"] = "rad"
    frequency_unit: Literal["hz", "khz", "mhz", "channel_index"] = "mhz"
    hop_table: HopTable | None = None
    tx_power_unit: Literal["dbm", "cdbm"] = "dbm"
    length_unit: Literal["m", "cm", "mm", "ft", "in"] = "m"
    reader_id: wire.Identifier = Field(default="reader", description="when no reader column")
    antenna: int = Field(default=1, ge=1, description="when no antenna column")
    tx_power_dbm: float | None = Field(default=None, description="when no power column")
    track_robot: wire.Identifier = Field(default="track", description="robot of track_x")
    dwell_s: float = Field(default=1.0, gt=0, description="no time column: time per file")
    sort_by_time: bool = True

    @model_validator(mode="after")
    def _check(self) -> Self:
        indexed = self.frequency_unit == "channel_index" and self.columns.frequency is not None
        if indexed and self.hop_table is None:
            raise ValueError("hop_table: needed when frequency_unit is channel_index")
        try:
            ZoneInfo(self.timezone)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"timezone: unknown zone {self.timezone!r}") from None
        return self


def _integer(value: str, what: str) -> int:
    x = parse_number(value, what)
    if x != int(x):
        raise RowDrop(LogDropReason.MALFORMED_ROW, f"{what} {value!r} is not a whole number")
    return int(x)


def unwrap_epc(value: str) -> str:
    """An EPC cell as hex digits: spaces and a ``b'...'`` bytes literal removed."""
    text = value.strip()
    if len(text) >= 3 and text[0] in "bB" and text[1] in "'\"" and text[-1] == text[1]:
        text = text[2:-1]
    return text.replace(" ", "").replace("-", "")


class _TimeParser:
    """Turns a file's time cells into Unix seconds, its kind fixed by the first value."""

    def __init__(self, unit: str, zone: str) -> None:
        self._unit = unit
        self._zone = ZoneInfo(zone)
        self._scale: float | None = {"unix_s": 1.0, "unix_ms": 1e-3, "unix_us": 1e-6}.get(unit)

    def __call__(self, value: str) -> float:
        value = value.strip()
        if not value:
            raise RowDrop(LogDropReason.MALFORMED_ROW, "time is empty")
        if self._unit == "auto":
            try:
                x = float(value)
                self._scale = 1e-6 if abs(x) > 1e14 else 1e-3 if abs(x) > 1e11 else 1.0
                self._unit = "unix"
            except ValueError:
                self._unit = "iso"
        if self._unit == "iso":
            try:
                stamp = datetime.fromisoformat(value)
            except ValueError:
                raise RowDrop(
                    LogDropReason.MALFORMED_ROW, f"time {value!r} is not ISO 8601"
                ) from None
            if stamp.tzinfo is None:
                stamp = stamp.replace(tzinfo=self._zone)
            return stamp.astimezone(UTC).timestamp()
        assert self._scale is not None
        return parse_number(value, "time") * self._scale


class CsvReader:
    """Reads files of one :class:`CsvFormat` into raw rounds (and track positions)."""

    suffixes: tuple[str, ...] = (".csv", ".tsv")

    def __init__(self, fmt: CsvFormat) -> None:
        self.fmt = fmt
        self.name = fmt.name

    def header(self, file: SourceFile) -> list[str]:
        """The file's header row (BOM removed); ``LogError`` if it has none."""
        text = _text(file)
        first = next(csv.reader(io.StringIO(text), delimiter=self.fmt.delimiter), None)
        if not first:
            raise NotThisFormat(f"{file.name}: empty, no header row")
        return [h.strip() for h in first]

    def _indices(self, file: SourceFile, header: list[str]) -> dict[str, int]:
        where: dict[str, int] = {}
        for field, column in self.fmt.columns.model_dump().items():
            if column is None:
                continue
            if column in header:
                where[field] = header.index(column)
            elif field not in self.fmt.optional:
                raise NotThisFormat(
                    f"{file.name}: format {self.name}: column {column!r} ({field}) is not in "
                    f"the header {header}"
                )
        return where

    def read(self, file: SourceFile, index: int, drops: Drops) -> tuple[list[RawEvent], int]:
        """The raw events of one file (``index``: its position in the log) and its row count."""
        fmt = self.fmt
        rows = list(csv.reader(io.StringIO(_text(file)), delimiter=fmt.delimiter))
        if not rows:
            raise NotThisFormat(f"{file.name}: empty, no header row")
        header = [h.strip() for h in rows[0]]
        col = self._indices(file, header)
        body = [(i + 2, r) for i, r in enumerate(rows[1:]) if any(c.strip() for c in r)]
        parse_time = _TimeParser(fmt.time_unit, fmt.timezone) if "time" in col else None
        t0 = SYNTHETIC_EPOCH + index * fmt.dwell_s
        step = fmt.dwell_s / max(1, len(body))
        events: list[RawEvent] = []
        last_x: float | None = None
        for k, (lineno, row) in enumerate(body):
            try:
                if len(row) != len(header):
                    raise RowDrop(
                        LogDropReason.MALFORMED_ROW,
                        f"{len(row)} fields, the header has {len(header)}",
                    )
                t = parse_time(row[col["time"]]) if parse_time else t0 + (k + 0.5) * step
                doc = self._round(row, col, t)
            except RowDrop as exc:
                drops.add(exc.reason, f"{file.name} line {lineno}: {exc.detail}")
                continue
            if "track_x" in col:
                try:
                    x = parse_number(row[col["track_x"]], "track_x") * _LENGTH_M[fmt.length_unit]
                except RowDrop as exc:
                    drops.add(exc.reason, f"{file.name} line {lineno}: {exc.detail}")
                    continue
                if x != last_x:  # the antenna moved: odometry before this round
                    moved_at = t if parse_time else t - 0.5 * step  # just before the row
                    events.append(RawPosition(moved_at, fmt.track_robot, x))
                    last_x = x
            events.append(RawRound(t, doc, lineno))
        if fmt.sort_by_time and parse_time:
            events.sort(key=lambda e: e.t)  # stable: equal times keep file order
        return events, len(body)

    def _round(self, row: list[str], col: dict[str, int], t: float) -> dict[str, Any]:
        fmt = self.fmt
        epc = unwrap_epc(row[col["epc"]])
        if not epc:
            raise RowDrop(LogDropReason.MALFORMED_ROW, "epc is empty")
        read: dict[str, object] = {"epc": epc}
        if "rssi" in col and row[col["rssi"]].strip():
            read["rssi_dbm"] = parse_number(row[col["rssi"]], "rssi") * _POWER_DBM[fmt.rssi_unit]
        if "phase" in col and row[col["phase"]].strip():
            phase = parse_number(row[col["phase"]], "phase") * _PHASE_RAD[fmt.phase_unit]
            read["phase_rad"] = phase % TWO_PI
        if "frequency" in col and row[col["frequency"]].strip():
            read["channel_mhz"] = self._frequency(row[col["frequency"]])
        if "count" in col and row[col["count"]].strip():
            read["count"] = _integer(row[col["count"]], "count")
        power = fmt.tx_power_dbm
        if "tx_power" in col and row[col["tx_power"]].strip():
            power = parse_number(row[col["tx_power"]], "tx_power") * _POWER_DBM[fmt.tx_power_unit]
        doc = {
            "reader_id": row[col["reader"]].strip() if "reader" in col else fmt.reader_id,
            "seq": 0,
            "t": t,
            "antenna": _integer(row[col["antenna"]], "antenna")
            if "antenna" in col
            else fmt.antenna,
            "tx_power_dbm": power,
            "reads": [read],
        }
        return doc

    def _frequency(self, value: str) -> float:
        fmt = self.fmt
        if fmt.frequency_unit != "channel_index":
            return parse_number(value, "frequency") * _FREQ_MHZ[fmt.frequency_unit]
        index = _integer(value, "channel index")
        assert fmt.hop_table is not None
        mhz = fmt.hop_table.frequency_mhz(index)
        if mhz is None:
            raise RowDrop(LogDropReason.INVALID_FIELD, f"channel index {index} not in hop_table")
        return mhz


def _text(file: SourceFile) -> str:
    try:
        return file.data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise NotThisFormat(f"{file.name}: not UTF-8 text ({exc})") from None


_FCC_HOP_TABLE = HopTable(first_mhz=902.75, step_mhz=0.5, channels=50)

PRESETS: dict[str, CsvFormat] = {
    "csv": CsvFormat(
        name="csv",
        columns=CsvColumns(
            epc="epc",
            time="t",
            reader="reader_id",
            antenna="antenna",
            rssi="rssi_dbm",
            phase="phase_rad",
            frequency="channel_mhz",
            count="count",
            tx_power="tx_power_dbm",
        ),
        optional=["reader", "antenna", "rssi", "phase", "frequency", "count", "tx_power"],
        time_unit="unix_s",
    ),
    "sllurp-csv": CsvFormat(
        name="sllurp-csv",
        columns=CsvColumns(
            epc="epc", time="timestamp", reader="reader", antenna="antenna", rssi="rssi"
        ),
        time_unit="unix_s",
    ),
    "rfid-locate": CsvFormat(
        name="rfid-locate",
        columns=CsvColumns(
            epc="epc",
            time="timestamp",
            antenna="antenna",
            rssi="rssi",
            phase="phase_angle",
            frequency="channel_index",
        ),
        time_unit="auto",
        phase_unit="impinj4096",
        frequency_unit="channel_index",
        hop_table=_FCC_HOP_TABLE,
    ),
    "adarf": CsvFormat(
        name="adarf",
        columns=CsvColumns(
            epc="epc",
            antenna="antennaIndex",
            rssi="RSSI",
            phase="phase",
            frequency="frequency",
            track_x="x",
        ),
        frequency_unit="hz",
        phase_unit="rad",
    ),
}
"""The CSV presets by name (see the module docstring)."""


def csv_format(doc: dict[str, object]) -> CsvFormat:
    """A format from a YAML document: ``preset`` (if given) overlaid by the other fields."""
    base = doc.get("preset")
    if base is None:
        return CsvFormat.model_validate(doc)
    if base not in PRESETS:
        raise ValueError(f"preset: {base!r} is none of {sorted(PRESETS)}")
    merged = PRESETS[str(base)].model_dump(exclude_unset=False)
    for key, value in doc.items():
        if key == "columns" and isinstance(value, dict):
            merged["columns"] = {**merged["columns"], **value}
        else:
            merged[key] = value
    return CsvFormat.model_validate(merged)
