"""A hostile process on the bus cannot freeze a source with one forged message.

Real parts: `rfidloc serve` (the lab site) in a subprocess, our own Zenoh peer on loopback
publishing the real stream and the forgery.
"""

from __future__ import annotations

import time

import httpx
import pytest
import zenoh
from service_support import box_round, metric

from rfidloc import wire
from rfidloc.procs import wait_for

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
