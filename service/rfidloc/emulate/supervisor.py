"""``rfidloc emulate``: validate a scenario, start one process per unit, stop them cleanly
(:class:`rfidloc.procs.Supervisor`)."""

from __future__ import annotations

import sys
import time

from rfidloc.emulate.options import KidnapOption, load_with_kidnap
from rfidloc.procs import ChildProcess, Stopped, Supervisor
from rfidloc.sim.world import units
from rfidloc.zenoh_config import DEFAULT_ENDPOINT, client_config

#: Seconds between starting the processes and simulated t = 0 (all units start together).
START_DELAY_S = 3.0
#: Grace period after SIGTERM before a child is killed.
STOP_GRACE_S = 5.0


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
    """Run every unit of the scenario until they finish or SIGINT/SIGTERM/SIGHUP; returns an
    exit code.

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
    try:
        with Supervisor() as children:
            names: list[str] = []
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
                children.start(ChildProcess(cmd, grace_s=STOP_GRACE_S))
                names.append(unit.name)
            target = zenoh_config or ", ".join(endpoints)
            print(
                f"rfidloc emulate {scenario.name}: {len(names)} processes "
                f"({', '.join(names)}) -> {target}; speed {speed}, seed {seed}"
                + (f"; kidnap at {kidnap.at_s:g} s to {kidnap.to}" if kidnap else ""),
                flush=True,
            )
            while True:
                states = [child.poll() for child in children.children]
                if any(s not in (None, 0) for s in states):
                    return 1
                if all(s is not None for s in states):
                    return 0
                time.sleep(0.1)
    except Stopped:  # SIGINT, SIGTERM, SIGHUP: the units were stopped
        return 0
