"""``rfidloc demo``: the service and the warehouse-demo emulators, supervised until Ctrl-C.

A small supervisor: it writes the scenario's site to a temporary directory, starts
``rfidloc serve`` on it (HTTP and Zenoh on loopback, SQLite in the temporary directory) and
``rfidloc emulate warehouse-demo`` connected to the service's Zenoh endpoint, prints the
URLs, and on Ctrl-C/SIGTERM (or when a child dies) stops exactly the processes it started.
:func:`start_service` and :func:`wait_ready` are reused by ``rfidloc eval``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import httpx

from rfidloc.ports import free_port
from rfidloc.scenarios.schema import Scenario, load_scenario, site_yaml

DEMO_SCENARIO = "warehouse-demo"
STOP_GRACE_S = 8.0


@dataclass
class ServiceProcess:
    """A running ``rfidloc serve`` child."""

    proc: subprocess.Popen[bytes]
    http_port: int
    zenoh_endpoint: str
    site: str

    @property
    def base_url(self) -> str:
        """``http://127.0.0.1:{port}``."""
        return f"http://127.0.0.1:{self.http_port}"


def start_service(
    scenario: Scenario,
    workdir: Path,
    *,
    http_port: int | None = None,
    zenoh_port: int | None = None,
    seed: int = 0,
    accept_any_time: bool = False,
    quiet: bool = False,
) -> ServiceProcess:
    """Start ``rfidloc serve`` with the scenario's site; ``accept_any_time`` turns the
    freshness checks off (needed when emulators run faster than real time)."""
    site_path = workdir / f"{scenario.site.name}.site.yaml"
    site_path.write_text(site_yaml(scenario), encoding="utf-8")
    http_port = http_port or free_port()
    zenoh_port = zenoh_port or free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    env = dict(os.environ)
    env.update(
        {
            "RFIDLOC_ZENOH_LISTEN": json.dumps([endpoint]),
            "RFIDLOC_ZENOH_MODE": "peer",
            "RFIDLOC_SEED": str(seed),
        }
    )
    if accept_any_time:
        env["RFIDLOC_MAX_FUTURE_S"] = "0"
        env["RFIDLOC_MAX_AGE_S"] = "0"
    cmd = [sys.executable, "-m", "rfidloc.cli", "serve", "--site", str(site_path)]
    cmd += ["--port", str(http_port), "--db", str(workdir / "rfidloc.sqlite3")]
    out = subprocess.DEVNULL if quiet else None
    proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=out, start_new_session=True)
    return ServiceProcess(proc, http_port, endpoint, scenario.site.name)


def wait_ready(service: ServiceProcess, timeout_s: float = 60.0) -> None:
    """Poll ``/api/v1/ready`` until the engine and Zenoh are up; raise if the child died."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if service.proc.poll() is not None:
            raise RuntimeError(f"rfidloc serve exited with {service.proc.returncode}")
        try:
            r = httpx.get(f"{service.base_url}/api/v1/ready", timeout=1.0)
            if r.status_code == 200 and r.json().get("ready"):
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise TimeoutError("rfidloc serve did not become ready")


def stop_process(proc: subprocess.Popen[bytes], grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM one child we started, then SIGKILL it after ``grace_s``."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def emulate_command(
    scenario_ref: str,
    endpoint: str,
    *,
    speed: float = 1.0,
    duration_s: float | None = None,
    seed: int = 1,
    epoch: float | None = None,
) -> list[str]:
    """The ``rfidloc emulate`` command line connected to ``endpoint``."""
    cmd = [sys.executable, "-m", "rfidloc.cli", "emulate", scenario_ref, "--connect", endpoint]
    cmd += ["--speed", repr(speed), "--seed", str(seed)]
    if duration_s is not None:
        cmd += ["--duration", repr(duration_s)]
    if epoch is not None:
        cmd += ["--epoch", repr(epoch)]
    return cmd


def run_demo(
    scenario_ref: str = DEMO_SCENARIO,
    *,
    http_port: int = 8000,
    zenoh_port: int = 7447,
    seed: int = 1,
    speed: float = 1.0,
    duration_s: float | None = None,
) -> int:
    """Run the demo until Ctrl-C/SIGTERM, the emulators finish, or a child dies."""
    scenario = load_scenario(scenario_ref)
    stopping = {"flag": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stopping["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs: list[subprocess.Popen[bytes]] = []
    with tempfile.TemporaryDirectory(prefix="rfidloc-demo-") as tmp:
        try:
            service = start_service(
                scenario,
                Path(tmp),
                http_port=http_port,
                zenoh_port=zenoh_port,
                accept_any_time=speed != 1.0,
            )
            procs.append(service.proc)
            # the emulators start at once: they wait for the service's endpoint themselves
            emu = subprocess.Popen(
                emulate_command(
                    scenario_ref,
                    service.zenoh_endpoint,
                    speed=speed,
                    duration_s=duration_s,
                    seed=seed,
                ),
                start_new_session=True,
            )
            procs.append(emu)
            wait_ready(service, timeout_s=120.0)
            base = service.base_url
            print(
                "\nrfidloc demo is running (Ctrl-C stops everything):\n"
                f"  dashboard  {base}/\n"
                f"  REST       {base}/api/v1/sites/{scenario.site.name}/poses\n"
                f"  entities   {base}/api/v1/sites/{scenario.site.name}/entities\n"
                f"  WebSocket  ws://127.0.0.1:{http_port}/api/v1/ws\n"
                f"  API docs   {base}/docs\n"
                f"  Zenoh      {service.zenoh_endpoint} (rfid/v1/{scenario.site.name}/poses/**)\n",
                flush=True,
            )
            code = 0
            while not stopping["flag"]:
                if service.proc.poll() is not None:
                    print("rfidloc demo: the service exited", file=sys.stderr)
                    code = 1
                    break
                if emu.poll() is not None:
                    code = emu.returncode
                    break
                time.sleep(0.2)
            return code
        finally:
            for proc in reversed(procs):
                stop_process(proc)
            for s, h in old.items():
                signal.signal(s, h)
            print("rfidloc demo: stopped", flush=True)
