"""The typed client against a real service (uvicorn subprocess, SQLite, Zenoh on loopback)."""

from __future__ import annotations

import asyncio
import math
import os
import runpy
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import get_args

import pytest
import yaml
from support import YARD, ObjectFeeder, live_service

from rfidloc import wire
from rfidloc.api_models import EntityList, Health, Particles, Ready, SiteList
from rfidloc.cli import main as cli_main
from rfidloc.procs import wait_for
from rfidloc.sites import Site, load_site
from rfidloc_client import (
    ApiError,
    AsyncRfidlocClient,
    Backoff,
    PoseStream,
    RfidlocClient,
    StreamUnauthorised,
    SyncPoseStream,
)
from rfidloc_client.zenoh_poses import ZenohPoses

RFIDLOC = [sys.executable, "-m", "rfidloc.cli"]
CLEAR = "\x1b[H\x1b[2J"


def test_rest_returns_the_services_own_models(fed_service) -> None:
    with RfidlocClient(fed_service.url) as api:
        assert isinstance(api.health(), Health)
        ready = api.ready()
        assert isinstance(ready, Ready) and ready.ready and ready.sites == ["yard"]
        sites = api.sites()
        assert isinstance(sites, SiteList) and [s.name for s in sites.sites] == ["yard"]
        site = api.site("yard")
        assert isinstance(site, Site) and site == load_site(YARD)
        ents = api.entities("yard")
        assert isinstance(ents, EntityList)
        assert {e.entity_id for e in ents.entities} == {"bot", "crate", "pallet"}
        poses = api.poses("yard")
        assert poses and all(isinstance(p, wire.PoseMessage) for p in poses)
        assert {p.entity_id for p in api.poses("yard", kinds=["object"])} == {"crate", "pallet"}
        assert api.poses("yard", kinds=["robot"]) == []
        crate = api.pose("yard", "crate")
        assert crate.entity_id == "crate" and crate.status in get_args(wire.PoseStatus)
        assert crate.status != "lost" and crate.quality["n_valid"] >= 1
        assert len(crate.cov) == 3 and all(len(row) == 3 for row in crate.cov)


def test_history_json_and_csv_cover_the_same_poses(fed_service) -> None:
    with RfidlocClient(fed_service.url) as api:
        t_to = time.time()
        rows = api.history("yard", "crate", t_to=t_to, limit=50)
        assert rows and all(r.entity_id == "crate" for r in rows)
        assert [r.t_update for r in rows] == sorted(r.t_update for r in rows)
        text = api.history_csv("yard", "crate", t_to=t_to, limit=50)
        lines = text.strip().splitlines()
        assert lines[0].split(",")[:4] == ["t_update", "t", "x", "y"]
        assert len(lines) - 1 == len(rows)
        later = api.history("yard", "crate", t_from=rows[-1].t_update + 1e-6, t_to=t_to)
        assert later == []


def test_particles_and_errors(fed_service) -> None:
    with RfidlocClient(fed_service.url) as api:
        parts = api.particles("yard", "bot", max_n=50)
        assert isinstance(parts, Particles) and 0 < parts.n <= 50 and len(parts.xy) == parts.n
        with pytest.raises(ApiError) as missing:
            api.site("nowhere")
        assert missing.value.status == 404
        with pytest.raises(ApiError) as no_particles:
            api.particles("yard", "crate")
        assert no_particles.value.status == 409


def test_async_client_matches_sync(fed_service) -> None:
    async def fetch() -> tuple[Site, list[wire.PoseMessage]]:
        async with AsyncRfidlocClient(fed_service.url) as api:
            site, poses = await asyncio.gather(api.site("yard"), api.poses("yard"))
            return site, poses

    site, poses = asyncio.run(fetch())
    assert site.name == "yard"
    assert {p.entity_id for p in poses} == {"crate", "pallet"}


def test_async_stream_yields_snapshot_then_live_poses(fed_service) -> None:
    async def collect() -> list[tuple[str, list[wire.PoseMessage]]]:
        stream = PoseStream(fed_service.url, site="yard", kinds=["object"])
        got = []
        async for batch in stream.batches():
            got.append((batch.type, batch.poses))
            if len(got) >= 4:
                break
        return got

    got = asyncio.run(asyncio.wait_for(collect(), 20.0))
    assert got[0][0] == "snapshot" and {p.entity_id for p in got[0][1]} == {"crate", "pallet"}
    live = [p for kind, poses in got[1:] if kind == "poses" for p in poses]
    assert live and all(p.kind == "object" for p in live)
    assert max(p.t_update for p in live) > max(p.t_update for p in got[0][1])


def test_zenoh_helper_queries_latest_and_subscribes(fed_service) -> None:
    with ZenohPoses(connect=[fed_service.zenoh_endpoint]) as bus:
        latest = wait_for(lambda: bus.latest("yard"), 10.0, what="queryable answers")
        assert {p.entity_id for p in latest} == {"crate", "pallet"}
        assert {p.entity_id for p in bus.latest("yard", "crate")} == {"crate"}
        live = []
        for pose in bus.subscribe("yard", timeout_s=5.0):
            live.append(pose)
            if len(live) >= 4:
                break
        assert len(live) == 4 and {p.site for p in live} == {"yard"}


def _cli(capsys: pytest.CaptureFixture[str], url: str, *args: str) -> str:
    """Run the real ``rfidloc`` entry point in-process; its stdout."""
    capsys.readouterr()
    assert cli_main([*args, "--url", url]) == 0
    return capsys.readouterr().out


def test_cli_poses_sites_history(fed_service, tmp_path: Path, capsys) -> None:
    table = _cli(capsys, fed_service.url, "poses", "--site", "yard")
    lines = table.splitlines()
    assert lines[0].split()[:4] == ["site", "entity", "kind", "status"]
    assert {line.split()[1] for line in lines[2:]} == {"crate", "pallet"}

    doc = yaml.safe_load(_cli(capsys, fed_service.url, "sites", "get", "yard"))
    assert Site.model_validate(doc) == load_site(YARD)

    changed = doc | {"description": "applied by the CLI test"}
    path = tmp_path / "yard.yaml"
    path.write_text(yaml.safe_dump(changed))
    applied = _cli(capsys, fed_service.url, "sites", "apply", str(path))
    assert "site yard updated" in applied
    mcl = changed["robots"][0]["estimators"][0]["params"]
    drop = mcl["reader_height_m"] - mcl["detection_centre_depth_m"]
    disc_mm = 1000 * math.sqrt(mcl["detection_radius_m"] ** 2 - drop**2)
    assert f"  bot: HF floor disc radius {disc_mm:.1f} mm" in applied.splitlines()[1]
    assert "applied by the CLI test" in _cli(capsys, fed_service.url, "sites", "list")

    csv_text = _cli(
        capsys, fed_service.url, "history", "pallet", "--site", "yard", "--format", "csv"
    )
    rows = csv_text.strip().splitlines()
    assert rows[0].startswith("t_update,t,x,y") and len(rows) > 2


def test_cli_watch_draws_a_live_table(fed_service) -> None:
    proc = subprocess.Popen(
        [*RFIDLOC, "poses", "--watch", "--site", "yard", "--refresh", "0.2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "RFIDLOC_URL": fed_service.url},
    )
    chunks: list[str] = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(proc.stdout.readline, "")))
    reader.start()
    try:
        wait_for(lambda: "".join(chunks).count(CLEAR) >= 3, 60.0, what="three redraws")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        reader.join(5)
    assert proc.returncode == 0, err
    frames = "".join(chunks).split(CLEAR)
    assert len(frames) >= 4  # redrawn while poses came in, then the final table
    assert "crate" in frames[-1] and "pallet" in frames[-1]


def test_tokens_and_stream_reconnect(tmp_path: Path) -> None:
    """Writes need the API token; the stream survives a service restart on the same port."""
    env = {"RFIDLOC_API_TOKEN": "w-secret", "RFIDLOC_READ_TOKEN": "r-secret"}
    with live_service(tmp_path, extra_env=env) as svc:
        with RfidlocClient(svc.url) as anonymous, pytest.raises(ApiError) as denied:
            anonymous.sites()
        assert denied.value.status == 401
        with RfidlocClient(svc.url, "w-secret") as writer:
            assert writer.put_site(YARD).created is False
        with pytest.raises(StreamUnauthorised):
            next(iter(SyncPoseStream(svc.url, "wrong", backoff=Backoff(0.05, 0.1))))

        feeder = ObjectFeeder([svc.zenoh_endpoint], svc.site).start()
        states: list[str] = []
        stream = SyncPoseStream(
            svc.url, "r-secret", site="yard", backoff=Backoff(0.1, 0.5), on_state=states.append
        )
        batches = stream.batches(idle_timeout_s=15.0)
        try:
            assert next(batches).type == "snapshot"
            wait_for(lambda: next(batches).poses, 10.0, what="live poses")
            svc.proc.stop()
            svc.proc.start()  # same ports, same database
            after = wait_for(lambda: next(batches), 40.0, what="a batch after the restart")
            assert stream.connects == 2 and after.type == "snapshot"
            assert "disconnected" in states and states.count("connected") == 2
        finally:
            batches.close()
            feeder.stop()


def test_examples_run_against_the_service(
    fed_service, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The examples in clients/examples/ work as documented (run as __main__, in-process)."""
    examples = Path(__file__).parents[2] / "clients" / "examples"
    monkeypatch.setenv("RFIDLOC_URL", fed_service.url)

    def run(name: str, *args: str) -> str:
        monkeypatch.setattr(sys, "argv", [name, *args])
        capsys.readouterr()
        with pytest.raises(SystemExit) as done:
            runpy.run_path(str(examples / name), run_name="__main__")
        assert done.value.code == 0
        return capsys.readouterr().out

    assert "site yard: 2 poses" in run("rest_poses.py")
    live = run("stream_async.py", "--site", "yard", "--seconds", "3")
    assert "[connected]" in live and "snapshot crate" in live
    endpoint = fed_service.zenoh_endpoint
    bus = run("zenoh_subscriber.py", "--connect", endpoint, "--site", "yard", "--count", "3")
    assert bus.count("latest yard/") == 2 and bus.count("live   yard/") == 3
    posted = run("post_reads.py", "--site", "yard", "--reader", "gate", "--epc", "C0C0001:-45")
    assert posted.startswith("accepted 1")
