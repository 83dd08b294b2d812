"""Ingest throughput over real Zenoh on loopback: ``python -m rfidloc.service.loadtest``.

Opens the engine and bus in-process (SQLite in a temporary folder), publishes ``--rounds``
read rounds of one site from a second Zenoh session with ``CongestionControl.BLOCK``, and
reports rounds/s from the first publish until the last estimator update, plus drops.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import zenoh

from rfidloc import wire
from rfidloc.service.bus import Bus, zenoh_config
from rfidloc.service.engine import Engine, EngineSettings
from rfidloc.service.metrics import Metrics
from rfidloc.service.storage import Store
from rfidloc.sites import load_site


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(
    site_file: Path, reader: str, antenna: int, epcs: list[str], rounds: int, rate: float = 0.0
) -> dict[str, float]:
    """Publish ``rounds`` rounds of ``reader``/``antenna`` (paced at ``rate``/s if > 0) and
    time their processing."""
    site = load_site(site_file)
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        store = Store(Path(tmp) / "db.sqlite3")
        metrics = Metrics()
        engine = Engine(EngineSettings(max_age_s=0, max_future_s=0), store, metrics)
        bus = Bus(
            zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]), engine.submit, engine.latest_matching
        )
        engine.set_publisher(bus.publish)
        pub_session = None
        try:
            bus.open()
            engine.start([site])
            pub_session = zenoh.open(
                zenoh_config(
                    listen=[f"tcp/127.0.0.1:{_free_port()}"], connect=[f"tcp/127.0.0.1:{port}"]
                )
            )
            while not list(pub_session.info.peers_zid()):
                time.sleep(0.01)
            pub = pub_session.declare_publisher(
                wire.reads_key(site.name, reader),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            payloads = [
                wire.encode(
                    wire.ReadRound(
                        reader_id=reader,
                        seq=i,
                        t=float(i),
                        antenna=antenna,
                        reads=[wire.TagRead(epc=e, rssi_dbm=-48.0 - j) for j, e in enumerate(epcs)],
                    )
                )
                for i in range(rounds)
            ]
            start = time.perf_counter()
            for i, p in enumerate(payloads):
                if rate > 0:
                    ahead = start + i / rate - time.perf_counter()
                    if ahead > 0:
                        time.sleep(ahead)
                pub.put(p)
            published = time.perf_counter() - start
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                done = sum(
                    s.value
                    for f in metrics.registry.collect()
                    if f.name == "rfidloc_estimator_updates"
                    for s in f.samples
                    if s.name.endswith("_total")
                )
                dropped = sum(
                    s.value
                    for f in metrics.registry.collect()
                    if f.name == "rfidloc_dropped"
                    for s in f.samples
                    if s.name.endswith("_total")
                )
                if done + dropped >= rounds:
                    break
                time.sleep(0.005)
            elapsed = time.perf_counter() - start
            pub.undeclare()
            return {
                "rounds": rounds,
                "updates": done,
                "dropped": dropped,
                "publish_s": published,
                "elapsed_s": elapsed,
                "rounds_per_s": done / elapsed,
                "rate": rate,
            }
        finally:
            if pub_session is not None:
                pub_session.close()
            bus.stop_ingress()
            engine.stop()
            bus.close()
            store.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", type=Path, default=Path("tests/service/data/lab.yaml"))
    ap.add_argument("--reader", default="fix0")
    ap.add_argument("--antenna", type=int, default=1)
    ap.add_argument("--epcs", default="B0B0001,B0B0002,B0B0003")
    ap.add_argument("--rounds", type=int, default=5000)
    ap.add_argument("--rate", type=float, default=0.0, help="rounds/s (0: one burst)")
    args = ap.parse_args()
    epcs = args.epcs.split(",")
    print(json.dumps(run(args.site, args.reader, args.antenna, epcs, args.rounds, args.rate)))


if __name__ == "__main__":
    main()
