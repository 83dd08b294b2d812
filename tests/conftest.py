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
