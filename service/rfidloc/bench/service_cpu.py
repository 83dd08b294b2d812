"""The CPU the service's engine needs per second of the issue's load, measured in-process.

The load generators of :mod:`rfidloc.bench.service_load` record ``seconds`` of the load (the
same payloads, on a virtual clock so read times are spaced as in real time); the recording is
then fed, as fast as the engine takes it, through :meth:`Engine.ingest` on this thread (the
dispatcher's work: decode, check, route) with the engine's worker threads running the
estimators and building the poses (SQLite history in a temporary folder; poses handed to a
publisher that only counts them, so Zenoh's own cost is not included). CPU time
(``time.process_time``, every thread of this process) over the load's duration is the number
of cores the engine needs for it; a single Python process runs one core at a time (the GIL),
so a figure above 1 means one process cannot keep up whatever the machine.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rfidloc.bench import service_load as sl
from rfidloc.bench.common import BenchRow, Progress, row
from rfidloc.service.engine import EngineSettings

DEFAULT_WORKERS: int = EngineSettings.model_fields["workers"].default
"""The engine's default number of estimator worker threads."""


DRAIN_EVERY_S = 0.2
""":func:`measure` waits for the engine to finish the work of each this much of the load
before feeding more, whatever roles are fed: how many queued updates fold into one estimate
(``max_batch``) depends on how much waits, so the parts of the load fed alone and the whole
load fold alike."""


class _Recorder:
    """Stands in for the generators' Zenoh publisher: keeps (due time, key, payload)."""

    def __init__(self) -> None:
        self.items: list[tuple[float, str, bytes]] = []
        self.due = 0.0

    def put(self, key: str, payload: bytes) -> None:
        self.items.append((self.due, key, payload))


ROLES, SHARDS, split_role = sl.ROLES, sl.SHARDS, sl.split_role


Samples = dict[tuple[str, tuple[tuple[str, str], ...]], float]


def _metric_samples(metrics: Any) -> Samples:
    """Every Prometheus sample of the engine's registry, by (name, sorted labels)."""
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for f in metrics.registry.collect()
        for s in f.samples
    }


def _metric_total(samples: Samples, name: str, **labels: str) -> float:
    """Sum of the samples of ``name`` whose labels include ``labels``."""
    return sum(
        v
        for (n, lab), v in samples.items()
        if n == name and all(dict(lab).get(k) == val for k, val in labels.items())
    )


@contextlib.contextmanager
def _bench_engine(
    seed: int,
    settings: EngineSettings,
    publish: Callable[[str, bytes], bool],
    prefix: str,
    freeze: bool = True,
) -> Iterator[tuple[Any, Any]]:
    """(engine, metrics) on the bench site, SQLite history in a temporary folder, started
    and drained of the site load, the heap then frozen as the service freezes it
    (``freeze``, :mod:`rfidloc.service.heap`); stopped, closed and unfrozen on exit."""
    from rfidloc.service import heap
    from rfidloc.service.engine import Engine
    from rfidloc.service.metrics import Metrics
    from rfidloc.service.storage import Store
    from rfidloc.sites import Site

    site = Site.model_validate(sl.site_document(sl.make_plan(seed)))
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        store = Store(Path(tmp) / "db.sqlite3")
        metrics = Metrics()
        engine = Engine(settings, store, metrics, publish)
        try:
            engine.start([site])
            engine.drain(timeout=120)
            if freeze:
                heap.freeze()
            yield engine, metrics
        finally:
            engine.stop()
            store.close()
            heap.unfreeze()


def _feed(engine: Any, key: str, payload: bytes) -> None:
    """Hand one recorded payload to the engine as the bus would; a refused one is counted."""
    from rfidloc import wire

    channel = wire.ingest_channel(key) or "reads"
    try:
        engine.ingest(channel, key, payload)
    except wire.WireError as exc:
        engine._drop(channel, exc.reason, exc.detail)


def record_load(
    seconds: float, seed: int, roles: tuple[str, ...] = ROLES, t_base: float | None = None
) -> list[tuple[float, str, bytes]]:
    """``seconds`` of the payloads of the generators of ``roles``, ordered by due time; a
    payload due at ``due`` carries the read time ``t_base + due`` (default: just past)."""
    from rfidloc import wire

    plan = sl.make_plan(seed)
    if t_base is None:
        t_base = time.time() - seconds - 1.0
    items: list[tuple[float, str, bytes]] = []
    for role in roles:
        name, part, parts = split_role(role)
        rec = _Recorder()
        next_seq = sl.seq_counter()
        counts: dict[str, Any] = {"payloads": 0, "rounds": 0, "reads": 0, "odometry": 0}
        rng = np.random.default_rng([seed, 61, part])

        def clock(rec: _Recorder = rec) -> float:
            return t_base + rec.due

        tick, period, _ = sl._tick_function(
            name, part, parts, plan, rng, rec, counts, next_seq, wire, clock=clock
        )
        for k in range(round(seconds / period)):
            rec.due = k * period
            tick(k)
        items += rec.items
    items.sort(key=lambda it: it[0])
    return items


def measure(
    seconds: float, seed: int, progress: Progress, roles: tuple[str, ...] = ROLES
) -> dict[str, Any]:
    """Feed ``seconds`` of the load (of ``roles``) through an engine; CPU and wall time,
    drops, poses."""
    items = record_load(seconds, seed, roles)
    progress(f"service cpu: {'+'.join(roles)}: {len(items)} payloads ({seconds:.0f} s of load)")
    published = [0]

    def publish(key: str, payload: bytes) -> bool:
        published[0] += 1
        return True

    settings = EngineSettings(  # as fast as it takes it: no time-based shedding
        max_age_s=0, max_future_s=0, snapshot_interval_s=0, slot_queue_age_s=0
    )
    with _bench_engine(seed, settings, publish, "rfidloc-cpu-") as (engine, metrics):
        c0, w0, d0 = time.process_time(), time.perf_counter(), time.thread_time()
        next_drain = DRAIN_EVERY_S
        for due, key, payload in items:
            if due >= next_drain:  # the work of each DRAIN_EVERY_S of load done before more
                next_drain += DRAIN_EVERY_S
                engine.drain(timeout=120)
            _feed(engine, key, payload)
        dispatch_cpu = time.thread_time() - d0
        engine.drain(timeout=300)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        engine.flush_history()
        samples = _metric_samples(metrics)

    def total(name: str, **labels: str) -> float:
        return _metric_total(samples, name, **labels)

    update_s = {
        kind: total("rfidloc_estimator_update_seconds_sum", estimator=kind)
        + total("rfidloc_estimate_seconds_sum", estimator=kind)
        for kind in ("hf_mcl", "map_match", "uhf_tag_pf")
    }
    return {
        "roles": list(roles),
        "load_s": seconds,
        "payloads": len(items),
        "reads": total("rfidloc_reads_received_total"),
        "rounds": total("rfidloc_rounds_received_total"),
        "dropped": total("rfidloc_dropped_total"),
        "poses": published[0],
        "cpu_s": cpu,
        "wall_s": wall,
        "dispatch_cpu_s": dispatch_cpu,
        "estimator_wall_s": update_s,
    }


def pose_stream(
    seconds: float,
    seed: int,
    roles: tuple[str, ...] = ROLES,
    t_base: float = 1000.0,
    leave_out: tuple[str, ...] = ("t_update",),
) -> dict[str, str]:
    """Entity -> SHA-256 of every pose the engine publishes for it, in order, over
    ``seconds`` of the load: to compare two builds' pose streams bit for bit.

    The path is made deterministic: each queued update is its own batch (``max_batch=1``,
    so no timing folds updates into one estimate), no idle tick (it closes a period on the
    wall clock) and no freshness check (read times from ``t_base``). The fields of
    ``leave_out`` are left out of each pose (by default ``t_update``, the wall time of the
    estimate; ``source_seq`` too to compare the HF readouts, which number their rounds on
    other sources); everything else is hashed as encoded.
    """
    import hashlib
    import json
    import threading

    items = record_load(seconds, seed, roles, t_base=t_base)
    streams: dict[str, Any] = {}
    lock = threading.Lock()

    def publish(key: str, payload: bytes) -> bool:
        doc = json.loads(payload)
        for name in leave_out:
            doc.pop(name)
        with lock:
            h = streams.get(key)
            if h is None:
                h = streams[key] = hashlib.sha256()
            h.update(json.dumps(doc, sort_keys=True).encode())
        return True

    settings = EngineSettings(
        max_age_s=0,
        max_future_s=0,
        snapshot_interval_s=0,
        slot_queue_age_s=0,
        slot_queue_max=1_000_000,
        max_batch=1,
        history_flush_s=1e6,
    )
    with _bench_engine(seed, settings, publish, "rfidloc-poses-") as (engine, _):
        for _, key, payload in items:
            _feed(engine, key, payload)
        engine.drain(timeout=300)
    return {k: h.hexdigest() for k, h in sorted(streams.items())}


def measure_map_match(seconds: float, seed: int, warmup_s: float = 1.0) -> dict[str, Any]:
    """CPU per object update of the objects' map matching, a pose each round.

    ``seconds`` of the fixed readers' payloads (decoded first) go through the ``map_match``
    feeders of the bench site, one thread, one payload at a time: ``on_rounds``, then
    ``outputs`` of the objects it updated, as a worker does when it keeps up with real time.
    The first ``warmup_s`` of the load is not counted (every object's first covariance).
    """
    from rfidloc import wire
    from rfidloc.estimation import build_feeders, resolve_site
    from rfidloc.estimation.base import Resources
    from rfidloc.estimation.map_match import MapMatchGroupFeeder, group_id
    from rfidloc.sites import Site

    site = Site.model_validate(sl.site_document(sl.make_plan(seed)))
    specs = [s for s in resolve_site(site) if s.kind == "map_match"]
    feeders = {f.key: f for f in build_feeders(specs, seed=seed, resources=Resources())}
    items = record_load(seconds, seed, ("objects",))
    jobs: list[tuple[float, MapMatchGroupFeeder, list[wire.QueuedRound]]] = []
    for due, _, payload in items:
        rounds = wire.decode_queued_reads(payload)
        feeder = feeders[f"map_match:{group_id(rounds[0].reader_id)}"]
        assert isinstance(feeder, MapMatchGroupFeeder)
        jobs.append((due, feeder, rounds))
    upd = est = 0.0
    n = 0
    for due, feeder, rounds in jobs:
        t0 = time.process_time()
        dirty = feeder.on_rounds(rounds, batch=True)
        t1 = time.process_time()
        feeder.outputs(dirty)
        t2 = time.process_time()
        if due >= warmup_s:
            upd, est = upd + t1 - t0, est + t2 - t1
            n += sum(len(feeder.members_on(r.antenna)) for r in rounds)
    return {
        "object_updates": n,
        "update_us": 1e6 * upd / max(n, 1),
        "estimate_us": 1e6 * est / max(n, 1),
        "total_us": 1e6 * (upd + est) / max(n, 1),
    }


def map_match_estimates(seconds: float, seed: int) -> list[tuple[Any, ...]]:
    """Every object estimate of ``seconds`` of the fixed readers' payloads through the
    ``map_match`` feeders (as :func:`measure_map_match`): entity, x, y, theta, covariance
    (as a list), status, quality and source sequence, to compare two builds with ``==``."""
    from rfidloc import wire
    from rfidloc.estimation import build_feeders, resolve_site
    from rfidloc.estimation.base import Resources
    from rfidloc.estimation.map_match import group_id
    from rfidloc.sites import Site

    site = Site.model_validate(sl.site_document(sl.make_plan(seed)))
    specs = [s for s in resolve_site(site) if s.kind == "map_match"]
    feeders = {f.key: f for f in build_feeders(specs, seed=seed, resources=Resources())}
    out: list[tuple[Any, ...]] = []
    for _, _, payload in record_load(seconds, seed, ("objects",)):
        rounds = wire.decode_queued_reads(payload)
        feeder = feeders[f"map_match:{group_id(rounds[0].reader_id)}"]
        for o in feeder.outputs(feeder.on_rounds(rounds, batch=True)):
            e = o.estimate
            cov = [float(v) for v in e.cov.ravel()]
            out.append(
                (o.entity_id, e.x, e.y, e.theta, cov, e.status.value, e.quality, o.source_seq)
            )
    return out


HF_STEP_PARTS = ("rounds", "odometry", "odometry_kernels", "estimate", "estimate_kernel", "pose")
""":func:`measure_hf_step`'s split of one robot step, in microseconds per step: the 8 reader
rounds (``on_rounds``), the odometry that closes the period (the observation and the
motion; ``odometry_kernels``: ``mcl_update`` and ``mcl_motion_drawn`` of it), the estimate
(``outputs``; ``estimate_kernel``: ``pose_stats`` of it) and the pose document with its
JSON (``Output.pose_payload``)."""

_HF_KERNELS = {"mcl_update": "odometry_kernels", "mcl_motion_drawn": "odometry_kernels"}
_HF_KERNELS |= {"pose_stats": "estimate_kernel"}


def _hf_specs(seed: int) -> tuple[list[Any], dict[str, str]]:
    """The bench site's ``hf_mcl`` specs, and each HF reader's robot."""
    from rfidloc.estimation import resolve_site
    from rfidloc.sites import Site

    site = Site.model_validate(sl.site_document(sl.make_plan(seed)))
    specs = [s for s in resolve_site(site) if s.kind == "hf_mcl"]
    robots = {s.entity_id for s in specs}
    return specs, {r.id: r.robot for r in site.readers if r.robot in robots}


def _hf_feeders(specs: list[Any], seed: int) -> dict[str, Any]:
    """New ``hf_mcl`` feeders of ``specs``, by robot."""
    from rfidloc.estimation import build_feeders
    from rfidloc.estimation.base import Resources

    return {f.entity_id: f for f in build_feeders(specs, seed=seed, resources=Resources())}


def _hf_jobs(seconds: float, seed: int, robot_of: dict[str, str]) -> list[tuple[str, Any]]:
    """The HF robots' payloads of ``seconds`` of the load, decoded: (robot, rounds or a
    motion), in due order."""
    from rfidloc import wire

    jobs: list[tuple[str, Any]] = []
    for _, key, payload in record_load(seconds, seed, ("hf",), t_base=1000.0):
        if wire.ingest_channel(key) == "odom":
            for msg in wire.decode_queued_odometry(payload):
                jobs.append((msg.robot_id, msg))
        else:
            rounds = wire.decode_queued_reads(payload)
            jobs.append((robot_of[rounds[0].reader_id], rounds))
    return jobs


def _timed_kernels(kern: Any, spent: dict[str, float]) -> Any:
    """``kern`` with the kernels of :data:`_HF_KERNELS` timed (thread CPU) into ``spent``."""
    from types import SimpleNamespace

    def timed(fn: Callable[..., Any], part: str) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            t0 = time.thread_time()
            try:
                return fn(*args)
            finally:
                spent[part] += time.thread_time() - t0

        return call

    names = {n: getattr(kern, n) for n in vars(kern)}
    return SimpleNamespace(
        **{n: timed(f, _HF_KERNELS[n]) if n in _HF_KERNELS else f for n, f in names.items()}
    )


def measure_hf_step(seconds: float, seed: int, passes: int = 1) -> dict[str, Any]:
    """Microseconds per HF robot step (one robot's 50 ms), the feeder path alone.

    ``seconds`` of the 50 HF robots' payloads (decoded first) go through the bench site's
    ``hf_mcl`` feeders on this thread, as a worker runs them when it keeps up with real time:
    each reader round its own ``on_rounds``; each odometry message ``on_odometry``, then
    ``outputs`` and the pose's ``pose_payload``. Thread CPU time per part
    (:data:`HF_STEP_PARTS`), the heap frozen as the service freezes it. Each pass starts
    from new feeders (the same seeds, so the same work); the kernels are timed in a pass of
    their own (the timing wrappers left out of the other parts' figures). Returns the
    smallest figure of each part over ``passes``, the steps, a digest of every pose
    (``digest``) and one of every pose with its ``source_seq`` left out
    (``estimates_digest``: the same at both HF readouts, whose rounds carry the seqs of other
    sources: a reader's own at ``reader``, the robot's 8-port reader's at ``robot``).
    """
    import hashlib

    from rfidloc import wire
    from rfidloc.service import heap

    best: dict[str, float] = {}
    digest = estimates_digest = ""
    steps = 0
    specs, robot_of = _hf_specs(seed)
    jobs = _hf_jobs(seconds, seed, robot_of)  # rounds and motions are only read
    for k in range(passes + 1):
        kernels_pass = k == passes
        feeders = _hf_feeders(specs, seed)
        spent = dict.fromkeys(HF_STEP_PARTS, 0.0)
        if kernels_pass:
            for f in feeders.values():
                f.filter._kern = _timed_kernels(f.filter._kern, spent)
        h, h_est = hashlib.sha256(), hashlib.sha256()
        steps = 0
        clock = time.thread_time
        heap.freeze()
        try:
            for robot, job in jobs:
                feeder = feeders[robot]
                if isinstance(job, list):
                    t0 = clock()
                    feeder.on_rounds(job, batch=False)
                    spent["rounds"] += clock() - t0
                    continue
                t0 = clock()
                dirty = feeder.on_odometry(job)
                t1 = clock()
                outs = feeder.outputs(dirty) if dirty else []
                t2 = clock()
                payloads = [o.pose_payload(sl.SITE, 0.0) for o in outs]
                t3 = clock()
                spent["odometry"] += t1 - t0
                spent["estimate"] += t2 - t1
                spent["pose"] += t3 - t2
                steps += 1
                for doc, p in payloads:
                    h.update(p)
                    h_est.update(wire.encode_pose_doc(doc | {"source_seq": None}))
        finally:
            heap.unfreeze()
        if kernels_pass:
            for part in ("odometry_kernels", "estimate_kernel"):
                best[part] = 1e6 * spent[part] / steps
        else:
            digest, estimates_digest = h.hexdigest(), h_est.hexdigest()
            for part in ("rounds", "odometry", "estimate", "pose"):
                us = 1e6 * spent[part] / steps
                best[part] = min(best.get(part, us), us)
        if h.hexdigest() != digest:
            raise RuntimeError("HF step: the kernels' pass gave other poses")
    whole = best["rounds"] + best["odometry"] + best["estimate"] + best["pose"]
    return {
        "steps": steps,
        "us": {"step": whole} | best,
        "digest": digest,
        "estimates_digest": estimates_digest,
    }


def run(
    *, quick: bool, seed: int, progress: Progress, hf_readout: str = "reader"
) -> tuple[list[BenchRow], dict[str, Any]]:
    """Rows: cores needed for the whole load, in the dispatcher, and (full run only) for
    each generator role fed alone (HF robots, objects, UHF robots)."""
    sl.set_hf_readout(hf_readout)
    seconds = 2.0 if quick else 10.0
    whole = measure(seconds, seed, progress)
    s = whole["load_s"]
    rows = [
        row(
            "service_cpu",
            "cores_needed",
            "cores",
            whole["cpu_s"] / s,
            1.0,
            lower_is_better=True,
            note="one Python process runs at most 1 core at a time (the GIL)",
        ),
        row("service_cpu", "dispatch_cores", "cores", whole["dispatch_cpu_s"] / s, None),
        row("service_cpu", "realtime_factor", "x", s / whole["wall_s"], 1.0),
    ]
    details: dict[str, Any] = {"whole": whole}
    for role in () if quick else ROLES:
        m = measure(seconds, seed, progress, (role,))
        details[role] = m
        rows.append(row("service_cpu", f"{role}_cores", "cores", m["cpu_s"] / s, None))
    progress(
        "service cpu: "
        + ", ".join(f"{r.metric} {r.value:.2f}" for r in rows if r.unit == "cores")
        + f"; real-time factor {s / whole['wall_s']:.2f}"
    )
    if not quick:
        shard_rows, details["sharding"] = run_sharding(
            seconds=s, seed=seed, progress=progress, hf_readout=hf_readout
        )
        rows += shard_rows
    return rows, details


# ------------------------------------------------------------------ sharding, measured


def measure_paced(
    seconds: float,
    seed: int,
    roles: tuple[str, ...],
    start_at: float,
    hf_readout: str,
    workers: int = DEFAULT_WORKERS,
    gc_freeze: bool = False,
) -> dict[str, Any]:
    """Feed the load of ``roles`` through one engine *in real time*, as the bus would.

    Each payload is handed to :meth:`Engine.ingest` at its due time (from ``start_at``, unix
    seconds) and carries that time as its read time, with the service's default engine
    settings (2 s queue age shedding). Read-to-pose latency is the pose's computation time
    minus the newest read time it used, for every pose; it includes any lag of the feeding
    thread (the dispatcher) behind the schedule. CPU is that of the whole process over the
    load and its drain. Zenoh's own cost is not included (poses are counted, not sent).
    Full (generation 2) garbage collections during the load are counted with their longest
    pause; ``gc_freeze`` moves the heap built at site load out of the collector's reach.
    """
    import gc

    sl.set_hf_readout(hf_readout)
    items = record_load(seconds, seed, roles, t_base=start_at)
    delays: list[float] = []
    lags: list[float] = []
    gc_pauses: list[float] = []
    gc_started = [0.0]

    def listener(_site: str, docs: list[dict[str, Any]]) -> None:
        delays.extend(d["t_update"] - d["t"] for d in docs if d.get("t") is not None)

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if info["generation"] != 2:
            return
        if phase == "start":
            gc_started[0] = time.perf_counter()
        else:
            gc_pauses.append(time.perf_counter() - gc_started[0])

    settings = EngineSettings(snapshot_interval_s=0, workers=workers)
    paced = _bench_engine(seed, settings, lambda k, p: True, "rfidloc-paced-", gc_freeze)
    with paced as (engine, metrics):
        engine.add_listener(listener)
        ready_late = time.time() - start_at
        while time.time() < start_at:
            time.sleep(min(0.05, max(0.0, start_at - time.time())))
        delays.clear()
        gc.callbacks.append(on_gc)
        c0 = time.process_time()
        for due, key, payload in items:
            ahead = start_at + due - time.time()
            if ahead > 0:
                time.sleep(ahead)
            else:
                lags.append(-ahead)
            _feed(engine, key, payload)
        engine.drain(timeout=300)
        cpu = time.process_time() - c0
        gc.callbacks.remove(on_gc)
        wall = time.time() - start_at
        samples = _metric_samples(metrics)

    def total(name: str) -> float:
        return _metric_total(samples, name)

    d = np.asarray(delays) * 1e3
    lag = np.asarray(lags or [0.0]) * 1e3
    return {
        "roles": list(roles),
        "hf_readout": hf_readout,
        "load_s": seconds,
        "payloads": len(items),
        "rounds": total("rfidloc_rounds_received_total"),
        "reads_per_s": total("rfidloc_reads_received_total") / seconds,
        "dropped": total("rfidloc_dropped_total"),
        "odometry": total("rfidloc_odometry_received_total"),
        "poses": int(d.size),
        "cores": cpu / seconds,
        "wall_over_load": wall / seconds,
        "ready_late_s": ready_late,
        "latency_p50_ms": float(np.percentile(d, 50)) if d.size else float("nan"),
        "latency_p99_ms": float(np.percentile(d, 99)) if d.size else float("nan"),
        "feeder_lag_p99_ms": float(np.percentile(lag, 99)),
        "workers": workers,
        "gc_freeze": gc_freeze,
        "gc_full_collections": len(gc_pauses),
        "gc_full_max_ms": 1e3 * max(gc_pauses, default=0.0),
    }


def run_paced_processes(
    groups: list[tuple[str, ...]],
    seconds: float,
    seed: int,
    hf_readout: str,
    lead_s: float | None = None,
) -> list[dict[str, Any]]:
    """One process per group of roles, all fed in real time from one common start
    (``lead_s`` from now: the site load and the recording must be done by then)."""
    import json
    import subprocess
    import sys

    lead_s = 20.0 + seconds if lead_s is None else lead_s
    start_at = time.time() + lead_s
    common = ["--seconds", str(seconds), "--seed", str(seed), "--start-at", str(start_at)]
    common += ["--hf-readout", hf_readout]
    cmd = [sys.executable, "-m", "rfidloc.bench.service_cpu", "paced", *common, "--roles"]
    procs = [subprocess.Popen([*cmd, ",".join(g)], stdout=subprocess.PIPE) for g in groups]
    out = []
    try:
        for proc in procs:
            stdout, _ = proc.communicate(timeout=lead_s + 20 * seconds + 300)
            if proc.returncode != 0:
                raise RuntimeError(f"paced replay exited {proc.returncode}")
            out.append(json.loads(stdout.decode().strip().splitlines()[-1]))
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return out


def run_sharding(
    *, seconds: float, seed: int, progress: Progress, hf_readout: str = "reader"
) -> tuple[list[BenchRow], dict[str, Any]]:
    """The engine sharded by routing component, against one engine, on the same load.

    Each run feeds the load in real time (:func:`measure_paced`): the whole load through one
    engine process; the :data:`SHARDS` (HF robots, each half of the fixed readers' objects,
    UHF robots: each fed its share of the payloads, as a shard subscribing to its own keys
    would be) as processes all at once, which is what this host's cores give them; then
    each shard alone, which is what it gets with a core of its own.
    """
    one = run_paced_processes([ROLES], seconds, seed, hf_readout)[0]
    progress(
        f"service shards ({hf_readout} readout): 1 process: p99 {one['latency_p99_ms']:.0f} ms, "
        f"{one['cores']:.2f} cores, {one['dropped']:.0f} dropped"
    )
    together = run_paced_processes([(r,) for r in SHARDS], seconds, seed, hf_readout)
    alone = [run_paced_processes([(r,)], seconds, seed, hf_readout)[0] for r in SHARDS]
    for label, runs in ((f"{len(SHARDS)} processes at once", together), ("each alone", alone)):
        progress(
            f"service shards: {label}: "
            + ", ".join(
                f"{s['roles'][0]} p99 {s['latency_p99_ms']:.0f} ms {s['cores']:.2f} cores "
                f"{s['dropped']:.0f} dropped"
                for s in runs
            )
        )
    target = sl.TARGETS["read_to_pose_latency_p99"]
    rows = [
        row(
            "service_shards",
            "read_to_pose_latency_p99",
            "ms",
            max(s["latency_p99_ms"] for s in together),
            one["latency_p99_ms"],
            lower_is_better=True,
            note=f"{len(SHARDS)} shard processes at once; baseline: the load through one process",
        ),
        row(
            "service_shards",
            "dropped_jobs",
            "jobs",
            sum(s["dropped"] for s in together),
            None,
            one_process=one["dropped"],
        ),
    ]
    for s in alone:
        role = s["roles"][0].replace(":", "_").replace("/", "of")
        rows.append(
            row(
                "service_shard_alone",
                f"{role}_latency_p99",
                "ms",
                s["latency_p99_ms"],
                target,
                lower_is_better=True,
                note="one shard with the host to itself; baseline: the issue's target",
            )
        )
        rows.append(row("service_shard_alone", f"{role}_cores", "cores", s["cores"], None))
    return rows, {"one_process": one, "together": together, "alone": alone}


def hf_role(seconds: float, seed: int) -> dict[str, Any]:
    """The HF robots' payloads alone through one engine: cores and microseconds of CPU per
    robot step (50 robots x 20 Hz).

    ``engine_*``: :func:`measure` (the dispatcher on this thread, the workers beside it;
    ``dispatch``: this thread's share). ``run_batch_us_per_step``: the same decoded jobs run
    through the engine's :meth:`Engine._run_batch` on this thread, one job per batch as a
    worker runs them when it keeps up (the feeder, the update metrics, the publication with
    its history buffer and listeners; no queue, no thread hand-off, no dispatching)."""
    from rfidloc import wire
    from rfidloc.service.engine import _odometry_job, _rounds_job

    steps = sl.N_HF_ROBOTS * seconds / sl.HF_PERIOD_S
    m = measure(seconds, seed, lambda _: None, ("hf",))
    jobs = _hf_jobs(seconds, seed, _hf_specs(seed)[1])
    settings = EngineSettings(max_age_s=0, max_future_s=0, snapshot_interval_s=0)
    with _bench_engine(seed, settings, lambda k, p: True, "rfidloc-hfrun-") as (engine, _):
        runtime = engine.site(sl.SITE)
        assert runtime is not None
        batches: list[tuple[Any, list[tuple[Any, Any]]]] = []
        for robot, job in jobs:
            if isinstance(job, list):
                rnd: wire.QueuedRound = job[0]
                for slot in runtime.antenna_slots[(rnd.reader_id, rnd.antenna)]:
                    batches.append((slot, [("reads", _rounds_job(job, False))]))
            else:
                for slot in runtime.robot_slots[robot]:
                    batches.append((slot, [("odom", _odometry_job(job))]))
        t0 = time.thread_time()
        for slot, batch in batches:
            engine._run_batch(slot, batch)
        run_batch = time.thread_time() - t0
    return {
        "engine_cores": m["cpu_s"] / seconds,
        "engine_us_per_step": 1e6 * m["cpu_s"] / steps,
        "dispatch_us_per_step": 1e6 * m["dispatch_cpu_s"] / steps,
        "workers_us_per_step": 1e6 * (m["cpu_s"] - m["dispatch_cpu_s"]) / steps,
        "run_batch_us_per_step": 1e6 * run_batch / steps,
        "poses": m["poses"],
        "dropped": m["dropped"],
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m rfidloc.bench.service_cpu paced ...``: one paced engine process;
    ``... hf-step``: the HF robot step's split (:func:`measure_hf_step`; ``--engine``: and
    the HF role through one engine, :func:`hf_role`)."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description="rfidloc bench: one engine fed in real time")
    ap.add_argument("what", choices=["paced", "hf-step"])
    ap.add_argument(
        "--roles",
        help="paced, required: comma-separated: hf, objects, uhf (ROLE:PART/PARTS: a share)",
    )
    ap.add_argument("--seconds", type=float, default=4.0, help="seconds of load")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--start-at", type=float, help="paced, required: unix seconds")
    ap.add_argument("--hf-readout", choices=sl.HF_READOUTS, default="reader")
    ap.add_argument("--workers", type=int, default=DEFAULT_WORKERS, help="engine threads")
    ap.add_argument("--gc-freeze", action="store_true", help="gc.freeze() after the site load")
    ap.add_argument("--passes", type=int, default=3, help="hf-step: passes, best kept")
    ap.add_argument("--engine", action="store_true", help="hf-step: the HF role's engine too")
    args = ap.parse_args(argv)
    if args.what == "hf-step":
        sl.set_hf_readout(args.hf_readout)
        out: dict[str, Any] = {"load": Path("/proc/loadavg").read_text().split()[:3]}
        out["hf_readout"] = args.hf_readout
        out |= measure_hf_step(args.seconds, args.seed, args.passes)
        if args.engine:
            out["engine"] = hf_role(args.seconds, args.seed)
        print(json.dumps(out))
        return 0
    if args.roles is None or args.start_at is None:
        ap.error("paced: --roles and --start-at are required")
    roles = tuple(args.roles.split(","))
    try:
        for role in roles:
            split_role(role)
    except ValueError as exc:
        ap.error(f"--roles: {exc}")
    result = measure_paced(
        args.seconds, args.seed, roles, args.start_at, args.hf_readout, args.workers, args.gc_freeze
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
