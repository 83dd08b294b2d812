"""A hostile process on the bus cannot freeze a source with one forged message.

Real parts: `rfidloc serve` (the lab site) in a subprocess, our own Zenoh peer on loopback
publishing the real stream and the forgery.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import zenoh
from service_support import LAB, READ, Server, box_round, hf_round, metric

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.zenoh_config import session_config

pytestmark = pytest.mark.timeout(120)

FORGED_SEQ = 2**62


def _box_round(seq: int, t: float) -> wire.ReadRound:
    """A round of the fixed reader with seq ``seq`` (the box's tags, as service_support's)."""
    return box_round(t).model_copy(update={"seq": seq})


def test_one_forged_round_or_odometry_does_not_freeze_the_real_stream(
    bus: zenoh.Session, http: httpx.Client
) -> None:
    n_before, n_after = 10, 30

    def counts() -> dict[str, float]:
        return {
            "rounds": metric(http, "rfidloc_rounds_received_total", site="lab"),
            "odom": metric(http, "rfidloc_odometry_received_total", site="lab"),
            "reads_jump": metric(http, "rfidloc_dropped_total", channel="reads", reason="seq_jump"),
            "odom_jump": metric(http, "rfidloc_dropped_total", channel="odom", reason="seq_jump"),
            "ooo": metric(http, "rfidloc_dropped_total", reason="out_of_order"),
        }

    start = counts()
    reads_key, odom_key = wire.reads_key("lab", "fix0"), wire.odom_key("lab", "r1")
    for i in range(1, n_before + n_after + 1):
        t = time.time()
        if i == n_before + 1:  # the forgery: seq 2^62, t inside the future window
            bus.put(reads_key, wire.encode(_box_round(FORGED_SEQ, t + 4.9)))
            forged = wire.Odometry(robot_id="r1", seq=FORGED_SEQ, t=t + 4.9, dx=5, dy=5, dtheta=1)
            bus.put(odom_key, wire.encode(forged))
        bus.put(reads_key, wire.encode(_box_round(i, t)))
        real_odom = wire.Odometry(robot_id="r1", seq=i, t=t, dx=0.01, dy=0, dtheta=0)
        bus.put(odom_key, wire.encode(real_odom))
        time.sleep(0.01)
    real = n_before + n_after
    wait_for(lambda: counts()["rounds"] - start["rounds"] >= real, timeout=20)
    wait_for(lambda: counts()["odom"] - start["odom"] >= real, timeout=20)
    time.sleep(0.3)  # anything else in flight has arrived
    got = {k: v - start[k] for k, v in counts().items()}
    assert got == {"rounds": real, "odom": real, "reads_jump": 1, "odom_jump": 1, "ooo": 0}
    pose = http.get("/api/v1/sites/lab/entities/box/pose").json()
    assert pose["source_seq"] == real, "the box follows the real stream, not seq 2^62"


def test_one_flooded_key_is_rate_limited_and_the_other_readers_go_on(
    tmp_path: Path,
) -> None:
    """A publisher flooding one reader's key costs that key its rate (counted
    ``rate_limited``, dropped before decoding); another reader's rounds are all applied; a
    flood on a key no site has is dropped undecoded as ``unknown_reader``."""
    rate = 20
    srv = Server(
        db=tmp_path / "db.sqlite3",
        log=tmp_path / "server.log",
        sites=[LAB],
        env={"RFIDLOC_INGEST_KEY_RATE_PER_S": str(rate), "RFIDLOC_INGEST_KEY_MESSAGES_PER_S": "0"},
    )
    srv.start()
    session = zenoh.open(
        session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[srv.zenoh_endpoint])
    )
    try:
        wait_for(lambda: bool(list(session.info.peers_zid())))
        time.sleep(0.3)
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
            flood, n_flood, n_real = wire.reads_key("lab", "hf0"), 400, 20
            big = wire.encode([hf_round(time.time()) for _ in range(50)])  # one valid batch
            pubs = [  # BLOCK: nothing lost in the publisher's own queue
                session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                for key in (flood, wire.reads_key("lab", "ghost"), wire.reads_key("lab", "fix0"))
            ]
            time.sleep(0.3)
            start = time.monotonic()
            for i in range(n_flood):
                pubs[0].put(big)
                pubs[1].put(big)
                if i % (n_flood // n_real) == 0:
                    pubs[2].put(wire.encode(box_round(time.time())))

            def dropped(reason: str) -> float:
                return metric(http, "rfidloc_dropped_total", channel="reads", reason=reason)

            wait_for(
                lambda: (
                    metric(http, "rfidloc_payloads_received_total", channel="reads")
                    >= 2 * n_flood + n_real
                ),
                timeout=20,
            )
            # everything arrived within `elapsed`: the burst plus at most that much refill
            allowed = 2 * rate + rate * (time.monotonic() - start)
            wait_for(lambda: dropped("unknown_reader") >= n_flood, timeout=20)
            time.sleep(0.5)
            assert dropped("rate_limited") <= n_flood - 2 * rate  # the burst went through
            received = metric(http, "rfidloc_rounds_received_total", site="lab")
            # fix0's rounds (1 each) all accepted, and at most the flood's allowance
            assert n_real <= received <= n_real + 50 * (allowed + 1)
            assert dropped("rate_limited") >= n_flood - allowed - 1
    finally:
        session.close()
        srv.stop()


BUDGET = {
    "RFIDLOC_INGEST_KEY_RATE_PER_S": "100",
    "RFIDLOC_INGEST_KEY_BYTES_PER_S": str(512 * 1024),
    "RFIDLOC_INGEST_KEY_MESSAGES_PER_S": "200",
}
"""Per-key budgets sized for the lab's readers (the defaults suit the bundled scenarios)."""


FLOODER = """
import itertools, signal, sys, time, zenoh
from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config
signal.signal(signal.SIGTERM, signal.default_int_handler)
s = zenoh.open(session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[sys.argv[1]]))
pub = s.declare_publisher(sys.argv[2], congestion_control=zenoh.CongestionControl.BLOCK)
seq, n = itertools.count(), 0
print("ready", flush=True)
try:
    while True:
        pub.put(wire.encode([wire.ReadRound(reader_id="hf0", seq=next(seq), t=time.time(),
            antenna=1, reads=[wire.TagRead(epc="F1000012")]) for _ in range(50)]))
        n += 1
except KeyboardInterrupt:
    print(n, flush=True)
finally:
    s.close()
"""
"""A process flooding key argv[2] with fresh valid 50-round HF batches as fast as Zenoh
takes them, until SIGTERM; prints the payloads it sent. Its own process, so its encoding
does not slow the paced reader of the test process."""


def _flooded_phase(
    session: zenoh.Session, http: httpx.Client, endpoint: str, *, flood: bool, n_real: int = 150
) -> dict[str, float]:
    """``n_real`` rounds of lab's fixed reader, paced as a reader would publish them, while
    (``flood``) a :data:`FLOODER` process floods site lab2's hf0 key. Returns lab's applied
    rounds a second (from the first real publish until the last is applied), and the
    flood's payloads sent, rounds applied and messages rate-limited."""
    real = session.declare_publisher(
        wire.reads_key("lab", "fix0"), congestion_control=zenoh.CongestionControl.BLOCK
    )
    limited = {"channel": "reads", "reason": "rate_limited"}
    proc = None
    sent = 0
    try:
        if flood:
            proc = subprocess.Popen(
                [sys.executable, "-c", FLOODER, endpoint, wire.reads_key("lab2", "hf0")],
                stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
            wait_for(lambda: metric(http, "rfidloc_rounds_received_total", site="lab2") > 0, 20)
            time.sleep(1.0)  # the flood is under way, past its key's burst
        flood_before = metric(http, "rfidloc_rounds_received_total", site="lab2")
        limited_before = metric(http, "rfidloc_dropped_total", **limited)
        phase_start = time.monotonic()
        before = metric(http, "rfidloc_rounds_received_total", site="lab")
        for _ in range(n_real):
            real.put(wire.encode(box_round(time.time())))
            time.sleep(0.01)
        wait_for(
            lambda: metric(http, "rfidloc_rounds_received_total", site="lab") >= before + n_real,
            timeout=60,
            interval=0.02,
        )
        elapsed = time.monotonic() - phase_start
        flood_applied = metric(http, "rfidloc_rounds_received_total", site="lab2") - flood_before
        rate_limited = metric(http, "rfidloc_dropped_total", **limited) - limited_before
    finally:
        real.undeclare()
        if proc is not None:
            proc.terminate()
            out, _ = proc.communicate(timeout=20)
            sent = int(out.split()[-1]) if out.split() else 0
    return {
        "rounds_per_s": n_real / elapsed,
        "phase_s": elapsed,
        "flood_sent": sent,
        "flood_applied": flood_applied,
        "flood_rate_limited": rate_limited,
    }


def test_a_flooding_publisher_does_not_starve_another_keys_rounds(tmp_path: Path) -> None:
    """Side by side on one service: lab's reader alone, then the same while a publisher
    floods site lab2's hf0 key with valid batches. The real reader's applied rate under the
    flood stays within a factor of two of its rate alone (figures printed, quoted in
    docs/reliability.md); the flood gets no more than its key's rounds a second, the rest is
    counted rate_limited."""
    lab2 = tmp_path / "lab2.yaml"
    lab2.write_text(LAB.read_text().replace("name: lab\n", "name: lab2\n", 1))
    srv = Server(
        db=tmp_path / "db.sqlite3",
        log=tmp_path / "server.log",
        sites=[LAB, lab2],
        env={"RFIDLOC_MAX_PAYLOAD_BYTES": "200000"} | BUDGET,
    )
    srv.start()
    session = zenoh.open(
        session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[srv.zenoh_endpoint])
    )
    try:
        wait_for(lambda: bool(list(session.info.peers_zid())))
        time.sleep(0.3)
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
            alone = _flooded_phase(session, http, srv.zenoh_endpoint, flood=False)
            flooded = _flooded_phase(session, http, srv.zenoh_endpoint, flood=True)
        ratio = flooded["rounds_per_s"] / alone["rounds_per_s"]
        print(json.dumps({"flood_side_by_side": {"alone": alone, "flooded": flooded,
                                                 "ratio": round(ratio, 3)}}))  # fmt: skip
        assert flooded["flood_rate_limited"] > 0, "the flood never reached its key's limit"
        # lab2's hf0 got at most its key's burst and rate (200 rounds a second here)
        assert 0 < flooded["flood_applied"] <= 2 * 200 + 200 * (flooded["phase_s"] + 1)
        assert ratio >= 0.5, (alone, flooded)
    finally:
        session.close()
        srv.stop()
