"""Other experiments of the two shared datasets' layouts through the documented commands
(``replay --offline --truth``, ``calibrate [--localise-heldout] [--residual-field] [--out]``)
with the example site files as shipped: made-up logs (never real rows) that vary what
another experiment may vary. Each either works (poses, score rows) or is one clear error
line (status 2), never a traceback."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import synthetic as syn

from rfidloc.cli import main

ROOT = Path(__file__).resolve().parents[2]
ADARF = str(ROOT / "examples" / "sites" / "adarf.yaml")
LOCATE = str(ROOT / "examples" / "sites" / "rfid-locate.yaml")


def _truth(path: Path, layout: str, table: dict[str, Any]) -> str:
    path.write_text(json.dumps({layout: table}), encoding="utf-8")
    return str(path)


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


def _replay(
    log: Path, site: str, truth: str, tmp: Path, capsys: Any, *extra: str
) -> dict[str, Any]:
    out = tmp / f"{log.name}-replay.json"
    args = ["replay", str(log), "--site", site, "--truth", truth, "--offline", "--json", str(out)]
    code, _, err = _run([*args, *extra], capsys)
    assert code == 0, err
    doc: dict[str, Any] = json.loads(out.read_text(encoding="utf-8"))
    return doc


def _pooled(doc: dict[str, Any]) -> dict[str, Any]:
    return {r["metric"]: r["value"] for r in doc["rows"] if r["entity"] == "*" and r["kind"] == "*"}


def test_adarf_experiment_with_fewer_apertures_crlf_no_bom_an_unread_tag_and_stray_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Six apertures (not 50), CRLF line ends without a BOM, two channels (not the eight),
    the tag line elsewhere, one tag never read, and beside the aperture files a config
    text, a CSV of another layout, an empty file and a header-only file; the truth also
    holds an experiment the log lacks."""
    log = tmp_path / "190101-21-50-8"
    entry = syn.adarf_like(
        log,
        apertures=6,
        y=0.55,
        x_center=0.62,
        channels_hz=[915_250_000, 926_750_000],
        unread=(syn.ADARF_EPCS[4],),
        bom=False,
        newline="\r\n",
        rows=2,
    )
    syn.write(log / "config.txt", "number,x_center,y,num_location,num_fre\n")
    syn.write(log / "notes.csv", "when,what\n1,2\n")
    (log / "7.csv").write_bytes(b"")
    syn.write(log / "8.csv", syn.BOM + ",".join(syn.ADARF_COLUMNS) + "\n")
    other = syn.adarf_like(tmp_path / "elsewhere", apertures=2)
    truth = _truth(tmp_path / "truth.json", "experiments", {"elsewhere": other, log.name: entry})
    for fmt in ((), ("--format", "adarf")):  # guessed past the stray files, or named
        doc = _replay(log, ADARF, truth, tmp_path, capsys, *fmt)
        (facts,) = doc["logs"]
        assert facts["log"]["format"] == "adarf"
        assert facts["log"]["dropped"]["counts"] == {}
        ignored = set(facts["log"]["ignored_files"])
        assert {f"{log.name}/{n}" for n in ("config.txt", "notes.csv", "7.csv")} <= ignored
        assert any("7.csv: empty" in n for n in facts["log"]["notes"])
        assert facts["log"]["rounds"] == 6 * 4 * 2 * 2  # apertures x read tags x channels x rows
        assert facts["truth_missing_files"] == []  # 8.csv has no rows, so needs no truth
        tags = {r["entity"] for r in doc["rows"] if r["metric"] == "n_poses"}
        assert {f"track/tags/{e}" for e in syn.ADARF_EPCS[:4]} <= tags
        assert f"track/tags/{syn.ADARF_EPCS[4]}" not in tags  # never read: no pose, no row
        assert _pooled(doc)["n_poses"] and _pooled(doc)["n_poses"] > 0
    out = tmp_path / "cal.json"
    args = ["calibrate", str(log), "--truth", truth, "--site", ADARF, "--json", str(out)]
    code, _, err = _run([*args, "--geometry", "none", "--reflectors", "none"], capsys)
    assert code == 0, err
    rows = {(r["entity"], r["metric"]): r["value"] for r in json.loads(out.read_text())["rows"]}
    assert 0 < rows[("*", "heldout_rssi_rmse")] < rows[("*", "baseline_rssi_rmse")]


def test_a_log_the_truth_does_not_know_and_logs_of_no_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "unknown-exp"
    syn.adarf_like(log, apertures=2)
    two = {n: syn.adarf_like(tmp_path / n, apertures=2) for n in ("a", "b")}
    truth = _truth(tmp_path / "truth.json", "experiments", two)
    doc = _replay(log, ADARF, truth, tmp_path, capsys)
    assert doc["logs"][0]["truth_missing_files"] == [f"{log.name}/0.csv", f"{log.name}/1.csv"]
    code, _, err = _run(["calibrate", str(log), "--truth", truth, "--site", ADARF], capsys)
    assert code == 2 and err.count("\n") == 1 and "no read could be placed" in err
    assert "no_truth_for_file" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "0.csv").write_bytes(b"")
    code, _, err = _run(["replay", str(empty), "--site", ADARF, "--offline"], capsys)
    assert code == 2 and err.count("\n") == 1 and "0.csv: empty, no header row" in err


@pytest.mark.slow
def test_adarf_experiment_of_48_apertures_archive_and_folder_alike(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A far line ('11-15:48'-like: 48 apertures, tags 0.08-0.88 m) as a .tar.xz and as its
    folder: the same rows, every tag scored."""
    log = tmp_path / "181299-11-48-8"
    entry = syn.adarf_like(log, apertures=48, y=0.9, x_center=0.48)
    truth = _truth(tmp_path / "truth.json", "experiments", {log.name: entry})
    folder = _replay(log, ADARF, truth, tmp_path, capsys, "--format", "adarf")
    archive = syn.tar_xz(log, tmp_path / f"{log.name}.tar.xz")
    shutil.rmtree(log)
    packed = _replay(archive, ADARF, truth, tmp_path, capsys)
    assert folder["rows"] == packed["rows"]
    assert packed["logs"][0]["log"]["rounds"] == 48 * 5 * 8
    assert packed["logs"][0]["truth_missing_files"] == []
    scored = {r["entity"] for r in packed["rows"] if r["metric"] == "median_final_pos_error"}
    assert {f"track/tags/{e}" for e in syn.ADARF_EPCS} <= scored


def test_locate_grid_of_another_size_calibrates_localises_heldout_and_replays_calibrated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 4 x 4 grid (Test7-like, 2..5 ft) in the Test12 file layout (Unix times, a reader
    column, EPCs as bytes literals) and a stray file of an unknown tag, through the whole
    documented chain: calibrate --localise-heldout --residual-field --out, then replay."""
    log = tmp_path / "Test7"
    grid = [(x, y) for x in (2, 3, 4, 5) for y in (2, 3, 4, 5)]
    entry = syn.locate_like(log, grid, unix=True)
    stray = "timestamp,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency\n"
    syn.write(log / "Test7-Mystery.csv", stray + f"{syn.iso_local(1.76e9)},1,-60,ab01,1,1,0\n")
    first = log / "(2,2).csv"  # a row of a channel the hop table lacks, a row cut short
    last = first.read_text().splitlines()[-1].split(",")
    bad = [",".join([*last[:6], "51", "0"]), ",".join(last[:4])]
    first.write_text(first.read_text() + "\n".join(bad) + "\n")
    truth = _truth(tmp_path / "truth.json", "tests", {"Test7": entry})
    out, site = tmp_path / "cal.json", tmp_path / "calibrated.yaml"
    args = ["calibrate", str(log), "--truth", truth, "--site", LOCATE, "--json", str(out)]
    fast = ["--geometry", "none", "--reflectors", "none"]
    code, _, err = _run(
        [*args, *fast, "--localise-heldout", "--residual-field", "--out", str(site)], capsys
    )
    assert code == 0, err
    rows = {(r["kind"], r["metric"]): r["value"] for r in json.loads(out.read_text())["rows"]}
    assert rows[("fixed_tag", "n_positions")] == 16
    assert rows[("fixed_tag", "median_pos_error")] < rows[("centre", "centre_median_pos_error")]
    doc = _replay(log, str(site), truth, tmp_path, capsys)
    facts = doc["logs"][0]
    assert facts["log"]["dropped"]["counts"] == {"invalid_field": 1, "malformed_row": 1}
    assert facts["truth_missing_files"] == ["Test7/Test7-Mystery.csv"]
    assert facts["site"]["reads_unknown_epc"] == 1
    assert facts["log"]["notes"] == []  # the truth's antennas are the site's
    pooled = _pooled(doc)
    assert pooled["n_poses"] and pooled["n_poses"] >= 16 and pooled["median_pos_error_all"]


@pytest.mark.parametrize(
    ("ports", "epc"),
    [((1,), syn.LOCATE_EPC), ((2, 4), "e2806995000050182224441d"), ((1, 3, 4), syn.LOCATE_EPC)],
    ids=["one-antenna", "two-antennas-other-tag", "an-antenna-never-reads"],
)
def test_locate_with_fewer_antennas_or_another_tag(
    ports: tuple[int, ...], epc: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "TestX"
    entry = syn.locate_like(
        log, [(2, 2), (2, 5), (5, 2), (5, 5), (3, 4)], ports=ports, epc=epc, name="TestX-{k}.csv"
    )
    truth = _truth(tmp_path / "truth.json", "tests", {"TestX": entry})
    doc = _replay(log, LOCATE, truth, tmp_path, capsys)
    facts = doc["logs"][0]
    assert facts["truth_missing_files"] == [] and facts["log"]["dropped"]["counts"] == {}
    if epc == syn.LOCATE_EPC:
        assert _pooled(doc)["n_poses"]
    else:  # a tag the site does not declare: counted, no pose, noted
        assert facts["site"]["reads_unknown_epc"] == facts["log"]["reads"]
        assert any(f"tag {epc.upper()} is no tag of site" in n for n in facts["log"]["notes"])
    out = tmp_path / "cal.json"
    args = ["calibrate", str(log), "--truth", truth, "--site", LOCATE, "--json", str(out)]
    code, _, err = _run(
        [*args, "--geometry", "none", "--reflectors", "none", "--localise-heldout"], capsys
    )
    assert code == 0, err
    rows = {(r["kind"], r["metric"]): r["value"] for r in json.loads(out.read_text())["rows"]}
    assert rows[("fixed_tag", "n_positions")] == 5


def test_locate_layout_that_is_not_the_sites_is_scored_and_noted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A Test8-like layout (15 ft square, the ports at other corners): the replay still
    scores every position, and the report says the truth's antennas are not the site's
    and that most positions lie outside the search bounds."""
    log = tmp_path / "Test8"
    side = 15 * syn.FT
    corners = {1: (0.0, 0.0), 2: (0.0, side), 3: (side, side), 4: (side, 0.0)}
    grid = [(x, y) for x in (1, 7, 14) for y in (1, 8, 14)]
    entry = syn.locate_like(log, grid, corners=corners, unix=True)
    truth = _truth(tmp_path / "truth.json", "tests", {"Test8": entry})
    doc = _replay(log, LOCATE, truth, tmp_path, capsys)
    notes = doc["logs"][0]["log"]["notes"]
    assert sum("the site describes another layout" in n for n in notes) == 4
    (outside,) = [n for n in notes if "outside its search bounds" in n]
    assert outside.startswith("truth: 7 of 9 positions")
    assert _pooled(doc)["n_poses"] == 9
    code, out, _ = _run(
        [
            "calibrate",
            str(log),
            "--truth",
            truth,
            "--site",
            LOCATE,
            "--geometry",
            "none",
            "--reflectors",
            "none",
        ],
        capsys,
    )
    assert code == 0 and "the site describes another layout" in out


def test_locate_truth_names_files_by_other_rules(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Truth entries by distance along port 1's boresight, with the test's folder in the
    file name, for a file the log lacks; the archive holds the test one folder deeper
    (``Testing/T9/...``); an entry without a position is one error line."""
    log = tmp_path / "Testing" / "T9"
    entry = syn.locate_like(log, [(1, 1), (2, 2), (3, 3)])
    entry["files"][0] = {"file": "(1,1).csv", "distance_m": 0.5}
    entry["files"][1]["file"] = "T9/(2,2).csv"
    entry["files"].append({"file": "(6,6).csv", "x": 1.8, "y": 1.8})
    truth = _truth(tmp_path / "truth.json", "tests", {"T9": entry, "Other": dict(entry)})
    archive = syn.tar_xz(tmp_path / "Testing", tmp_path / "T9.tar.xz")
    doc = _replay(archive, LOCATE, truth, tmp_path, capsys)
    facts = doc["logs"][0]
    assert facts["truth_missing_files"] == [] and facts["log"]["truth"] > 0
    assert _pooled(doc)["n_poses"] == 3
    entry["files"] = [{"file": "(2,2).csv"}]
    bad = _truth(tmp_path / "bad.json", "tests", {"T9": entry})
    code, _, err = _run(
        ["replay", str(archive), "--site", LOCATE, "--truth", bad, "--offline"], capsys
    )
    assert code == 2 and err.count("\n") == 1 and "no x, y or distance_m" in err
    entry["files"], entry["antenna"] = [{"file": "(2,2).csv", "distance_m": 0.6}], {"port": 7}
    bad = _truth(tmp_path / "bad.json", "tests", {"T9": entry})
    code, _, err = _run(
        ["replay", str(archive), "--site", LOCATE, "--truth", bad, "--offline"], capsys
    )
    assert code == 2 and err.count("\n") == 1 and "antenna.port 7: no fixed antenna" in err


@pytest.mark.slow
def test_adarf_experiment_of_two_passes_along_the_track(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """99 aperture files (some train experiments have 98-99): the carriage's positions go back
    to the start after the first pass; odometry moves it back, every tag is still scored."""
    log = tmp_path / "181199-02-50-8"
    xs = [0.02 * (k + 1) for k in range(50)] + [0.83] + [0.02 * (k + 3) for k in range(48)]
    entry = syn.adarf_like(log, xs=xs)
    truth = _truth(tmp_path / "truth.json", "experiments", {log.name: entry})
    doc = _replay(log, ADARF, truth, tmp_path, capsys)
    facts = doc["logs"][0]
    assert facts["log"]["odometry"] == 99 and facts["truth_missing_files"] == []
    final = {
        r["entity"]: r["value"] for r in doc["rows"] if r["metric"] == "median_final_pos_error"
    }
    assert all(final[f"track/tags/{e}"] < 0.05 for e in syn.ADARF_EPCS)


def test_calibrate_on_too_few_positions_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One aperture file, or two grid points for --localise-heldout: the replay still works,
    the calibration says what it needs."""
    log = tmp_path / "one"
    truth = _truth(tmp_path / "a.json", "experiments", {"one": syn.adarf_like(log, apertures=1)})
    assert _pooled(_replay(log, ADARF, truth, tmp_path, capsys))["n_poses"] is not None
    code, _, err = _run(["calibrate", str(log), "--truth", truth, "--site", ADARF], capsys)
    assert code == 2 and err.count("\n") == 1 and "needs reads at 2 positions" in err
    grid = tmp_path / "two"
    truth = _truth(tmp_path / "l.json", "tests", {"two": syn.locate_like(grid, [(2, 2), (4, 4)])})
    args = ["calibrate", str(grid), "--truth", truth, "--site", LOCATE, "--localise-heldout"]
    code, _, err = _run(args, capsys)
    assert code == 2 and err.count("\n") == 1 and "needs 3 positions or more" in err
