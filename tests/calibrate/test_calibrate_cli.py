"""``rfidloc calibrate`` on small synthetic logs made here (never real rows): the rows, the
calibrated site it writes, an offsets-only refit, Deyle's read/no-read fit, error lines."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from rfidloc import wire
from rfidloc.cli import main
from rfidloc.core.pathloss import QuadraticLoss, RssiModel, TagPattern
from rfidloc.estimation import resolve_site
from rfidloc.logs import LogItem, write_jsonl
from rfidloc.sites import Site, load_site

EPC = "30AA00000000000000000001"
SIDE_M = 2.0
CORNERS = {1: (0.0, SIDE_M), 2: (SIDE_M, SIDE_M), 3: (SIDE_M, 0.0), 4: (0.0, 0.0)}
TRUE_GAIN = {1: 0.8, 2: 1.2, 3: 0.0, 4: -2.0}
TRUE = RssiModel(p_r_d0_dbm=-52.0, q=2.4, angle_loss=QuadraticLoss(coeff_db_per_deg2=1e-3))
CHANNEL_INDEX = (3, 11, 27, 40)
HEADER = "timestamp,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency\n"


def _boresight(port: int) -> float:
    x, y = CORNERS[port]
    return math.atan2(SIDE_M / 2 - y, SIDE_M / 2 - x)


def _site(tmp: Path) -> Path:
    doc = {
        "v": 1,
        "name": "square",
        "readers": [
            {
                "id": "r1",
                "band": "uhf",
                "antennas": [
                    {"port": p, "pose": {"x": x, "y": y, "theta": _boresight(p)}}
                    for p, (x, y) in CORNERS.items()
                ],
            }
        ],
    }
    path = tmp / "square.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _square_log(
    folder: Path,
    seed: int,
    gains: dict[int, float],
    grid: tuple[float, ...],
    pattern: TagPattern | None = None,
) -> dict[str, Any]:
    """An RFID-Locate-like test: one file per tag position, every antenna reading on four
    channels (the tag with its own ``pattern`` if given); returns its truth entry (layout
    ``tests``)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    files = []
    t = 1_750_000_000.0
    for gx in grid:
        for gy in grid:
            name = f"({gx:g},{gy:g}).csv"
            rows = []
            for port, (ax, ay) in CORNERS.items():
                d = math.hypot(gx - ax, gy - ay)
                phi = math.atan2(gy - ay, gx - ax) - _boresight(port)
                shadow = rng.normal(0.0, 0.7)
                for ch in CHANNEL_INDEX:
                    mhz = 902.75 + 0.5 * (ch - 1)
                    mean = float(TRUE.mean_rss_dbm(d, phi, antenna_offset_db=gains[port]))
                    if pattern is not None:
                        mean -= float(pattern.loss_db(math.atan2(ay - gy, ax - gx)))
                    for _ in range(2):
                        t += 0.05
                        rssi = round(mean + shadow + rng.normal(0.0, 0.5))
                        stamp = datetime.fromtimestamp(t, UTC).replace(tzinfo=None).isoformat()
                        rows.append(f"{stamp},{port},{rssi},{EPC.lower()},{int(mhz) % 4096},{ch},0")
            (folder / name).write_text(HEADER + "\n".join(rows) + "\n", encoding="utf-8")
            files.append({"file": name, "x": gx, "y": gy})
    return {"tag": {"epc": EPC}, "files": files}


@pytest.fixture
def square(tmp_path: Path) -> dict[str, Path]:
    grid = (0.3, 0.8, 1.2, 1.7)
    log = tmp_path / "Square1"
    truth = {"tests": {"Square1": _square_log(log, 1, TRUE_GAIN, grid)}}
    # the next day: every antenna 1.5 dB weaker and antenna 2 recabled (+1 dB)
    drift = {p: g - 1.5 + (1.0 if p == 2 else 0.0) for p, g in TRUE_GAIN.items()}
    day2 = tmp_path / "Square2"
    truth["tests"]["Square2"] = _square_log(day2, 2, drift, (0.5, 1.5))
    truth_path = tmp_path / "truth.json"
    truth_path.write_text(json.dumps(truth), encoding="utf-8")
    return {"log": log, "day2": day2, "truth": truth_path, "site": _site(tmp_path)}


def _rows(path: Path) -> dict[tuple[str, str], float]:
    doc = json.loads(path.read_text(encoding="utf-8"))
    for r in doc["rows"]:
        assert set(r) == {"scenario", "entity", "kind", "metric", "unit", "value"}
    return {(r["entity"], r["metric"]): r["value"] for r in doc["rows"]}


def test_calibrate_writes_rows_and_a_site_that_serve_takes(
    square: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, rows_path = tmp_path / "cal.yaml", tmp_path / "rows.json"
    args = ["calibrate", str(square["log"]), "--truth", str(square["truth"])]
    args += ["--site", str(square["site"]), "--out", str(out), "--json", str(rows_path)]
    assert main([*args, "--folds", "4"]) == 0
    assert "heldout_rssi_rmse" in capsys.readouterr().out
    rows = _rows(rows_path)
    held, base = rows[("*", "heldout_rssi_rmse")], rows[("*", "baseline_rssi_rmse")]
    assert held < 0.5 * base
    assert rows[("*", "positions")] == 16 and rows[("*", "folds")] == 4
    assert rows[("antenna_offsets", "offset_contribution")] > 0.3
    # where the held-out error comes from: per fold, tag and channel, over the same reads
    floor = rows[("*", "floor_rssi_rmse")]
    assert 0.0 < floor < held
    by_fold = [v for (e, m), v in rows.items() if m == "heldout_rssi_rmse_by_fold"]
    assert len(by_fold) == 4 and min(by_fold) <= held <= max(by_fold)
    by_chan = {e for (e, m) in rows if m == "heldout_rssi_rmse_by_channel"}
    assert by_chan == {f"r1/{902.75 + 0.5 * (c - 1):g}" for c in CHANNEL_INDEX}
    assert [m for (e, m) in rows if m == "heldout_rssi_rmse_by_tag"]
    site = load_site(out)  # what `rfidloc serve --site` loads, then resolves
    resolve_site(site)
    reader = site.readers[0]
    assert reader.rssi_model is not None
    assert reader.rssi_model.q == pytest.approx(TRUE.q, abs=0.4)
    assert reader.rssi_model.sigma_db == pytest.approx(rows[("r1", "sigma_db")])
    gains = np.array([a.gain_offset_db for a in reader.antennas])
    truth = np.array(list(TRUE_GAIN.values()))
    np.testing.assert_allclose(gains, truth - truth.mean(), atol=0.6)
    assert set(reader.rssi_model.channel_offsets_db) == {
        902.75 + 0.5 * (c - 1) for c in CHANNEL_INDEX
    }

    # offsets only, from a short log of the next day: the model stays, the gains follow
    again = tmp_path / "day2.yaml"
    args = ["calibrate", str(square["day2"]), "--truth", str(square["truth"])]
    args += ["--site", str(out), "--offsets-only", "--out", str(again), "--json", str(rows_path)]
    assert main(args) == 0
    rows2 = _rows(rows_path)
    assert rows2[("*", "heldout_rssi_rmse")] < rows2[("*", "previous_rssi_rmse")]
    assert ("form=refit=antenna,ridge=0", "candidate_heldout_rssi_rmse") in rows2
    site2 = load_site(again)
    m1, m2 = reader.rssi_model, site2.readers[0].rssi_model
    assert m2 is not None
    assert (m2.p_r_d0_dbm, m2.q, m2.angle_loss, m2.sigma_db) == (
        m1.p_r_d0_dbm, m1.q, m1.angle_loss, m1.sigma_db,
    )  # fmt: skip
    change = [b.gain_offset_db - a.gain_offset_db for a, b in zip(
        reader.antennas, site2.readers[0].antennas, strict=True
    )]  # fmt: skip
    np.testing.assert_allclose(change, [-1.5, -0.5, -1.5, -1.5], atol=0.8)


def _robot_site(tmp: Path) -> Site:
    doc = {
        "v": 1,
        "name": "bot-room",
        "readers": [
            {
                "id": "u1",
                "band": "uhf",
                "robot": "bot",
                "power_levels_dbm": [10.0, 15.0, 20.0, 25.0, 30.0],
                "antennas": [
                    {"port": 1, "pose": {"theta": 0.0, "z": 1.0}},
                    {"port": 2, "pose": {"theta": math.pi / 2, "z": 1.0}},
                ],
            }
        ],
        "robots": [{"id": "bot", "estimators": [{"kind": "uhf_tag_pf"}]}],
    }
    (tmp / "bot.yaml").write_text(yaml.safe_dump(doc), encoding="utf-8")
    return Site.model_validate(doc)


def test_read_no_read_at_several_powers_fits_the_threshold(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A robot sweeping power: the round at each power reads the tags the forward link
    powers up (threshold -9 dBm in truth); calibrate finds it and writes it to the filter."""
    from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter

    site = _robot_site(tmp_path)
    config = {s.kind: s for s in resolve_site(site)}["uhf_tag_pf"].config
    truth_filter = UhfTagFilter(config.model_copy(update={"tag_threshold_dbm": -9.0}), seed=0)  # type: ignore[attr-defined]
    tags = {f"BB{i:02X}": (1.0 + 0.6 * i, 0.4 * (i % 3)) for i in range(6)}
    items: list[LogItem] = []
    t, seq = 1_700_000_000.0, 0
    for k, robot_x in enumerate((0.0, -0.8, -1.6)):
        source = f"pos{k}"
        items.append(
            LogItem(
                wire.Truth(entity_id="bot", kind="robot", t=t, x=robot_x, y=0.0, theta=0.0), source
            )
        )
        for epc, (x, y) in tags.items():
            items.append(LogItem(wire.Truth(entity_id=epc, kind="tag", t=t, x=x, y=y), source))
        rel = np.array([(x - robot_x, y) for x, y in tags.values()])
        need = truth_filter.required_tx_dbm(rel)
        for port in (1, 2):
            for power in (10.0, 15.0, 20.0, 25.0, 30.0):
                t += 0.1
                seq += 1
                reads = [
                    wire.TagRead(epc=epc, rssi_dbm=-60.0 + power / 2 - 3.0 * j % 5)
                    for j, epc in enumerate(tags)
                    if need[j, port - 1] <= power
                ]
                rnd = wire.ReadRound(
                    reader_id="u1", seq=seq, t=t, antenna=port, tx_power_dbm=power, reads=reads
                )
                items.append(LogItem(rnd, source))
    log = tmp_path / "sweep.jsonl"
    write_jsonl(log, items)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"truth": []}), encoding="utf-8")
    out, rows_path = tmp_path / "cal.yaml", tmp_path / "rows.json"
    args = ["calibrate", str(log), "--truth", str(truth), "--site", str(tmp_path / "bot.yaml")]
    assert main([*args, "--folds", "3", "--out", str(out), "--json", str(rows_path)]) == 0
    rows = _rows(rows_path)
    assert rows[("bot", "read_model_identifiable")] == 1.0
    assert rows[("bot", "read_attempts")] == 3 * 2 * 5 * len(tags)
    threshold = rows[("bot", "tag_threshold_dbm")]
    assert -9.0 - 5.0 < threshold < -9.0 + 5.0  # 5 dB power steps bound it
    params = load_site(out).robots[0].estimators[0].params
    assert params["tag_threshold_dbm"] == pytest.approx(threshold)


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(["calibrate", *args])
    return code, capsys.readouterr().err


def test_error_lines_name_what_is_wrong(
    square: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, truth, site = str(square["log"]), str(square["truth"]), str(square["site"])
    code, err = _run([log, "--truth", str(tmp_path / "nope.json"), "--site", site], capsys)
    assert code == 2 and "rfidloc calibrate: truth file" in err and "nope.json" in err
    code, err = _run([log, "--truth", truth, "--site", site, "--format", "morse"], capsys)
    assert code == 2 and "format 'morse'" in err
    code, err = _run([log, "--truth", truth, "--site", site, "--offsets-only"], capsys)
    assert code == 2 and "--offsets-only: reader 'r1' has no rssi_model" in err
    code, err = _run(
        [log, "--truth", truth, "--site", site, "--offsets-only", "--refit", "x"], capsys
    )
    assert code == 2 and "--refit: 'x' is none of tag, channel" in err
    code, err = _run([log, "--truth", truth, "--site", site, "--folds", "1"], capsys)
    assert code == 2 and "--folds" in err
    code, err = _run([log, "--truth", truth, "--site", site, "--reflectors", "roof"], capsys)
    assert code == 2 and "--reflectors: 'roof' is none of floor, wall" in err
    code, err = _run([log, "--truth", truth, "--site", site, "--geometry", "tilt"], capsys)
    assert code == 2 and "--geometry: 'tilt' is none of tag-dipole, antenna-yaw" in err
    code, err = _run([log, "--truth", truth, "--site", site, "--tag-angle", "odd"], capsys)
    assert code == 2 and "--tag-angle: 'odd' is none of symmetric, signed" in err
    args = [log, "--truth", truth, "--site", site, "--phase-offsets", "--geometry", "none"]
    code, err = _run(args, capsys)
    assert code == 0  # the synthetic log has phase
    bad_site = tmp_path / "bad.yaml"
    bad_site.write_text("v: 1\nname: bad\nreaders: [{id: r1, antennas: []}]\n", encoding="utf-8")
    code, err = _run([log, "--truth", truth, "--site", str(bad_site)], capsys)
    assert code == 2 and "site file" in err and "antennas" in err
    code, err = _run([str(tmp_path / "missing-log"), "--truth", truth, "--site", site], capsys)
    assert code == 2 and "missing-log" in err
    empty_truth = tmp_path / "other.json"
    empty_truth.write_text(json.dumps({"tests": {"Elsewhere": {"tag": {"epc": EPC}, "files": []}}}))
    code, err = _run([log, "--truth", str(empty_truth), "--site", site], capsys)
    assert code == 2 and "no read could be placed" in err
    with pytest.raises(SystemExit) as info:
        main(["calibrate", log, "--site", site])
    assert info.value.code == 2 and "--truth" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["adarf", "rfid-locate"])
def test_example_sites_load_and_resolve(name: str) -> None:
    root = Path(__file__).resolve().parents[2]
    site = load_site(root / "examples" / "sites" / f"{name}.yaml")
    resolve_site(site)
    assert all(r.rssi_model is None for r in site.readers)  # fitted by calibrate, not shipped


def test_per_tag_angle_loss_goes_into_the_site_and_back(tmp_path: Path) -> None:
    """A fitted per-tag angle loss is written to ``tag_angle_loss_db`` (kept for tags the
    fit did not see), read back as the previous calibration, and applied by ``fixed_tag``."""
    from rfidloc.calibrate import merged_site, previous_calibration
    from rfidloc.core import calibration as cal
    from rfidloc.core.pathloss import TabulatedLoss

    other = "30AA00000000000000000002"
    own = TabulatedLoss(angles_deg=(0.0, 20.0, 40.0), loss_db_values=(0.0, 0.5, 1.5))
    doc = load_site(_site(tmp_path)).model_dump(mode="json")
    doc["tag_angle_loss_db"] = {other: own.model_dump(mode="json")}
    doc["tags"] = [{"epc": EPC, "estimator": {"kind": "fixed_tag"}}]
    site = Site.model_validate(doc)
    fitted = cal.RssiCalibration(
        models={"r1": TRUE},
        antenna_offsets_db={},
        tag_offsets_db={EPC: 0.3},
        form=cal.ModelForm(),
        tag_angle_loss={EPC: own.model_copy(update={"loss_db_values": (0.0, -0.5, -1.5)})},
    )
    merged = merged_site(site, fitted)
    assert set(merged.tag_angle_loss_db) == {EPC, other}
    assert merged.tag_angle_loss_db[EPC].loss_db_values == (0.0, -0.5, -1.5)
    again = previous_calibration(merged)
    assert again.tag_angle_loss[EPC] == merged.tag_angle_loss_db[EPC]
    # fixed_tag's derived config carries the tag's own loss and its model applies it
    from rfidloc.core.estimators.fixed_tag import FixedTagConfig, _model_means

    base = FixedTagConfig.model_validate(
        {
            "antennas": [{"reader": "r1", "port": 1, "x": 0.0, "y": 0.0}],
            "models": {"r1": TRUE.model_dump()},
            "bounds": (0.0, -1.0, 2.0, 1.0),
        }
    )
    with_loss = base.model_copy(update={"tag_angle_loss": merged.tag_angle_loss_db[EPC]})
    xy = np.array([[1.0, 1.0]])  # 45 deg off boresight: -(-1.5) dB of own loss
    assert _model_means(with_loss, xy)[0, 0] == pytest.approx(_model_means(base, xy)[0, 0] + 1.5)


def test_selection_stack_reports_the_stack_and_writes_the_best_form(
    square: dict[str, Path], tmp_path: Path
) -> None:
    """``--selection stack``: the nested figure is the stacked prediction's, the single
    best form's nested figure and the weights come as rows, and ``--out`` writes the best
    form (the same model ``--selection best`` writes)."""
    base = ["calibrate", str(square["log"]), "--truth", str(square["truth"])]
    base += ["--site", str(square["site"]), "--folds", "4", "--reflectors", "none"]
    base += ["--geometry", "none"]  # the geometry forms are tested in tests/core
    out = {s: tmp_path / f"{s}.yaml" for s in ("best", "stack")}
    js = {s: tmp_path / f"{s}.json" for s in ("best", "stack")}
    for s in ("best", "stack"):
        assert main([*base, "--selection", s, "--out", str(out[s]), "--json", str(js[s])]) == 0
    best, stack = _rows(js["best"]), _rows(js["stack"])
    assert stack[("*", "heldout_rssi_rmse_selected")] == best[("*", "heldout_rssi_rmse")]
    assert ("*", "heldout_rssi_rmse_selected") not in best
    weights = [v for (e, m), v in stack.items() if m == "stack_weight"]
    assert weights and sum(weights) == pytest.approx(1.0, abs=1e-4)
    assert stack[("*", "heldout_rssi_rmse")] < 0.5 * stack[("*", "baseline_rssi_rmse")]
    assert load_site(out["stack"]) == load_site(out["best"])
    resolve_site(load_site(out["stack"]))


def test_calibrate_out_writes_the_tag_pattern_it_finds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A tag whose own dipole pattern shapes its reads at the four antennas: the default
    calibration chooses ``+tag-dipole``, reports its axis and scale, and ``--out`` writes it
    to ``tag_patterns``; ``--geometry none`` does not."""
    pattern = TagPattern(yaw_deg=60.0, scale=0.8)
    truth = {
        "tests": {
            "Square1": _square_log(
                tmp_path / "Square1", 4, TRUE_GAIN, (0.3, 0.7, 1.0, 1.3, 1.7), pattern
            )
        }
    }
    truth_path = tmp_path / "truth.json"
    truth_path.write_text(json.dumps(truth), encoding="utf-8")
    base = ["calibrate", str(tmp_path / "Square1"), "--truth", str(truth_path)]
    base += ["--site", str(_site(tmp_path)), "--folds", "4", "--reflectors", "none"]
    out, js = tmp_path / "cal.yaml", tmp_path / "rows.json"
    assert main([*base, "--out", str(out), "--json", str(js)]) == 0
    assert "+tag-dipole" in capsys.readouterr().out
    rows = _rows(js)
    assert abs((rows[(EPC, "tag_pattern_yaw_deg")] - 60.0 + 90.0) % 180.0 - 90.0) <= 5.0
    assert rows[(EPC, "tag_pattern_scale")] == pytest.approx(0.8, abs=0.2)
    site = load_site(out)
    assert site.tag_patterns[EPC].yaw_deg == rows[(EPC, "tag_pattern_yaw_deg")]
    plain_out = tmp_path / "plain.yaml"
    assert main([*base, "--geometry", "none", "--out", str(plain_out)]) == 0
    assert load_site(plain_out).tag_patterns == {}


def test_a_simulated_survey_without_rssi_calibrates_the_read_model(tmp_path: Path) -> None:
    """``emulate --log`` writes the deyle-room world's messages (reads without RSSI); with
    the tags' truth, ``calibrate --read-model-fit likelihood`` fits the UHF tag filter's
    threshold and loss per bounce from them and ``--out`` writes both."""
    from rfidloc.scenarios.schema import load_scenario

    scenario = load_scenario("deyle-room")
    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(scenario.site.model_dump(mode="json")))
    truth = tmp_path / "truth.json"
    tags = [{"entity": t.epc, "kind": "tag", "x": t.x, "y": t.y} for t in scenario.world.uhf_tags]
    truth.write_text(json.dumps({"truth": tags}))
    log, out, rows = tmp_path / "survey.jsonl", tmp_path / "cal.yaml", tmp_path / "rows.json"
    assert main(["emulate", "deyle-room", "--duration", "5", "--log", str(log)]) == 0
    args = ["--truth", str(truth), "--site", str(site), "--read-model-fit", "likelihood"]
    assert main(["calibrate", str(log), *args, "--out", str(out), "--json", str(rows)]) == 0
    got = {r["metric"]: r["value"] for r in json.loads(rows.read_text())["rows"]}
    assert got["read_model_identifiable"] == 1.0 and got["dropped_reads"] > 0  # no_rssi
    assert got["read_attempts"] == 51 * 54 * len(tags)  # each tag in every sweep (0-5 s)
    assert -16.0 < got["tag_threshold_dbm"] < -10.0 and 1.0 < got["read_noise_db"] < 4.0
    assert got["reflection_loss_low_db"] <= got["reflection_loss_high_db"]
    params = load_site(out).robots[0].estimators[0].params
    assert params["tag_threshold_dbm"] == pytest.approx(got["tag_threshold_dbm"])
    assert params.get("reflection_loss_db") == got.get("reflection_loss_db")
