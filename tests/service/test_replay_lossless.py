"""A live ``--fast`` replay into a real ``rfidloc serve`` (real Zenoh on loopback) sheds
nothing and gives the offline poses, one for every period, even when the service would shed
work queued longer than a few milliseconds (synthetic log: made here, never real rows)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from service_support import WRITE_TOKEN, Server

from rfidloc import wire
from rfidloc.core.pathloss import RssiModel
from rfidloc.logs import LogItem
from rfidloc.replay import LiveTarget, compare_poses, plan_payloads, replay_live, replay_offline
from rfidloc.sites import Site

EPC = "30BB0000000000000000000A"
SIDE_M = 2.0
CORNERS = {1: (0.0, SIDE_M), 2: (SIDE_M, SIDE_M), 3: (SIDE_M, 0.0), 4: (0.0, 0.0)}
MODEL = RssiModel(p_r_d0_dbm=-50.0, q=2.4, sigma_db=1.5)
PERIOD_S = 0.5
PERIODS = 40
ROUNDS_PER_PERIOD = 10  # per antenna


def _boresight(port: int) -> float:
    x, y = CORNERS[port]
    return math.atan2(SIDE_M / 2 - y, SIDE_M / 2 - x)


def _site() -> Site:
    return Site.model_validate(
        {
            "v": 1,
            "name": "lossless",
            "readers": [
                {
                    "id": "r1",
                    "band": "uhf",
                    "rssi_model": MODEL.model_dump(mode="json"),
                    "antennas": [
                        {"port": p, "pose": {"x": x, "y": y, "theta": _boresight(p)}}
                        for p, (x, y) in CORNERS.items()
                    ],
                }
            ],
            "tags": [
                {"epc": EPC, "estimator": {"kind": "fixed_tag", "params": {"period_s": PERIOD_S}}}
            ],
        }
    )


def _items() -> list[LogItem]:
    """The tag moving across the square, read by each antenna every 0.05 s (RSSI falling
    with distance, noisy), a few reads of a tag the site does not know."""
    rng = np.random.default_rng(11)
    items = []
    t0 = 1_760_000_000.0
    seq = 0
    n = PERIODS * ROUNDS_PER_PERIOD
    for k in range(n):
        tx, ty = 0.3 + 1.4 * k / n, 1.0 + 0.5 * math.sin(k / 50)
        for port, (ax, ay) in CORNERS.items():
            seq += 1
            d = math.hypot(tx - ax, ty - ay)
            phi = math.atan2(ty - ay, tx - ax) - _boresight(port)
            rssi = float(MODEL.mean_rss_dbm(d, phi)) + float(rng.normal(0.0, 1.0))
            reads = [wire.TagRead(epc=EPC, rssi_dbm=round(rssi, 1))]
            if k % 97 == 0:
                reads.append(wire.TagRead(epc="30BB00000000000000000FFF", rssi_dbm=-70.0))
            rnd = wire.ReadRound(
                reader_id="r1",
                seq=seq,
                t=t0 + PERIOD_S * k / ROUNDS_PER_PERIOD + 0.001 * port,
                antenna=port,
                reads=reads,
            )
            items.append(LogItem(rnd, "log/a"))
    return items


@pytest.fixture(scope="module")
def strict_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The service shedding work queued longer than 10 ms (2 s by default), folding up to
    64 queued updates into one pose (the default)."""
    tmp = tmp_path_factory.mktemp("lossless")
    srv = Server(
        db=tmp / "db.sqlite3",
        log=tmp / "server.log",
        sites=[],
        env={"RFIDLOC_SLOT_QUEUE_AGE_S": "0.01", "RFIDLOC_MAX_BATCH": "64"},
    )
    try:
        srv.start()
        yield srv
    finally:
        srv.stop()


def test_a_live_fast_replay_sheds_nothing_and_gives_every_offline_pose(
    strict_server: Server,
) -> None:
    site = _site()
    items = _items()
    payloads = plan_payloads(items, site)
    assert len(payloads) < len(items) / 10  # the rounds go in batches
    target = LiveTarget(
        url=strict_server.url, token=WRITE_TOKEN, connect=[strict_server.zenoh_endpoint]
    )
    live, facts = replay_live(site, payloads, target, speed=None)
    offline, drops = replay_offline(site, payloads, seed=0)
    assert drops == {}
    service = facts["service"]
    assert service["rounds_accepted"] == len(items)  # every round sent was applied
    assert service["dropped"] == {}  # nothing shed (queue_full), nothing refused
    assert facts["drained"] and facts["periods_closed"]
    assert facts["poses_received"] == facts["poses_published"]
    # one pose per period, the last closed at the replay's end, as offline
    assert len(offline.poses) == PERIODS
    check = compare_poses(live, offline)
    assert check["poses_live"] == check["poses_offline"] == check["pairs"] == PERIODS
    assert check["same"], check
    # the poses follow the tag: not all alike
    xs = [p.x for p in live.poses]
    assert max(xs) - min(xs) > 0.5
