"""``rfidloc demo`` as a real process: every robot and tag converged and every object posed
within 30 s, clean Ctrl-C."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import httpx
import pytest

from rfidloc.ports import free_port
from rfidloc.scenarios.schema import load_scenario

pytestmark = pytest.mark.slow


def _expected_entities() -> tuple[set[str], set[str]]:
    """(robots and tags, which converge; objects, which one antenna rarely pins down: their
    status is their validity set's, mostly initialising or ambiguous)."""
    site = load_scenario("warehouse-demo").site
    out = {r.id for r in site.robots if r.estimator("hf_mcl")}
    for r in site.robots:
        out |= {f"{r.id}/tags/{e}" for e in r.tracked_tags}
    return out, {o.id for o in site.objects}


def test_demo_converges_and_stops(started: list[subprocess.Popen[bytes]]) -> None:
    http, zport = free_port(), free_port()
    cmd = [sys.executable, "-m", "rfidloc.cli", "demo", "--port", str(http)]
    cmd += ["--zenoh-port", str(zport)]
    t_start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    started.append(proc)
    url = f"http://127.0.0.1:{http}/api/v1/sites/warehouse/poses"
    want, objects = _expected_entities()
    t_ready: float | None = None
    converged: set[str] = set()
    seen: dict[str, str] = {}
    while time.monotonic() - t_start < 90.0:
        assert proc.poll() is None, "rfidloc demo exited early"
        try:
            poses = httpx.get(url, timeout=2.0).json()
        except (httpx.HTTPError, ValueError):
            time.sleep(0.5)
            continue
        if t_ready is None:
            t_ready = time.monotonic()
        seen = {p["entity_id"]: p["status"] for p in poses}
        converged = {e for e, s in seen.items() if s == "converged"}
        posed = {e for e, s in seen.items() if s != "lost"}
        if (want <= converged and objects <= posed) or time.monotonic() - t_ready > 30.0:
            break
        time.sleep(0.5)
    assert t_ready is not None, "the service never answered"
    elapsed_ready = time.monotonic() - t_ready
    print(
        f"all converged {elapsed_ready:.1f} s after the service answered "
        f"({time.monotonic() - t_start:.1f} s after start)"
    )
    assert want <= converged, f"not converged within 30 s: {sorted(want - converged)} {seen}"
    assert objects <= posed, f"objects without a pose: {sorted(objects - posed)} {seen}"
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    text = out.decode(errors="replace")
    assert proc.returncode == 0, text
    assert "/api/v1/ws" in text and "/docs" in text
    assert "rfidloc demo: stopped" in text
    # the children are gone: nothing answers on the HTTP port any more
    with pytest.raises(httpx.HTTPError):
        httpx.get(url, timeout=1.0)
