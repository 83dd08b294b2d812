"""CPU per read of the service's per-message path, no estimator running.

The load generators' payloads (:func:`rfidloc.bench.service_cpu.record_load`) go through an
engine whose threads are not started, on this one thread: admission in batches of
:data:`rfidloc.service.bus.INGEST_BATCH` as the bus's ingest thread hands them on
(``Engine.submit_many``: key checks, per-key limits, the ingress queue), then the dispatcher's
work on each batch it takes off the ingress queue (decode, checks, order, routing into the
estimators' queues). The queued work is then thrown away, untimed, so no estimator runs.

Run as a script, it measures whatever ``rfidloc`` its ``sys.path`` finds, so two builds can
be compared side by side in one run: ``python -m rfidloc.bench.ingest_path --against DIR``
alternates this build with the checkout in ``DIR`` (its ``service`` folder first on
``PYTHONPATH``), each in a process of its own; ``--decoders`` times the two builds' decoders
alone, interleaved in one process.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

BATCH = 256
"""Samples per hand-on (the bus's ``INGEST_BATCH``)."""
DISPATCH = 64
"""Payloads per dispatcher take (the engine's ``DISPATCH_BATCH``)."""


def _discard(engine: Any) -> None:
    """Throw away what the dispatcher queued for the estimators."""
    for runtime in engine._sites.values():
        for slot in runtime.slots.values():
            slot.pending.clear()
            slot.scheduled = False
    engine._ready = queue.Queue()
    engine._pending_total = 0


def _dispatch(engine: Any, items: list[Any]) -> None:
    """The dispatcher's work on one take from the ingress queue."""
    batch = getattr(engine, "dispatch_batch", None)
    if batch is not None:
        batch(items)
        return
    from rfidloc import wire

    for channel, key, payload, _ in items:  # the dispatcher loop of builds without it
        try:
            engine.ingest(channel, key, payload)
        except wire.WireError as exc:
            engine._drop(channel, exc.reason, exc.detail)


def measure(seconds: float = 4.0, seed: int = 1, repeats: int = 5) -> dict[str, Any]:
    """Best-of-``repeats`` CPU per payload and per read of admission and dispatch."""
    from rfidloc import wire
    from rfidloc.bench import service_cpu
    from rfidloc.bench import service_load as sl
    from rfidloc.service.engine import Engine, EngineSettings
    from rfidloc.service.metrics import Metrics
    from rfidloc.service.storage import Store
    from rfidloc.sites import Site

    site = Site.model_validate(sl.site_document(sl.make_plan(seed)))
    samples = [
        (wire.ingest_channel(key) or "reads", key, payload)
        for _, key, payload in service_cpu.record_load(seconds, seed)
    ]
    settings = EngineSettings(
        max_age_s=0, max_future_s=0, snapshot_interval_s=0, slot_queue_age_s=0
    )
    admit: list[float] = []
    dispatch: list[float] = []
    with tempfile.TemporaryDirectory(prefix="rfidloc-ingest-") as tmp:
        store = Store(Path(tmp) / "db.sqlite3")
        metrics = Metrics()
        engine = Engine(settings, store, metrics, lambda k, p: True)
        engine.put_site(site, persist=False)
        reads0 = rounds0 = 0.0
        for _ in range(repeats):
            engine._guard.forget()
            engine._limits._buckets.clear()
            a = d = 0.0
            for i in range(0, len(samples), BATCH):
                t0 = time.process_time()
                engine.submit_many(samples[i : i + BATCH])
                t1 = time.process_time()
                while engine._ingress.qsize():
                    got = engine._ingress.get_many(DISPATCH) or []
                    _dispatch(engine, got)
                    engine._ingress.task_done(len(got))
                t2 = time.process_time()
                a, d = a + t1 - t0, d + t2 - t1
                _discard(engine)
            admit.append(a)
            dispatch.append(d)
        reads = _total(metrics, "rfidloc_reads_received_total") - reads0
        rounds = _total(metrics, "rfidloc_rounds_received_total") - rounds0
        dropped = _total(metrics, "rfidloc_dropped_total")
        store.close()
    n_reads = reads / repeats
    return {
        "payloads": len(samples),
        "rounds": rounds / repeats,
        "reads": n_reads,
        "dropped": dropped / repeats,
        "admit_us_per_read": 1e6 * min(admit) / n_reads,
        "dispatch_us_per_read": 1e6 * min(dispatch) / n_reads,
        "total_us_per_read": 1e6
        * min(a + d for a, d in zip(admit, dispatch, strict=True))
        / n_reads,
        "admit_us_per_payload": 1e6 * min(admit) / len(samples),
        "dispatch_us_per_payload": 1e6 * min(dispatch) / len(samples),
    }


def compare_decoders(against: str, runs: int = 15) -> list[tuple[str, int, int, float, float]]:
    """Each payload shape of the load decoded by this build's ``rfidloc.wire`` and by the
    one in the checkout ``against`` (its ``wire.py`` loaded as a module of its own, in this
    process), timings interleaved: (shape, bytes, reads, best us before, best us now)."""
    import importlib.util
    import timeit

    from rfidloc import wire
    from rfidloc.bench import service_cpu

    spec = importlib.util.spec_from_file_location(
        "rfidloc_wire_against", Path(against) / "service" / "rfidloc" / "wire.py"
    )
    assert spec is not None and spec.loader is not None
    other = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = other  # its dataclasses look their module up
    spec.loader.exec_module(other)
    rec = [(k, p) for _, k, p in service_cpu.record_load(1.0, 1)]

    def reads_of(kind: str, with_reads: bool | None = None) -> tuple[str, bytes]:
        return next(
            (k, p)
            for k, p in rec
            if f"/reads/{kind}" in k and (with_reads is None or (b'"epc"' in p) == with_reads)
        )

    shapes = {
        "HF round, no read": reads_of("hf", False),
        "HF round, 1 read": reads_of("hf", True),
        "fixed reader batch": reads_of("fix"),
        "UHF sweep": reads_of("uhf"),
        "odometry": next((k, p) for k, p in rec if "/odom/" in k),
    }
    out = []
    for name, (key, payload) in shapes.items():
        ent = key.rsplit("/", 1)[1]
        before: Any
        now: Any
        if name == "odometry":
            before = getattr(other, "decode_queued_odometry", other.decode_odometry)
            now = wire.decode_queued_odometry
            kw = {"robot_id": ent}
        else:
            before, now, kw = (
                other.decode_queued_reads,
                wire.decode_queued_reads,
                {"reader_id": ent},
            )
        n = 5000 if len(payload) < 200 else 300
        tb: list[float] = []
        tn: list[float] = []
        for _ in range(runs):
            for f, times in ((before, tb), (now, tn)):
                call = functools.partial(f, payload, **kw)
                times.append(timeit.timeit(call, number=n) / n * 1e6)
        reads = sum(len(r.epcs) for r in now(payload, **kw)) if name != "odometry" else 0
        out.append((name, len(payload), reads, min(tb), min(tn)))
    return out


def _total(metrics: Any, name: str) -> float:
    return sum(s.value for f in metrics.registry.collect() for s in f.samples if s.name == name)


def _run(against: str | None, seconds: float, repeats: int) -> dict[str, Any]:
    env = dict(os.environ)
    if against is not None:
        env["PYTHONPATH"] = os.pathsep.join(
            [str(Path(against) / "service"), *filter(None, [env.get("PYTHONPATH")])]
        )
    cmd = [sys.executable, __file__, "--one", "--seconds", str(seconds)]
    out = subprocess.run(
        [*cmd, "--repeats", str(repeats)], env=env, capture_output=True, check=True
    )
    return dict(json.loads(out.stdout.decode().strip().splitlines()[-1]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", help="a checkout of the build to compare with")
    ap.add_argument("--pairs", type=int, default=3, help="alternated runs of each build")
    ap.add_argument("--seconds", type=float, default=4.0, help="seconds of the load")
    ap.add_argument("--repeats", type=int, default=5, help="passes per run (best taken)")
    ap.add_argument(
        "--decoders", action="store_true", help="only the decoders of both builds, in process"
    )
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.decoders:
        if not args.against:
            ap.error("--decoders needs --against")
        for name, size, reads, before, now in compare_decoders(args.against):
            print(
                f"{name} ({size} B, {reads} reads): against {before:.1f} us, this build "
                f"{now:.1f} us ({before / now:.2f}x)"
            )
        return 0
    if args.one:
        print(json.dumps(measure(args.seconds, 1, args.repeats)))
        return 0
    builds = [("this build", None)]
    if args.against:
        builds.insert(0, ("against", args.against))
    for k in range(args.pairs):
        for name, where in builds:
            r = _run(where, args.seconds, args.repeats)
            print(
                f"{name} (run {k + 1}): {r['reads']:.0f} reads in {r['payloads']} payloads; "
                f"us per read: admission {r['admit_us_per_read']:.2f}, dispatch "
                f"{r['dispatch_us_per_read']:.2f}, both {r['total_us_per_read']:.2f} "
                f"(us per payload {r['admit_us_per_payload']:.2f} + "
                f"{r['dispatch_us_per_payload']:.2f}); dropped {r['dropped']:.0f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
