"""The log formats by name, the guess when none is given, and :func:`read_log`.

:func:`read_log` reads every data file of a LOG with one format, then orders the whole log
in time: files by their first time (their natural name order when they carry none, or when
times tie), rows within a file by time, files that overlap merged by time (noted). It then
numbers the messages (``seq`` per reader and per robot, from 1, in that order; a JSON-lines
log keeps its recorded ``seq``) and turns a track's positions into odometry (``dx``: the
change of position since the previous one, from 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import yaml
from pydantic import TypeAdapter, ValidationError

from rfidloc import wire
from rfidloc.logs.impinj import ImpinjIotReader, SpeedwayConnectReader, json_values
from rfidloc.logs.jsonl import parse_jsonl
from rfidloc.logs.model import (
    Drops,
    Log,
    LogDropReason,
    LogError,
    LogItem,
    NotThisFormat,
    RawEvent,
    RawPosition,
    RawRound,
    SourceSpan,
)
from rfidloc.logs.sources import SourceFile, log_name, open_log
from rfidloc.logs.tabular import PRESETS, CsvReader, csv_format
from rfidloc.sites import Site


class FormatReader(Protocol):
    """Reads one file of a LOG: its raw events and its row count, drops counted."""

    name: str
    suffixes: tuple[str, ...]

    def read(self, file: SourceFile, index: int, drops: Drops) -> tuple[list[RawEvent], int]: ...


class JsonlReader:
    """The project's own JSON-lines format (:mod:`rfidloc.logs.jsonl`)."""

    name = "jsonl"
    suffixes: tuple[str, ...] = (".jsonl", ".ndjson", ".json")

    def read(self, file: SourceFile, index: int, drops: Drops) -> tuple[list[RawEvent], int]:
        """The file's wire messages as they were recorded."""
        items, n = parse_jsonl(file, drops)
        return list(items), n


FORMATS = ("jsonl", *PRESETS, "speedway-connect", "impinj-iot")
"""Every format name ``--format`` takes (or a YAML file of a CSV format)."""

_CSV_SUFFIXES = (".csv", ".tsv")
_JSON_SUFFIXES = (".jsonl", ".ndjson", ".json")

# header columns that identify a CSV preset, most specific first
_HEADER_RULES: list[tuple[str, frozenset[str]]] = [
    ("adarf", frozenset({"epc", "antennaIndex", "frequency", "RSSI", "phase", "x"})),
    (
        "rfid-locate",
        frozenset({"timestamp", "antenna", "rssi", "epc", "phase_angle", "channel_index"}),
    ),
    ("sllurp-csv", frozenset({"timestamp", "reader", "antenna", "rssi", "epc"})),
    ("csv", frozenset({"t", "epc"})),
]


def resolve_format(spec: str, *, reader_id: str = "reader") -> FormatReader:
    """The reader of format ``spec``: a name of :data:`FORMATS` or a CSV format YAML file."""
    if spec == "jsonl":
        return JsonlReader()
    if spec == "speedway-connect":
        return SpeedwayConnectReader(reader_id)
    if spec == "impinj-iot":
        return ImpinjIotReader(reader_id)
    if spec in PRESETS:
        return CsvReader(PRESETS[spec])
    path = Path(spec)
    if path.suffix.lower() in (".yaml", ".yml") and path.is_file():
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
            if not isinstance(doc, dict):
                raise ValueError("a CSV format is a mapping of fields")
            return CsvReader(csv_format(doc))
        except (ValidationError, ValueError, yaml.YAMLError) as exc:
            raise LogError(f"format file {path}: {exc}") from None
    raise LogError(f"format {spec!r}: none of {', '.join(FORMATS)}, nor a CSV format YAML file")


def guess_format(file: SourceFile) -> str:
    """The format of a data file from its name and first line (header or first value)."""
    if file.suffix in _CSV_SUFFIXES:
        header = set(CsvReader(PRESETS["csv"]).header(file))
        for name, needed in _HEADER_RULES:
            if needed <= header:
                return name
        raise LogError(
            f"{file.name}: cannot guess the CSV format from its header {sorted(header)}; "
            f"give --format (one of {', '.join(FORMATS)}, or a CSV format YAML file)"
        )
    if file.suffix in _JSON_SUFFIXES:
        head = SourceFile(file.name, file.data[: 1 << 20].decode("utf-8", "replace").encode())
        first = next(json_values(head, Drops()), (0, None))[1]
        if isinstance(first, dict):
            if "channel" in first and ("message" in first or first.get("channel") == "meta"):
                return "jsonl"
            if {"tagInventoryEvent", "TagInventoryEvent", "eventType"} & set(first):
                return "impinj-iot"
            if {"tag_reads", "isHeartBeat", "antennaPort"} & set(first):
                return "speedway-connect"
        raise LogError(
            f"{file.name}: cannot guess the JSON format from its first value; give --format "
            "(jsonl, speedway-connect or impinj-iot)"
        )
    raise LogError(
        f"{file.name}: cannot guess the format of a {file.suffix or 'suffix-less'} file; "
        f"give --format (one of {', '.join(FORMATS)})"
    )


def _guess(path: Path, files: list[SourceFile]) -> str:
    """The format of the first data file a rule recognises (a stray file of another layout
    or an empty one is passed over); the first file's error when none is."""
    if not files:
        raise LogError(f"{path}: no data file (.csv, .tsv, .json, .jsonl, .ndjson) in it")
    first_error: LogError | None = None
    for file in files:
        try:
            return guess_format(file)
        except LogError as exc:
            first_error = first_error or exc
    assert first_error is not None
    raise first_error


def site_reader_id(site: Site) -> str | None:
    """The reader a log's rounds are given when the site has exactly one UHF reader (a log
    rarely names its reader as the site does: an IP address, or no reader column at all);
    None when the site has several, whose ids the log must then carry."""
    uhf = [r for r in site.readers if r.band == "uhf"]
    return uhf[0].id if len(uhf) == 1 else None


def read_log(path: str | Path, fmt: str | None = None, *, reader_id: str | None = None) -> Log:
    """Read a LOG (file, folder or tar archive) into time-ordered wire messages.

    ``fmt`` None guesses the format from the first data file. ``reader_id`` replaces every
    round's reader id (a log whose reader the site names differently).
    """
    path = Path(path)
    files = open_log(path)
    data_suffixes = _CSV_SUFFIXES + _JSON_SUFFIXES
    if fmt is None:
        fmt = _guess(path, [f for f in files if f.suffix in data_suffixes])
    reader = resolve_format(fmt, reader_id=reader_id or "reader")
    data = [f for f in files if f.suffix in reader.suffixes]
    ignored = [f.name for f in files if f.suffix not in reader.suffixes]
    if not data:
        raise LogError(f"{path}: no file of format {reader.name} ({', '.join(reader.suffixes)})")
    drops = Drops()
    per_file: list[tuple[SourceFile, list[RawEvent], int]] = []
    skipped: list[NotThisFormat] = []
    for index, file in enumerate(data):  # a skipped file keeps its index (a time window)
        try:
            events, rows = reader.read(file, index, drops)
        except NotThisFormat as exc:
            skipped.append(exc)
            ignored.append(file.name)
            continue
        per_file.append((file, events, rows))
    if not per_file:
        raise skipped[0]
    log = Log(log_name(path), reader.name, [], [], drops, ignored)
    log.notes += [f"ignored {exc}" for exc in skipped]
    _assemble(log, per_file, reader_id)
    return log


def _assemble(
    log: Log, per_file: Sequence[tuple[SourceFile, list[RawEvent], int]], reader_id: str | None
) -> None:
    """Order the files and their events in time, number them, make odometry of positions."""
    order = sorted(
        range(len(per_file)),
        key=lambda i: (per_file[i][1][0].t if per_file[i][1] else math.inf, i),
    )
    tagged: list[tuple[RawEvent, str]] = []
    last_t = -math.inf
    for i in order:
        file, events, rows = per_file[i]
        log.sources.append(SourceSpan(file.name, rows=rows))
        if events and events[0].t < last_t:
            log.notes.append(f"{file.name} overlaps the file before it in time: merged by time")
        if events:
            last_t = max(last_t, events[-1].t)
        tagged += [(e, file.name) for e in events]
    tagged.sort(key=lambda pair: pair[0].t)  # stable: a merge when files overlap
    rounds = _numbered_rounds(tagged, reader_id, log.drops)
    spans = {s.name: s for s in log.sources}
    where: dict[str, float] = {}
    seqs: dict[str, int] = {}
    for n, (event, name) in enumerate(tagged):
        if isinstance(event, RawRound):
            item = None if n not in rounds else LogItem(rounds[n], name)
        else:
            item = _item(event, name, seqs, where, reader_id, log.drops)
        if item is None:
            continue
        log.items.append(item)
        span = spans[name]
        span.t_first = item.t if span.t_first is None else span.t_first
        span.t_last = item.t
        if item.channel == "odom":
            span.odometry += 1
        in_item = item.rounds()
        span.rounds += len(in_item)
        span.reads += sum(len(r.reads) for r in in_item)


_ROUNDS: TypeAdapter[list[wire.ReadRound]] = TypeAdapter(list[wire.ReadRound])


def _numbered_rounds(
    tagged: list[tuple[RawEvent, str]], reader_id: str | None, drops: Drops
) -> dict[int, wire.ReadRound]:
    """The raw rounds (by position in ``tagged``) numbered per reader in time order and
    validated in one pass; when any breaks the contract, one by one, each refusal counted
    with its file and line (its ``seq`` is then skipped: still strictly increasing)."""
    places = [n for n, (e, _) in enumerate(tagged) if isinstance(e, RawRound)]
    docs = [tagged[n][0].doc for n in places]  # type: ignore[union-attr]
    for doc in docs:
        if reader_id is not None:
            doc["reader_id"] = reader_id
    _number(docs)
    try:
        return dict(zip(places, _ROUNDS.validate_python(docs), strict=True))
    except ValidationError:
        pass
    good: dict[int, wire.ReadRound] = {}
    for n, doc in zip(places, docs, strict=True):
        try:
            good[n] = wire.ReadRound.model_validate(doc)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(p) for p in err["loc"])
            event, name = tagged[n]
            line = event.line  # type: ignore[union-attr]
            drops.add(LogDropReason.INVALID_FIELD, f"{name} line {line}: {loc}: {err['msg']}")
    return good


def _number(docs: list[dict[str, Any]]) -> None:
    """``seq`` per reader, from 1, in the order given."""
    seqs: dict[object, int] = {}
    for doc in docs:
        seq = seqs[doc.get("reader_id")] = seqs.get(doc.get("reader_id"), 0) + 1
        doc["seq"] = seq


def _item(
    event: RawEvent,
    source: str,
    seqs: dict[str, int],
    where: dict[str, float],
    reader_id: str | None,
    drops: Drops,
) -> LogItem | None:
    """A recorded message (its reader renamed), or a track position as odometry."""
    if isinstance(event, LogItem):
        if reader_id is None:
            return event
        msg: Any = event.message
        if isinstance(msg, tuple):
            msg = tuple(r.model_copy(update={"reader_id": reader_id}) for r in msg)
        elif isinstance(msg, wire.ReadRound):
            msg = msg.model_copy(update={"reader_id": reader_id})
        return LogItem(msg, event.source)
    assert isinstance(event, RawPosition)
    dx = event.x - where.get(event.robot_id, 0.0)
    where[event.robot_id] = event.x
    if dx == 0.0:
        return None
    key = f"robot/{event.robot_id}"
    try:
        odom = wire.Odometry(
            robot_id=event.robot_id, seq=seqs.get(key, 0) + 1, t=event.t, dx=dx, dy=0.0, dtheta=0.0
        )
    except ValidationError as exc:
        drops.add(LogDropReason.INVALID_FIELD, f"{source}: odometry {exc.errors()[0]['msg']}")
        return None
    seqs[key] = odom.seq
    return LogItem(odom, source)
