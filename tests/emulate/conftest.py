"""Fixtures for the emulator tests: processes we start are always stopped."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest

from rfidloc.procs import ChildProcess, stop_all


@pytest.fixture
def started() -> Iterator[list[subprocess.Popen[bytes]]]:
    """Append every Popen you start; they are stopped (SIGTERM, then SIGKILL) at teardown."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        yield procs
    finally:
        stop_all([ChildProcess(proc=proc) for proc in procs])
