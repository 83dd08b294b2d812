"""Recorded logs: readers that turn a LOG (file, folder or tar archive) into time-ordered
wire messages (:class:`rfidloc.wire.ReadRound`, :class:`~rfidloc.wire.Odometry`,
:class:`~rfidloc.wire.Truth`) with every dropped row counted by reason, and the truth files
that score them. Pure parsing: no network, no clock (docs/replay.md)."""

from rfidloc.logs.formats import FORMATS, guess_format, read_log, resolve_format
from rfidloc.logs.jsonl import JsonlWriter, write_jsonl
from rfidloc.logs.model import Drops, Log, LogDropReason, LogError, LogItem, SourceSpan
from rfidloc.logs.sources import open_log
from rfidloc.logs.tabular import PRESETS, CsvColumns, CsvFormat, HopTable

__all__ = [
    "FORMATS",
    "PRESETS",
    "CsvColumns",
    "CsvFormat",
    "Drops",
    "HopTable",
    "JsonlWriter",
    "Log",
    "LogDropReason",
    "LogError",
    "LogItem",
    "SourceSpan",
    "guess_format",
    "open_log",
    "read_log",
    "resolve_format",
    "write_jsonl",
]
