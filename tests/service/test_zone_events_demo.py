"""docs/zones.md's "warehouse demo with zones", over real processes on loopback:
``rfidloc serve --site examples/sites/warehouse-zones.yaml`` fed by ``rfidloc emulate
warehouse-demo --duration 90`` (real time). The demo's robots enter and leave a zone within
the first 90 s, each stay gives one ``entered`` and one ``exited`` (no repeats from the
border), and the CSV export lists the same events. Stops as soon as both robots have
entered and left a zone (about 80 s on a loaded 2-core host): slow."""

from __future__ import annotations

import csv
import io
import sys
import time
from collections import defaultdict
from pathlib import Path

import httpx
import pytest
from service_support import READ, Server

from rfidloc.procs import ChildProcess, wait_for
from rfidloc.sites import load_site

pytestmark = [
    pytest.mark.slow,
    pytest.mark.long,
    pytest.mark.timeout(240),
]  # 81 s: run with -m long

SITE = Path(__file__).parents[2] / "examples" / "sites" / "warehouse-zones.yaml"
ROBOTS = ("agv-a", "agv-b")


def test_the_demo_robots_enter_and_leave_a_zone_within_90_s(tmp_path: Path) -> None:
    site = load_site(SITE)
    srv = Server(db=tmp_path / "db.sqlite3", log=tmp_path / "serve.log", sites=[SITE])
    cmd = [sys.executable, "-m", "rfidloc.cli", "emulate", "warehouse-demo", "--duration", "90"]
    # --connect: the service's endpoint (the documented default is the service's default
    # port, which the test's service does not take)
    cmd += ["--connect", srv.zenoh_endpoint]
    emulate = ChildProcess(cmd, log=tmp_path / "emulate.log")
    url = f"/api/v1/sites/{site.name}/events"
    try:
        srv.start()
        t0 = time.time()
        emulate.start()
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:

            def left() -> list[dict] | None:  # type: ignore[type-arg]
                events = http.get(url).json()
                done = {e["entity"] for e in events if e["type"] == "exited"}
                return events if done >= set(ROBOTS) else None

            wait_for(left, timeout=100, interval=1.0, what="both robots leaving a zone")
            time.sleep(2.0)  # an event repeated from the border would be in by now
            events = http.get(url).json()
            rows = list(csv.DictReader(io.StringIO(http.get(url, params={"format": "csv"}).text)))
    finally:
        emulate.stop()
        srv.stop()
    assert [r["id"] for r in rows] == [e["id"] for e in events]
    zones = {z.id for z in site.zones}
    for robot in ROBOTS:
        mine = [e for e in events if e["entity"] == robot and e["zone"] in zones]
        exits = [e for e in mine if e["type"] == "exited"]
        assert exits and min(e["t"] for e in exits) - t0 < 90.0, robot
        by_zone: dict[str, list[str]] = defaultdict(list)
        for e in mine:
            if e["type"] in ("entered", "exited"):
                by_zone[e["zone"]].append(e["type"])
        for zone, kinds in by_zone.items():  # one entered and one exited per stay
            assert kinds[::2] == ["entered"] * len(kinds[::2]), (robot, zone, kinds)
            assert kinds[1::2] == ["exited"] * len(kinds[1::2]), (robot, zone, kinds)
    assert {e["zone"] for e in events if e["entity"] == "agv-a"} >= {"aisle-east"}
    assert {e["zone"] for e in events if e["entity"] == "agv-b"} >= {"shelf-west"}
