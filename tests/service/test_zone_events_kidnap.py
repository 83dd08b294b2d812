"""A kidnapped robot's events over real processes: ``rfidloc serve`` with mi-8reader's site
plus a zone where the robot is put down, off its route, ``rfidloc emulate`` of the kidnap
scenario (the robot teleported at 20 s, reliability/kidnap.py) at speed 2 over Zenoh on
loopback. The robot appears (cold fix), is lost once at the jump, appears again, enters the
landing zone and drives out of it. About 40 s: slow; the quick form is the jammed crate of
test_zone_events.py."""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

import httpx
import pytest
import yaml
from service_support import READ, Server

from rfidloc.procs import ChildProcess, wait_for
from rfidloc.reliability.kidnap import TO, kidnap_scenario, scenario_file
from rfidloc.sites import dump_site

pytestmark = pytest.mark.slow


def test_a_kidnapped_robot_is_lost_once_and_appears_again(tmp_path: Path) -> None:
    scenario = kidnap_scenario()
    robot = scenario.world.kidnaps[0].robot
    doc = yaml.safe_load(dump_site(scenario.site))
    x, y, _ = TO  # the landing zone: around where the robot is put down, off its route
    h = 0.25
    ring = [[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h], [x - h, y - h]]
    doc["zones"] = [{"id": "landing", "geometry": {"type": "Polygon", "coordinates": [ring]}}]
    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(doc))
    path = scenario_file(scenario, tmp_path)
    # the emulators run at twice real time: no freshness checks or ingest limits (as demo.py)
    env = {"RFIDLOC_MAX_FUTURE_S": "0", "RFIDLOC_MAX_AGE_S": "0", "RFIDLOC_SEED": "1"}
    env |= {f"RFIDLOC_INGEST_KEY_{v}_PER_S": "0" for v in ("RATE", "BYTES", "MESSAGES")}
    server = Server(db=tmp_path / "db.sqlite3", log=tmp_path / "serve.log", sites=[site], env=env)
    cmd = [sys.executable, "-m", "rfidloc.cli", "emulate", str(path), "--speed", "2"]
    emulate = ChildProcess(
        argv=[*cmd, "--connect", server.zenoh_endpoint],
        log=tmp_path / "emulate.log",
    )
    try:
        server.start()
        emulate.start()
        emulate.wait(timeout=scenario.duration_s / 2 + 60)
        with httpx.Client(base_url=server.url, headers=READ, timeout=10) as http:

            def events() -> list[dict]:  # type: ignore[type-arg]
                r = http.get(f"/api/v1/sites/{doc['name']}/events", params={"entity": robot})
                return r.json()  # type: ignore[no-any-return]

            wait_for(lambda: sum(e["type"] == "appeared" for e in events()) >= 2, 20.0)
            time.sleep(1.0)
            got = events()
    finally:
        emulate.stop()
        server.stop()
    types = [e["type"] for e in got]
    assert Counter(types)["lost"] == 1 and Counter(types)["appeared"] == 2, types
    lost = types.index("lost")
    assert types[0] == "appeared" and types[lost + 1 :].count("appeared") == 1, types
    zoned = [(e["type"], e["zone"]) for e in got if e["zone"]]
    assert zoned == [("entered", "landing"), ("exited", "landing")], types
    entered = next(e for e in got if e["type"] == "entered")
    assert entered["t"] > got[lost]["t"]  # never there before the jump
