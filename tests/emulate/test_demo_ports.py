"""A second ``rfidloc demo`` whose ports another process holds: refused before it starts
anything, one line naming the port and the option that moves it (fast: no service starts)."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from rfidloc.ports import free_port


@pytest.mark.parametrize("which", ["http", "zenoh"])
def test_a_demo_whose_port_is_taken_refuses_to_start(which: str) -> None:
    http, zport = free_port(), free_port()
    cmd = [sys.executable, "-m", "rfidloc.cli", "demo", "--port", str(http)]
    cmd += ["--zenoh-port", str(zport)]
    with socket.socket() as holder:  # stands for the first demo's service
        holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        holder.bind(("127.0.0.1", http if which == "http" else zport))
        holder.listen()
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    assert "is running" not in res.stdout  # never announced another instance's service
    (line,) = res.stderr.strip().splitlines()
    port, option = (http, "--port") if which == "http" else (zport, "--zenoh-port")
    assert line.startswith(f"rfidloc demo: {'HTTP' if which == 'http' else 'Zenoh'} port {port} ")
    assert line.endswith(f"choose another with {option}"), line
    assert res.stdout == ""  # nothing started, so nothing to stop or announce
