"""``rfidloc emulate``: validate a scenario, start one process per unit, stop them cleanly."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from types import FrameType

from rfidloc.emulate.options import KidnapOption, load_with_kidnap
from rfidloc.sim.world import units
from rfidloc.zenoh_config import DEFAULT_ENDPOINT, client_config

#: Seconds between starting the processes and simulated t = 0 (all units start together).
START_DELAY_S = 3.0
#: Grace period after SIGTERM before a child is killed.
STOP_GRACE_S = 5.0


@dataclass
class Children:
    """Processes this supervisor started (and only those)."""

    procs: list[tuple[str, subprocess.Popen[bytes]]] = field(default_factory=list)

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        """SIGTERM every live child, wait, then SIGKILL the ones still running."""
        for _, proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for _, proc in self.procs:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def unit_command(
    scenario_ref: str,
    unit: str,
    *,
    epoch: float,
    seed: int,
    speed: float,
    duration_s: float | None,
    connect: list[str],
    zenoh_config: str | None = None,
    kidnap: KidnapOption | None = None,
) -> list[str]:
    """The command line of one emulator process."""
    cmd = [sys.executable, "-m", "rfidloc.emulate.unit", "--scenario", scenario_ref]
    cmd += ["--unit", unit, "--epoch", repr(epoch), "--seed", str(seed), "--speed", repr(speed)]
    if duration_s is not None:
        cmd += ["--duration", repr(duration_s)]
    for ep in connect:
        cmd += ["--connect", ep]
    if zenoh_config is not None:
        cmd += ["--zenoh-config", zenoh_config]
    if kidnap is not None:
        cmd += kidnap.argv()
    return cmd


def emulate(
    scenario_ref: str,
    *,
    speed: float = 1.0,
    duration_s: float | None = None,
    seed: int = 1,
    connect: list[str] | None = None,
    epoch: float | None = None,
    zenoh_config: str | None = None,
    kidnap: KidnapOption | None = None,
) -> int:
    """Run every unit of the scenario until they finish or SIGINT/SIGTERM; returns an exit code.

    ``zenoh_config``: a Zenoh JSON5 file every unit opens its session with (TLS, user and
    password), instead of ``connect``. ``kidnap`` (``--kidnap-at/--kidnap-to``) is validated
    here and passed on to every unit."""
    scenario = load_with_kidnap(scenario_ref, kidnap)  # validated before anything starts
    if speed <= 0:
        raise ValueError("--speed must be positive")
    endpoints = connect or [DEFAULT_ENDPOINT]
    if zenoh_config is not None:
        client_config(endpoints, config_file=zenoh_config)  # a bad file fails here, once
    start = time.time() + START_DELAY_S if epoch is None else epoch
    children = Children()
    stopping = {"flag": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stopping["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for unit in units(scenario):
            cmd = unit_command(
                scenario_ref,
                unit.name,
                epoch=start,
                seed=seed,
                speed=speed,
                duration_s=duration_s,
                connect=endpoints,
                zenoh_config=zenoh_config,
                kidnap=kidnap,
            )
            children.procs.append((unit.name, subprocess.Popen(cmd)))
        target = zenoh_config or ", ".join(endpoints)
        print(
            f"rfidloc emulate {scenario.name}: {len(children.procs)} processes "
            f"({', '.join(n for n, _ in children.procs)}) -> {target}; "
            f"speed {speed}, seed {seed}"
            + (f"; kidnap at {kidnap.at_s:g} s to {kidnap.to}" if kidnap else ""),
            flush=True,
        )
        code = 0
        while not stopping["flag"]:
            states = [p.poll() for _, p in children.procs]
            if any(s not in (None, 0) for s in states):
                code = 1
                break
            if all(s is not None for s in states):
                break
            time.sleep(0.1)
        return code
    finally:
        children.stop()
        for s, h in old.items():
            signal.signal(s, h)
