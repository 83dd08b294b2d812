"""Runs the selected benchmarks, prints the table and builds the JSON document."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from rfidloc.bench.common import BenchRow, Progress, format_table, machine

SUITES = ("estimators", "service")


def run_suites(
    suites: list[str],
    *,
    quick: bool,
    seed: int,
    plots_dir: Path | None,
    progress: Progress,
    scale: float = 1.0,
    hf_readout: str = "reader",
    shards: bool = False,
    api_alone: bool = False,
) -> dict[str, Any]:
    """Run each suite in turn and return ``{"rows", "machine", "details", ...}``."""
    doc: dict[str, Any] = {"machine": machine(), "quick": quick, "seed": seed, "shards": shards}
    doc["api_alone"] = api_alone
    rows: list[BenchRow] = []
    details: dict[str, Any] = {}
    plots: list[Path] = []
    t0 = time.perf_counter()
    for suite in suites:
        if suite == "estimators":
            from rfidloc.bench import estimators

            r, d, p = estimators.run(quick=quick, seed=seed, progress=progress, plots_dir=plots_dir)
        elif suite == "service":
            from rfidloc.bench import service_cpu, service_load

            r, d, p = service_load.run(
                quick=quick,
                seed=seed,
                progress=progress,
                plots_dir=plots_dir,
                scale=scale,
                hf_readout=hf_readout,
                shards=shards,
                api_alone=api_alone,
            )
            if not api_alone:  # the engine's CPU: there is no engine to measure alone
                cpu_rows, cpu = service_cpu.run(
                    quick=quick, seed=seed, progress=progress, hf_readout=hf_readout
                )
                r, d = r + cpu_rows, d | {"cpu": cpu}
        else:
            raise ValueError(f"unknown benchmark suite {suite!r}")
        rows += r
        details[suite] = d
        plots += p
    doc["rows"] = [r.as_json() for r in rows]
    doc["details"] = details
    doc["plots"] = [str(p) for p in plots]
    doc["wall_s"] = time.perf_counter() - t0
    doc["machine"]["loadavg_at_end"] = [round(x, 2) for x in os.getloadavg()]
    doc["_table"] = format_table(rows)
    return doc
