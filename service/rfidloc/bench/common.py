"""Rows, timing and the machine description shared by the benchmarks."""

from __future__ import annotations

import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

Progress = Callable[[str], None]


@dataclass(frozen=True)
class BenchRow:
    """One measured figure. ``ratio`` is ours over the baseline, oriented so larger is better.

    For rates (``.../s``, bytes counted as capacity) ``ratio = value / baseline``; for costs
    (times, latencies, memory) ``ratio = baseline / value``. For service rows the baseline
    is the issue's target, so ``ratio >= 1`` means the target is met.
    """

    name: str
    metric: str
    unit: str
    value: float
    baseline: float | None
    ratio: float | None
    lower_is_better: bool = False
    detail: dict[str, Any] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        """The row of the JSON document (the detail dict kept under ``detail``)."""
        d = asdict(self)
        for k in ("value", "baseline", "ratio"):
            v = d[k]
            d[k] = None if v is None or not math.isfinite(v) else float(v)
        return d


def row(
    name: str,
    metric: str,
    unit: str,
    value: float,
    baseline: float | None,
    *,
    lower_is_better: bool = False,
    **detail: Any,
) -> BenchRow:
    """A row with its ratio oriented so larger is better."""
    ratio: float | None = None
    if baseline is not None and value > 0 and baseline > 0:
        ratio = baseline / value if lower_is_better else value / baseline
    return BenchRow(name, metric, unit, float(value), baseline, ratio, lower_is_better, detail)


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem_gib = math.nan
    try:
        with open("/proc/meminfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    mem_gib = int(line.split()[1]) / 2**20
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": round(mem_gib, 2),
        "loadavg_at_start": [round(x, 2) for x in load],
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "platform": platform.platform(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def interleaved_seconds(
    ours: Callable[[], Any], baseline: Callable[[], Any], repeats: int
) -> tuple[float, float]:
    """Median seconds per call of ``ours`` and ``baseline``, called alternately.

    Alternating the two over ``repeats`` rounds exposes both to the same machine load, which
    is what makes their ratio meaningful on a shared, noisy host.
    """
    t_ours: list[float] = []
    t_base: list[float] = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ours()
        t1 = time.perf_counter()
        baseline()
        t2 = time.perf_counter()
        t_ours.append(t1 - t0)
        t_base.append(t2 - t1)
    return statistics.median(t_ours), statistics.median(t_base)


def format_table(rows: list[BenchRow]) -> str:
    """A plain-text table of the rows."""
    head = ("name", "metric", "unit", "value", "baseline", "ratio")
    body = [
        (
            r.name,
            r.metric,
            r.unit,
            _num(r.value),
            "-" if r.baseline is None else _num(r.baseline),
            "-" if r.ratio is None else f"{r.ratio:.2f}x",
        )
        for r in rows
    ]
    widths = [
        max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)
    ]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)


def _num(v: float) -> str:
    if v == 0 or not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 1e5:
        return f"{v:,.0f}"
    if a >= 100:
        return f"{v:.1f}"
    if a >= 1:
        return f"{v:.3f}"
    return f"{v:.3g}"
