"""``rfidloc demo``: the service and the warehouse-demo emulators, supervised until Ctrl-C.

A small supervisor (:class:`rfidloc.procs.Supervisor`): it writes the scenario's site to a
temporary directory, starts ``rfidloc serve`` on it (HTTP and Zenoh on loopback, SQLite in
the temporary directory) and ``rfidloc emulate warehouse-demo`` connected to the service's
Zenoh endpoint, prints the URLs, and on Ctrl-C/SIGTERM/SIGHUP (or when a child dies) stops
exactly the processes it started. :func:`scenario_service` and :func:`emulate_command` are
reused by ``rfidloc eval``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from rfidloc.ports import free_port, in_use
from rfidloc.procs import (
    ChildProcess,
    NotOurs,
    NotReady,
    ServeProcess,
    Stopped,
    Supervisor,
    unique_instance,
)
from rfidloc.scenarios.schema import Scenario, load_scenario, site_yaml

DEMO_SCENARIO = "warehouse-demo"
STOP_GRACE_S = 8.0
"""Seconds ``rfidloc emulate`` has to stop its units (it gives each 5 s) before a SIGKILL."""


def scenario_service(
    scenario: Scenario,
    workdir: Path,
    *,
    http_port: int | None = None,
    zenoh_port: int | None = None,
    seed: int = 0,
    accept_any_time: bool = False,
    log: Path | None = None,
    instance_prefix: str = "demo",
) -> ServeProcess:
    """``rfidloc serve`` (not started) with the scenario's site, its database in ``workdir``,
    its output in ``log`` (None: this process's); ``accept_any_time`` turns the freshness
    checks and the per-key ingest limits off (needed when emulators run faster than real
    time: they publish ``speed`` times a real reader's rate). It runs as an instance id of
    its own (:func:`rfidloc.procs.unique_instance`), so its ``wait_ready`` refuses another
    service that answers on its port."""
    site_path = workdir / f"{scenario.site.name}.site.yaml"
    site_path.write_text(site_yaml(scenario), encoding="utf-8")
    # the scenario's emulators publish truth: the dashboard draws it as ghosts
    env = {"RFIDLOC_SEED": str(seed), "RFIDLOC_WS_TRUTH": "true"}
    if accept_any_time:
        env |= {"RFIDLOC_MAX_FUTURE_S": "0", "RFIDLOC_MAX_AGE_S": "0"}
        env |= {f"RFIDLOC_INGEST_KEY_{v}_PER_S": "0" for v in ("RATE", "BYTES", "MESSAGES")}
    return ServeProcess(
        db=workdir / "rfidloc.sqlite3",
        sites=[site_path],
        env=env,
        log=log,
        http_port=http_port or free_port(),
        zenoh_port=zenoh_port or free_port(),
        instance=unique_instance(instance_prefix),
    )


def ports_taken(http_port: int, zenoh_port: int) -> str | None:
    """What to tell a person when another process holds the demo's HTTP or Zenoh port on
    127.0.0.1 (then nothing is started, and no emulator can feed another service)."""
    if in_use("127.0.0.1", http_port):
        return (
            f"HTTP port {http_port} is in use by another process (another rfidloc demo or "
            "serve?): stop it or choose another with --port"
        )
    if in_use("127.0.0.1", zenoh_port):
        return (
            f"Zenoh port {zenoh_port} is in use by another process (another rfidloc demo or "
            "serve?): stop it or choose another with --zenoh-port"
        )
    return None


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
    """Run the demo until Ctrl-C/SIGTERM/SIGHUP, the emulators finish, or a child dies."""
    scenario = load_scenario(scenario_ref)
    if (taken := ports_taken(http_port, zenoh_port)) is not None:
        print(f"rfidloc demo: {taken}", file=sys.stderr)
        return 2
    code = 0
    try:
        with (
            tempfile.TemporaryDirectory(prefix="rfidloc-demo-") as tmp,
            Supervisor() as children,
        ):
            service = scenario_service(
                scenario,
                Path(tmp),
                http_port=http_port,
                zenoh_port=zenoh_port,
                accept_any_time=speed != 1.0,
            )
            children.start(service)
            # the emulators start at once: they wait for the service's endpoint themselves
            emulators = children.start(
                ChildProcess(
                    emulate_command(
                        scenario_ref,
                        service.zenoh_endpoint,
                        speed=speed,
                        duration_s=duration_s,
                        seed=seed,
                    ),
                    grace_s=STOP_GRACE_S,
                )
            )
            service.wait_ready(timeout=120.0)
            base = service.url
            print(
                "\nrfidloc demo is running (Ctrl-C stops everything):\n"
                f"  dashboard  {base}/\n"
                f"  REST       {base}/api/v1/sites/{scenario.site.name}/poses\n"
                f"  entities   {base}/api/v1/sites/{scenario.site.name}/entities\n"
                f"  WebSocket  ws://127.0.0.1:{service.http_port}/api/v1/ws\n"
                f"  API docs   {base}/docs\n"
                f"  Zenoh      {service.zenoh_endpoint} (rfid/v1/{scenario.site.name}/poses/**)\n",
                flush=True,
            )
            while True:
                if service.poll() is not None:
                    print("rfidloc demo: the service exited", file=sys.stderr)
                    code = 1
                    break
                if (status := emulators.poll()) is not None:
                    code = status
                    break
                time.sleep(0.2)
    except Stopped:
        code = 0
    except NotOurs as exc:  # its own service did not start, or not yet: another answered
        print(f"rfidloc demo: {exc}", file=sys.stderr)
        code = 2
    except NotReady as exc:
        print(f"rfidloc demo: {exc}", file=sys.stderr)
        code = 1
    finally:
        print("rfidloc demo: stopped", flush=True)
    return code
