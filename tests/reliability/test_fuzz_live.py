"""Fuzzed payloads over real Zenoh into a running service, interleaved with valid traffic.

Every payload is accounted for: ``rounds received + rounds dropped (by reason)`` on /metrics
equals what the payloads owe (``rfidloc.reliability.fuzz.expected_units``), the same for
odometry; valid rounds of another site interleaved with the fuzz are all applied; the
service stays up and keeps answering. CI sends ``RFIDLOC_FUZZ_PAYLOADS`` (default 1,000)
payloads; the long run sends 100,000:

    RFIDLOC_FUZZ_PAYLOADS=100000 .venv/bin/pytest -q tests/reliability/test_fuzz_live.py -s
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from pathlib import Path

import zenoh
from conftest import peer, site_copy
from hypothesis import HealthCheck, given, settings

from rfidloc import wire
from rfidloc.procs import wait_for
from rfidloc.reliability.fuzz import Fuzzed, expected_units, fuzzed_payloads
from rfidloc.reliability.procs import Service, metric_samples, metrics_by_label

MAX_PAYLOAD = 20_000
NO_KEY_LIMITS = {f"RFIDLOC_INGEST_KEY_{v}_PER_S": "0" for v in ("RATE", "BYTES", "MESSAGES")}
"""The per-key ingest limits off: a burst of payloads on one key would be rate_limited."""
PAYLOADS = int(os.environ.get("RFIDLOC_FUZZ_PAYLOADS", "1000"))
VALID_EVERY = 10
BOX = ("B0B0001", "B0B0002", "B0B0003")


def _valid_round(seq: int) -> bytes:
    reads = [wire.TagRead(epc=e, rssi_dbm=-50.0 - 3 * i) for i, e in enumerate(BOX)]
    return wire.encode(
        wire.ReadRound(reader_id="fix0", seq=seq, t=time.time(), antenna=1, reads=reads)
    )


def test_fuzzed_payloads_are_each_applied_or_counted_and_valid_traffic_goes_on(
    tmp_path: Path, service_factory: list[Service], sessions: list[zenoh.Session]
) -> None:
    svc = Service(
        db=tmp_path / "db.sqlite3",
        log=tmp_path / "service.log",
        sites=[site_copy(tmp_path, "lab"), site_copy(tmp_path, "lab-valid")],
        env={"RFIDLOC_MAX_PAYLOAD_BYTES": str(MAX_PAYLOAD), "RFIDLOC_SLOT_QUEUE_MAX": "100000"}
        | NO_KEY_LIMITS,  # decoding and counting, not rate limits, are under test here
    )
    service_factory.append(svc)
    svc.start()
    bus = peer(svc.zenoh_endpoint)
    sessions.append(bus)
    owed: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    sent = {"reads": 0, "odom": 0, "valid": 0}
    valid_key = wire.reads_key("lab-valid", "fix0")
    block = zenoh.CongestionControl.BLOCK
    started = time.monotonic()

    @settings(
        max_examples=PAYLOADS,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(fuzzed_payloads(MAX_PAYLOAD))
    def publish(f: Fuzzed) -> None:
        bus.put(f.key, f.payload, congestion_control=block)
        sent[f.channel] += 1
        owed[f.channel] += expected_units(f, {"lab", "lab-valid"}, MAX_PAYLOAD)
        kinds[f.kind] += 1
        if (sent["reads"] + sent["odom"]) % VALID_EVERY == 0:
            bus.put(valid_key, _valid_round(sent["valid"]), congestion_control=block)
            sent["valid"] += 1

    publish()
    publish_s = time.monotonic() - started
    with svc.client() as http:

        def payloads_in() -> float:
            text = http.get("/metrics").text
            return sum(
                metric_samples(
                    text, "rfidloc_payloads_received_total", channel=c, transport="zenoh"
                )
                for c in ("reads", "odom")
            )

        total = sent["reads"] + sent["odom"] + sent["valid"]
        wait_for(lambda: payloads_in() >= total, timeout=60)
        text = http.get("/metrics").text
        # the service is not stalled: a valid round sent now is applied promptly
        rounds_before = metric_samples(text, "rfidloc_rounds_received_total", site="lab-valid")
        bus.put(valid_key, _valid_round(sent["valid"]), congestion_control=block)
        sent["valid"] += 1
        wait_for(
            lambda: (
                metric_samples(
                    http.get("/metrics").text, "rfidloc_rounds_received_total", site="lab-valid"
                )
                > rounds_before
            ),
            timeout=30,
        )
        text = http.get("/metrics").text
        drops = metrics_by_label(text, "rfidloc_dropped_total", "reason", channel="reads")
        odom_drops = metrics_by_label(text, "rfidloc_dropped_total", "reason", channel="odom")
        estimator_errors = drops.pop("estimator_error", 0.0)
        rounds = metrics_by_label(text, "rfidloc_rounds_received_total", "site")
        odom_ok = metric_samples(text, "rfidloc_odometry_received_total")
        assert payloads_in() == total + 1
        assert rounds.get("lab-valid", 0.0) == sent["valid"], "valid interleaved rounds lost"
        assert rounds.get("lab", 0.0) + rounds["lab-valid"] + sum(drops.values()) == (
            owed["reads"] + sent["valid"]
        )
        assert odom_ok + sum(odom_drops.values()) == owed["odom"]
        assert estimator_errors == 0
        pose = http.get("/api/v1/sites/lab-valid/entities/box/pose")
        assert pose.status_code == 200 and pose.json()["source_seq"] == sent["valid"] - 1
        assert http.get("/api/v1/ready").status_code == 200
    assert svc.proc is not None and svc.proc.poll() is None
    assert "unexpected error" not in svc.log_text()
    report = {
        "payloads": sent["reads"] + sent["odom"],
        "valid_interleaved": sent["valid"],
        "publish_s": round(publish_s, 1),
        "rounds_accepted_lab": rounds.get("lab", 0.0),
        "odometry_accepted": odom_ok,
        "drops_reads": drops,
        "drops_odom": odom_drops,
        "kinds": dict(kinds),
    }
    print(json.dumps(report, sort_keys=True))
    (tmp_path / "fuzz_report.json").write_text(json.dumps(report, sort_keys=True))
