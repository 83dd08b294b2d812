"""`rfidloc reproduce all --quick`: the document's shape, across all three papers."""

from __future__ import annotations

import math
import re
from typing import Any

TABLES = {
    "deyle": {"Table I", "Statuses"},
    "saab": {"Fig. 3", "Table 1", "Table 2", "Table 3", "Table 4", "Table 5", "Statuses"},
    "mi": {"Table 2", "Table 3", "Table 4", "Table 5", "Table 6", "Statuses"},
}


def test_every_paper_reports_rows(quick_reproduction: dict[str, Any]) -> None:
    doc = quick_reproduction
    assert isinstance(doc["seed"], int) and doc["settings"]["quick"] is True
    papers = {r["paper"] for r in doc["rows"]}
    assert papers == {"deyle", "saab", "mi"}
    for r in doc["rows"]:
        assert r["table"] in TABLES[r["paper"]], r
        assert r["metric"].split("_")[0] in {"mean", "max", "std", "var", "converged"}, r
        assert isinstance(r["row"], dict) and r["unit"]
        assert isinstance(r["ours"], int | float) and math.isfinite(r["ours"]), r
        assert r["paper_value"] is None or math.isfinite(r["paper_value"])
        assert isinstance(r["variant"], str) and r["variant"]


def test_each_paper_has_faithful_rows_with_published_values(
    quick_reproduction: dict[str, Any],
) -> None:
    for paper in ("deyle", "saab", "mi"):
        faithful = [
            r
            for r in quick_reproduction["rows"]
            if r["paper"] == paper and r["variant"] == "faithful"
        ]
        assert sum(r["paper_value"] is not None for r in faithful) >= 6, paper


def test_each_paper_scores_its_statuses(quick_reproduction: dict[str, Any]) -> None:
    """Every paper reports, per configuration, how many poses said converged and how many
    of those lie inside their 95 % ellipse; shares are shares."""
    for paper in ("deyle", "saab", "mi"):
        rows = [r for r in quick_reproduction["rows"] if r["paper"] == paper]
        status = [r for r in rows if r["table"] == "Statuses"]
        metrics = {r["metric"] for r in status}
        assert {"converged_share", "converged_in_2sigma", "mean_pos_error_converged"} <= metrics
        for r in status:
            if r["metric"].startswith("converged_"):
                assert r["unit"] == "1" and 0.0 <= r["ours"] <= 1.0, r
            assert r["paper_value"] is None


def test_each_paper_measures_an_improvement(quick_reproduction: dict[str, Any]) -> None:
    for paper in ("deyle", "saab", "mi"):
        variants = {r["variant"] for r in quick_reproduction["rows"] if r["paper"] == paper}
        assert len(variants - {"faithful"}) >= 1, paper


def test_tables_printed_report_written_plots_saved(quick_reproduction: dict[str, Any]) -> None:
    out = quick_reproduction["_stdout"]
    assert "ours/paper" in out and "Table I" in out and "Table 4" in out
    md = quick_reproduction["_markdown"]
    assert md.startswith("# Results") and md.count("## ") >= 3
    summary = md[md.index("## Summary of this run") : md.index("## Deyle")]
    assert all(f"| {name}" in summary for name in ("Deyle", "Saab", "Mi"))
    pngs = list(quick_reproduction["_plots"].glob("*.png"))
    assert len(pngs) >= 3
    assert all(p.stat().st_size > 1000 for p in pngs)
    assert "[deyle] done" in quick_reproduction["_stderr"]


def test_terminal_output_is_a_summary_first_then_compact_tables(
    quick_reproduction: dict[str, Any],
) -> None:
    out = quick_reproduction["_stdout"].splitlines()
    assert out[0] == "Summary"
    heads = [ln for ln in out if "published mean errors within x1.5 of the paper" in ln]
    assert len(heads) == 3 and out.index(heads[-1]) < next(
        i for i, ln in enumerate(out) if ln.startswith("=== ")
    )
    assert any(ln.startswith("  variant ") and "lower than faithful on" in ln for ln in out)
    tables = [ln for ln in out if ln.startswith("    ")]  # was up to 179 characters wide
    assert tables and max(len(ln) for ln in tables) <= 100
    # --markdown keeps the full form: every variant as its own column
    md = quick_reproduction["_markdown"]
    assert re.search(r"^\| row \| metric \| unit \| paper \| ours \| ours/paper \| \w", md, re.M)
