"""The CI form of the soak (``rfidloc.reliability.soak``): 20 s of the performance issue's
load after a 5 s warm-up; the 10-minute run is ``python -m rfidloc.reliability.soak``."""

from __future__ import annotations

import json

from rfidloc.reliability.soak import run


def test_short_soak_drops_nothing_after_warmup_and_stays_up() -> None:
    result = run(duration_s=20.0, warmup_s=5.0, sample_s=2.0)
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, sort_keys=True))
    assert result["alive"]
    assert result["rounds_per_s"] > 0 and result["poses_per_s"] > 0
    assert result["drops_after_warmup"] == {}
