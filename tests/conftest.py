"""Shared test fixtures."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture(scope="session")
def quick_reproduction(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``rfidloc reproduce all --quick --json`` run once, through the real CLI.

    Returns the parsed JSON document plus ``"_stdout"`` (the printed tables) and
    ``"_plots"`` (the plot folder). Every paper's quick-run test reads this one run.
    """
    out = tmp_path_factory.mktemp("reproduce")
    path = out / "results.json"
    plots = out / "plots"
    cmd = [
        sys.executable,
        "-m",
        "rfidloc.cli",
        "reproduce",
        "all",
        "--quick",
        "--seed",
        "1",
        "--json",
        str(path),
        "--plots",
        str(plots),
        "--markdown",
        str(out / "results.md"),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=900, env={**os.environ, "MPLBACKEND": "Agg"}
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    doc = json.loads(path.read_text())
    doc["_stdout"] = proc.stdout
    doc["_stderr"] = proc.stderr
    doc["_plots"] = plots
    doc["_markdown"] = Path(out / "results.md").read_text()
    return doc


@pytest.fixture(scope="session")
def demo_service(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """``rfidloc demo`` on free ports (the service forwarding the scenario's truth, as the
    dashboard's ghosts need), shared by the tests that act as a person in front of the demo;
    its base URL. Stopped (SIGTERM: the demo stops what it started) even when tests fail."""
    from rfidloc.ports import free_port
    from rfidloc_client.local import ChildProcess, wait_ready

    tmp = tmp_path_factory.mktemp("demo")
    port, zenoh_port = free_port(), free_port()
    argv = [sys.executable, "-m", "rfidloc.cli", "demo", "--port", str(port)]
    proc = ChildProcess(
        [*argv, "--zenoh-port", str(zenoh_port)],
        tmp / "demo.log",
        env={"RFIDLOC_WS_TRUTH": "true"},
        cwd=tmp,
        grace_s=20.0,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        proc.start()
        wait_ready(url, 120.0, proc)
        yield url
    finally:
        proc.stop()
