"""Soak: the service under the performance issue's load for a long time.

``python -m rfidloc.reliability.soak --duration 600 [--warmup 60] [--json out.json]``

Reuses the load of ``rfidloc.bench.service_load`` (its generated warehouse site of 1,060
entities and its five generator processes: 50 HF-MCL robots, 900 objects on 30 fixed
readers, 10 UHF robots, all paced in real time with ``CongestionControl.BLOCK``) against one
``rfidloc serve`` process (tokens on, SQLite on disk, snapshots every 30 s). Every
``--sample`` seconds it records the service's RSS (``/proc``), the drop counters and the
queue depths of ``/metrics``. It reports the RSS growth from the first sample at or after the
end of the warm-up (``--warmup``, default 60 s: it covers the first estimator snapshots) to
the end, the growth over the second half and the least-squares slope after the warm-up, the
queue depths, and every drop counted after the warm-up (by channel and reason); ``--json``
also writes every sample. ``--generators`` runs a share of the load, ``--env`` sets the
service's environment, ``--tracemalloc N`` turns on the service's memory diagnostic
(:mod:`rfidloc.service.memtrace`) and reports the top growth by traceback, and
``--decoded-sizes`` prints what one queued job holds. docs/reliability.md ("Soak result")
has the figures.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from prometheus_client.parser import text_string_to_metric_families

from rfidloc.bench import service_load
from rfidloc.procs import ChildProcess, stop_all
from rfidloc.reliability.procs import READ, Service, metrics_by_label, rss_kib


def _drops(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            if s.name in ("rfidloc_dropped_total", "rfidloc_ws_poses_dropped_total"):
                key = f"{s.labels.get('channel', 'ws')}:{s.labels.get('reason', 'slow_client')}"
                out[key] = out.get(key, 0.0) + s.value
    return out


def _counter(text: str, name: str) -> float:
    return sum(
        s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
        if s.name == name
    )


def _queues(text: str) -> dict[str, float]:
    return metrics_by_label(text, "rfidloc_queue_depth", "queue")


def _slope_mib_per_min(samples: list[dict[str, Any]]) -> float:
    """Least-squares RSS slope over ``samples`` (MiB per minute)."""
    if len(samples) < 2:
        return 0.0
    t = [s["t_s"] for s in samples]
    m = [s["rss_kib"] / 1024 for s in samples]
    tm, mm = sum(t) / len(t), sum(m) / len(m)
    den = sum((x - tm) ** 2 for x in t)
    slope: float = sum((x - tm) * (y - mm) for x, y in zip(t, m, strict=True)) / max(den, 1e-9)
    return 60.0 * slope


def _memtrace_lines(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _wait_lines(path: Path, n: int, proc: subprocess.Popen[bytes], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while len(_memtrace_lines(path)) < n and time.monotonic() < deadline:
        if proc.poll() is not None:
            return
        time.sleep(0.5)


def run(
    *,
    duration_s: float,
    warmup_s: float,
    sample_s: float = 5.0,
    seed: int = 1,
    generators: tuple[tuple[str, int, int], ...] = service_load.GENERATORS,
    env: dict[str, str] | None = None,
    tracemalloc_frames: int = 0,
    trim_probe: bool = False,
) -> dict[str, Any]:
    """Run the soak; returns the figures (RSS series, growth, drops after warm-up).

    ``generators`` is a share of the bench load ((role, part, parts) as in
    ``service_load.GENERATORS``; e.g. ``("hf", 0, 4)`` is a quarter of the HF robots).
    ``env`` adds to the service's environment (e.g. ``MALLOC_ARENA_MAX``).
    ``tracemalloc_frames > 0`` arms the service's memory diagnostic
    (:mod:`rfidloc.service.memtrace`): tracing starts at the end of the warm-up, a baseline is
    taken a third of the way through the rest (at most 60 s later), and the result's
    ``tracemalloc`` holds the traced totals and the top growth from that baseline to the end.
    ``trim_probe`` (without tracemalloc) signals the service once at the end: ``malloc_trim``
    reports how much of its RSS is freed memory glibc kept.
    """
    with tempfile.TemporaryDirectory(prefix="rfidloc-soak-") as tmp_s:
        tmp = Path(tmp_s)
        site_file = tmp / "bench-site.json"
        site_file.write_text(json.dumps(service_load.site_document(service_load.make_plan(seed))))
        trace_file = tmp / "memtrace.jsonl"
        svc = Service(db=tmp / "db.sqlite3", log=tmp / "service.log", sites=[site_file])
        svc.env = {"RFIDLOC_SNAPSHOT_INTERVAL_S": "30", **(env or {})}
        if tracemalloc_frames > 0 or trim_probe:
            svc.env["RFIDLOC_TRACEMALLOC_PATH"] = str(trace_file)
            svc.env["RFIDLOC_TRACEMALLOC_FRAMES"] = str(max(1, tracemalloc_frames))
        gens: list[ChildProcess] = []
        trace: list[dict[str, Any]] = []
        try:
            svc.start(timeout=240)
            assert svc.proc is not None
            total = warmup_s + duration_s
            outs = []
            for role, part, parts in generators:
                out = tmp / f"gen-{role}-{part}.json"
                outs.append(out)
                cmd = [sys.executable, "-m", "rfidloc.bench.service_load", "gen", "--role", role]
                cmd += ["--part", str(part), "--parts", str(parts), "--seed", str(seed)]
                cmd += ["--connect", svc.zenoh_endpoint, "--url", svc.url]
                cmd += ["--duration", str(total), "--out", str(out)]
                gens.append(ChildProcess(cmd, tmp / f"gen-{role}-{part}.log").start())
            deadline = time.monotonic() + 300
            while not all(Path(str(o) + ".ready").exists() for o in outs):
                if any(g.poll() is not None for g in gens) or time.monotonic() > deadline:
                    logs = {f.name: f.read_text()[-800:] for f in tmp.glob("gen-*.log")}
                    raise RuntimeError(f"a load generator failed to start: {logs}")
                time.sleep(0.1)
            start_at = time.time() + 2.0
            for o in outs:
                Path(str(o) + ".go.tmp").write_text(repr(start_at))
                Path(str(o) + ".go.tmp").rename(Path(str(o) + ".go"))
            time.sleep(max(0.0, start_at - time.time()))
            t0 = time.monotonic()
            samples: list[dict[str, Any]] = []
            signals = [warmup_s, warmup_s + min(60.0, duration_s / 3)] if tracemalloc_frames else []
            with httpx.Client(base_url=svc.url, headers=READ, timeout=30) as http:
                while True:
                    elapsed = time.monotonic() - t0
                    try:
                        text = http.get("/metrics").text
                    except httpx.HTTPError:  # the service died: report what was sampled
                        if svc.proc.poll() is None:
                            raise
                        break
                    samples.append(
                        {
                            "t_s": round(elapsed, 1),
                            "rss_kib": rss_kib(svc.proc.pid),
                            "drops": _drops(text),
                            "rounds": _counter(text, "rfidloc_rounds_received_total"),
                            "poses": _counter(text, "rfidloc_poses_published_total"),
                            "queues": _queues(text),
                        }
                    )
                    if signals and elapsed >= signals[0]:  # start tracing, then the baseline
                        _wait_lines(trace_file, 2 - len(signals), svc.proc, 300)
                        svc.proc.send_signal(signal.SIGUSR1)
                        signals.pop(0)
                    if elapsed >= total or svc.proc.poll() is not None:
                        break
                    time.sleep(min(sample_s, max(0.1, total - elapsed)))
            if tracemalloc_frames > 0 and svc.proc.poll() is None:
                _wait_lines(trace_file, 2, svc.proc, 300)
                svc.proc.send_signal(signal.SIGUSR1)  # the end's dump
                _wait_lines(trace_file, 3, svc.proc, 300)
            if trim_probe and not tracemalloc_frames and svc.proc.poll() is None:
                svc.proc.send_signal(signal.SIGUSR1)
                _wait_lines(trace_file, 1, svc.proc, 120)
            trace = _memtrace_lines(trace_file)
            alive = svc.proc.poll() is None
        finally:
            stop_all(gens)
            svc.stop()
    warm = next((s for s in samples if s["t_s"] >= warmup_s), samples[-1])
    end = samples[-1]
    after = {
        k: v - warm["drops"].get(k, 0.0)
        for k, v in end["drops"].items()
        if v - warm["drops"].get(k, 0.0) > 0
    }
    span = max(1e-9, end["t_s"] - warm["t_s"])
    steady = [s for s in samples if s["t_s"] >= warm["t_s"]]
    mid = steady[len(steady) // 2]
    result: dict[str, Any] = {
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "generators": [list(g) for g in generators],
        "env": env or {},
        "alive": alive,
        "rss_warm_mib": round(warm["rss_kib"] / 1024, 1),
        "rss_mid_mib": round(mid["rss_kib"] / 1024, 1),
        "rss_end_mib": round(end["rss_kib"] / 1024, 1),
        "rss_max_mib": round(max(s["rss_kib"] for s in samples) / 1024, 1),
        "rss_growth_pct": round(100.0 * (end["rss_kib"] / warm["rss_kib"] - 1.0), 2),
        "rss_growth_second_half_pct": round(100.0 * (end["rss_kib"] / mid["rss_kib"] - 1.0), 2),
        "rss_slope_mib_per_min": round(_slope_mib_per_min(steady), 2),
        "queues_warm": warm["queues"],
        "queues_end": end["queues"],
        "queues_max": {q: max(s["queues"].get(q, 0.0) for s in samples) for q in end["queues"]},
        "drops_after_warmup": after,
        "drops_during_warmup": warm["drops"],
        "rounds_per_s": round((end["rounds"] - warm["rounds"]) / span, 1),
        "poses_per_s": round((end["poses"] - warm["poses"]) / span, 1),
        "samples": samples,
    }
    if trace and trace[0].get("rss_after_malloc_trim_kib") is not None:
        result["malloc_trim"] = {
            "t": "end" if trim_probe and not tracemalloc_frames else "warm-up",
            "rss_mib": round(trace[0]["rss_kib"] / 1024, 1),
            "rss_after_trim_mib": round(trace[0]["rss_after_malloc_trim_kib"] / 1024, 1),
        }
    if trace and tracemalloc_frames:  # lines: tracing started (end of warm-up), baseline, end
        result["tracemalloc"] = {
            "frames": tracemalloc_frames,
            "dumps": [{k: v for k, v in line.items() if k != "top"} for line in trace],
            "top_growth_baseline_to_end": trace[2]["top"] if len(trace) >= 3 else [],
            "top_growth_start_to_baseline": trace[1]["top"] if len(trace) >= 2 else [],
        }
    return result


def decoded_sizes(n: int = 200) -> dict[str, dict[str, float]]:
    """Bytes on the wire, KiB held once decoded into the wire models, and KiB held as
    :class:`~rfidloc.wire.QueuedRound` (what one queued job keeps alive) for
    the bench load's three payload shapes: an HF round of 3 reads, a fixed reader's batch of
    4 antennas x 22 reads with RSSI (7.5 objects of 3 tags per antenna), a UHF sweep of
    6 antennas x 9 power levels x 3 reads. Measured with ``tracemalloc`` over ``n`` decodes."""
    import tracemalloc

    from rfidloc import wire

    now = time.time()

    def rnd(reader: str, seq: int, port: int, reads: list[dict[str, Any]]) -> dict[str, Any]:
        return {"v": 1, "reader_id": reader, "seq": seq, "t": now, "antenna": port, "reads": reads}

    shapes = {
        "hf_round": ("hf00-r0", rnd("hf00-r0", 1, 1, [{"epc": f"F100{i:04X}"} for i in range(3)])),
        "objects_batch": (
            "fix00",
            [
                rnd(
                    "fix00",
                    i,
                    i + 1,
                    [{"epc": f"0B{j:06X}", "rssi_dbm": -61.25} for j in range(22)],
                )
                for i in range(4)
            ],
        ),
        "uhf_sweep": (
            "uhf0-rdr",
            [
                rnd("uhf0-rdr", i, i % 6 + 1, [{"epc": f"0C00{j:02X}"} for j in range(3)])
                | {"tx_power_dbm": 15.0 + i // 6}
                for i in range(54)
            ],
        ),
    }

    def held_kib(decode: Any) -> float:
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        kept = [decode() for _ in range(n)]
        held = (tracemalloc.get_traced_memory()[0] - before) / n
        tracemalloc.stop()
        del kept
        return held / 1024

    out = {}
    for name, (reader, doc) in shapes.items():
        payload = json.dumps(doc).encode()
        decoded = held_kib(lambda p=payload, r=reader: wire.decode_reads(p, reader_id=r))
        queued = held_kib(
            lambda p=payload, r=reader: [
                wire.QueuedRound.of(m) for m in wire.decode_reads(p, reader_id=r)
            ]
        )
        out[name] = {
            "payload_bytes": len(payload),
            "rounds": len(doc) if isinstance(doc, list) else 1,
            "decoded_kib": round(decoded, 1),
            "ratio": round(decoded * 1024 / len(payload), 1),
            "queued_kib": round(queued, 1),
            "queued_ratio": round(queued * 1024 / len(payload), 1),
        }
    return out


def _generators(text: str) -> tuple[tuple[str, int, int], ...]:
    """``hf:0:4,objects:0:2`` -> ``(("hf", 0, 4), ("objects", 0, 2))``."""
    out = []
    for item in text.split(","):
        parts = item.split(":")
        ok = len(parts) == 3 and parts[0] in ("hf", "objects", "uhf")
        ok = ok and all(p.isdigit() for p in parts[1:]) and int(parts[1]) < int(parts[2])
        if not ok:
            raise argparse.ArgumentTypeError(
                f"generator {item!r}: want ROLE:PART:PARTS, ROLE hf|objects|uhf, PART < PARTS"
            )
        out.append((parts[0], int(parts[1]), int(parts[2])))
    return tuple(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="seconds after the warm-up")
    ap.add_argument("--warmup", type=float, default=60.0)
    ap.add_argument("--sample", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="summary plus every sample")
    ap.add_argument(
        "--generators",
        type=_generators,
        default=service_load.GENERATORS,
        help="share of the bench load, ROLE:PART:PARTS,... (default: all of it)",
    )
    ap.add_argument("--env", action="append", default=[], help="KEY=VALUE for the service")
    ap.add_argument(
        "--tracemalloc", type=int, default=0, help="frames per traceback (0: diagnostic off)"
    )
    ap.add_argument(
        "--decoded-sizes", action="store_true", help="only print what one queued job holds"
    )
    ap.add_argument(
        "--trim-probe", action="store_true", help="at the end: RSS before/after malloc_trim"
    )
    args = ap.parse_args(argv)
    if args.decoded_sizes:
        print(json.dumps(decoded_sizes(), indent=2))
        return 0
    result = run(
        duration_s=args.duration,
        warmup_s=args.warmup,
        sample_s=args.sample,
        seed=args.seed,
        generators=args.generators,
        env=dict(kv.split("=", 1) for kv in args.env),
        tracemalloc_frames=args.tracemalloc,
        trim_probe=args.trim_probe,
    )
    summary = {k: v for k, v in result.items() if k != "samples"}
    print(json.dumps(summary, indent=2, sort_keys=True))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
