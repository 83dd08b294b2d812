"""``fixed_tag`` end to end: a small synthetic RFID-Locate-format log (made here, never real
rows) replayed offline through a site file, and the leave-one-position-out command."""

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
from rfidloc.core.pathloss import QuadraticLoss, RssiModel
from rfidloc.estimation import build_feeders, resolve_site, routes
from rfidloc.estimation.fixed_tag import VARIANTS
from rfidloc.sites import Site, load_site

EPC = "30BB00000000000000000007"
SIDE_M = 2.4
CORNERS = {1: (0.0, SIDE_M), 2: (SIDE_M, SIDE_M), 3: (SIDE_M, 0.0), 4: (0.0, 0.0)}
GAIN = {1: 0.5, 2: 1.5, 3: 0.0, 4: -2.0}
TRUE = RssiModel(
    p_r_d0_dbm=-50.0, q=2.6, angle_loss=QuadraticLoss(coeff_db_per_deg2=8e-4), sigma_db=1.2
)
HEADER = "timestamp,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency\n"
GRID = (0.5, 1.2, 1.9)


def _boresight(port: int) -> float:
    x, y = CORNERS[port]
    return math.atan2(SIDE_M / 2 - y, SIDE_M / 2 - x)


def _site(tmp: Path, *, calibrated: bool) -> Path:
    reader: dict[str, Any] = {
        "id": "r1",
        "band": "uhf",
        "antennas": [
            {
                "port": p,
                "pose": {"x": x, "y": y, "theta": _boresight(p)},
                "gain_offset_db": GAIN[p] if calibrated else 0.0,
            }
            for p, (x, y) in CORNERS.items()
        ],
    }
    if calibrated:
        reader["rssi_model"] = TRUE.model_dump(mode="json")
    doc = {"v": 1, "name": "square", "readers": [reader], "tags": [{"epc": EPC}]}
    path = tmp / ("calibrated.yaml" if calibrated else "square.yaml")
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _log(folder: Path, seed: int) -> dict[str, Any]:
    """One file per position, 30 s of 2 s runs with one report per antenna each (rows of a
    run out of time order, channels hopping); the truth entry (layout ``tests``)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    files = []
    t = 1_750_000_000.0
    for gx in GRID:
        for gy in GRID:
            name = f"({gx:g},{gy:g}).csv"
            rows = []
            shadow = {p: rng.normal(0.0, 0.8) for p in CORNERS}  # this position's multipath
            for run in range(15):
                for port in (3, 1, 4, 2):
                    ax, ay = CORNERS[port]
                    d = math.hypot(gx - ax, gy - ay)
                    phi = math.atan2(gy - ay, gx - ax) - _boresight(port)
                    mean = float(TRUE.mean_rss_dbm(d, phi, antenna_offset_db=GAIN[port]))
                    rssi = round(mean + shadow[port] + rng.normal(0.0, 0.8))
                    when = t + 2.0 * run + 0.1 * port
                    stamp = datetime.fromtimestamp(when, UTC).replace(tzinfo=None).isoformat()
                    ch = int(rng.integers(1, 51))
                    rows.append(f"{stamp},{port},{rssi},{EPC.lower()},{(run * 97) % 4096},{ch},0")
            (folder / name).write_text(HEADER + "\n".join(rows) + "\n", encoding="utf-8")
            files.append({"file": name, "x": gx, "y": gy})
            t += 100.0
    return {"tag": {"epc": EPC}, "files": files}


@pytest.fixture
def square(tmp_path: Path) -> dict[str, Path]:
    log = tmp_path / "Square"
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"tests": {"Square": _log(log, 3)}}), encoding="utf-8")
    return {"log": log, "truth": truth}


def _rows(path: Path) -> dict[tuple[str, str, str], float]:
    doc = json.loads(path.read_text(encoding="utf-8"))
    for r in doc["rows"]:
        assert set(r) == {"scenario", "entity", "kind", "metric", "unit", "value"}
    return {(r["entity"], r["kind"], r["metric"]): r["value"] for r in doc["rows"]}


def test_the_site_declares_the_tag_and_routes_its_fixed_antennas(tmp_path: Path) -> None:
    site = load_site(_site(tmp_path, calibrated=True))
    (spec,) = resolve_site(site)
    assert (spec.kind, spec.entity_id) == ("fixed_tag", EPC)
    assert spec.config.bounds == (0.0, 0.0, SIDE_M, SIDE_M)  # type: ignore[attr-defined]
    assert [r.entity_id for r in routes(site, "r1", 2)] == [EPC]
    doc = site.model_dump(mode="json")
    doc["readers"][0]["robot"] = "bot"
    doc["robots"] = [{"id": "bot", "estimators": [{"kind": "fixed_tag"}]}]
    with pytest.raises(ValueError, match="localises the site's tags, not robots"):
        Site.model_validate(doc)
    doc = site.model_dump(mode="json")
    doc["tags"][0]["observed_by"] = ["nope"]
    with pytest.raises(ValueError, match=r"tags\[0\].observed_by\[0\]: unknown reader"):
        Site.model_validate(doc)


def test_offline_replay_of_a_synthetic_log_localises_the_tag(
    square: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "replay.json"
    args = ["replay", str(square["log"]), "--site", str(_site(tmp_path, calibrated=True))]
    args += ["--format", "rfid-locate", "--truth", str(square["truth"]), "--offline"]
    assert main([*args, "--json", str(out)]) == 0
    rows = _rows(out)
    n_poses = rows[(EPC, "tag", "n_poses")]
    assert n_poses >= 2 * len(GRID) ** 2  # 30 s per position, 10 s periods
    assert rows[(EPC, "tag", "converged_share")] > 0.5
    assert rows[(EPC, "tag", "median_pos_error")] < 0.25
    assert rows[(EPC, "tag", "converged_in_2sigma")] >= 0.8


def test_localise_heldout_beats_the_centre(square: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "lopo.json"
    args = ["calibrate", str(square["log"]), "--truth", str(square["truth"]), "--folds", "3"]
    args += ["--site", str(_site(tmp_path, calibrated=False)), "--format", "rfid-locate"]
    args += ["--reflectors", "none"]  # one calibration per position: the linear forms only
    written = tmp_path / "with-fields.yaml"
    args += ["--residual-field", "--out", str(written)]
    assert main([*args, "--localise-heldout", "--json", str(out)]) == 0
    rows = _rows(out)
    # the residual fields: written on every antenna, fitted inside each fold for the variant
    site = load_site(written)
    fields = [a.residual_field for a in site.readers[0].antennas]
    assert all(f is not None and len(f.points) == len(GRID) ** 2 for f in fields)
    assert rows[("*", "rssi_model", "residual_field_length_scale_m")] > 0.0
    for variant in ("residual_field", "residual_field+student_t"):
        assert rows[(EPC, f"fixed_tag+{variant}", "n_positions")] == len(GRID) ** 2
        assert rows[(EPC, f"fixed_tag+{variant}", "mean_pos_error")] < 0.5 * centre_of(rows)
    assert 0.0 <= rows[("*", "fixed_tag+residual_field", "residual_field_signal_share")] < 1.0
    assert rows[(EPC, "fixed_tag", "n_positions")] == len(GRID) ** 2
    assert rows[(EPC, "fixed_tag+profile_offset", "n_positions")] == len(GRID) ** 2
    assert rows[(EPC, "fixed_tag+student_t", "n_positions")] == len(GRID) ** 2
    centre = rows[(EPC, "centre", "centre_mean_pos_error")]
    assert rows[(EPC, "fixed_tag", "mean_pos_error")] < 0.5 * centre
    assert rows[(EPC, "fixed_tag+student_t", "mean_pos_error")] < 0.5 * centre
    per_position = [k for k in rows if k[2] == "heldout_pos_error" and k[1] == "fixed_tag"]
    assert len(per_position) == len(GRID) ** 2
    # eq. 2r's per-antenna stds, fitted inside each fold from its held-out residuals
    assert rows[(EPC, "fixed_tag+random_effects", "n_positions")] == len(GRID) ** 2
    assert rows[(EPC, "fixed_tag+random_effects", "mean_pos_error")] < 0.5 * centre
    sigmas = [v for k, v in rows.items() if k[2] == "sigma_sys_db"]
    assert len(sigmas) == 2 * len(CORNERS)  # both random_effects variants, every antenna
    assert all(0.0 <= v < 10.0 for v in sigmas)
    for kind in ("fixed_tag", "fixed_tag+random_effects"):
        low, high = (rows[(EPC, kind, f"median_pos_error_ci95_{s}")] for s in ("low", "high"))
        assert low <= rows[(EPC, kind, "median_pos_error")] <= high


def centre_of(rows: dict[tuple[str, str, str], float]) -> float:
    return rows[(EPC, "centre", "centre_mean_pos_error")]


def _rounds(seed: int, n: int) -> list[wire.QueuedRound]:
    """Rounds of the four antennas, one read of the tag each (a tag at (0.9, 1.6))."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        port = 1 + k % 4
        ax, ay = CORNERS[port]
        d, phi = math.hypot(0.9 - ax, 1.6 - ay), math.atan2(1.6 - ay, 0.9 - ax) - _boresight(port)
        rssi = float(TRUE.mean_rss_dbm(d, phi, antenna_offset_db=GAIN[port])) + rng.normal()
        reads = [{"epc": EPC, "rssi_dbm": round(rssi), "channel_mhz": 902.75 + 0.5 * (k % 50)}]
        reads.append({"epc": "30BB00000000000000000099", "rssi_dbm": -40.0})  # not this tag
        rnd = wire.ReadRound.model_validate(
            {"reader_id": "r1", "seq": k, "t": 100.0 + 0.5 * k, "antenna": port, "reads": reads}
        )
        out.append(wire.QueuedRound.of(rnd))
    return out


def test_the_feeder_closes_periods_and_restores_bit_exactly(tmp_path: Path) -> None:
    site = load_site(_site(tmp_path, calibrated=True))
    (feeder,) = build_feeders(resolve_site(site), seed=4)
    rounds = _rounds(1, 100)  # 50 s: 10 s periods
    assert feeder.on_rounds(rounds[:19], batch=False) == set()  # 9 s: the period is open
    assert feeder.outputs() == []
    assert feeder.on_rounds(rounds[19:21], batch=False) == {EPC}  # the round at 10 s closes it
    (first,) = feeder.outputs()
    assert first.entity_id == EPC and first.kind == "tag" and first.frame == "world"
    assert first.estimate.quality["reads"] == 20  # the other EPC's reads are not the tag's
    assert first.estimate.t == rounds[19].t  # the closed period's last round
    assert first.source_seq == rounds[19].seq
    snap = json.loads(json.dumps(feeder.snapshot()))  # JSON-safe mid-period
    (again,) = build_feeders(resolve_site(site), seed=4)
    assert again.fingerprint == feeder.fingerprint
    again.restore(snap)
    for f in (feeder, again):
        f.on_rounds(rounds[21:], batch=False)
        assert f.wants_tick(11.0) and not f.wants_tick(5.0)
        f.tick()
    a, b = feeder.outputs()[0].estimate, again.outputs()[0].estimate
    assert (a.x, a.y, a.status) == (b.x, b.y, b.status) and np.array_equal(a.cov, b.cov)
    assert math.hypot(a.x - 0.9, a.y - 1.6) < 0.3
    assert feeder.updates == 5
    feeder.reset()
    assert feeder.outputs() == [] and not feeder.wants_tick(100.0)


def test_localise_heldout_gives_undeclared_tags_a_default_entry(tmp_path: Path) -> None:
    from rfidloc.heldout import with_default_tags

    site = load_site(_site(tmp_path, calibrated=False))
    assert with_default_tags(site, [EPC, "30BB00000000000000000099"]) == (site, [])
    bare = Site.model_validate(site.model_dump(mode="json") | {"tags": []})
    other = "30BB00000000000000000099"
    target, added = with_default_tags(bare, [other])
    assert added == [other] and [t.epc for t in target.tags] == [other]
    assert [s.kind for s in resolve_site(target)] == ["fixed_tag"]


def test_a_sites_reflectors_reach_the_fixed_tag_model(tmp_path: Path) -> None:
    """The calibrated multipath term flows from the site document into the estimator's
    model (the one RssiModel): its predicted RSSI differs from the model without it by the
    reflector's coherent gain at the model's carrier."""
    from rfidloc.core.estimators.fixed_tag import _model_means
    from rfidloc.core.pathloss import Reflector

    floor = Reflector(distance_m=0.4, normal_elevation_deg=-90.0, reflection_coeff=0.5)
    path = _site(tmp_path, calibrated=True)
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    plain = resolve_site(Site.model_validate(doc))[0].config
    doc["readers"][0]["rssi_model"]["reflectors"] = [floor.model_dump(mode="json")]
    (spec,) = resolve_site(Site.model_validate(doc))
    config = spec.config
    assert config.model("r1").reflectors == (floor,)  # type: ignore[attr-defined]
    xy = np.array([[0.6, 0.9], [1.7, 1.1]])
    gain = _model_means(config, xy) - _model_means(plain, xy)  # type: ignore[arg-type]
    for i, (ax, ay) in enumerate(CORNERS.values()):
        d = np.hypot(xy[:, 0] - ax, xy[:, 1] - ay)
        np.testing.assert_allclose(gain[:, i], config.model("r1").multipath_db(d, 0.0 * d))  # type: ignore[attr-defined]
    assert np.ptp(gain) > 0.5


def _offline_poses(log: Path, site_path: Path) -> list[Any]:
    from rfidloc.logs import read_log, site_reader_id
    from rfidloc.replay import plan_payloads, replay_offline

    site = load_site(site_path)
    items = read_log(log, "rfid-locate", reader_id=site_reader_id(site)).items
    rec, _ = replay_offline(site, plan_payloads(items, site), seed=0)
    return rec.poses


@pytest.mark.parametrize(
    ("variant", "params"),
    [(v, {}) for v in sorted(VARIANTS)]
    + [("faithful", {"read_threshold_dbm": -75.0})],  # the censored term: array code
)
def test_the_compiled_refinement_gives_the_reference_poses(
    square: dict[str, Path], tmp_path: Path, variant: str, params: dict[str, Any]
) -> None:
    """The kept fine grid and the compiled sums of eq. 3 (``kernel: numba``, the default)
    give the poses of the array code on the same cells (``kernel: numpy``), pose by pose,
    for every variant."""
    doc = yaml.safe_load(_site(tmp_path, calibrated=True).read_text(encoding="utf-8"))
    params = {**params, "antenna_sigma_sys_db": [1.0, 2.0, 0.5, 1.5]}  # eq. 2r's, if used
    poses = []
    for kernel in ("numpy", "numba"):
        est = {"kind": "fixed_tag", "variant": variant, "params": {**params, "kernel": kernel}}
        doc["tags"] = [{"epc": EPC, "estimator": est}]
        path = tmp_path / f"{kernel}.yaml"
        path.write_text(yaml.safe_dump(doc), encoding="utf-8")
        poses.append(_offline_poses(square["log"], path))
    ref, fast = poses
    assert len(ref) == len(fast) >= 2 * len(GRID) ** 2
    for a, b in zip(ref, fast, strict=True):
        assert a.status == b.status and a.t == b.t
        assert math.hypot(a.x - b.x, a.y - b.y) < 1e-9
        np.testing.assert_allclose(b.cov, a.cov, rtol=1e-8, atol=1e-12)
    assert len({(p.x, p.y) for p in fast}) > len(GRID) ** 2  # the poses do move
    assert {p.status for p in fast} >= {"converged"}


def test_the_fine_grid_keeps_eq1_of_its_cells(tmp_path: Path, monkeypatch: Any) -> None:
    """Eq. 1 kept by :class:`FineGrid`, filled window by window, is eq. 1 at the cells'
    centres, and the cells are the coarse cells divided five times each way; without room
    to keep it, the same values come from each window afresh."""
    from rfidloc.core.estimators import fixed_tag as ft

    (spec,) = resolve_site(load_site(_site(tmp_path, calibrated=True)))
    config = spec.config
    assert isinstance(config, ft.FixedTagConfig)
    fine = ft.FineGrid(config)
    coarse = ft.coarse_grid(config)
    nx, ny = config.shape
    assert fine.shape == (5 * nx, 5 * ny)
    first = fine.centres(0, 5, 0, 5)  # the first coarse cell's 25
    np.testing.assert_allclose(first.mean(axis=0), coarse.xy[0], atol=1e-12)
    for window in [(0.3, 0.2, 0.9, 1.1), (0.7, 0.5, 2.4, 1.6), (1.0, 1.0, 1.004, 1.004)]:
        i0, i1, j0, j1 = fine.window(window)
        assert i1 > i0 and j1 > j0
        xy = fine.centres(i0, i1, j0, j1)
        inside = (xy[:, 0] >= window[0]) & (xy[:, 0] <= window[2])
        assert inside.all() or (i1 - i0, j1 - j0) == (1, 1)
        kept, (a, b) = fine.means(config, i0, i1, j0, j1)
        got = kept[:, a : a + i1 - i0, b : b + j1 - j0].reshape(kept.shape[0], -1).T
        np.testing.assert_allclose(got, ft._model_means(config, xy), rtol=0, atol=1e-9)
        monkeypatch.setattr(ft, "_FINE_CACHE_BYTES", 0)
        alone, (a, b) = ft.FineGrid(config).means(config, i0, i1, j0, j1)
        assert alone.shape == (len(config.antennas), i1 - i0, j1 - j0) and (a, b) == (0, 0)
        np.testing.assert_allclose(alone.reshape(alone.shape[0], -1).T, got, atol=1e-9)
        monkeypatch.undo()
