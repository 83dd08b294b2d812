"""`rfidloc serve` as a user runs it: empty start, sites over REST, bad site files refused."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml
from service_support import LAB, READ, WRITE, Server

from rfidloc.cli import main
from rfidloc.ports import free_port
from rfidloc.service.storage import Store


def test_serve_without_site_starts_empty_and_takes_sites_over_rest(tmp_path: Path) -> None:
    srv = Server(db=tmp_path / "db.sqlite3", log=tmp_path / "log", sites=[])
    try:
        srv.start()
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
            assert http.get("/api/v1/sites").json() == {"sites": []}
            assert http.get("/api/v1/ready").json()["sites"] == []
            doc = yaml.safe_load(LAB.read_text())
            hf_params = doc["robots"][0]["estimators"][0]["params"]
            sphere = hf_params.pop("detection_radius_m")
            for antenna in doc["readers"][1]["antennas"]:  # the former name, antennas raised
                antenna["detection_radius_m"] = sphere
                antenna["pose"]["z"] = 0.04
            del hf_params["reader_height_m"]
            r = http.put("/api/v1/sites/lab", json=doc, headers=WRITE)
            assert r.status_code == 200 and r.json()["created"] is True
            (disc,) = r.json()["floor_discs"]
            depth = hf_params["detection_centre_depth_m"]
            assert disc["robot_id"] == "r1" and disc["sphere_radius_m"] == sphere
            assert disc["radius_m"] == pytest.approx((sphere**2 - (0.04 - depth) ** 2) ** 0.5)
            notes = r.json()["notes"]
            assert [n.split(":")[0] for n in notes] == [
                f"readers[1].antennas[{k}].detection_radius_m" for k in (0, 1)
            ]
            assert [s["name"] for s in http.get("/api/v1/sites").json()["sites"]] == ["lab"]
        log = srv.log.read_text()
        assert f"http://127.0.0.1:{srv.http_port}/api/v1" in log
        assert f"tcp/127.0.0.1:{srv.zenoh_port}" in log
    finally:
        srv.stop()


def test_serve_refuses_an_invalid_site_file_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = yaml.safe_load(LAB.read_text())
    doc["objects"][0]["observed_by"]["reader"] = "ghost"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    args = ["serve", "--site", str(bad), "--port", str(free_port())]
    assert main([*args, "--db", str(tmp_path / "db.sqlite3")]) == 2
    assert "objects[0].observed_by.reader" in capsys.readouterr().err
    assert not (tmp_path / "db.sqlite3").exists()  # nothing was opened


@pytest.mark.parametrize("verb", ["serve", "openapi"])
def test_verbs_are_listed_in_help(verb: str) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert verb in out.stdout


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_serve_stops_cleanly_on_a_signal_with_one_line_and_status_0(
    tmp_path: Path, stop_signal: signal.Signals
) -> None:
    """A supervisor's SIGTERM, Ctrl-C's SIGINT or a closed terminal's SIGHUP: the lifespan
    shuts down (final snapshots written), one line says so, no traceback, exit status 0."""
    srv = Server(db=tmp_path / "db.sqlite3", log=tmp_path / "log", sites=[LAB])
    try:
        srv.start()
        store = Store(srv.db)
        try:
            assert store.snapshots("lab") == {}  # RFIDLOC_SNAPSHOT_INTERVAL_S=0: only at stop
            assert srv.proc is not None
            srv.proc.send_signal(stop_signal)
            assert srv.proc.wait(timeout=30) == 0, srv.log.read_text()
            assert len(store.snapshots("lab")) == 3  # r1's MCL and tag tracker, the box
        finally:
            store.close()
        log = srv.log.read_text()
        assert "Traceback" not in log, log
        assert log.count("rfidloc serve: stopped") == 1
        assert log.rstrip().endswith(f"rfidloc serve: stopped by {stop_signal.name}"), log
        assert "r1: HF floor disc radius" in log  # what validation derived from the site
    finally:
        srv.stop()


@pytest.mark.parametrize("which", ["http", "zenoh", "zenoh-config"])
def test_serve_with_a_port_taken_says_which_and_what_changes_it(tmp_path: Path, which: str) -> None:
    """Another process holds the HTTP port or the Zenoh listen port: one line naming the port
    and the flag or setting that moves it, no traceback, exit status 2, nothing opened."""
    import json
    import os
    import socket

    http, zport = free_port(), free_port()
    held = http if which == "http" else zport
    endpoint = f"tcp/127.0.0.1:{zport}"
    env = {**os.environ, "RFIDLOC_ZENOH_LISTEN": json.dumps([endpoint])}
    cmd = [sys.executable, "-m", "rfidloc.cli", "serve", "--port", str(http)]
    cmd += ["--db", str(tmp_path / "db.sqlite3")]
    if which == "zenoh-config":
        conf = tmp_path / "zenoh.json5"
        conf.write_text(
            json.dumps(
                {
                    "mode": "peer",
                    "listen": {"endpoints": [endpoint]},
                    "scouting": {"multicast": {"enabled": False}},
                }
            )
        )
        cmd += ["--zenoh-config", str(conf)]
        del env["RFIDLOC_ZENOH_LISTEN"]
    with socket.socket() as holder:
        holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        holder.bind(("127.0.0.1", held))
        holder.listen()
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    hint = {
        "http": f"HTTP port 127.0.0.1:{http} is in use by another process: choose another "
        "with --port (or RFIDLOC_PORT)",
        "zenoh": f"Zenoh port {endpoint} is in use by another process: choose another with "
        "RFIDLOC_ZENOH_LISTEN",
        "zenoh-config": f"Zenoh port {endpoint} is in use by another process: choose another "
        f"with listen/endpoints in {tmp_path / 'zenoh.json5'}",
    }[which]
    assert lines[0].startswith(f"rfidloc serve: {hint}"), lines[0]
    assert not (tmp_path / "db.sqlite3").exists()  # refused before anything opened
