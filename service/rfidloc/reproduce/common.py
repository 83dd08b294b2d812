"""Result rows shared by the paper reproductions."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

Paper = Literal["deyle", "saab", "mi"]
Progress = Callable[[str], None]


@dataclass(frozen=True)
class Row:
    """One published number and ours.

    ``metric`` begins with ``mean_``, ``max_``, ``std_`` or ``var_``; ``paper_value`` is None
    where the paper prints no number for the row (an improved variant, a figure read-off we
    do not claim).
    """

    paper: Paper
    table: str
    row: dict[str, Any]
    metric: str
    unit: str
    paper_value: float | None
    ours: float
    variant: str = "faithful"

    def __post_init__(self) -> None:
        if not self.metric.startswith(("mean_", "max_", "std_", "var_")):
            raise ValueError(f"metric {self.metric!r} must start with mean_/max_/std_/var_")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class PaperResult:
    """All rows of one paper, its settings and the prose explaining departures."""

    paper: Paper
    title: str
    rows: list[Row]
    settings: dict[str, Any]
    notes_md: str = ""
    plots: list[Path] = field(default_factory=list)


def no_progress(_: str) -> None:
    """A progress sink that prints nothing."""
