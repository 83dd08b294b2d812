"""The feeders with the real estimators: grouping rules, variants and bit-exact resume."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rfidloc import wire
from rfidloc.estimation import ESTIMATORS, FAITHFUL, Feeder, Resources, resolve_site
from rfidloc.estimation.base import ResolvedSpec
from rfidloc.estimation.hf_mcl import HfMclFeeder
from rfidloc.estimation.map_match import MapMatchFeeder
from rfidloc.estimation.uhf_tag_pf import UhfTagsFeeder
from rfidloc.sites import Site, load_site

LAB = Path(__file__).parents[1] / "service" / "data" / "lab.yaml"
ADARF = Path(__file__).parents[2] / "examples" / "sites" / "adarf.yaml"


def _calibrated_adarf() -> Site:
    """The AdaRF example site (``phase_track``, which the lab does not run: its UHF robot runs
    ``uhf_tag_pf``) with a phase offset table, so every variant has a field to change."""
    doc = load_site(ADARF).model_dump(mode="json")
    doc["readers"][0]["phase_offsets_rad"] = {"1": {"920.625": 0.5, "921.125": 1.5}}
    return Site.model_validate(doc)


RFID_LOCATE = Path(__file__).parents[2] / "examples" / "sites" / "rfid-locate.yaml"


def _adapters() -> dict[str, Feeder[Any]]:
    """One feeder per estimator of the lab site (the map matcher on its own, not grouped)."""
    res = Resources()
    return {
        s.kind: ESTIMATORS[s.kind].feeder(s, seed=3, resources=res)
        for s in resolve_site(load_site(LAB))
    }


def _queued(**fields: object) -> wire.QueuedRound:
    """A round as the engine queues it for an adapter."""
    return wire.QueuedRound.of(wire.ReadRound.model_validate(fields))


def _uhf_round(seq: int, antenna: int, power: float, seen: bool) -> wire.QueuedRound:
    reads = [{"epc": "E2001234", "rssi_dbm": -60.0}] if seen else []
    return _queued(
        reader_id="uhf0", seq=seq, t=seq * 0.01, antenna=antenna, tx_power_dbm=power, reads=reads
    )


def test_uhf_single_rounds_close_a_sweep_when_every_pair_was_tried() -> None:
    uhf = _adapters()["uhf_tag_pf"]
    assert isinstance(uhf, UhfTagsFeeder)
    pairs = [(1, 15.0), (1, 30.0), (2, 15.0)]
    for seq, (ant, pw) in enumerate(pairs):
        assert uhf.on_rounds([_uhf_round(seq, ant, pw, ant == 1)], batch=False) == set()
    dirty = uhf.on_rounds([_uhf_round(3, 2, 30.0, False)], batch=False)
    assert dirty == {"r1/tags/E2001234"}
    out = uhf.outputs(dirty)
    assert out[0].kind == "tag" and out[0].frame == "robot/r1"


def test_uhf_repeated_pair_closes_the_sweep_and_empty_rounds_inform_tracked_tags() -> None:
    uhf = _adapters()["uhf_tag_pf"]
    assert isinstance(uhf, UhfTagsFeeder)
    uhf.on_rounds([_uhf_round(0, 1, 30.0, True)], batch=True)  # a batch is one sweep
    before = uhf.filters["E2001234"].particles()[0]
    assert uhf.on_rounds([_uhf_round(1, 2, 30.0, False)], batch=False) == set()
    dirty = uhf.on_rounds([_uhf_round(2, 2, 30.0, False)], batch=False)  # (2, 30) again
    assert dirty == {"r1/tags/E2001234"}
    after = uhf.filters["E2001234"].particles()[0]
    assert not np.array_equal(before, after)  # the no-read sweep reweighed and resampled


def test_hf_rounds_group_into_sampling_periods() -> None:
    hf = _adapters()["hf_mcl"]
    assert isinstance(hf, HfMclFeeder)
    hf.on_odometry(wire.Odometry(robot_id="r1", seq=0, t=0.0, dx=0.01, dy=0.0, dtheta=0.0))
    r = [
        _queued(reader_id="hf0", seq=i, t=t, antenna=1 + i % 2, reads=[{"epc": "F1000012"}])
        for i, t in enumerate([0.0, 0.02, 0.04, 0.051])
    ]
    assert hf.on_rounds(r[:3], batch=True) == set()  # same 50 ms period
    dirty = hf.on_rounds(r[3:], batch=False)  # next period starts: the first one closes
    out = hf.outputs(dirty)
    assert len(out) == 1 and out[0].entity_id == "r1" and out[0].frame == "world"
    assert hf.take_update_counts() == [("r1", "motion"), ("r1", "observation")]


def _drive(adapters: dict[str, Feeder[Any]], start: int) -> list[object]:
    hf, uhf, mm = adapters["hf_mcl"], adapters["uhf_tag_pf"], adapters["map_match"]
    assert isinstance(hf, HfMclFeeder) and isinstance(uhf, UhfTagsFeeder)
    assert isinstance(mm, MapMatchFeeder)
    outs: list[Any] = []

    def record(adapter: Feeder[Any], dirty: set[str]) -> None:
        assert dirty  # every step below changes an estimate
        outs.extend(adapter.outputs(dirty))

    for k in range(start, start + 4):
        odom = wire.Odometry(robot_id="r1", seq=k, t=k, dx=0.05, dy=0.0, dtheta=0.01)
        hf.on_odometry(odom)
        uhf.on_odometry(odom)
        hf_round = _queued(reader_id="hf0", seq=k, t=k, antenna=1, reads=[{"epc": "F1000011"}])
        hf.on_rounds([hf_round], batch=False)
        record(hf, hf.tick())
        sweep = [
            _uhf_round(10 * k + i, 1 + i // 2, (15.0, 30.0)[i % 2], i % 3 == 0) for i in range(4)
        ]
        record(uhf, uhf.on_rounds(sweep, batch=True))
        rssi = [-46.3 + 0.1 * k, -49.3, -47.6]
        reads = [
            {"epc": e, "rssi_dbm": v}
            for e, v in zip(["B0B0001", "B0B0002", "B0B0003"], rssi, strict=True)
        ]
        rnd = _queued(reader_id="fix0", seq=k, t=k, antenna=1, reads=reads)
        record(mm, mm.on_rounds([rnd], batch=False))
    return [
        (o.entity_id, o.estimate.x, o.estimate.y, o.estimate.theta, o.estimate.cov.tolist())
        for o in outs
    ]


def test_snapshot_restore_continues_bit_exactly() -> None:
    original = _adapters()
    _drive(original, 0)
    # leave an HF period and a UHF sweep open: they are part of the state too
    hf, uhf = original["hf_mcl"], original["uhf_tag_pf"]
    open_round = _queued(reader_id="hf0", seq=99, t=3.5, antenna=2, reads=[{"epc": "F1000013"}])
    assert hf.on_rounds([open_round], batch=False) == set()
    assert uhf.on_rounds([_uhf_round(98, 1, 15.0, True)], batch=False) == set()
    snaps = {k: a.snapshot() for k, a in original.items()}
    restored = _adapters()
    for k, a in restored.items():
        assert a.fingerprint == original[k].fingerprint
        a.restore(snaps[k])
    assert _drive(restored, 4) == _drive(original, 4)


def test_the_kernel_choice_does_not_change_a_fingerprint() -> None:
    """Compiled and reference kernels compute the same step: a snapshot taken with one
    restores into the other (an upgrade that adds or changes ``kernel`` keeps the state);
    a field that changes the step still changes the fingerprint."""

    def printed(spec: ResolvedSpec, **update: object) -> str:
        changed = replace(spec, config=spec.config.model_copy(update=update))
        return ESTIMATORS[spec.kind].feeder(changed, seed=3, resources=Resources()).fingerprint

    specs = [s for s in resolve_site(load_site(LAB)) if "kernel" in type(s.config).model_fields]
    assert {s.kind for s in specs} >= {"hf_mcl", "uhf_tag_pf", "map_match"}
    for spec in specs:
        assert printed(spec, kernel="numpy") == printed(spec, kernel="numba"), spec.kind
    (hf,) = [s for s in specs if s.kind == "hf_mcl"]
    assert printed(hf, detection_radius_m=0.05) != printed(hf, kernel="numpy")


def _with_variant(site: Site, kind: str, variant: str) -> Site:
    doc = site.model_dump(mode="json")
    for robot in doc["robots"]:
        for est in robot["estimators"]:
            if est["kind"] == kind:
                est["variant"] = variant
    for obj in doc["objects"] + doc["tags"]:
        if obj["estimator"]["kind"] == kind:
            obj["estimator"]["variant"] = variant
    return Site.model_validate(doc)


def _site_params(site: Site, kind: str) -> dict[str, Any]:
    """The ``params`` the site gives its first estimator of ``kind``."""
    doc = site.model_dump(mode="json")
    ests = [e for r in doc["robots"] for e in r["estimators"]]
    ests += [o["estimator"] for o in doc["objects"] + doc["tags"]]
    return next((dict(e.get("params") or {}) for e in ests if e["kind"] == kind), {})


def test_every_built_in_variant_is_an_overlay_of_the_faithful_config() -> None:
    lab = load_site(LAB)
    fixed = load_site(RFID_LOCATE)  # the lab has no fixed-antenna tag
    sites = {s.kind: lab for s in resolve_site(lab)}
    sites |= {"fixed_tag": fixed, "phase_track": _calibrated_adarf()}
    faithful = {k: s.config for k, site in sites.items() for s in resolve_site(site) if s.kind == k}
    assert set(ESTIMATORS) <= set(sites)
    for kind, plugin in ESTIMATORS.items():
        assert plugin.variants[FAITHFUL] == {}
        site = sites[kind]
        for name, overlay in plugin.variants.items():
            config = next(
                s.config for s in resolve_site(_with_variant(site, kind, name)) if s.kind == kind
            )
            dump, base = config.model_dump(), faithful[kind].model_dump()
            changed = {k for k in dump if dump[k] != base[k]}
            # what it names, nothing else; the site's own params lie over the preset, so a
            # field the site sets may stay as it was
            params = _site_params(site, kind)
            shadowed = {k for k in overlay if k in params and dump[k] == base[k]}
            assert changed == set(overlay) - shadowed, (kind, name, changed)
    with pytest.raises(ValueError, match=r"robots\[0\]\.estimators\[0\]\.variant: unknown variant"):
        resolve_site(_with_variant(lab, "hf_mcl", "no-such-variant"))


def test_entity_params_beat_the_variant_overlay() -> None:
    site = _with_variant(load_site(LAB), "hf_mcl", "kld")
    doc = site.model_dump(mode="json")
    doc["robots"][0]["estimators"][0]["params"] = {"filter": {"max_particles": 700}}
    spec = next(s for s in resolve_site(Site.model_validate(doc)) if s.kind == "hf_mcl")
    assert spec.config.filter.max_particles == 700  # type: ignore[attr-defined]
    assert spec.config.filter.min_particles == 100  # type: ignore[attr-defined]  # the overlay's


def test_an_initial_pose_applies_the_open_period_to_the_belief_before_it() -> None:
    """Reads of the period open when an initial pose arrives belong to the belief before the
    pose: they must not pull the new particles towards where the robot was."""
    hf = _adapters()["hf_mcl"]
    assert isinstance(hf, HfMclFeeder)
    before = [_queued(reader_id="hf0", seq=0, t=0.0, antenna=1, reads=[{"epc": "F1000012"}])]
    assert hf.on_rounds(before, batch=False) == set()  # F1000012 lies at (0.1, 0.1)
    hf.initial_pose(0.8, 0.8, 0.0, [0.01, 0.01, 0.01])
    hf.on_odometry(wire.Odometry(robot_id="r1", seq=0, t=0.1, dx=0.0, dy=0.0, dtheta=0.0))
    hf.on_odometry(wire.Odometry(robot_id="r1", seq=1, t=0.2, dx=0.1, dy=0.0, dtheta=0.0))
    (out,) = hf.outputs()
    assert out.estimate.x == pytest.approx(0.9, abs=0.02)
    assert out.estimate.y == pytest.approx(0.8, abs=0.02)


def test_a_pose_after_odometry_is_stamped_with_the_odometry_time() -> None:
    """Odometry closes the open period (or sweep) and then moves the filter: the pose it
    publishes is the state after the motion, so its ``t`` is the odometry's."""
    feeders = _adapters()
    hf, uhf = feeders["hf_mcl"], feeders["uhf_tag_pf"]
    rounds = [
        _queued(reader_id="hf0", seq=i, t=t, antenna=1, reads=[{"epc": "F1000012"}])
        for i, t in enumerate([0.0, 0.02])
    ]
    assert hf.on_rounds(rounds, batch=False) == set()
    dirty = hf.on_odometry(wire.Odometry(robot_id="r1", seq=0, t=0.05, dx=0.01, dy=0, dtheta=0))
    assert [o.estimate.t for o in hf.outputs(dirty)] == [0.05]
    assert uhf.on_rounds([_uhf_round(0, 1, 15.0, True)], batch=False) == set()
    dirty = uhf.on_odometry(wire.Odometry(robot_id="r1", seq=0, t=0.07, dx=0.01, dy=0, dtheta=0))
    assert [o.estimate.t for o in uhf.outputs(dirty)] == [0.07]
    sweep = uhf.on_rounds([_uhf_round(i, 1 + i % 2, 30.0, True) for i in range(2)], batch=True)
    assert [o.estimate.t for o in uhf.outputs(sweep)] == [0.01]  # a sweep: its last round's
