"""Saab & Msheik reproduction, read from the one quick run of ``rfidloc reproduce all``."""

from __future__ import annotations

import math
from typing import Any

import pytest

from rfidloc.reproduce import saab


def _rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in doc["rows"] if r["paper"] == "saab"]


def _find(rows: list[dict[str, Any]], table: str, variant: str = "faithful", **labels: Any):
    return [
        r
        for r in rows
        if r["table"] == table
        and r["variant"] == variant
        and all(r["row"].get(k) == v for k, v in labels.items())
    ]


def test_every_published_number_has_a_row(quick_reproduction: dict[str, Any]) -> None:
    rows = _rows(quick_reproduction)
    for (m, q, dp), (avg, std) in saab.TABLE1.items():
        got = {r["metric"]: r for r in _find(rows, "Table 1", M=m, q=q, delta_p_db=dp)}
        assert got["mean_pos_error"]["paper_value"] == avg
        assert got["std_mean_pos_error"]["paper_value"] == std
    for (sigma, q, dp), v in saab.TABLE2.items():
        (r,) = _find(rows, "Table 2", M=3, q=q, delta_p_db=dp, sigma_db=sigma)
        assert r["paper_value"] == v and r["metric"] == "mean_pos_error"
    for (sigma, q), v in saab.TABLE3.items():
        (r,) = _find(rows, "Table 3", M=3, q=q, delta_p_db=1.0, sigma_db=sigma)
        assert r["paper_value"] == v and r["metric"] == "mean_orient_error"
    metrics = [
        "mean_pos_error",
        "std_pos_error",
        "max_pos_error",
        "mean_orient_error",
        "std_orient_error",
        "max_orient_error",
    ]
    for (sep, m), values in saab.TABLE5.items():
        got = {
            r["metric"]: r["paper_value"]
            for r in _find(rows, "Table 5", separation_cm=sep, M=m)
            if "figure" not in r["row"]
        }
        assert got == dict(zip(metrics, values, strict=True))
    for (sep, m), (p_pos, p_ori) in saab.FIG78_P90.items():
        fig = _find(rows, "Table 5", separation_cm=sep, M=m)
        assert {r["metric"]: r["paper_value"] for r in fig if "figure" in r["row"]} == {
            "max_pos_error_at_90pct": p_pos,
            "max_orient_error_at_90pct": p_ori,
        }
    facts = [r for r in _find(rows, "Fig. 3", M=3, separation_cm=80) if "figure" in r["row"]]
    assert sorted(r["paper_value"] for r in facts) == [7.0, 16.0, 25.0, 80.0, 105.0]


def test_values_finite_and_units_sane(quick_reproduction: dict[str, Any]) -> None:
    rows = _rows(quick_reproduction)
    assert len(rows) > 100
    for r in rows:
        assert math.isfinite(r["ours"]) and r["ours"] >= 0, r
        if r["table"] == "Statuses":  # shares (unit 1) and errors of the scored statuses
            assert r["unit"] == ("1" if r["metric"].startswith("converged_") else "cm"), r
        elif "orient" in r["metric"]:
            assert r["unit"] == "deg" and r["ours"] <= 180.0 + 1e-9, r
        else:
            assert r["unit"] == "cm", r


def test_fig3_curves_and_averaging_helps(quick_reproduction: dict[str, Any]) -> None:
    """Remark 1: a 100-sample RSS average cuts the error at every separation, M = 3 and 4."""
    rows = _rows(quick_reproduction)
    seps = {r["row"]["separation_cm"] for r in _find(rows, "Fig. 3")}
    assert {40, 80, 120} <= seps
    for m in (3, 4):
        for sep in seps:
            for metric in ("mean_pos_error", "mean_orient_error"):
                (none,) = [
                    r
                    for r in _find(rows, "Fig. 3", M=m, separation_cm=sep, averaging="none")
                    if r["metric"] == metric and "figure" not in r["row"]
                ]
                (avg,) = [
                    r
                    for r in _find(rows, "Fig. 3", M=m, separation_cm=sep, averaging="100 samples")
                    if r["metric"] == metric and "figure" not in r["row"]
                ]
                assert avg["ours"] < none["ours"], (m, sep, metric)


def test_variants_present_and_best_beats_faithful(quick_reproduction: dict[str, Any]) -> None:
    rows = _rows(quick_reproduction)
    variants = {r["variant"] for r in _find(rows, "Table 5", separation_cm=80, M=3)} | {
        r["variant"] for r in rows if r["table"] == "Table 5"
    }
    assert set(saab.VARIANTS) <= variants

    def mean_pos(variant: str) -> float:
        (r,) = [
            r
            for r in rows
            if r["table"] == "Table 5"
            and r["variant"] == variant
            and r["row"] == {"separation_cm": 80, "M": 3}
            and r["metric"] == "mean_pos_error"
        ]
        return r["ours"]

    best = min(mean_pos(v) for v in saab.VARIANTS if v != "faithful")
    assert best < mean_pos("faithful")
    assert _find(rows, "Fig. 3", variant="refine")
    assert _find(rows, "Fig. 3", variant="posterior")


def test_plots_notes_and_settings(quick_reproduction: dict[str, Any]) -> None:
    names = {p.name for p in quick_reproduction["_plots"].glob("saab_*.png")}
    assert {
        "saab_fig3_error_vs_separation.png",
        "saab_fig4_position_cdf.png",
        "saab_fig5_orientation_cdf.png",
        "saab_fig7_position_cdf.png",
        "saab_fig8_orientation_cdf.png",
    } <= names
    md = quick_reproduction["_markdown"]
    assert "Saab & Msheik" in md and "L_D sign" in md and "Eq. 12" in md
    st = quick_reproduction["settings"]["saab"]
    assert st["design"]["sec6_C_M3"] == pytest.approx(2.364, abs=1e-3)
    assert st["section6"]["rounds_per_placement"] == saab.SEC6_ROUNDS
