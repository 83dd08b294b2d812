"""One emulator process: plays one unit's stream on its own Zenoh session, in real time.

``python -m rfidloc.emulate.unit --scenario S --unit NAME --epoch T [--speed X] ...``

A message due at simulated time ``s`` is published at wall time ``epoch + s / speed``
(stamps stay ``epoch + s``); a late process catches up without dropping anything. Every
publisher uses ``CongestionControl.BLOCK`` so bursts are not lost. Each reader holds the
liveliness token ``rfid/v1/{site}/alive/reader/{reader_id}``. With ``RFIDLOC_BUS_KEY`` or
its sources' keys (``RFIDLOC_SOURCE_KEY``) in its environment every read and odometry message
is signed with its source's key (:class:`rfidloc.busauth.InputSigner`).
SIGINT/SIGTERM stop the loop; tokens and publishers are undeclared and the session closed
in ``finally``.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
from types import FrameType
from typing import Any

import zenoh

from rfidloc import wire
from rfidloc.busauth import InputSigner
from rfidloc.emulate.options import (
    KidnapOption,
    add_kidnap_args,
    kidnap_from_args,
    load_with_kidnap,
)
from rfidloc.sim.world import stream, units
from rfidloc.zenoh_config import DEFAULT_ENDPOINT, client_config

#: Longest single sleep, so a stop request is seen quickly.
MAX_SLEEP_S = 0.05


class Stop:
    """Set by SIGINT/SIGTERM."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True


def run_unit(
    scenario_ref: str,
    unit_name: str,
    *,
    epoch: float,
    seed: int,
    speed: float,
    duration_s: float | None,
    connect: list[str],
    mode: str = "client",
    zenoh_config: str | None = None,
    stop: Stop | None = None,
    kidnap: KidnapOption | None = None,
) -> int:
    """Publish the unit's stream until it ends or ``stop`` is requested; returns messages sent."""
    scenario = load_with_kidnap(scenario_ref, kidnap)
    unit = next((u for u in units(scenario) if u.name == unit_name), None)
    if unit is None:
        raise SystemExit(f"unit {unit_name!r} is not in scenario {scenario.name!r}")
    stop = stop or Stop()
    site = scenario.site.name
    signer = InputSigner.from_env(f"emulator-{unit_name}")  # its sources' keys: signed inputs
    session = zenoh.open(client_config(connect, mode=mode, config_file=zenoh_config))
    tokens: list[Any] = []
    publishers: dict[str, Any] = {}
    sent = 0
    lag = Lag()
    try:
        for reader in unit.readers:
            tokens.append(session.liveliness().declare_token(wire.alive_reader_key(site, reader)))
        print(f"{unit.name}: connected, readers {', '.join(unit.readers)}", flush=True)
        for pub in stream(scenario, unit, seed=seed, epoch=epoch, duration_s=duration_s):
            due = epoch + pub.sim_t / speed
            while not stop.requested:
                wait = due - time.time()
                if wait <= 0:
                    break
                time.sleep(min(wait, MAX_SLEEP_S))
            if stop.requested:
                break
            publisher = publishers.get(pub.key)
            if publisher is None:
                publisher = session.declare_publisher(
                    pub.key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                publishers[pub.key] = publisher
            publisher.put(pub.payload, attachment=signer.sign(pub.key, pub.payload))
            sent += 1
            lag.add(time.time() - due)
    finally:
        print(f"{unit.name}: {sent} messages, {lag.text()}", flush=True)
        for p in publishers.values():
            _quietly(p.undeclare)
        for tok in tokens:
            _quietly(tok.undeclare)
        _quietly(session.close)
    return sent


class Lag:
    """How late messages went out against their due time (pacing diagnostics)."""

    def __init__(self) -> None:
        self.n = 0
        self.total = 0.0
        self.worst = 0.0

    def add(self, late_s: float) -> None:
        self.n += 1
        self.total += max(late_s, 0.0)
        self.worst = max(self.worst, late_s)

    def text(self) -> str:
        mean = 1000.0 * self.total / self.n if self.n else 0.0
        return f"lateness mean {mean:.1f} ms, max {1000.0 * self.worst:.0f} ms"


def _quietly(fn: Any) -> None:
    with contextlib.suppress(Exception):
        fn()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rfidloc-emulate-unit", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True)
    p.add_argument("--unit", required=True)
    p.add_argument("--epoch", type=float, required=True, help="unix time of simulated t = 0")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--connect", action="append", default=None)
    p.add_argument("--mode", default="client", choices=["client", "peer"])
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file (wins over --connect/--mode)")
    add_kidnap_args(p)
    args = p.parse_args(argv)
    stop = Stop()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    sent = run_unit(
        args.scenario,
        args.unit,
        epoch=args.epoch,
        seed=args.seed,
        speed=args.speed,
        duration_s=args.duration,
        connect=args.connect or [DEFAULT_ENDPOINT],
        mode=args.mode,
        zenoh_config=args.zenoh_config,
        stop=stop,
        kidnap=kidnap_from_args(args),
    )
    print(
        f"{args.unit}: {'stopped' if stop.requested else 'finished'}, {sent} messages", flush=True
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
