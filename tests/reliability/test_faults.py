"""Faults survived, with real processes: the service killed with SIGKILL mid-stream and
restarted, an emulator killed and restarted (its seq starting over), the Zenoh router
(a Python stand-in) killed and restarted, SQLite locked by another process and full.

The measured figures are printed as JSON lines (``-s``) and quoted in docs/reliability.md.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

import httpx
import yaml
from conftest import peer, site_copy

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.procs import ChildProcess, wait_for
from rfidloc.reliability.procs import WRITE, Service, emulator_unit, metric_samples, zenoh_router
from rfidloc.scenarios.schema import load_scenario
from rfidloc.sites import dump_site

SCENARIO = "warehouse-demo"
SITE = "warehouse"


def _site_file(tmp: Path) -> Path:
    path = tmp / "warehouse.yaml"
    path.write_text(dump_site(load_scenario(SCENARIO).site))
    return path


def _pose(http: httpx.Client, entity: str) -> dict[str, object] | None:
    r = http.get(f"/api/v1/sites/{SITE}/entities/{entity}/pose")
    return r.json() if r.status_code == 200 else None


def _rounds(http: httpx.Client) -> float:
    return metric_samples(http.get("/metrics").text, "rfidloc_rounds_received_total", site=SITE)


def _report(name: str, **figures: float | str) -> None:
    print(json.dumps({"fault": name, **figures}, sort_keys=True))


def _converged_after(http: httpx.Client, entity: str, since: float, timeout: float) -> float:
    """Seconds from ``since`` (monotonic) until the entity's pose says converged."""
    wait_for(lambda: (p := _pose(http, entity)) and p["status"] == "converged", timeout, 0.1)
    return time.monotonic() - since


def test_kill9_mid_stream_then_restart_loses_at_most_a_second_and_resumes_warm(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    svc = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "service.log")
    svc.sites = [_site_file(tmp_path)]
    svc.env = {"RFIDLOC_SNAPSHOT_INTERVAL_S": "1"}
    service_factory.append(svc)
    svc.start()
    epoch = time.time() + 1.0
    emu = emulator_unit(
        SCENARIO, "robot-agv-a", [svc.zenoh_endpoint], epoch=epoch, log=tmp_path / "emu.log"
    )
    try:
        with svc.client() as http:
            cold_s = _converged_after(http, "agv-a", time.monotonic(), timeout=90)
            site_before = http.get(f"/api/v1/sites/{SITE}").json()
            time.sleep(2.5)  # a few snapshots and history flushes later, mid-stream
            assert _pose(http, "agv-a") is not None
        killed_at = time.time()
        svc.kill9()
        svc.start()
        restarted = time.monotonic()
        with svc.client() as http:
            assert http.get(f"/api/v1/sites/{SITE}").json() == site_before
            hist = http.get(
                f"/api/v1/sites/{SITE}/entities/agv-a/history", params={"limit": 10_000}
            ).json()
            stored = [p["t_update"] for p in hist if p["t_update"] <= killed_at]
            gap_s = killed_at - max(stored)
            assert gap_s <= 1.0, f"history lost {gap_s:.2f} s before the kill"
            assert metric_samples(http.get("/metrics").text, "rfidloc_snapshots_restored_total") > 0
            # the emulator reconnects by itself; the resumed MCL must converge before a cold one
            first = wait_for(
                lambda: (p := _pose(http, "agv-a")) and p["t_update"] > killed_at and p, 30, 0.05
            )
            warm_s = _converged_after(http, "agv-a", restarted, timeout=90)
    finally:
        emu.stop()
    _report(
        "kill9",
        cold_converge_s=round(cold_s, 2),
        warm_converge_s=round(warm_s, 2),
        history_gap_s=round(gap_s, 3),
        first_status_after_restart=str(first["status"]),
        history_rows=len(hist),
    )
    assert warm_s < cold_s


def test_emulator_and_router_restarts_resume_ingestion_within_5_s(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh_router(router_ep, tmp_path / "router.log")
    emu: ChildProcess | None = None
    try:
        svc = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "service.log")
        svc.sites = [_site_file(tmp_path)]
        svc.zenoh_mode, svc.zenoh_connect = "client", [router_ep]
        svc.env = {"RFIDLOC_ZENOH_LISTEN": "[]"}
        service_factory.append(svc)
        svc.start()

        def start_emulator() -> ChildProcess:
            return emulator_unit(
                SCENARIO,
                "reader-dock-reader",
                [router_ep],
                epoch=time.time(),
                log=tmp_path / "emu.log",
            )

        def resumed_after(since: float, before: float) -> float:
            wait_for(lambda: _rounds(http) > before, timeout=30, interval=0.05)
            return time.monotonic() - since

        with svc.client() as http:
            emu = start_emulator()
            wait_for(lambda: _rounds(http) > 20, timeout=30)
            # 1) the emulator dies and comes back: its seq starts over at 0
            emu.kill9()
            time.sleep(1.0)
            before = _rounds(http)
            t0 = time.monotonic()
            emu = start_emulator()
            emulator_s = resumed_after(t0, before)
            text = http.get("/metrics").text
            restarts = metric_samples(text, "rfidloc_source_restarts_total", site=SITE)
            out_of_order = metric_samples(
                text, "rfidloc_dropped_total", channel="reads", reason="out_of_order"
            )
            # 2) the router dies and comes back on the same endpoint
            router.kill9()
            time.sleep(1.0)
            before = _rounds(http)
            t0 = time.monotonic()
            router = zenoh_router(router_ep, tmp_path / "router.log")
            router_s = resumed_after(t0, before)
            assert http.get("/api/v1/ready").status_code == 200
    finally:
        if emu is not None:
            emu.stop()
        router.stop()
    _report(
        "restarts",
        emulator_resume_s=round(emulator_s, 2),
        router_resume_s=round(router_s, 2),
        restarts_counted=restarts,
        out_of_order_drops=out_of_order,
    )
    assert restarts >= 1
    assert emulator_s < 5.0 and router_s < 5.0


def _feed_fixed_reader(bus: object, n: int, start_seq: int) -> int:
    reads = [wire.TagRead(epc=e, rssi_dbm=-50.0 - 3 * i) for i, e in enumerate(BOX)]
    for k in range(n):
        rnd = wire.ReadRound(
            reader_id="fix0", seq=start_seq + k, t=time.time(), antenna=1, reads=reads
        )
        bus.put(wire.reads_key("lab", "fix0"), wire.encode(rnd))  # type: ignore[attr-defined]
        time.sleep(0.002)
    return start_seq + n


BOX = ("B0B0001", "B0B0002", "B0B0003")


def _pose_lab(http: httpx.Client) -> dict[str, object] | None:
    r = http.get("/api/v1/sites/lab/entities/box/pose")
    return r.json() if r.status_code == 200 else None


def _storage_state(http: httpx.Client) -> tuple[bool, float, float]:
    ready = http.get("/api/v1/ready")
    text = http.get("/metrics").text
    return (
        bool(ready.json()["storage"]),
        metric_samples(text, "rfidloc_storage_ok"),
        metric_samples(text, "rfidloc_storage_errors_total"),
    )


def test_sqlite_locked_then_released_keeps_ingesting_and_writes_the_backlog(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    svc = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "service.log")
    svc.sites = [site_copy(tmp_path, "lab")]
    service_factory.append(svc)
    svc.start()
    bus = peer(svc.zenoh_endpoint)
    try:
        with svc.client() as http:
            seq = _feed_fixed_reader(bus, 20, 0)
            wait_for(lambda: _pose_lab(http) is not None, timeout=30)
            locker = sqlite3.connect(tmp_path / "db.sqlite3", timeout=1, isolation_level=None)
            locker.execute("BEGIN EXCLUSIVE")
            try:
                seq = _feed_fixed_reader(bus, 200, seq)
                wait_for(lambda: not _storage_state(http)[0], timeout=30)
                _, gauge, errors = _storage_state(http)
                assert gauge == 0 and errors >= 1
                assert http.get("/api/v1/ready").status_code == 200  # still serving
                seq = _feed_fixed_reader(bus, 50, seq)
                live = wait_for(
                    lambda: (
                        (r := http.get("/api/v1/sites/lab/entities/box/pose")).status_code == 200
                        and r.json()["source_seq"] == seq - 1
                        and r.json()
                    ),
                    timeout=30,
                )
                # an internal error path: a site write while the database is locked
                put = http.put(
                    "/api/v1/sites/lab2",
                    json=yaml.safe_load(site_copy(tmp_path, "lab2").read_text()),
                    headers=WRITE,
                    timeout=60,
                )
                assert put.status_code == 503 and "locked" in put.json()["detail"]
                assert "Traceback" not in put.text and 'File "' not in put.text
            finally:
                locker.execute("ROLLBACK")
                locker.close()
            wait_for(lambda: _storage_state(http)[0], timeout=30)
            hist = http.get(
                "/api/v1/sites/lab/entities/box/history", params={"limit": 10_000}
            ).json()
            seqs = {p["source_seq"] for p in hist}
            published = metric_samples(
                http.get("/metrics").text, "rfidloc_poses_published_total", site="lab"
            )
    finally:
        bus.close()
    _report(
        "sqlite_locked", put_status=str(put.status_code), history_rows=len(hist), poses=published
    )
    assert live["source_seq"] in seqs, "poses computed while locked never reached history"
    assert len(hist) == published, "every pose computed (locked or not) is in history"


def test_disk_full_is_reported_and_ingestion_goes_on_in_memory(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    limit = 3 * 1024 * 1024  # RLIMIT_FSIZE: the kernel refuses to grow any file beyond this

    svc = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "service.log", file_size_limit=limit)
    svc.sites = [site_copy(tmp_path, "lab")]
    service_factory.append(svc)
    svc.start()
    bus = peer(svc.zenoh_endpoint)
    try:
        with svc.client() as http:
            seq = 0
            deadline = time.monotonic() + 120
            while _storage_state(http)[0] and time.monotonic() < deadline:
                seq = _feed_fixed_reader(bus, 500, seq)
            ok, gauge, errors = _storage_state(http)
            assert not ok and gauge == 0 and errors >= 1
            detail = http.get("/api/v1/ready").json()["storage_error"]
            seq = _feed_fixed_reader(bus, 50, seq)
            wait_for(
                lambda: (
                    (r := http.get("/api/v1/sites/lab/entities/box/pose")).status_code == 200
                    and r.json()["source_seq"] == seq - 1
                ),
                timeout=30,
            )
            assert http.get("/api/v1/ready").status_code == 200
    finally:
        bus.close()
    assert svc.proc is not None and svc.proc.poll() is None
    _report("disk_full", storage_error=str(detail), rounds_sent=seq)
