"""The soak (``rfidloc.reliability.soak``) and its memory diagnostic.

The CI form of the soak is 20 s of the performance issue's load after a 5 s warm-up; the
10-minute run is ``python -m rfidloc.reliability.soak``.
"""

from __future__ import annotations

import argparse
import json
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from rfidloc.procs import wait_for
from rfidloc.reliability.procs import Service
from rfidloc.reliability.soak import _generators, _slope_mib_per_min, decoded_sizes, run

LAB = Path(__file__).parent / "data" / "lab.yaml"  # as conftest.LAB (not imported: module clash)


# At the performance issue's load the service does not yet keep up on 2 cores (issue 6: it
# drops as queue_full and its memory grows with the per-entity backlog), so this assertion
# fails today; it is a measurement for docs/reliability.md, run with `pytest -m long`.
@pytest.mark.long
def test_short_soak_drops_nothing_after_warmup_and_stays_up() -> None:
    result = run(duration_s=20.0, warmup_s=5.0, sample_s=2.0)
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, sort_keys=True))
    assert result["alive"]
    assert result["rounds_per_s"] > 0 and result["poses_per_s"] > 0
    assert result["drops_after_warmup"] == {}


@pytest.mark.long
def test_a_sustainable_share_of_the_load_holds_its_memory() -> None:
    """A leak shows where there is no backlog: at a share of the load the service keeps up
    with (2 HF robots, 3 fixed readers), RSS after the warm-up (which covers the first
    estimator snapshots) stays within the issue's 10 % and nothing is dropped."""
    result = run(
        duration_s=90.0, warmup_s=60.0, sample_s=5.0, generators=_generators("hf:0:25,objects:0:10")
    )
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, sort_keys=True))
    assert result["alive"]
    assert result["drops_after_warmup"] == {}
    assert result["rss_growth_pct"] <= 10.0


def _lines(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_memtrace_starts_on_sigusr1_then_dumps_growth(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    trace = tmp_path / "memtrace.jsonl"
    svc = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "svc.log", sites=[LAB])
    svc.env = {"RFIDLOC_TRACEMALLOC_PATH": str(trace), "RFIDLOC_TRACEMALLOC_FRAMES": "4"}
    service_factory.append(svc)
    svc.start()
    assert svc.proc is not None
    assert not trace.exists()  # armed, not tracing, until the first signal
    svc.proc.send_signal(signal.SIGUSR1)
    wait_for(lambda: len(_lines(trace)) == 1, timeout=30)
    with svc.client() as http:  # some work between the two dumps
        for _ in range(20):
            assert http.get("/api/v1/sites").status_code == 200
    time.sleep(0.2)
    svc.proc.send_signal(signal.SIGUSR1)
    wait_for(lambda: len(_lines(trace)) == 2, timeout=30)
    first, second = _lines(trace)
    assert first["started"] is True and first["top"] == []
    assert 0 < first["rss_after_malloc_trim_kib"] <= first["rss_kib"] * 1.05  # glibc here
    assert second["n"] == 2 and second["traced_kib"] > 0
    assert second["rss_kib"] > second["traced_kib"]
    assert second["top"], "no traceback in the growth dump"
    top = second["top"][0]
    assert top["traceback"] and all(":" in frame for frame in top["traceback"])
    assert top["size_diff_kib"] >= second["top"][-1]["size_diff_kib"]
    assert svc.proc.poll() is None  # the signal did not kill it
    assert svc.stop() in (0, -signal.SIGTERM)  # uvicorn re-raises SIGTERM after shutdown


def test_soak_generator_shares_parse_and_refuse_nonsense() -> None:
    assert _generators("hf:0:25,objects:0:10") == (("hf", 0, 25), ("objects", 0, 10))
    for bad in ("hf:2:2", "robots:0:1", "hf:0", "hf:x:2"):
        with pytest.raises(argparse.ArgumentTypeError, match="ROLE:PART:PARTS"):
            _generators(bad)


def test_rss_slope_is_mib_per_minute() -> None:
    samples = [{"t_s": t, "rss_kib": 1024 * (100 + t / 60)} for t in (0.0, 30.0, 60.0, 90.0)]
    assert _slope_mib_per_min(samples) == pytest.approx(1.0)
    assert _slope_mib_per_min(samples[:1]) == 0.0


def test_decoded_sizes_name_what_one_queued_job_holds() -> None:
    sizes = decoded_sizes(n=20)
    assert {k: v["rounds"] for k, v in sizes.items()} == {
        "hf_round": 1,
        "objects_batch": 4,
        "uhf_sweep": 54,
    }
    for v in sizes.values():  # decoded rounds are far larger than their JSON
        assert v["decoded_kib"] * 1024 > 2 * v["payload_bytes"]
        # and what the engine queues is at least 3x smaller than the decoded models
        assert v["queued_kib"] * 3 < v["decoded_kib"]
