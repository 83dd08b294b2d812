"""The project's own log format: JSON lines of wire messages (``rfidloc record`` writes it).

One JSON object per line (UTF-8, no blank lines needed, ``#`` lines are not allowed):

- ``{"channel": "reads", "message": ROUND}``: one read round (the wire message as published);
  ``"message": [ROUND, ...]`` is one batch (a JSON-array payload, e.g. a UHF sweep), kept as
  one payload on replay.
- ``{"channel": "odom", "message": ODOMETRY}``, ``{"channel": "truth", "message": TRUTH}``.
- ``{"channel": "meta", ...}``: anything about the recording (the first line ``rfidloc
  record`` writes: format, version, site, start time); read and ignored.

Any line may carry ``"source": NAME``: the file or experiment the message belongs to, which
decides the truth epoch when a truth file is given (docs/replay.md). Messages keep their
recorded ``seq`` and ``t``. A line that breaks the wire contract is dropped and counted under
the wire's reason (``malformed_json``, ``non_finite``, ``invalid_field``, ...).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from rfidloc import wire
from rfidloc.logs.model import Drops, LogDropReason, LogItem, Message
from rfidloc.logs.sources import SourceFile

FORMAT_NAME = "rfidloc-jsonl"
FORMAT_VERSION = 1
CHANNELS = ("reads", "odom", "truth")


class _Line(BaseModel):
    model_config = ConfigDict(extra="ignore")
    source: str | None = None


class _ReadsLine(_Line):
    channel: Literal["reads"]
    message: wire.ReadRound | list[wire.ReadRound]


class _OdomLine(_Line):
    channel: Literal["odom"]
    message: wire.Odometry


class _TruthLine(_Line):
    channel: Literal["truth"]
    message: wire.Truth


class _MetaLine(BaseModel):
    model_config = ConfigDict(extra="allow")
    channel: Literal["meta"]


_LINE: TypeAdapter[_ReadsLine | _OdomLine | _TruthLine | _MetaLine] = TypeAdapter(
    Annotated[_ReadsLine | _OdomLine | _TruthLine | _MetaLine, Field(discriminator="channel")]
)


def _finite(msg: Message) -> bool:
    """The message's unconstrained floats are finite (the fast parse reads NaN)."""
    if isinstance(msg, tuple):
        return all(math.isfinite(r.t) for r in msg)
    if isinstance(msg, wire.Truth):
        values = [msg.t, msg.x, msg.y] + ([msg.theta] if msg.theta is not None else [])
        return all(map(math.isfinite, values))
    return math.isfinite(msg.t)


def _message(line: _ReadsLine | _OdomLine | _TruthLine) -> Message:
    msg = line.message
    return tuple(msg) if isinstance(msg, list) else msg


def _strict(raw: bytes) -> tuple[str | None, Message | None, str, str]:
    """The slow path that names why a line is refused: (source, message, reason, detail)."""
    try:
        obj = wire.parse_json(raw, max_bytes=0)
    except wire.WireError as exc:
        return None, None, exc.reason.value, exc.detail
    if not isinstance(obj, dict):
        return None, None, LogDropReason.MALFORMED_ROW.value, "a line must be a JSON object"
    channel = obj.get("channel")
    if channel not in CHANNELS:
        return None, None, LogDropReason.UNKNOWN_CHANNEL.value, f"channel {channel!r}"
    if "message" not in obj:
        return None, None, LogDropReason.MALFORMED_ROW.value, "no 'message'"
    body = json.dumps(obj["message"], allow_nan=True).encode()
    try:
        if channel == "reads":
            rounds = wire.decode_reads(body, max_bytes=0)
            msg: Message = tuple(rounds) if isinstance(obj["message"], list) else rounds[0]
        elif channel == "odom":
            msg = wire.decode_odometry(body, max_bytes=0)[0]
        else:
            msg = wire.decode_truth(body, max_bytes=0)
    except wire.WireError as exc:
        return None, None, exc.reason.value, exc.detail
    source = obj.get("source")
    return (source if isinstance(source, str) else None), msg, "", ""


def parse_jsonl(file: SourceFile, drops: Drops) -> tuple[list[LogItem], int]:
    """The items of one JSON-lines file, in file order, and how many lines it had."""
    items: list[LogItem] = []
    n = 0
    for lineno, raw in enumerate(file.data.splitlines(), start=1):
        if not raw.strip():
            continue
        n += 1
        source: str | None
        msg: Message | None
        try:
            parsed = _LINE.validate_json(raw)
            if isinstance(parsed, _MetaLine):
                continue
            source, msg = parsed.source, _message(parsed)
            if not _finite(msg):
                raise ValueError("non-finite")
        except (ValidationError, ValueError):
            source, msg, reason, detail = _strict(raw)
            if msg is None:
                drops.add(reason, f"{file.name} line {lineno}: {detail}")
                continue
        if isinstance(msg, tuple) and not msg:
            drops.add(LogDropReason.INVALID_FIELD, f"{file.name} line {lineno}: empty batch")
            continue
        items.append(LogItem(msg, source or file.name))
    return items, n


class JsonlWriter:
    """Writes a JSON-lines log: a ``meta`` line first, then one line per payload."""

    def __init__(self, out: IO[bytes], **meta: Any) -> None:
        self._out = out
        self.lines = 0
        head = {"channel": "meta", "format": FORMAT_NAME, "v": FORMAT_VERSION, **meta}
        out.write(wire.encode_json(head) + b"\n")

    def write(self, message: Message, source: str | None = None) -> None:
        """One line: the message (a batch as an array) and, if given, its source."""
        if isinstance(message, tuple):
            body, channel = wire.encode(list(message)), "reads"
        else:
            body = wire.encode(message)
            channel = LogItem(message, "").channel
        head = b'{"channel":"' + channel.encode() + b'",'
        if source is not None:
            head += b'"source":' + json.dumps(source).encode() + b","
        self._out.write(head + b'"message":' + body + b"}\n")
        self.lines += 1


def write_jsonl(path: str | Path, items: list[LogItem], **meta: Any) -> int:
    """Write ``items`` (with their sources) as a JSON-lines log; returns the lines written."""
    with Path(path).open("wb") as out:
        writer = JsonlWriter(out, **meta)
        for item in items:
            writer.write(item.message, item.source)
        return writer.lines
