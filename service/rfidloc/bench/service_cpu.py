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

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from rfidloc.bench import service_load as sl
from rfidloc.bench.common import BenchRow, Progress, row


class _Recorder:
    """Stands in for the generators' Zenoh publisher: keeps (due time, key, payload)."""

    def __init__(self) -> None:
        self.items: list[tuple[float, str, bytes]] = []
        self.due = 0.0

    def put(self, key: str, payload: bytes) -> None:
        self.items.append((self.due, key, payload))


ROLES = ("hf", "objects", "uhf")


def record_load(
    seconds: float, seed: int, roles: tuple[str, ...] = ROLES
) -> list[tuple[float, str, bytes]]:
    """``seconds`` of the payloads of the generators of ``roles``, ordered by due time."""
    from rfidloc import wire

    plan = sl.make_plan(seed)
    t_base = time.time() - seconds - 1.0
    items: list[tuple[float, str, bytes]] = []
    for role in roles:
        rec = _Recorder()
        next_seq = sl.seq_counter()
        counts: dict[str, Any] = {"payloads": 0, "rounds": 0, "reads": 0, "odometry": 0}
        rng = np.random.default_rng([seed, 61, 0])

        def clock(rec: _Recorder = rec) -> float:
            return t_base + rec.due

        tick, period, _ = sl._tick_function(
            role, 0, 1, plan, rng, rec, counts, next_seq, wire, clock=clock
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
    from rfidloc import wire
    from rfidloc.service.engine import Engine, EngineSettings
    from rfidloc.service.metrics import Metrics
    from rfidloc.service.storage import Store
    from rfidloc.sites import Site

    items = record_load(seconds, seed, roles)
    progress(f"service cpu: {'+'.join(roles)}: {len(items)} payloads ({seconds:.0f} s of load)")
    site = Site.model_validate(sl.site_document(sl.make_plan(seed)))
    published = [0]

    def publish(key: str, payload: bytes) -> bool:
        published[0] += 1
        return True

    with tempfile.TemporaryDirectory(prefix="rfidloc-cpu-") as tmp:
        store = Store(Path(tmp) / "db.sqlite3")
        metrics = Metrics()
        settings = EngineSettings(  # as fast as it takes it: no time-based shedding
            max_age_s=0, max_future_s=0, snapshot_interval_s=0, slot_queue_age_s=0
        )
        engine = Engine(settings, store, metrics, publish)
        try:
            engine.start([site])
            engine.drain(timeout=60)
            c0, w0, d0 = time.process_time(), time.perf_counter(), time.thread_time()
            for i, (_, key, payload) in enumerate(items):
                channel = wire.ingest_channel(key) or "reads"
                try:
                    engine.ingest(channel, key, payload)
                except wire.WireError as exc:
                    engine._drop(channel, exc.reason, exc.detail)
                if i % 2000 == 1999:  # keep the per-entity queues below their bound
                    engine.drain(timeout=120)
            dispatch_cpu = time.thread_time() - d0
            engine.drain(timeout=300)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            engine.flush_history()
            samples = {
                (s.name, tuple(sorted(s.labels.items()))): s.value
                for f in metrics.registry.collect()
                for s in f.samples
            }
        finally:
            engine.stop()
            store.close()

    def total(name: str, **labels: str) -> float:
        return sum(
            v
            for (n, lab), v in samples.items()
            if n == name and all(dict(lab).get(k) == val for k, val in labels.items())
        )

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


def run(*, quick: bool, seed: int, progress: Progress) -> tuple[list[BenchRow], dict[str, Any]]:
    """Rows: cores needed for the whole load, in the dispatcher, and (full run only) for
    each generator role fed alone (HF robots, objects, UHF robots)."""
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
    return rows, details
