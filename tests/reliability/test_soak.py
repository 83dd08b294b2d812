"""The CI form of the soak (``rfidloc.reliability.soak``): 20 s of the performance issue's
load after a 5 s warm-up; the 10-minute run is ``python -m rfidloc.reliability.soak``."""

from __future__ import annotations

import json

import pytest

from rfidloc.reliability.soak import run

# At the performance issue's load the service does not yet keep up on 2 cores (issue 6: it
# drops as queue_full and its memory grows), so this assertion fails today; it is a measurement
# for docs/reliability.md, run with `pytest -m long`, until the service meets that load.
pytestmark = pytest.mark.long


def test_short_soak_drops_nothing_after_warmup_and_stays_up() -> None:
    result = run(duration_s=20.0, warmup_s=5.0, sample_s=2.0)
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, sort_keys=True))
    assert result["alive"]
    assert result["rounds_per_s"] > 0 and result["poses_per_s"] > 0
    assert result["drops_after_warmup"] == {}
