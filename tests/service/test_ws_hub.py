"""The WebSocket hub holds only what some client wants while the event loop is busy."""

from __future__ import annotations

import asyncio
import threading

from rfidloc.service.api.deps import ServiceState
from rfidloc.service.api.ws import Batch, Hub, WsFilter
from rfidloc.service.metrics import Metrics
from rfidloc.service.settings import ServiceSettings


def _pose(entity: str, kind: str) -> dict[str, object]:
    return {"entity_id": entity, "kind": kind, "x": 0.0}


def test_a_busy_loop_holds_only_the_poses_some_client_wants() -> None:
    loop = asyncio.new_event_loop()
    try:
        hub = Hub(ServiceState(settings=ServiceSettings(), metrics=Metrics()), loop)
        robots: asyncio.Queue[tuple[str, Batch]] = asyncio.Queue(100)
        one_box: asyncio.Queue[tuple[str, Batch]] = asyncio.Queue(100)
        hub.clients[1] = (WsFilter(kinds={"robot"}), robots)
        hub.clients[2] = (WsFilter(site="lab", entities={"box7"}), one_box)
        poses = [_pose(f"r{i}", "robot") for i in range(10)]
        poses += [_pose(f"box{i}", "object") for i in range(90)]
        # the engine's worker threads publish while the loop is not running
        workers = [threading.Thread(target=hub.publish, args=(s, poses)) for s in ("lab", "yard")]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        held = [(site, p["entity_id"]) for site, ps in hub._pending for p in ps]
        assert sorted(held) == sorted(
            [("lab", f"r{i}") for i in range(10)]
            + [("yard", f"r{i}") for i in range(10)]
            + [("lab", "box7")]
        )
        loop.run_until_complete(asyncio.sleep(0))  # the scheduled flush runs
        assert hub._pending == []
        got_robots = [
            p["entity_id"] for _ in range(robots.qsize()) for p in robots.get_nowait()[1].poses
        ]
        assert sorted(got_robots) == sorted([f"r{i}" for i in range(10)] * 2)
        site, batch = one_box.get_nowait()
        assert (site, [p["entity_id"] for p in batch.poses]) == ("lab", ["box7"])
        assert one_box.empty()
    finally:
        loop.close()
