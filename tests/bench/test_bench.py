"""The benchmarks keep working: ``rfidloc bench all --quick --scale 0.25 --json`` through the
real CLI (the service's load at a quarter: the same processes, rows and checks, less CPU).

Nothing here asserts a time or a target: ratios are measured on a noisy machine. What is
asserted is the document's shape, the correctness conditions the benchmarks are built on
(identical cells, equal weights, equal accuracy) and that every measured ratio is a finite
positive number.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rfidloc.bench.common import row
from rfidloc.bench.estimators import (
    hf_entities_us,
    mcl_config,
    mcl_step_cpu_us,
    mcl_step_parts_us,
    naive_sweep_weights,
    onepass_sweep_weights,
    record_mcl_run,
    sweep_for,
    uhf_config,
    uhf_entities_us,
    uhf_update_parts_us,
)
from rfidloc.bench.service_load import make_plan, site_document, summarise_collapsed
from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter
from rfidloc.sites import Site

ROW_KEYS = {"name", "metric", "unit", "value", "baseline", "ratio"}


@pytest.fixture(scope="module")
def bench_doc(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    plots = out.parent / "plots"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rfidloc.cli",
            "bench",
            "all",
            "--quick",
            "--scale",  # the service rows at a quarter of the load (225 objects, 13 HF robots)
            "0.25",
            "--json",
            str(out),
            "--plots",
            str(plots),
        ],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    doc = json.loads(out.read_text())
    doc["_stdout"] = proc.stdout
    return doc


def _rows(doc: dict[str, Any], name: str) -> dict[str, dict[str, Any]]:
    return {r["metric"]: r for r in doc["rows"] if r["name"] == name}


@pytest.mark.slow
def test_document_shape(bench_doc: dict[str, Any]) -> None:
    assert {"rows", "machine"} <= set(bench_doc)
    assert bench_doc["machine"]["cores"] >= 1
    for r in bench_doc["rows"]:
        assert set(r) >= ROW_KEYS, r
    names = {r["name"] for r in bench_doc["rows"]}
    assert {"map_match", "uhf_update", "mcl_step"} <= names
    assert {
        "ingest_reads_per_s",
        "read_to_pose_latency_p99",
        "rest_pose_latency_p99",
        "ws_delay_p99",
        "rss_peak",
    } <= names
    assert any(r["unit"] == "us" for r in _rows(bench_doc, "uhf_update").values())
    assert _rows(bench_doc, "ingest_reads_per_s")["reads_per_s"]["unit"] == "reads/s"
    assert _rows(bench_doc, "read_to_pose_latency_p99")["p99"]["unit"] == "ms"
    # the printed table names every row
    for name in names:
        assert name in bench_doc["_stdout"]


@pytest.mark.slow
def test_estimator_correctness_and_ratios(bench_doc: dict[str, Any]) -> None:
    mm = _rows(bench_doc, "map_match")
    assert mm["mismatched_cells"]["value"] == 0
    assert mm["matches_per_s"]["detail"]["mismatches"] == 0
    assert mm["matches_per_s"]["detail"]["queries_checked"] >= 100
    uhf = _rows(bench_doc, "uhf_update")
    assert uhf["max_rel_weight_difference"]["value"] <= 1e-9
    mcl = _rows(bench_doc, "mcl_step")
    assert mcl["mean_pos_error"]["detail"]["relative_difference"] <= 0.10
    _assert_mcl_kernel_rows(mcl)
    scaling = _rows(bench_doc, "scaling")
    assert {"hf_mcl_step_us_at_1000", "hf_mcl_numba_step_us_at_1000"} <= set(scaling)
    for name in ("map_match", "uhf_update", "mcl_step"):
        for r in _rows(bench_doc, name).values():
            if r["baseline"] is not None:
                assert r["ratio"] is not None and math.isfinite(r["ratio"]) and r["ratio"] > 0
    mem = _rows(bench_doc, "memory")
    assert mem["uhf_bytes_per_particle"]["value"] >= 16  # at least x and y as float64
    assert mem["power_map_table"]["value"] > 0
    assert any(Path(p).name == "bench_scaling_particles.png" for p in bench_doc["plots"])


def _assert_mcl_kernel_rows(mcl: dict[str, dict[str, Any]]) -> None:
    """Main rows for the fastest kernel, ``_<kernel>_kernel`` rows for the other, each at
    the library's accuracy."""
    main = mcl["steps_per_s"]["detail"]["kernel"]
    other = ({"numpy", "numba"} - {main}).pop()
    suffix = f"_{other}_kernel"
    assert {f"steps_per_s{suffix}", f"time_per_step{suffix}", f"mean_pos_error{suffix}"} <= set(mcl)
    assert mcl[f"steps_per_s{suffix}"]["detail"]["kernel"] == other
    assert mcl["steps_per_s"]["value"] >= mcl[f"steps_per_s{suffix}"]["value"]
    for s in ("", suffix):
        assert mcl[f"mean_pos_error{s}"]["detail"]["relative_difference"] <= 0.10
        assert mcl[f"steps_per_s{s}"]["baseline"] == mcl["steps_per_s"]["baseline"]
        t = mcl[f"time_per_step{s}"]
        assert t["unit"] == "us" and math.isclose(t["value"] * mcl[f"steps_per_s{s}"]["value"], 1e6)


@pytest.mark.slow
def test_mcl_step_rows_compare_both_kernels_with_the_library(bench_doc: dict[str, Any]) -> None:
    """The ``mcl_step`` rows of the shared quick run (``bench_mcl_step``, quick form): both
    kernels against the library, at its accuracy."""
    rows = _rows(bench_doc, "mcl_step")
    _assert_mcl_kernel_rows(rows)
    assert rows["mean_pos_error"]["value"] < 30.0  # tracked, not just equal


@pytest.mark.slow
def test_service_rows_are_measured(bench_doc: dict[str, Any]) -> None:
    ingest = _rows(bench_doc, "ingest_reads_per_s")["reads_per_s"]
    assert ingest["detail"]["offered_reads_per_s"] > 0
    drops = _rows(bench_doc, "drop_fraction")["dropped_or_lost_share"]["detail"]
    # nothing counted that was not published, and every round accepted was published
    assert 0 < drops["payloads_received"] <= drops["payloads_published"]
    assert drops["rounds_accepted"] <= drops["rounds_published"]
    rss = _rows(bench_doc, "rss_peak")["max"]
    assert rss["value"] > 0 and math.isfinite(rss["value"])
    rest = _rows(bench_doc, "rest_pose_latency_p99")["p99"]
    assert rest["detail"]["requests"] > 0
    assert _rows(bench_doc, "ws_delay_p99")["p99"]["detail"]["clients"] == 50
    cores = _rows(bench_doc, "service_cores")["mean"]  # the service process did the work
    assert len(cores["detail"]["by_instance"]) == 1 and 0 < cores["value"] < os.cpu_count() + 1
    # the engine's CPU budget: the recorded load all processed, nothing dropped
    cpu = _rows(bench_doc, "service_cpu")
    assert cpu["cores_needed"]["value"] > 0 and cpu["dispatch_cores"]["value"] > 0
    whole = bench_doc["details"]["service"]["cpu"]["whole"]
    assert whole["dropped"] == 0 and whole["poses"] > 0
    assert whole["rounds"] > 0 and whole["reads"] > whole["rounds"] / 2
    for r in bench_doc["rows"]:
        if r["ratio"] is not None:
            assert math.isfinite(r["ratio"]) and r["ratio"] > 0


@pytest.mark.parametrize("kernel", ["numpy", "numba"])
@pytest.mark.parametrize("propagation", ["multipath", "los"])
def test_both_baselines_give_the_filters_weights(propagation: str, kernel: str) -> None:
    cfg = uhf_config(300, resample=False).model_copy(
        update={"propagation": propagation, "kernel": kernel}
    )
    flt = UhfTagFilter(cfg, seed=5)
    rng = np.random.default_rng(5)
    xy, _, w = flt.particles()
    for _ in range(4):
        sweep = sweep_for(flt, (2.0, -1.0), rng, flip=0.2)
        ref = naive_sweep_weights(cfg, xy, w, *sweep)
        onepass = onepass_sweep_weights(cfg, xy, w, *sweep)
        flt.update_observation(*sweep)
        _, _, w = flt.particles()
        np.testing.assert_allclose(w, ref, rtol=1e-9, atol=0)
        np.testing.assert_allclose(w, onepass, rtol=1e-9, atol=0)


def test_baseline_disagrees_when_the_model_differs() -> None:
    """The equality check can fail: another ceiling height changes the naive weights."""
    cfg = uhf_config(300, resample=False)
    flt = UhfTagFilter(cfg, seed=6)
    rng = np.random.default_rng(6)
    xy, _, w = flt.particles()
    sweep = sweep_for(flt, (3.0, 0.5), rng)
    other = cfg.model_copy(update={"ceiling_height_m": 2.0})
    ref = naive_sweep_weights(other, xy, w, *sweep)
    onepass = onepass_sweep_weights(other, xy, w, *sweep)
    flt.update_observation(*sweep)
    _, _, w = flt.particles()
    assert np.max(np.abs(w - ref) / ref) > 1e-3
    assert np.max(np.abs(w - onepass) / onepass) > 1e-3


def test_bench_site_validates_and_counts() -> None:
    doc = site_document(make_plan(1))
    site = Site.model_validate(doc)
    kinds = list(site.estimator_entities())
    assert sum(k == "hf_mcl" for k, _ in kinds) == 50
    assert sum(k == "map_match" for k, _ in kinds) == 900
    assert sum(k == "uhf_tag_pf" for k, _ in kinds) == 10
    assert all(len(site.hf_readers(f"hf{i:02d}")) == 8 for i in range(50))


def test_ratio_orientation_and_profile_summary() -> None:
    assert row("a", "rate", "1/s", 10.0, 2.0).ratio == pytest.approx(5.0)
    assert row("a", "time", "us", 2.0, 10.0, lower_is_better=True).ratio == pytest.approx(5.0)
    assert row("a", "x", "us", 0.0, 10.0).ratio is None
    text = summarise_collapsed("main;a;b 3\nmain;a;c 1\nworker;b 4\n")
    assert "samples: 8" in text
    assert " 87.5%  b" in text  # b is the leaf of 3 + 4 of the 8 samples
    assert " 12.5%  c" in text
    assert " 50.0%  worker" in text


@pytest.fixture
def hf_readout_restored() -> Any:
    from rfidloc.bench import service_load

    yield service_load
    service_load.set_hf_readout("reader")
    service_load.set_scale(1.0)


def test_hf_robot_readout_carries_the_same_rounds_in_one_payload_per_period(
    hf_readout_restored: Any,
) -> None:
    """``--hf-readout robot``: each robot's 8 HF rounds in one batch on one 8-port reader;
    routed through the site, the detections (robot, MCL reader index, EPC) are the same
    (at a tenth of the load: 5 HF robots)."""
    from rfidloc import wire
    from rfidloc.bench.service_cpu import record_load

    sl = hf_readout_restored
    sl.set_scale(0.1)
    robots = sl.N_HF_ROBOTS
    assert robots == 5
    seen: dict[str, list[tuple[float, str, int, tuple[str, ...]]]] = {}
    payloads: dict[str, int] = {}
    for readout in sl.HF_READOUTS:
        sl.set_hf_readout(readout)
        site = Site.model_validate(site_document(make_plan(1)))
        index = {
            (r.id, a.port): (r.robot, i)
            for robot in site.robots
            for i, (r, a) in enumerate(
                (r, a) for r in site.hf_readers(robot.id) for a in r.antennas
            )
        }
        items = record_load(0.3, 1, ("hf",), t_base=1000.0)
        reads = [it for it in items if wire.ingest_channel(it[1]) == "reads"]
        payloads[readout] = len(reads)
        rows = []
        for _, key, payload in reads:
            for rnd in wire.decode_reads(payload, reader_id=key.rsplit("/", 1)[1]):
                robot, i = index[(rnd.reader_id, rnd.antenna)]
                rows.append((rnd.t, robot, i, tuple(r.epc for r in rnd.reads)))
        seen[readout] = sorted(rows)
        assert sum(len(site.hf_readers(f"hf{i:02d}")) for i in range(robots)) == (
            8 * robots if readout == "reader" else robots
        )
    assert payloads["reader"] == 8 * payloads["robot"] > 0
    assert seen["reader"] == seen["robot"]
    assert any(epcs for *_, epcs in seen["robot"])  # some floor tags were detected
    with pytest.raises(ValueError, match="--hf-readout"):
        sl.set_hf_readout("bus")


def test_hf_readouts_give_the_same_poses_but_for_the_source_seq(
    hf_readout_restored: Any,
) -> None:
    """The same rounds as 8 one-round payloads or one batch per period: through one engine
    (dispatcher, workers, feeders), every pose of every HF robot is the same but for its
    ``source_seq`` (the seq of the period's last round, numbered by its source: reader r7's
    own at ``reader``, the 8-port reader's at ``robot``). A tenth of the load: 5 robots."""
    from rfidloc.bench.service_cpu import pose_stream

    sl = hf_readout_restored
    sl.set_scale(0.1)
    estimates = {}
    for readout in sl.HF_READOUTS:
        sl.set_hf_readout(readout)
        estimates[readout] = pose_stream(0.3, 1, ("hf",), leave_out=("t_update", "source_seq"))
    assert len(estimates["robot"]) == sl.N_HF_ROBOTS == 5
    assert estimates["reader"] == estimates["robot"]


@pytest.mark.slow
def test_paced_shard_replay_reports_latency_cores_and_drops() -> None:
    """One paced engine process (the sharding rows' unit) feeds its share in real time."""
    from rfidloc.bench.service_cpu import run_paced_processes

    (res,) = run_paced_processes([("uhf",)], 1.0, 1, "reader", lead_s=6.0)
    # ready_late_s < 0 means ready before the start; a loaded host may be later (not asserted)
    assert res["roles"] == ["uhf"] and math.isfinite(res["ready_late_s"])
    assert res["rounds"] == 10 * 9 * 6 * 10  # 1 s of 10 robots' 54-round sweeps at 10 Hz
    assert res["poses"] > 0 and res["cores"] > 0
    assert 0 <= res["latency_p50_ms"] <= res["latency_p99_ms"] < 60_000
    assert res["dropped"] >= 0 and res["feeder_lag_p99_ms"] >= 0


def test_shard_roles_split_the_fixed_readers_and_bad_roles_are_named() -> None:
    from rfidloc.bench.service_cpu import record_load, split_role

    assert split_role("objects") == ("objects", 0, 1)
    assert split_role("objects:1/2") == ("objects", 1, 2)
    for bad in ("walls", "objects:2/2", "objects:x"):
        with pytest.raises(ValueError, match="role"):
            split_role(bad)
    whole = record_load(0.2, 1, ("objects",), t_base=0.0)
    halves = [record_load(0.2, 1, (f"objects:{i}/2",), t_base=0.0) for i in range(2)]
    keys = [{k for _, k, _ in h} for h in halves]
    assert not keys[0] & keys[1] and keys[0] | keys[1] == {k for _, k, _ in whole}
    assert len(halves[0]) + len(halves[1]) == len(whole)


def test_map_match_nees_counts_valid_estimates_and_is_finite() -> None:
    from rfidloc.bench.map_match_nees import nees

    res = nees(4, 5, seed=3)
    assert 0 < res["valid_estimates"] <= 20
    assert res["nees_median"] > 0 and math.isfinite(res["nees_mean"])
    assert 0 <= res["inside_95"] <= 1 and 0 <= res["position_inside_95"] <= 1


def test_bench_shards_partition_the_readers_as_the_generators_split_them() -> None:
    from fnmatch import fnmatchcase

    from rfidloc.bench.service_cpu import record_load
    from rfidloc.bench.service_load import SHARDS, shard_readers

    plan = make_plan(1)
    site = Site.model_validate(site_document(plan))
    globs = {role: shard_readers(role, plan) for role in SHARDS}
    for reader in site.readers:  # each reader is one shard's
        owners = [r for r, g in globs.items() if any(fnmatchcase(reader.id, p) for p in g)]
        assert len(owners) == 1, (reader.id, owners)
    for role in SHARDS:  # and a shard's generators publish only its readers
        keys = {k for _, k, _ in record_load(0.2, 1, (role,), t_base=0.0)}
        readers = {k.split("/")[-1] for k in keys if "/reads/" in k}
        assert readers and all(any(fnmatchcase(r, p) for p in globs[role]) for r in readers)


@pytest.mark.long  # the paced shard replay and the API-alone form stay in the default suite
def test_sharded_service_bench_runs_and_the_api_instance_serves_every_shard() -> None:
    """``rfidloc bench service --shards`` at a twentieth of the load, in-process runner."""
    from rfidloc.bench import service_load

    rows, details, _ = service_load.run(
        quick=True, seed=1, progress=lambda _: None, plots_dir=None, scale=0.05, shards=True
    )
    assert [i["name"] for i in details["instances"]] == [
        "hf",
        "objects-0of2",
        "objects-1of2",
        "uhf",
        "api",
    ]
    by = {r.name: r for r in rows}
    drops = by["drop_fraction"].detail
    assert 0 < drops["payloads_received"] <= drops["payloads_published"]
    assert by["rest_pose_latency_p99"].detail["requests"] > 0
    assert math.isfinite(by["read_to_pose_latency_p99"].value)  # poses of the shards arrived
    assert min(details["samples"][-1]["rss_mib_by_instance"]) > 0
    assert by["ws_delay_p99"].detail["poses_min_per_client"] > 0, "via the API instance"


@pytest.mark.long  # a second service start-up and 10 s of load; the mirroring is in tests/deploy
def test_api_alone_bench_replays_the_shards_pose_streams_to_the_api_instance() -> None:
    """``rfidloc bench service --api-alone`` at a twentieth of the load: the API instance
    alone takes the replayed poses (every one mirrored or counted) and serves them."""
    from rfidloc.bench import service_load

    rows, details, _ = service_load.run(
        quick=True, seed=1, progress=lambda _: None, plots_dir=None, scale=0.05, api_alone=True
    )
    assert [i["name"] for i in details["instances"]] == ["api"]
    by = {r.name: r for r in rows}
    assert set(by) == {"api_poses_mirrored", *service_load.API_ALONE_ROWS}
    mirrored = by["api_poses_mirrored"].detail
    assert mirrored["poses_published"] > 0
    assert mirrored["poses_mirrored"] + mirrored["dropped"] <= mirrored["poses_published"]
    assert by["api_poses_mirrored"].value > 0.5  # most poses taken at a twentieth of the load
    assert by["rest_pose_latency_p99"].detail["requests"] > 0
    assert by["ws_delay_p99"].detail["poses_min_per_client"] > 0  # mirrored robot poses


@pytest.mark.slow
def test_map_match_bench_counts_every_object_update_after_the_warmup() -> None:
    """``service_cpu.measure_map_match``: each of the 900 objects is updated once per
    payload of its reader (10 Hz); the updates after the warm-up are all counted."""
    from rfidloc.bench import service_load
    from rfidloc.bench.service_cpu import measure_map_match

    service_load.set_scale(1.0)  # the full load (an earlier bench test may have scaled it)
    m = measure_map_match(0.5, 1, warmup_s=0.2)
    assert m["object_updates"] == 900 * 3  # payloads due at 0.2, 0.3, 0.4 s
    assert m["total_us"] > 0.0 and m["total_us"] == pytest.approx(m["update_us"] + m["estimate_us"])


def test_uhf_entity_scaling_times_applied_updates() -> None:
    """The per-entity UHF figure times applied updates (motion, sweep, estimate), not the
    skip of an unmoved filter: every timed filter took both its sweeps."""
    us, filters = uhf_entities_us(3, 7, np.random.default_rng(7), warm=2)
    assert us > 0 and math.isfinite(us)
    assert len(filters) == 3 and all(f._n_observations == 3 for f in filters)


def test_uhf_update_parts_are_timed() -> None:
    """Every part of the UHF update's profile is timed (a finite, positive median)."""
    parts = uhf_update_parts_us(3)
    assert set(parts) == {
        "update_observation", "sweep_disagreements", "counts", "clusters_converged",
        "clusters_prior", "covariance", "update_after_onepass", "loadavg_1min",
    }  # fmt: skip
    assert all(v > 0.0 and math.isfinite(v) for k, v in parts.items() if k != "loadavg_1min")


def test_hf_entity_scaling_times_tracking_steps() -> None:
    """The per-entity HF figure times a tracking step: the robots drove the recording up
    to it first, and each one's estimate is near the true pose there."""
    rec = record_mcl_run(4, 1)
    us, robots = hf_entities_us(3, mcl_config(), rec, 4, warm_steps=10)
    assert us > 0 and math.isfinite(us)
    k = next(i for i, d in enumerate(rec.detections) if i >= 10 and len(d) >= 2)
    for r in robots:
        e = r.estimate()
        assert math.hypot(e.x - rec.truth[k + 1, 0], e.y - rec.truth[k + 1, 1]) < 0.05


def test_mcl_step_cpu_times_the_bench_drives_and_digests_them() -> None:
    """The side-by-side MCL figure: positive times, the bench's accuracy (the drives are
    tracked, not lost) and a digest that repeats for the same seed."""
    a = mcl_step_cpu_us(seed=2, repeats=1)
    assert a["wall_us"] > 0.0 and a["thread_cpu_us"] > 0.0
    assert a["mean_pos_error_mm"] < 30.0
    assert mcl_step_cpu_us(seed=2, repeats=1)["digest"] == a["digest"]


def test_mcl_step_parts_are_timed() -> None:
    """Every part of the MCL step breakdown is measured, and about half the bench drive's
    periods have detections."""
    parts = mcl_step_parts_us(seed=3, passes=1)
    share = parts.pop("share_with_detections")
    assert 0.2 < share < 0.9
    assert all(v > 0.0 and math.isfinite(v) for v in parts.values())


def test_ingest_path_bench_counts_every_read_it_routes() -> None:
    """``rfidloc.bench.ingest_path``: every read of the recorded load is admitted, decoded
    and routed (none dropped), and its CPU is reported per read and per payload."""
    from rfidloc import wire
    from rfidloc.bench import ingest_path, service_load
    from rfidloc.bench.service_cpu import record_load

    service_load.set_scale(0.05)
    try:
        sent = sum(
            len(r.reads)
            for _, key, payload in record_load(0.5, 1)
            if wire.ingest_channel(key) == "reads"
            for r in wire.decode_reads(payload)
        )
        got = ingest_path.measure(0.5, 1, repeats=2)
    finally:
        service_load.set_scale(1.0)
    assert got["reads"] == sent > 0
    assert got["dropped"] == 0
    assert got["admit_us_per_read"] > 0 and got["dispatch_us_per_read"] > 0
    assert got["total_us_per_read"] >= max(got["admit_us_per_read"], got["dispatch_us_per_read"])


def test_pose_stream_is_the_same_on_every_run_and_covers_each_kind() -> None:
    """The digest compares two builds' pose streams, so no timing may leak into it."""
    from rfidloc.bench import service_load
    from rfidloc.bench.service_cpu import pose_stream

    service_load.set_scale(0.05)
    try:
        first = pose_stream(0.5, 1)
        second = pose_stream(0.5, 1)
    finally:
        service_load.set_scale(1.0)
    assert first == second
    kinds = {key.split("/poses/")[1][:2] for key in first}
    assert {"hf", "ob", "uh"} <= kinds, kinds
    assert all(len(h) == 64 for h in first.values())


def test_hf_step_split_times_every_robot_step_and_its_poses_do_not_depend_on_the_timing() -> None:
    """``service_cpu.measure_hf_step`` (``python -m rfidloc.bench.service_cpu hf-step``):
    every robot's 50 ms step timed in parts; the pass that times the kernels gives the
    same poses as the one that times the rest."""
    from rfidloc.bench import service_load
    from rfidloc.bench.service_cpu import HF_STEP_PARTS, measure_hf_step

    service_load.set_scale(0.05)
    try:
        m = measure_hf_step(0.5, 1, passes=1)
        robots = service_load.N_HF_ROBOTS
    finally:
        service_load.set_scale(1.0)
    assert m["steps"] == robots * 10  # 0.5 s at 20 Hz
    us = m["us"]
    assert set(us) == {"step", *HF_STEP_PARTS} and all(v > 0 for v in us.values())
    parts = us["rounds"] + us["odometry"] + us["estimate"] + us["pose"]
    assert us["step"] == pytest.approx(parts)
    assert len(m["digest"]) == 64  # the kernels' pass gave the same (checked in the call)
