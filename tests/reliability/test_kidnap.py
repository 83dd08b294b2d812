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
from dataclasses import asdict
from pathlib import Path

from rfidloc.reliability.kidnap import (
    AT_S,
    THRESHOLD_M,
    analyse,
    kidnap_scenario,
    live_record,
    run_offline,
)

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
