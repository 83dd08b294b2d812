"""What a log reader produces: time-ordered wire messages, their sources, and what it dropped.

Nothing but :mod:`rfidloc.wire` messages crosses from the log readers to the estimators: a
:class:`LogItem` is one payload as it would be published (a round, a batch of rounds of one
reader, an odometry or a truth message), tagged with the file of the log it came from.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from rfidloc import wire

ReadBatch = tuple[wire.ReadRound, ...]
"""Several rounds of one reader published as one payload (a JSON array: a UHF sweep)."""

Message = wire.ReadRound | wire.Odometry | wire.Truth | ReadBatch


class LogDropReason(StrEnum):
    """Why a row or line of a log became no message (the wire's reasons where they apply)."""

    MALFORMED_ROW = "malformed_row"
    """A row that cannot be parsed: wrong number of fields, a number that is not one, a
    time that is not a time, a required value missing."""
    INVALID_FIELD = "invalid_field"
    """Parsed, but outside the wire contract (EPC not 4-64 hex digits, antenna < 1, ...)."""
    NOT_A_TAG_REPORT = "not_a_tag_report"
    """A line that is valid but reports no tag: heartbeats, inventory status events."""
    NON_FINITE = "non_finite"
    MALFORMED_JSON = "malformed_json"
    NOT_UTF8 = "not_utf8"
    WRONG_VERSION = "wrong_version"
    UNKNOWN_CHANNEL = "unknown_channel"
    """A JSON-lines record whose channel is none of ``reads``, ``odom``, ``truth``."""


_EXAMPLES_PER_REASON = 5


@dataclass
class Drops:
    """Counts of what was dropped, by reason, with the first few places (file and line)."""

    counts: Counter[str] = field(default_factory=Counter)
    examples: dict[str, list[str]] = field(default_factory=dict)

    def add(self, reason: str, where: str) -> None:
        """Count one drop of ``reason`` at ``where`` (``file line N: detail``)."""
        self.counts[reason] += 1
        shown = self.examples.setdefault(reason, [])
        if len(shown) < _EXAMPLES_PER_REASON:
            shown.append(where)

    def update(self, other: Drops) -> None:
        """Add another set of drops to this one."""
        for reason, n in other.counts.items():
            self.counts[reason] += n
            shown = self.examples.setdefault(reason, [])
            shown += other.examples.get(reason, [])[: _EXAMPLES_PER_REASON - len(shown)]

    @property
    def total(self) -> int:
        """Every drop."""
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, object]:
        """``{"counts": {reason: n}, "examples": {reason: [where, ...]}}``, sorted."""
        return {
            "counts": dict(sorted(self.counts.items())),
            "examples": dict(sorted(self.examples.items())),
        }


class RowDrop(Exception):
    """A row or value a reader drops: ``reason`` (a :class:`LogDropReason`) and where."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


def message_time(message: Message) -> float:
    """A message's time (a batch: its last round's)."""
    return message[-1].t if isinstance(message, tuple) else message.t


def parse_number(value: object, what: str) -> float:
    """A finite number from a cell or JSON value; :class:`RowDrop` names what it is not."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise RowDrop(LogDropReason.MALFORMED_ROW, f"{what} {value!r} is not a number")
    try:
        x = float(value)
    except ValueError:
        raise RowDrop(LogDropReason.MALFORMED_ROW, f"{what} {value!r} is not a number") from None
    if not math.isfinite(x):
        raise RowDrop(LogDropReason.NON_FINITE, f"{what} {value!r}")
    return x


@dataclass(frozen=True, slots=True)
class LogItem:
    """One payload of a log in publication order, and the log file it came from."""

    message: Message
    source: str
    """``{group}/{file}``: the archive's or folder's name, then the file within it."""

    @property
    def t(self) -> float:
        """The message's time (a batch: its last round's)."""
        return message_time(self.message)

    @property
    def channel(self) -> str:
        """``reads``, ``odom`` or ``truth``."""
        m = self.message
        if isinstance(m, tuple | wire.ReadRound):
            return "reads"
        return "odom" if isinstance(m, wire.Odometry) else "truth"

    def rounds(self) -> ReadBatch:
        """The rounds this item carries (none for odometry and truth)."""
        m = self.message
        if isinstance(m, tuple):
            return m
        return (m,) if isinstance(m, wire.ReadRound) else ()


@dataclass(slots=True)
class RawRound:
    """A round as a reader parsed it: the document of a :class:`wire.ReadRound` without its
    ``seq``, validated once the log is ordered and numbered, and the line it came from."""

    t: float
    doc: dict[str, Any]
    line: int


@dataclass(slots=True)
class RawPosition:
    """A robot's position along its own x axis (a track): odometry once the log is ordered."""

    t: float
    robot_id: str
    x: float


RawEvent = RawRound | RawPosition | LogItem
"""What a format reader yields per file; a :class:`LogItem` is already a wire message."""


@dataclass
class SourceSpan:
    """One file of a log: how many rows it had, what it gave, and its time span."""

    name: str
    rows: int = 0
    rounds: int = 0
    reads: int = 0
    odometry: int = 0
    t_first: float | None = None
    t_last: float | None = None


@dataclass
class Log:
    """A whole log read: its items in time order, its files in order, its drops."""

    name: str
    format: str
    items: list[LogItem]
    sources: list[SourceSpan]
    drops: Drops
    ignored: list[str] = field(default_factory=list)
    """Files of the archive or folder that are no data of this format (a readme)."""
    notes: list[str] = field(default_factory=list)

    @property
    def rows(self) -> int:
        """Rows or lines read (data rows; headers not counted)."""
        return sum(s.rows for s in self.sources)

    @property
    def rounds(self) -> int:
        """Read rounds the log gives."""
        return sum(len(i.rounds()) for i in self.items)

    @property
    def reads(self) -> int:
        """Tag reads inside those rounds."""
        return sum(len(r.reads) for i in self.items for r in i.rounds())

    def summary(self) -> dict[str, object]:
        """Counts of the log for a report (rows, rounds, reads, odometry, truth, drops)."""
        return {
            "log": self.name,
            "format": self.format,
            "files": len(self.sources),
            "rows": self.rows,
            "rounds": self.rounds,
            "reads": self.reads,
            "odometry": sum(1 for i in self.items if i.channel == "odom"),
            "truth": sum(1 for i in self.items if i.channel == "truth"),
            "dropped": self.drops.as_dict(),
            "ignored_files": self.ignored,
            "notes": self.notes,
        }


class LogError(ValueError):
    """A log that cannot be read at all; the message names the file (and line)."""


class NotThisFormat(LogError):
    """A file that holds no data of the format: empty, not text, or a header without the
    format's columns. A folder or archive with other data files lists it as ignored (a
    stray file of another layout); a log of no other file is refused with this message."""


def natural_key(name: str) -> list[int | str]:
    """Sort key that orders ``2.csv`` before ``10.csv`` (digit runs compared as numbers)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]
