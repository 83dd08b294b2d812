"""The reproduction runner: rows, side-by-side tables, JSON and Markdown."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest

from rfidloc.reproduce.common import Highlight, PaperResult, Row
from rfidloc.reproduce.runner import (
    _highlight_md,
    markdown_report,
    summary_md,
    table_text,
    to_json,
    within_counts,
)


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
    doc = to_json([res], seed=7, quick=True, command="rfidloc reproduce mi")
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
    md = markdown_report([res], 7, True, {"mi": "rfidloc reproduce mi"}, md_path=tmp_path / "r.md")
    assert "### Table 4" in md and "Why." in md and "](plots/fig.png)" in md


def test_markdown_embeds_the_end_to_end_report_beside_it(tmp_path: Path) -> None:
    (tmp_path / "results-e2e.md").write_text("# End-to-end results\n\n## mi-8reader\n\n| a |\n")
    res = PaperResult("mi", "Mi", _rows(), {}, "", [])
    md = markdown_report([res], 1, False, {"mi": "rfidloc reproduce mi"}, md_path=tmp_path / "r.md")
    assert "\n## End-to-end results\n" in md and "\n### mi-8reader\n" in md


def test_terminal_output_is_a_summary_then_compact_tables() -> None:
    import io

    from rfidloc.reproduce.runner import compact_table, print_results, summary_text

    long_row = {"density": 16, "likelihood": "combination", "readers": 96, "reinit": False}
    rows = [
        *_rows(),
        Row("mi", "Table 3", long_row, "mean_abs_x", "mm", 10.0, 40.0),
        Row("mi", "Table 3", long_row, "mean_abs_x", "mm", 10.0, 12.0, variant="negative"),
        Row("mi", "Table 3", long_row, "var_x", "mm^2", 4.0, 5.0),
    ]
    res = PaperResult("mi", "Mi", rows, {})
    summary = summary_text(res).splitlines()
    # published means: 9.3/6.2 = 1.5 and 5.0/4.9 within, 40/10 outside
    assert summary[0] == (
        "Mi: 2 of 3 published mean errors within x1.5 of the paper (all published numbers: 3 of 4)"
    )
    assert summary[1].startswith("  furthest: Table 3, density=16") and summary[1].endswith("x4")
    assert summary[2] == "  variant negative: lower than faithful on 2 of 2 rows (median x0.44)"
    table = compact_table([r for r in rows if r.table == "Table 3"]).splitlines()
    assert sum("readers=96" in ln for ln in table) == 1  # the long label once, as a heading
    x_line = next(ln for ln in table if "mean_abs_x" in ln)
    assert x_line.split()[1:] == ["mm", "10.00", "40.00", "4.00", "negative", "12.00"]
    var_line = next(ln for ln in table if "var_x" in ln)
    assert var_line.split() == ["var_x", "mm^2", "4.00", "5.00", "1.25"]  # no empty columns
    out = io.StringIO()
    print_results([res], out=out)
    text = out.getvalue()
    assert text.startswith("Summary\nMi: 2 of 3") and text.index("=== Mi ===") > 0
    assert max(len(ln) for ln in text.splitlines()) <= 100


def test_a_variant_wider_than_its_column_puts_the_variants_under_their_line() -> None:
    """A long metric name and a long variant name: each line's variants go under it, every
    line within the terminal width, none lost."""
    from rfidloc.reproduce.runner import TERMINAL_WIDTH, compact_table

    row = {"range": "all"}
    metric = "mean_rel_range_error_of_converged_sweeps"
    names = ("phase+sensitivity+disc+calibrated+something-longer", "kld", "phase")
    rows = [
        Row("deyle", "Table I", row, metric, "%", 16.2, 18.6),
        *(Row("deyle", "Table I", row, metric, "%", 16.2, 15.0, variant=v) for v in names),
    ]
    table = compact_table(rows).splitlines()
    assert max(len(ln) for ln in table) <= TERMINAL_WIDTH
    line = next(i for i, ln in enumerate(table) if metric in ln)
    assert table[line].split() == [metric, "%", "16.20", "18.60", "1.15"]
    under = " ".join(table[line + 1 :])
    assert all(f"{v} 15.00" in under for v in names)


def test_summary_counts_and_highlights_come_from_the_rows(tmp_path: Path) -> None:
    r = {"density": 16, "likelihood": "combination"}
    rows = [*_rows(), Row("mi", "Table 5", r, "mean_abs_x", "mm", 1.0, 3.0)]
    rows.append(Row("mi", "Table 4", r, "mean_abs_y", "mm", 4.9, 2.5, variant="negative"))
    keep = Highlight("8 readers", "Table 4", r, "negative", ("mean_abs_x", "mean_abs_y"), "Why.")
    absent = Highlight("other row", "Table 4", {"density": 25}, "negative", ("mean_abs_x",))
    res = PaperResult("mi", "Mi", rows, {}, summary_reason="odometry", highlights=(keep, absent))
    # Table 4: 9.3 / 6.2 = 1.5 is within, 5.0 / 4.9 too; Table 5: 3.0 / 1.0 is not
    assert within_counts(res) == {"Table 4": (2, 2), "Table 5": (0, 1)}
    md = summary_md([res])
    assert "| Mi | 2 / 3 | Table 4: 2/2, Table 5: 0/1 | odometry |" in md
    bullet = next(ln for ln in md.splitlines() if ln.startswith("- "))
    assert "9.3 -> 4.1 mm (-56 %)" in bullet and "5 -> 2.5 mm (-50 %)" in bullet
    assert bullet.endswith("Why.") and "other row" not in md
    report = markdown_report(
        [res], 7, True, {"mi": "rfidloc reproduce mi"}, md_path=tmp_path / "r.md"
    )
    assert report.index("## Summary of this run") < report.index("## Mi")


def test_every_paper_highlight_names_rows_of_the_full_run() -> None:
    """Each paper's highlights match rows of the committed full run (docs/results.json), so
    a renamed row or variant fails here instead of vanishing from the summary."""
    doc = json.loads((Path(__file__).parents[2] / "docs" / "results.json").read_text())
    rows = [Row(**r) for r in doc["rows"]]
    for paper in ("deyle", "mi", "saab"):
        mod = importlib.import_module(f"rfidloc.reproduce.{paper}")
        assert mod.HIGHLIGHTS and mod.SUMMARY_REASON
        mine = [r for r in rows if r.paper == paper]
        for h in mod.HIGHLIGHTS:
            assert _highlight_md(h, mine) is not None, (paper, h.title, h.variant)


def test_update_replaces_one_papers_rows_and_section(tmp_path: Path) -> None:
    """``rfidloc reproduce PAPER --update``: that paper's rows and report section are the new
    run's, every other paper keeps its rows and its section verbatim, and the summary is
    recomputed over both."""
    from rfidloc.reproduce import mi, saab
    from rfidloc.reproduce.runner import (
        check_update,
        report_command,
        stored_results,
        update_json,
    )

    r = {"density": 16, "likelihood": "combination"}
    old_mi = PaperResult("mi", mi.TITLE, _rows(), {"n": 1}, "Old mi notes.")
    saab_rows = [Row("saab", "Table 5", {"m": 3}, "mean_pos_error", "cm", 29.3, 110.0)]
    old_saab = PaperResult("saab", saab.TITLE, saab_rows, {"n": 2}, "Saab notes.")
    cmd = "rfidloc reproduce all --json r.json --markdown r.md"
    md_path = tmp_path / "r.md"
    both = {"mi": cmd, "saab": cmd}
    old_md = markdown_report([old_mi, old_saab], 1, False, both, md_path=md_path)
    old_doc = to_json([old_mi, old_saab], seed=1, quick=False, command=cmd)
    new_rows = [Row("mi", "Table 4", r, "mean_abs_x", "mm", 6.2, 7.7)]
    new_mi = PaperResult("mi", mi.TITLE, new_rows, {"n": 3}, "New mi notes.")

    mi_cmd = "rfidloc reproduce mi --update r.json"
    doc = update_json(old_doc, [new_mi], seed=1, quick=False, command=mi_cmd)
    assert [row["paper"] for row in doc["rows"]] == ["saab", "mi"]  # PAPERS order
    assert doc["rows"][0] == saab_rows[0].to_json() and doc["rows"][1]["ours"] == 7.7
    assert doc["settings"] == {"quick": False, "saab": {"n": 2}, "mi": {"n": 3}}
    with pytest.raises(ValueError, match="seed 1"):
        check_update(old_doc, 2, False)
    with pytest.raises(ValueError, match="full run"):
        update_json(old_doc, [new_mi], seed=1, quick=True, command=mi_cmd)

    kept = stored_results(doc, old_md, {"mi"})
    assert [k.paper for k in kept] == ["saab"] and kept[0].rows == saab_rows
    assert kept[0].highlights == saab.HIGHLIGHTS and kept[0].section_md is not None
    old_saab_section = old_md[old_md.index(f"## {saab.TITLE}") :].strip()
    assert kept[0].section_md == old_saab_section
    assert report_command(old_md) == cmd
    assert doc["commands"] == {"saab": cmd, "mi": mi_cmd}
    md = markdown_report([kept[0], new_mi], 1, False, doc["commands"], md_path)
    assert old_saab_section in md and "New mi notes." in md and "Old mi notes." not in md
    assert f"Generated by `{cmd}`" in md and f"{mi.TITLE} then refreshed by `{mi_cmd}`" in md

    # A second refresh, of another paper: the header still names the first one's command.
    saab_cmd = "rfidloc reproduce saab --update r.json"
    again = update_json(doc, [old_saab], seed=1, quick=False, command=saab_cmd)
    assert again["commands"] == {"saab": saab_cmd, "mi": mi_cmd}
    header = markdown_report([old_saab, new_mi], 1, False, again["commands"], md_path)
    header = header[: header.index("## ")]
    assert f"`{mi_cmd}`" in header and f"`{saab_cmd}`" in header and f"`{cmd}`" not in header
    # A document from before commands were kept: the kept papers take the report's generator.
    legacy = {k: v for k, v in old_doc.items() if k != "commands"}
    assert update_json(legacy, [new_mi], 1, False, mi_cmd, old_md)["commands"] == doc["commands"]
    summary = md[: md.index(f"## {saab.TITLE}")]
    assert f"| {mi.TITLE} | 1 / 1 |" in summary  # 7.7 / 6.2 is within 1.5x, from the new row
    assert f"| {saab.TITLE} | 0 / 1 |" in summary  # 110 / 29.3 is not, from the kept row
    with pytest.raises(ValueError, match="no section"):
        stored_results(doc, "# an unrelated report\n", {"mi"})


def test_reproduce_cli_refuses_a_mismatched_update_and_misplaced_repeats(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Both are refused before any paper runs (exit 2, a message naming the option)."""
    from rfidloc.cli import build_parser, main

    doc = tmp_path / "r.json"
    doc.write_text(json.dumps({"seed": 1, "settings": {"quick": False}, "rows": []}))
    assert main(["reproduce", "mi", "--quick", "--update", str(doc)]) == 2
    assert "--update" in capsys.readouterr().err
    assert main(["reproduce", "saab", "--repeats", "5-19"]) == 2
    assert main(["reproduce", "deyle", "--repeats", "5-19", "--update", str(doc)]) == 2
    assert "--repeats" in capsys.readouterr().err
    assert main(["reproduce", "saab", "--variants", "kld"]) == 2
    assert main(["reproduce", "deyle", "--variants", "kld,nonesuch"]) == 2
    assert "'nonesuch' is none of" in capsys.readouterr().err
    assert build_parser().parse_args(["reproduce", "deyle", "--repeats", "5-19"]).repeats == (
        5,
        19,
    )
    with pytest.raises(SystemExit):
        build_parser().parse_args(["reproduce", "deyle", "--repeats", "19-5"])
