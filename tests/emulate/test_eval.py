"""A short end-to-end evaluation through the real CLI: service + emulators over Zenoh."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from rfidloc.procs import ChildProcess, descendants, pid_running, stop_all, wait_for

pytestmark = pytest.mark.slow


def test_short_end_to_end_evaluation(tmp_path: Path) -> None:
    out_json = tmp_path / "e2e.json"
    cmd = [sys.executable, "-m", "rfidloc.cli", "eval", "mi-8reader", "--duration", "12"]
    cmd += ["--json", str(out_json), "--plots", str(tmp_path / "plots")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads(out_json.read_text())
    rows = {(r["entity"], r["metric"]): r for r in doc["rows"]}
    for r in doc["rows"]:
        assert set(r) == {"scenario", "entity", "kind", "metric", "unit", "value"}
        assert r["scenario"] == "mi-8reader" and r["kind"] in ("robot", "object", "tag")
    for metric in (
        "mean_abs_x",
        "mean_abs_y",
        "mean_pos_error",
        "mean_orient_error",
        "converged_share",
        "read_to_pose_latency_p50",
        "read_to_pose_latency_p95",
        "read_to_pose_latency_p99",
    ):
        assert ("mi", metric) in rows and ("all robots", metric) in rows
    assert rows[("mi", "converged_share")]["value"] > 0.8
    assert rows[("mi", "mean_pos_error")]["value"] < 50.0  # mm: localised, not lost
    lat = [rows[("mi", f"read_to_pose_latency_p{q}")]["value"] for q in (50, 95, 99)]
    assert 0.0 < lat[0] <= lat[1] <= lat[2]
    # the network path does not degrade estimation: within 20 % of the offline library run
    cmp = {(c["entity"], c["metric"]): c for c in doc["comparison"]}
    pos = cmp[("mi", "mean_pos_error")]
    assert pos["offline"] is not None and abs(pos["rel_diff"]) <= 0.2, pos
    assert doc["facts"]["poses_received"] > 100
    plots = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert plots == ["e2e_mi-8reader_errors.png", "e2e_mi-8reader_trajectories.png"]


def _serve_has_poses(pids: set[int]) -> bool:
    """Whether the ``rfidloc serve`` among ``pids`` (its ``--port`` read from its command
    line) has published a pose of the scenario's robot."""
    for pid in pids:
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
        except OSError:
            continue
        if "serve" in argv and "--port" in argv:
            port = argv[argv.index("--port") + 1]
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/api/v1/sites/mi-8reader/poses", timeout=2)
            except httpx.HTTPError:
                return False
            return r.status_code == 200 and bool(r.json())
    return False


@pytest.mark.parametrize(
    "stop_signal",
    # SIGTERM (what docker stop and systemd send) in CI; SIGINT, the same handler, with -m long
    [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.long)],
)
def test_eval_stopped_by_a_signal_stops_its_children_and_writes_partial_results(
    tmp_path: Path, stop_signal: signal.Signals
) -> None:
    """A supervisor's SIGTERM or Ctrl-C's SIGINT once poses flow: one line, status 128 +
    signal, no orphan (serve, emulate and its unit), and the rows so far printed and written
    (marked partial, the simulated seconds reached named)."""
    out_json = tmp_path / "partial.json"
    cmd = [sys.executable, "-m", "rfidloc.cli", "eval", "mi-8reader", "--duration", "600"]
    cmd += ["--json", str(out_json)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def started() -> set[int] | None:  # rfidloc serve, rfidloc emulate, its one unit
        below = descendants(proc.pid)
        return below if len(below) >= 3 else None

    try:
        below = set(wait_for(started, 120.0, 0.2, "the service and the emulators") or ())
        wait_for(lambda: _serve_has_poses(below), 120.0, 0.5, "a pose from eval's service")
        below |= descendants(proc.pid)
        proc.send_signal(stop_signal)
        out, err = proc.communicate(timeout=60)
    finally:
        stop_all([ChildProcess(proc=proc)])
    assert proc.returncode == 128 + stop_signal, err
    assert f"rfidloc eval: stopped by {stop_signal.name} after" in err, err
    assert "partial results" in err and "Traceback" not in err + out
    assert not any(pid_running(p) for p in below)
    doc = json.loads(out_json.read_text())
    assert doc["partial"] is True and doc["duration_s"] == 600
    assert 0 < doc["facts"]["simulated_s"] < 600
    assert doc["facts"]["stopped_by"] == stop_signal.name
    rows = {(r["entity"], r["metric"]): r["value"] for r in doc["rows"]}
    assert rows[("mi", "n_poses")] > 0
    assert "offline_rows" not in doc  # no offline run after a stop
    assert "end-to-end evaluation: mi-8reader" in out
