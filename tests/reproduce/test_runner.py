"""The reproduction runner: rows, side-by-side tables, JSON and Markdown."""

from __future__ import annotations

from pathlib import Path

import pytest

from rfidloc.reproduce.common import PaperResult, Row
from rfidloc.reproduce.runner import markdown_report, table_text, to_json


def _rows() -> list[Row]:
    r = {"density": 16, "likelihood": "combination"}
    return [
        Row("mi", "Table 4", r, "mean_abs_x", "mm", 6.2, 9.3),
        Row("mi", "Table 4", r, "mean_abs_x", "mm", 6.2, 4.1, variant="negative"),
        Row("mi", "Table 4", r, "mean_abs_y", "mm", 4.9, 5.0),
    ]


def test_metric_prefix_is_enforced() -> None:
    with pytest.raises(ValueError, match="mean_"):
        Row("mi", "Table 4", {}, "abs_x", "mm", 1.0, 1.0)


def test_table_puts_paper_ours_ratio_and_variants_side_by_side() -> None:
    text = table_text(_rows(), markdown=True)
    lines = text.splitlines()
    assert lines[0].split("|")[1:-1] == [
        " row ",
        " metric ",
        " unit ",
        " paper ",
        " ours ",
        " ours/paper ",
        " negative ",
    ]
    x_line = next(ln for ln in lines if "mean_abs_x" in ln)
    cells = [c.strip() for c in x_line.split("|")[1:-1]]
    assert cells[3:] == ["6.20", "9.30", "1.50", "4.10"]
    y_line = next(ln for ln in lines if "mean_abs_y" in ln)
    assert [c.strip() for c in y_line.split("|")[1:-1]][-1] == ""


def test_json_and_markdown_documents(tmp_path: Path) -> None:
    plot = tmp_path / "plots" / "fig.png"
    res = PaperResult("mi", "Mi", _rows(), {"particles": 500}, "Why.", [plot])
    doc = to_json([res], seed=7, quick=True)
    assert doc["seed"] == 7 and doc["settings"]["mi"]["particles"] == 500
    assert len(doc["rows"]) == 3 and doc["rows"][1]["variant"] == "negative"
    assert set(doc["rows"][0]) == {
        "paper",
        "table",
        "row",
        "metric",
        "unit",
        "paper_value",
        "ours",
        "variant",
    }
    md = markdown_report([res], 7, True, "rfidloc reproduce mi", md_path=tmp_path / "r.md")
    assert "### Table 4" in md and "Why." in md and "](plots/fig.png)" in md


def test_markdown_embeds_the_end_to_end_report_beside_it(tmp_path: Path) -> None:
    (tmp_path / "results-e2e.md").write_text("# End-to-end results\n\n## mi-8reader\n\n| a |\n")
    res = PaperResult("mi", "Mi", _rows(), {}, "", [])
    md = markdown_report([res], 1, False, "rfidloc reproduce mi", md_path=tmp_path / "r.md")
    assert "\n## End-to-end results\n" in md and "\n### mi-8reader\n" in md
