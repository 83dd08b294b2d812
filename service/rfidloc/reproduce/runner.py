"""Run the reproductions and write JSON and Markdown."""

from __future__ import annotations

import importlib
import json
import math
import os
import re
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, TextIO

from rfidloc.reproduce.common import Highlight, Paper, PaperResult, Progress, Row

PAPERS: tuple[Paper, ...] = ("deyle", "saab", "mi")


def run_papers(
    papers: list[str],
    *,
    quick: bool,
    seed: int,
    plots_dir: Path | None,
    progress: Progress,
    repeats: tuple[int, int] | None = None,
    variants: tuple[str, ...] | None = None,
) -> list[PaperResult]:
    """Run each named paper's reproduction in turn; ``repeats`` and ``variants`` only for
    Deyle's (a slice of its repeats, some of its variants: :func:`rfidloc.reproduce.deyle.run`)."""
    if (repeats is not None or variants is not None) and papers != ["deyle"]:
        raise ValueError("repeats, variants: only the deyle reproduction has them to choose")
    results = []
    for name in papers:
        mod = importlib.import_module(f"rfidloc.reproduce.{name}")
        t0 = time.monotonic()
        progress(f"[{name}] starting ({'quick' if quick else 'full'}, seed {seed})")
        extra: dict[str, Any] = {"repeats": repeats} if repeats is not None else {}
        if variants is not None:
            extra["variants"] = variants
        res: PaperResult = mod.run(
            quick=quick, seed=seed, plots_dir=plots_dir, progress=progress, **extra
        )
        res.settings.setdefault("elapsed_s", round(time.monotonic() - t0, 1))
        progress(f"[{name}] done in {time.monotonic() - t0:.1f} s, {len(res.rows)} rows")
        results.append(res)
    return results


def to_json(results: list[PaperResult], seed: int, quick: bool, command: str) -> dict[str, Any]:
    """The ``--json`` document: ``{"seed", "settings", "commands", "rows"}``; ``commands``
    names, per paper, the command whose run gave its rows."""
    return {
        "seed": seed,
        "settings": {"quick": quick, **{r.paper: r.settings for r in results}},
        "commands": {r.paper: command for r in results},
        "rows": [row.to_json() for r in results for row in r.rows],
    }


def check_update(old: dict[str, Any], seed: int, quick: bool) -> None:
    """Refuse (ValueError) to update a document of another seed or quick/full setting: it
    would mix runs that are not comparable."""
    was = old.get("settings", {}).get("quick")
    if old.get("seed") != seed or was != quick:
        raise ValueError(
            f"it holds a {'quick' if was else 'full'} run with seed {old.get('seed')}; rerun "
            "with the same --seed and --quick setting"
        )


def update_json(
    old: dict[str, Any],
    results: list[PaperResult],
    seed: int,
    quick: bool,
    command: str,
    old_md: str = "",
) -> dict[str, Any]:
    """``old`` (a ``--json`` document) with the rows, settings and command of the papers in
    ``results`` replaced by theirs, every other paper's kept; papers in :data:`PAPERS`
    order (:func:`check_update` first). A document written before it named its commands
    takes the generator its report ``old_md`` names for the papers kept."""
    check_update(old, seed, quick)
    new = to_json(results, seed, quick, command)
    fresh = {r.paper for r in results}
    kept = {str(r["paper"]) for r in old["rows"]} - fresh
    papers = [p for p in PAPERS if p in fresh | kept]
    settings = {"quick": quick}
    for p in papers:
        settings[p] = new["settings"][p] if p in fresh else old["settings"].get(p, {})
    rows = [
        r for p in papers for r in (new["rows"] if p in fresh else old["rows"]) if r["paper"] == p
    ]
    earlier = old.get("commands") or dict.fromkeys(kept, report_command(old_md))
    commands = {p: command if p in fresh else earlier.get(p) for p in papers}
    return {"seed": seed, "settings": settings, "commands": commands, "rows": rows}


def report_sections(md: str) -> dict[str, str]:
    """The sections of a :func:`markdown_report` by title: each from its ``## title`` line to
    the next ``## `` heading or to the ``---`` before the embedded end-to-end report."""
    lines = md.splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.startswith("## ")]
    ends = sorted([*starts, *(i for i, ln in enumerate(lines) if ln == "---"), len(lines)])
    return {
        lines[i][3:]: "\n".join(lines[i : next(e for e in ends if e > i)]).strip("\n")
        for i in starts
    }


def stored_results(doc: dict[str, Any], md: str, skip: set[str]) -> list[PaperResult]:
    """The papers of a ``--json`` document other than ``skip``, as results that keep their
    section of the earlier report ``md`` verbatim (title, summary reason and highlights from
    each paper's module, rows and settings from the document)."""
    out = []
    sections = report_sections(md)
    for paper in PAPERS:
        rows = [Row(**r) for r in doc["rows"] if r["paper"] == paper]
        if paper in skip or not rows:
            continue
        mod = importlib.import_module(f"rfidloc.reproduce.{paper}")
        section = sections.get(mod.TITLE)
        if section is None:
            raise ValueError(f"the report has no section '## {mod.TITLE}' to keep")
        out.append(
            PaperResult(
                paper=paper,
                title=mod.TITLE,
                rows=rows,
                settings=doc["settings"].get(paper, {}),
                summary_reason=mod.SUMMARY_REASON,
                highlights=mod.HIGHLIGHTS,
                section_md=section,
            )
        )
    return out


def report_command(md: str) -> str | None:
    """The command an earlier :func:`markdown_report` names as its generator."""
    m = re.search(r"^Generated by `([^`]+)`", md, re.MULTILINE)
    return m.group(1) if m else None


def _fmt(v: float | None) -> str:
    if v is None:
        return "—"
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    a = abs(v)
    if a >= 100:
        return f"{v:.1f}"
    if a >= 1:
        return f"{v:.2f}"
    return f"{v:.3g}"


def _label(row: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in row.items())


def table_text(rows: list[Row], markdown: bool) -> str:
    """Paper and ours side by side, one line per (row, metric); variants as extra columns."""
    variants = sorted({r.variant for r in rows} - {"faithful"})
    groups: dict[tuple[str, str, str], dict[str, Row]] = defaultdict(dict)
    order: list[tuple[str, str, str]] = []
    for r in rows:
        key = (_label(r.row), r.metric, r.unit)
        if key not in groups:
            order.append(key)
        groups[key][r.variant] = r
    head = ["row", "metric", "unit", "paper", "ours", "ours/paper", *variants]
    lines = []
    for key in order:
        g = groups[key]
        f = g.get("faithful")
        paper = f.paper_value if f else next(iter(g.values())).paper_value
        ours = f.ours if f else None
        ratio = ours / paper if (ours is not None and paper) else None
        cells = [key[0], key[1], key[2], _fmt(paper), _fmt(ours), _fmt(ratio)]
        cells += [_fmt(g[v].ours) if v in g else "" for v in variants]
        lines.append(cells)
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(c) + " |" for c in lines]
        return "\n".join(out)
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), *(fmt.format(*c) for c in lines)])


def by_table(rows: list[Row]) -> dict[str, list[Row]]:
    out: dict[str, list[Row]] = defaultdict(list)
    for r in rows:
        out[r.table].append(r)
    return out


WITHIN = 1.5
"""The summary counts the published numbers ours is within this factor of (either way)."""


def near(ratio: float) -> bool:
    """Whether ours over the paper's number is within :data:`WITHIN` either way."""
    return 1 / WITHIN <= ratio <= WITHIN


def _faithful(res: PaperResult) -> dict[tuple[str, str, str], Row]:
    """The faithful rows by (row label, table, metric)."""
    return {(_label(r.row), r.table, r.metric): r for r in res.rows if r.variant == "faithful"}


def within_counts(res: PaperResult) -> dict[str, tuple[int, int]]:
    """Per table: how many published mean errors the faithful variant is within
    :data:`WITHIN` of, and how many there are."""
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for r in _faithful(res).values():
        if r.paper_value and r.metric.startswith("mean_"):
            counts[r.table][0] += near(r.ours / r.paper_value)
            counts[r.table][1] += 1
    return {table: (n, total) for table, (n, total) in counts.items()}


_METRIC_WORDS = {
    "mean_pos_error": "mean position error",
    "mean_orient_error": "mean orientation error",
    "mean_abs_theta": "mean heading error",
}


def _highlight_md(h: Highlight, rows: list[Row]) -> str | None:
    """One summary bullet: each metric faithful -> variant, or None when the run lacks it."""
    found = {(r.variant, r.metric): r for r in rows if r.table == h.table and r.row == h.row}
    parts = []
    for metric in h.metrics:
        v = found.get((h.variant, metric))
        if v is None:
            return None
        words = _METRIC_WORDS.get(metric, metric.replace("_", " "))
        b = found.get(("faithful", metric))
        if b is None:
            parts.append(f"{words} {v.ours:.3g} {v.unit}")
        else:
            change = f" ({(v.ours / b.ours - 1) * 100:+.0f} %)" if b.ours else ""
            parts.append(f"{words} {b.ours:.3g} -> {v.ours:.3g} {v.unit}{change}")
    remark = f" {h.remark}" if h.remark else ""
    head = f"- **{h.title}** ({h.table}), `{h.variant}` against faithful"
    return f"{head}: {'; '.join(parts)}.{remark}"


def summary_md(results: list[PaperResult]) -> str:
    """The report's opening section: the within-factor counts per paper and the highlights,
    every figure computed from this run's rows."""
    lines = [
        "## Summary of this run",
        "",
        f"Counts are of published *mean* errors whose faithful reproduction lands within a "
        f"factor of {WITHIN:g}; each paper's section below explains, with the run's own "
        "evidence, where and why the rest cannot be matched.",
        "",
        f"| paper | within {WITHIN:g}x | per table | main reason for the rest |",
        "|---|---|---|---|",
    ]
    for res in results:
        counts = within_counts(res)
        n = sum(c[0] for c in counts.values())
        total = sum(c[1] for c in counts.values())
        per_table = ", ".join(f"{t}: {a}/{b}" for t, (a, b) in counts.items())
        lines.append(f"| {res.title} | {n} / {total} | {per_table} | {res.summary_reason} |")
    found = (_highlight_md(h, res.rows) for res in results for h in res.highlights)
    bullets = [b for b in found if b is not None]
    if bullets:
        lines += ["", "Improvements, measured against the faithful variant on the same runs:", ""]
        lines += bullets
    return "\n".join(lines)


def summary_text(res: PaperResult) -> str:
    """How close the faithful variant came to the paper, and what each named variant changed.

    Every metric is an error, spread or cost (``mean_``/``max_``/``std_``/``var_``), so a
    variant "lower than faithful" on a row did better there.
    """
    faithful = _faithful(res)
    ratios = [(r.ours / r.paper_value, r) for r in faithful.values() if r.paper_value]
    counts = within_counts(res).values()
    lines = [
        f"{res.title}: {sum(c[0] for c in counts)} of {sum(c[1] for c in counts)} published "
        "mean errors within "
        f"x{WITHIN:g} of the paper (all published numbers: "
        f"{sum(near(x) for x, _ in ratios)} of {len(ratios)})"
    ]
    outside = sorted(
        (x for x in ratios if not near(x[0]) and x[1].metric.startswith("mean_")),
        key=lambda x: -abs(math.log(x[0])) if x[0] > 0 else -math.inf,
    )
    for x, r in outside[:3]:
        lines.append(f"  furthest: {r.table}, {_label(r.row)}, {r.metric}: x{x:.2g}")
    if len(outside) > 3:
        lines.append(f"  ... and {len(outside) - 3} more mean errors outside (tables below)")
    by_variant: dict[str, list[tuple[Row, Row]]] = defaultdict(list)
    for r in res.rows:
        base = faithful.get((_label(r.row), r.table, r.metric))
        if r.variant != "faithful" and base is not None:
            by_variant[r.variant].append((r, base))
    for variant, pairs in sorted(by_variant.items()):
        lower = [(v, b) for v, b in pairs if v.ours < b.ours]
        change = [v.ours / b.ours for v, b in pairs if b.ours > 0]
        median = sorted(change)[len(change) // 2] if change else math.nan
        lines.append(
            f"  variant {variant}: lower than faithful on {len(lower)} of {len(pairs)} rows "
            f"(median x{median:.2g})"
        )
    return "\n".join(lines)


TERMINAL_WIDTH = 100
"""The compact tables wrap their variants column to stay within this many characters."""
_VARIANTS_BELOW_INDENT = 6
"""Indent of the variants put under their line, where one is wider than the column."""


def compact_table(rows: list[Row]) -> str:
    """The terminal form: each row label once as a heading, its metrics under it, and only
    the variants measured on that line (``name value``, wrapped to :data:`TERMINAL_WIDTH`),
    instead of one mostly empty column per variant; ``table_text(markdown=True)`` keeps the
    full form."""
    groups: dict[str, dict[tuple[str, str], dict[str, Row]]] = defaultdict(dict)
    for r in rows:
        groups[_label(r.row)].setdefault((r.metric, r.unit), {})[r.variant] = r
    cells: list[tuple[str, list[str], list[str]]] = []
    for label, metrics in groups.items():
        for (metric, unit), g in metrics.items():
            f = g.get("faithful")
            paper = f.paper_value if f else next(iter(g.values())).paper_value
            ours = f.ours if f else None
            ratio = ours / paper if (ours is not None and paper) else None
            others = [f"{v} {_fmt(x.ours)}" for v, x in sorted(g.items()) if v != "faithful"]
            cells.append((label, [metric, unit, _fmt(paper), _fmt(ours), _fmt(ratio)], others))
    head = ["metric", "unit", "paper", "ours", "ours/paper"]
    widths = [max(len(h), *(len(c[i]) for _, c, _ in cells)) for i, h in enumerate(head)]
    fmt = "    " + "  ".join(f"{{:<{w}}}" for w in widths) + "  "
    indent = len(fmt.format(*head))
    longest = max((len(item) for _, _, others in cells for item in others), default=0)
    below = longest + 1 > TERMINAL_WIDTH - indent  # a variant wider than its column
    if below:  # then every line's variants go on the lines under it
        indent = _VARIANTS_BELOW_INDENT
    room = TERMINAL_WIDTH - indent
    out = [fmt.format(*head) + "variants"]
    last = None
    for label, c, others in cells:
        if label != last:
            out.append(f"  {label or '(all)'}")
            last = label
        lines = [""]
        for item in others:
            if lines[-1] and len(lines[-1]) + len(item) + 3 > room:  # ", " before, "," after
                lines[-1] += ","
                lines.append("")
            lines[-1] += (", " if lines[-1] else "") + item
        if below:
            out.append(fmt.format(*c).rstrip())
            out += [" " * indent + more for more in lines if more]
        else:
            out.append((fmt.format(*c) + lines[0]).rstrip())
            out += [" " * indent + more for more in lines[1:]]
    return "\n".join(out)


def print_results(results: list[PaperResult], out: TextIO = sys.stdout) -> None:
    """The summary of every paper first, then each paper's tables in compact form."""
    print("Summary", file=out)
    for res in results:
        print(summary_text(res), file=out)
    for res in results:
        print(f"\n=== {res.title} ===", file=out)
        for table, rows in by_table(res.rows).items():
            print(f"\n--- {table} ---", file=out)
            print(compact_table(rows), file=out)


def markdown_report(
    results: list[PaperResult],
    seed: int,
    quick: bool,
    commands: dict[str, str | None],
    md_path: Path,
) -> str:
    """docs/results.md: every table, paper and ours side by side, with settings. Results
    with a ``section_md`` (papers not rerun) keep it; ``commands`` names per paper the
    command whose run gave its rows, and the header says each."""
    run = f"seed {seed}, {'quick' if quick else 'full'} run"
    by_command: dict[str, list[str]] = {}
    for r in results:
        unknown = "an earlier rfidloc reproduce run"
        by_command.setdefault(commands.get(r.paper) or unknown, []).append(r.title)
    first, *later = sorted(by_command, key=lambda c: -len(by_command[c]))
    if later:
        refreshed = "; ".join(
            f"the sections of {', '.join(by_command[c])} then refreshed by `{c}`" for c in later
        )
        origin = (
            f"Generated by `{first}` ({run}); {refreshed} (same seed, the other papers' rows "
            "kept). Every number below comes from those runs; rerun the first command to "
            "regenerate this file from scratch. "
        )
    else:
        origin = (
            f"Generated by `{first}` ({run}). Every number below comes from that run; rerun "
            "the command to regenerate this file. "
        )
    parts = [
        "# Results: the papers' tables reproduced",
        "",
        origin + "`ours/paper` is the faithful variant over the published value; further "
        "columns are the named improvements, measured on the same simulated runs.",
        "",
        summary_md(results),
    ]
    for res in results:
        if res.section_md is not None:
            parts += ["", res.section_md]
            continue
        parts += ["", f"## {res.title}", ""]
        if res.notes_md:
            parts += [res.notes_md.strip(), ""]
        parts += [
            "<details><summary>Settings</summary>",
            "",
            "```json",
            json.dumps(res.settings, indent=2, sort_keys=True, default=str),
            "```",
            "",
            "</details>",
        ]
        for table, rows in by_table(res.rows).items():
            parts += ["", f"### {table}", "", table_text(rows, markdown=True)]
        for p in res.plots:
            rel = os.path.relpath(p, md_path.parent)
            parts += ["", f"![{p.stem}]({rel})"]
    e2e = md_path.parent / "results-e2e.md"
    if e2e.exists():  # rfidloc eval's report, kept beside this one, embedded one level down
        parts += ["", "---", "", f"<!-- embedded from {e2e.name}: rerun the commands it names -->"]
        parts += [("#" + ln) if ln.startswith("#") else ln for ln in e2e.read_text().splitlines()]
    return "\n".join(parts) + "\n"
