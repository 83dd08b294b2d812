"""Result rows shared by the paper reproductions."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from rfidloc.scoring import StatusScore

Paper = Literal["deyle", "saab", "mi"]
Progress = Callable[[str], None]


@dataclass(frozen=True)
class Row:
    """One published number and ours.

    ``metric`` begins with ``mean_``, ``max_``, ``std_`` or ``var_``, or is a share of
    ``converged_`` poses (:func:`status_rows`); ``paper_value`` is None where the paper
    prints no number for the row (an improved variant, a figure read-off we do not claim,
    every status row: the papers define no statuses).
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
        if not self.metric.startswith(("mean_", "max_", "std_", "var_", "converged_")):
            raise ValueError(
                f"metric {self.metric!r} must start with mean_/max_/std_/var_/converged_"
            )

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Highlight:
    """A named variant set beside the faithful one on one row, for the run's summary.

    ``row`` equals the :attr:`Row.row` of the rows compared; ``metrics`` are printed as
    faithful -> variant with the relative change, ``remark`` (prose without figures: the
    figures come from the run) follows them.
    """

    title: str
    table: str
    row: dict[str, Any]
    variant: str
    metrics: tuple[str, ...]
    remark: str = ""


@dataclass
class PaperResult:
    """All rows of one paper, its settings and the prose explaining departures.

    ``summary_reason`` says in one line why the faithful rows outside the summary's factor
    are out; ``highlights`` are the improvements the summary states. ``section_md``: a paper
    not rerun (``rfidloc reproduce --update``) keeps its report section verbatim.
    """

    paper: Paper
    title: str
    rows: list[Row]
    settings: dict[str, Any]
    notes_md: str = ""
    plots: list[Path] = field(default_factory=list)
    summary_reason: str = ""
    highlights: tuple[Highlight, ...] = ()
    section_md: str | None = None


#: The table of every paper's status rows.
STATUS_TABLE = "Statuses"


def status_rows(
    paper: Paper,
    row: dict[str, Any],
    score: StatusScore,
    unit: str,
    scale: float,
    variant: str = "faithful",
) -> list[Row]:
    """The :class:`~rfidloc.scoring.StatusScore` rows of one configuration: the share of
    poses that said converged, the shares of converged poses inside their 95 % region
    (unit 1) and the mean position errors of converged and other poses (metres times
    ``scale``, in ``unit``); a row with nothing to average (no converged pose) is left out."""
    values = [("converged_share", score.converged_share), *score.rows(scale)]
    return [
        Row(
            paper,
            STATUS_TABLE,
            row,
            metric,
            "1" if metric.startswith("converged_") else unit,
            None,
            value,
            variant,
        )
        for metric, value in values
        if math.isfinite(value)
    ]


def no_progress(_: str) -> None:
    """A progress sink that prints nothing."""
