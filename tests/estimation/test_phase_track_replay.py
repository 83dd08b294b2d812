"""``phase_track`` end to end: a synthetic AdaRF-format experiment (made up here: a carriage
on a straight track, round-trip phase with a different offset per channel and per tag)
replayed offline through the plug-in and scored against its truth."""

from __future__ import annotations

import json
import math
import tarfile
from pathlib import Path

import numpy as np

from rfidloc.core.estimators.phase_track import C_M_S
from rfidloc.replay import run_replay

EPCS = ["ABC000000000000000000001", "ABC000000000000000000002", "ABC000000000000000000003"]
TAGS = {EPCS[0]: (0.25, 0.55), EPCS[1]: (0.5, 0.7), EPCS[2]: (0.8, 0.6)}
CHANNELS_HZ = [920_625_000 + 500_000 * i for i in range(8)]
APERTURES = 26  # x = 0.04 ... 1.04 m
COLUMNS = ["epc", "antennaIndex", "frequency", "time", "RSSI", "phase"]
COLUMNS += ["dopplerShift", "velocity", "x", "y", "z", "angle"]
HEAD = ",".join(COLUMNS)


def _experiment(root: Path, name: str, seed: int) -> Path:
    """``name.tar.xz`` holding ``name/k.csv`` per aperture, and the truth file beside it."""
    rng = np.random.default_rng(seed)
    offset = {(e, f): rng.uniform(0, 2 * math.pi) for e in EPCS for f in CHANNELS_HZ}
    folder = root / name
    folder.mkdir()
    for k in range(APERTURES):
        ax = 0.04 * (k + 1)
        rows = []
        for f in CHANNELS_HZ:
            for epc, (tx, ty) in TAGS.items():
                d = math.hypot(tx - ax, ty)
                for _ in range(1):
                    phi = 4 * math.pi * d * f / C_M_S + offset[(epc, f)] + rng.vonmises(0, 100)
                    rssi = round(2 * (-45 - 20 * math.log10(d) + rng.normal(0, 0.5))) / 2
                    rows.append(f"{epc},1,{f},0,{rssi},{phi % (2 * math.pi)},0,0,{ax},1.63,0,0")
        (folder / f"{k}.csv").write_text("\ufeff" + HEAD + "\n" + "\n".join(rows) + "\n")
    archive = root / f"{name}.tar.xz"
    with tarfile.open(archive, "w:xz") as tar:
        tar.add(folder, arcname=name)
    truth = {
        "experiments": {
            name: {
                "archive": archive.name,
                "tags": [{"epc": e, "x": x, "y": y} for e, (x, y) in TAGS.items()],
                "antenna": {
                    "port": 1,
                    "apertures": [
                        {"file": f"{k}.csv", "x": 0.04 * (k + 1)} for k in range(APERTURES)
                    ],
                },
            }
        }
    }
    (root / "truth.json").write_text(json.dumps(truth))
    return archive


def _site(path: Path, variant: str | None = None, **params: object) -> Path:
    estimator: dict[str, object] = {
        "kind": "phase_track",
        "params": {"max_range_m": 1.5, "update_min_d_m": 0.12} | params,
    }
    if variant is not None:
        estimator["variant"] = variant
    site = {
        "v": 1,
        "name": "track-lab",
        "readers": [
            {
                "id": "impinj",
                "band": "uhf",
                "robot": "track",
                "frequency_mhz": 922.375,
                "antennas": [{"port": 1, "pose": {"x": 0, "y": 0, "theta": math.pi / 2}}],
            }
        ],
        "robots": [
            {
                "id": "track",
                "tracked_tags": EPCS,
                # a search region of the lab's size and fewer re-solves keep the test fast
                "estimators": [estimator],
            }
        ],
    }
    path.write_text(json.dumps(site))
    return path


def test_an_adarf_log_replayed_offline_locates_every_tag_within_two_centimetres(
    tmp_path: Path,
) -> None:
    archive = _experiment(tmp_path, "exp-a", seed=11)
    doc = run_replay(
        [archive],
        _site(tmp_path / "site.yaml"),
        truth_path=tmp_path / "truth.json",
        offline=True,
        json_path=tmp_path / "out.json",
    )
    rows = {(r["entity"], r["kind"], r["metric"]): r["value"] for r in doc["rows"]}
    for epc in EPCS:
        entity = f"track/tags/{epc}"
        assert rows[(entity, "tag", "n_scored")] >= 3, epc
        assert rows[(entity, "tag", "median_pos_error")] < 0.02, epc
        assert rows[(entity, "tag", "median_final_pos_error")] < 0.02, epc
    assert rows[("*", "phase_track", "converged_in_2sigma")] >= 0.5
    assert rows[("*", "phase_track", "converged_share")] > 0.3
    facts = doc["logs"][0]
    assert facts["log"]["odometry"] == APERTURES and facts["site"]["reads_unknown_epc"] == 0


def test_the_rigid_variant_locates_tags_of_a_known_layout_together(tmp_path: Path) -> None:
    archive = _experiment(tmp_path, "exp-r", seed=12)
    x0, y0 = TAGS[EPCS[0]]
    body = {e: [x - x0, y - y0] for e, (x, y) in TAGS.items()}  # the layout, not its place
    doc = run_replay(
        [archive],
        _site(tmp_path / "site.yaml", "rigid", rigid_bodies=[body]),
        truth_path=tmp_path / "truth.json",
        offline=True,
    )
    rows = {(r["entity"], r["kind"], r["metric"]): r["value"] for r in doc["rows"]}
    finals = [rows[(f"track/tags/{e}", "tag", "median_final_pos_error")] for e in EPCS]
    assert max(finals) < 0.02, finals
    assert rows[("*", "phase_track", "converged_share")] > 0.3
    assert rows[("*", "phase_track", "converged_in_2sigma")] >= 0.5


def test_the_steps_variant_replayed_offline_locates_every_tag(tmp_path: Path) -> None:
    archive = _experiment(tmp_path, "exp-s", seed=13)
    doc = run_replay(
        [archive],
        _site(tmp_path / "site.yaml", "steps"),
        truth_path=tmp_path / "truth.json",
        offline=True,
    )
    rows = {(r["entity"], r["kind"], r["metric"]): r["value"] for r in doc["rows"]}
    finals = [rows[(f"track/tags/{e}", "tag", "median_final_pos_error")] for e in EPCS]
    assert max(finals) < 0.03, finals
    assert rows[("*", "phase_track", "converged_share")] > 0.1
    assert rows[("*", "phase_track", "converged_in_2sigma")] >= 0.5
