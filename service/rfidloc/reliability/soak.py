"""Soak: the service under the performance issue's load for a long time.

``python -m rfidloc.reliability.soak --duration 600 [--warmup 60] [--json out.json]``

Reuses the load of ``rfidloc.bench.service_load`` (its generated warehouse site of 1,060
entities and its five generator processes: 50 HF-MCL robots, 900 objects on 30 fixed
readers, 10 UHF robots, all paced in real time with ``CongestionControl.BLOCK``) against one
``rfidloc serve`` process (tokens on, SQLite on disk, snapshots every 30 s). Every
``--sample`` seconds it records the service's RSS (``/proc``) and the drop counters of
``/metrics``. It reports the RSS growth from the end of the warm-up to the end, and every
drop counted after the warm-up (by channel and reason).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from prometheus_client.parser import text_string_to_metric_families

from rfidloc.bench import service_load
from rfidloc.reliability.procs import READ, Service, rss_kib, stop_process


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


def run(
    *, duration_s: float, warmup_s: float, sample_s: float = 5.0, seed: int = 1
) -> dict[str, Any]:
    """Run the soak; returns the figures (RSS series, growth, drops after warm-up)."""
    with tempfile.TemporaryDirectory(prefix="rfidloc-soak-") as tmp_s:
        tmp = Path(tmp_s)
        site_file = tmp / "bench-site.json"
        site_file.write_text(json.dumps(service_load.site_document(service_load.make_plan(seed))))
        svc = Service(db=tmp / "db.sqlite3", log=tmp / "service.log", sites=[site_file])
        svc.env = {"RFIDLOC_SNAPSHOT_INTERVAL_S": "30"}
        gens: list[subprocess.Popen[bytes]] = []
        try:
            svc.start(timeout=240)
            assert svc.proc is not None
            total = warmup_s + duration_s
            outs = []
            for role, part, parts in service_load.GENERATORS:
                out = tmp / f"gen-{role}-{part}.json"
                outs.append(out)
                cmd = [sys.executable, "-m", "rfidloc.bench.service_load", "gen", "--role", role]
                cmd += ["--part", str(part), "--parts", str(parts), "--seed", str(seed)]
                cmd += ["--connect", svc.zenoh_endpoint, "--url", svc.url]
                cmd += ["--duration", str(total), "--out", str(out)]
                with (tmp / f"gen-{role}-{part}.log").open("ab") as log:
                    gens.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT))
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
            with httpx.Client(base_url=svc.url, headers=READ, timeout=30) as http:
                while True:
                    elapsed = time.monotonic() - t0
                    text = http.get("/metrics").text
                    samples.append(
                        {
                            "t_s": round(elapsed, 1),
                            "rss_kib": rss_kib(svc.proc.pid),
                            "drops": _drops(text),
                            "rounds": _counter(text, "rfidloc_rounds_received_total"),
                            "poses": _counter(text, "rfidloc_poses_published_total"),
                        }
                    )
                    if elapsed >= total or svc.proc.poll() is not None:
                        break
                    time.sleep(min(sample_s, max(0.1, total - elapsed)))
            alive = svc.proc.poll() is None
        finally:
            for g in gens:
                stop_process(g)
            svc.stop()
    warm = next(s for s in samples if s["t_s"] >= warmup_s)
    end = samples[-1]
    after = {
        k: v - warm["drops"].get(k, 0.0)
        for k, v in end["drops"].items()
        if v - warm["drops"].get(k, 0.0) > 0
    }
    span = max(1e-9, end["t_s"] - warm["t_s"])
    return {
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "alive": alive,
        "rss_warm_mib": round(warm["rss_kib"] / 1024, 1),
        "rss_end_mib": round(end["rss_kib"] / 1024, 1),
        "rss_max_mib": round(max(s["rss_kib"] for s in samples) / 1024, 1),
        "rss_growth_pct": round(100.0 * (end["rss_kib"] / warm["rss_kib"] - 1.0), 2),
        "drops_after_warmup": after,
        "drops_during_warmup": warm["drops"],
        "rounds_per_s": round((end["rounds"] - warm["rounds"]) / span, 1),
        "poses_per_s": round((end["poses"] - warm["poses"]) / span, 1),
        "samples": samples,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="seconds after the warm-up")
    ap.add_argument("--warmup", type=float, default=60.0)
    ap.add_argument("--sample", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    result = run(
        duration_s=args.duration, warmup_s=args.warmup, sample_s=args.sample, seed=args.seed
    )
    summary = {k: v for k, v in result.items() if k != "samples"}
    print(json.dumps(summary, indent=2, sort_keys=True))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
