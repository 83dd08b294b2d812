"""Mi & Takahashi reproduction, checked on the shared quick run (one CLI run for all papers)."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from rfidloc.reproduce import mi

TABLES = {
    "Table 2": (mi.TABLE_2, 96, True),
    "Table 3": (mi.TABLE_3, 96, False),
    "Table 4": (mi.TABLE_4, 8, True),
    "Table 5": (mi.TABLE_5, 96, True),
    "Table 6": (mi.TABLE_6, 8, True),
}
METRICS = [m for m, _ in mi.METRICS]


def _rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in doc["rows"] if r["paper"] == "mi"]


def _groups(doc: dict[str, Any]) -> dict[tuple[str, tuple, str], dict[str, float]]:
    out: dict[tuple[str, tuple, str], dict[str, float]] = defaultdict(dict)
    for r in _rows(doc):
        if r["table"] == "Statuses":  # the scored statuses (test_quick_all checks them)
            continue
        key = (r["table"], tuple(sorted(r["row"].items())), r["variant"])
        out[key][r["metric"]] = r["ours"]
    return out


def test_every_published_number_has_a_row(quick_reproduction: dict[str, Any]) -> None:
    rows = [r for r in _rows(quick_reproduction) if r["variant"] == "faithful"]
    for table, (published, readers, reinit) in TABLES.items():
        for (density, likelihood), values in published.items():
            label = {
                "density": density,
                "likelihood": likelihood,
                "readers": readers,
                "reinit": reinit,
            }
            got = {r["metric"]: r for r in rows if r["table"] == table and r["row"] == label}
            assert set(METRICS) <= set(got), (table, label)
            for metric, value in zip(METRICS, values, strict=True):
                assert got[metric]["paper_value"] == pytest.approx(value), (table, metric)


def test_statistics_are_consistent(quick_reproduction: dict[str, Any]) -> None:
    for key, m in _groups(quick_reproduction).items():
        for axis in ("x", "y", "theta"):
            mean, peak, var = m[f"mean_abs_{axis}"], m[f"max_abs_{axis}"], m[f"var_{axis}"]
            assert 0.0 <= mean <= peak, key
            assert var >= 0.0 and math.sqrt(var) <= peak + 1e-9, key
        assert m["mean_pos_error"] >= max(m["mean_abs_x"], m["mean_abs_y"]) - 1e-9, key


def test_errors_are_in_the_physical_range(quick_reproduction: dict[str, Any]) -> None:
    """Millimetre-level tracking where the detection discs are small and tags dense."""
    g = _groups(quick_reproduction)
    for density in (400, 100):
        for likelihood in ("gaussian", "combination"):
            label = (("density", density), ("likelihood", likelihood))
            label += (("readers", 96), ("reinit", True))
            m = g[("Table 2", tuple(sorted(label)), "faithful")]
            # The 96-reader disc has a 9 mm radius: the error stays well below a pitch.
            assert m["mean_pos_error"] < 10.0, (density, likelihood)
    for (table, label, variant), m in g.items():
        if table == "Table 4" and variant == "faithful":
            assert m["mean_pos_error"] < 60.0, label  # 8 readers: 30 mm discs


def test_improved_variants_are_measured_on_table_4(quick_reproduction: dict[str, Any]) -> None:
    g = _groups(quick_reproduction)
    for likelihood in ("gaussian", "combination"):
        label = tuple(
            sorted({"density": 16, "likelihood": likelihood, "readers": 8, "reinit": True}.items())
        )
        faithful = g[("Table 4", label, "faithful")]
        for variant in mi.VARIANTS:
            assert set(METRICS) <= set(g[("Table 4", label, variant)]), variant
        # Negative information uses the silent periods the faithful filter skips: where
        # reads are this rare it must pay off in position and heading.
        negative = g[("Table 4", label, "negative")]
        assert negative["mean_pos_error"] < faithful["mean_pos_error"], likelihood
        assert negative["mean_abs_theta"] < faithful["mean_abs_theta"], likelihood
    paper_values = {
        r["paper_value"]
        for r in _rows(quick_reproduction)
        if r["table"] == "Table 4" and r["variant"] == "negative" and r["metric"] == "mean_abs_x"
    }
    assert paper_values == {mi.TABLE_4[(16, "gaussian")][0], mi.TABLE_4[(16, "combination")][0]}


def test_settings_notes_and_plots(quick_reproduction: dict[str, Any]) -> None:
    settings = quick_reproduction["settings"]["mi"]
    for key in ("route", "motion_sigma", "statistics_start", "reinit_alpha", "real_environment"):
        assert key in settings
    md = quick_reproduction["_markdown"]
    assert "Mi & Takahashi" in md and "Error floor" in md
    plots = Path(quick_reproduction["_plots"])
    for name in ("mi_fig14_trajectories.png", "mi_error_over_time.png"):
        p = plots / name
        assert p.exists() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
