"""The kidnapped robot with real processes: ``rfidloc serve`` on free ports and ``rfidloc
emulate`` for mi-8reader's HF-MCL robot, teleported at 20 s (``world.kidnaps``), poses and
truth read back over Zenoh on loopback.

The figures are printed as a JSON line (``-s``); docs/reliability.md quotes the repeated
measurement (``python -m rfidloc.reliability.kidnap``).
"""

from __future__ import annotations

import itertools
import json
import math
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

import zenoh

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.procs import ChildProcess
from rfidloc.reliability.kidnap import (
    AT_S,
    THRESHOLD_M,
    analyse,
    kidnap_scenario,
    live_record,
    run_offline,
)
from rfidloc.scenarios.schema import load_scenario, with_kidnap
from rfidloc.sim.world import stream, units
from rfidloc.zenoh_config import session_config

SPEED = 2.0
SEED = 1


def test_a_kidnapped_robot_says_lost_then_converges_again_near_the_new_truth(
    tmp_path: Path,
) -> None:
    scenario = kidnap_scenario()
    robot = scenario.world.kidnaps[0].robot
    rec, epoch = live_record(scenario, SEED, speed=SPEED, workdir=tmp_path)
    live = analyse(rec, scenario, epoch=epoch, mode="live", seed=SEED)
    offline = run_offline(scenario, SEED)
    print(json.dumps({"kidnap": asdict(live), "offline": asdict(offline)}))

    # the emulator published the jump in the truth (more than 1 m within one 50 ms step)
    truth = rec.truth[robot]
    jumps = [
        (b[0] - epoch, math.hypot(b[1] - a[1], b[2] - a[2])) for a, b in itertools.pairwise(truth)
    ]
    big = [t for t, d in jumps if d > 1.0]
    assert big and abs(big[0] - AT_S) < 1e-3, big

    # the filter had converged (cold start) and was as accurate as the threshold assumes
    assert live.cold_s is not None and live.cold_s < AT_S
    assert live.normal_p99_error_m < THRESHOLD_M
    # after the jump it said lost, then settled near the new truth within the run
    assert live.lost_s is not None, "no pose said lost after the kidnap"
    assert live.reconverged_s is not None, "never converged again near the new truth"
    assert live.lost_s <= live.reconverged_s
    assert AT_S + live.reconverged_s < scenario.duration_s
    # generous ratio against the cold start of the same run (both are a few sampling periods)
    assert live.reconverged_s <= 10.0 * max(live.cold_s, scenario.robot_truth(robot).step_s)
    statuses = [p.status for p in rec.poses if p.entity == robot and p.t - epoch >= AT_S]
    assert statuses[-1] == "converged"


def test_the_emulate_flags_publish_a_kidnap_whose_odometry_shows_no_jump(
    tmp_path: Path, sessions: list[zenoh.Session]
) -> None:
    """``rfidloc emulate --kidnap-at/--kidnap-to`` over real Zenoh: what the unit process
    publishes is byte-for-byte the kidnapped world's truth and the plain world's odometry."""
    at_s, to, seconds = 2.0, (1.23, 1.29, 0.0), 4.0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(session_config(listen=[endpoint], connect=[]))
    sessions.append(session)
    got: dict[str, list[bytes]] = {"odom": [], "truth": []}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        channel = "odom" if "/odom/" in str(sample.key_expr) else "truth"
        with lock:
            got[channel].append(sample.payload.to_bytes())

    subs = [
        session.declare_subscriber(f"{wire.PREFIX}/mi-8reader/{part}/mi", on_sample)
        for part in ("odom", "truth")
    ]
    epoch = time.time() + 5.0  # the unit process is up and connected before t = 0
    cmd = [sys.executable, "-m", "rfidloc.cli", "emulate", "mi-8reader", "--connect", endpoint]
    cmd += ["--speed", "2", "--duration", repr(seconds), "--epoch", repr(epoch)]
    cmd += ["--kidnap-at", repr(at_s), "--kidnap-to", ",".join(map(repr, to))]
    emu = ChildProcess(cmd, tmp_path / "emulate.log").start()
    try:
        assert emu.wait(timeout=60) == 0, emu.output()
    finally:
        emu.stop()
        for s in subs:
            s.undeclare()
    plain = load_scenario("mi-8reader")
    kidnapped = with_kidnap(plain, at_s=at_s, to=to)

    def expected(scenario: object, channel: str) -> list[bytes]:
        unit = units(scenario)[0]  # type: ignore[arg-type]
        pubs = stream(scenario, unit, seed=1, epoch=epoch, duration_s=seconds)  # type: ignore[arg-type]
        return [p.payload for p in pubs if p.channel == channel]

    assert got["odom"] == expected(plain, "odom")
    assert got["truth"] == expected(kidnapped, "truth")
    assert got["truth"] != expected(plain, "truth")
