"""The bus keeps one source's reads and odometry in the order they were published.

Real Zenoh on loopback: a publisher session alternates reads and odometry puts; the service's
bus must hand them to its sink in that order (they share one subscriber by design).
"""

from __future__ import annotations

import threading
import time

import zenoh

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.service.bus import Bus
from rfidloc.zenoh_config import session_config

N = 4000


def test_reads_and_odometry_arrive_in_publication_order() -> None:
    port = free_port()
    got: list[tuple[str, bytes]] = []
    done = threading.Event()

    def sink(channel: str, key: str, payload: bytes) -> None:
        got.append((channel, payload))
        if len(got) >= N:
            done.set()

    bus = Bus(session_config(listen=[f"tcp/127.0.0.1:{port}"]), sink, poses=lambda _k: [])
    bus.open()
    pub_session = zenoh.open(session_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        reads = pub_session.declare_publisher(
            wire.reads_key("s", "r1"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        odom = pub_session.declare_publisher(
            wire.odom_key("s", "bot"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        truth = pub_session.declare_publisher(wire.truth_key("s", "bot"))
        time.sleep(0.5)  # let the subscriber's declaration reach the publisher
        for i in range(N):
            (reads if i % 2 == 0 else odom).put(str(i).encode())
            if i % 100 == 0:
                truth.put(b"ignored")
        assert done.wait(20.0), f"only {len(got)} of {N} samples arrived"
    finally:
        pub_session.close()
        bus.close()
    assert [int(p) for _, p in got] == list(range(N))
    assert {c for c, _ in got} == {"reads", "odom"}  # truth matched the wildcard, not ingested
    assert wire.ingest_channel("rfid/v1/s/poses/bot") is None
    assert wire.ingest_channel("rfid/v1/s/odom/bot") == "odom"
