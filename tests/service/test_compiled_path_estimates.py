"""The compiled per-message path (msgspec decoding to columnar rounds and odometry structs)
gives the estimators exactly what the pydantic models give them: every estimate of the
bench load, fed both ways, is bit-identical."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from rfidloc import wire
from rfidloc.bench import service_load as sl
from rfidloc.bench.service_cpu import record_load
from rfidloc.estimation.offline import OfflineRun
from rfidloc.sites import Site


@pytest.fixture
def small_load() -> Iterator[Any]:
    """The bench site and load at a small scale (restored to the full load after)."""
    sl.set_scale(0.05)
    try:
        yield sl
    finally:
        sl.set_scale(1.0)


def _estimates(run: OfflineRun, messages: list[Any]) -> list[str]:
    """Every estimate the messages give, as text (``repr`` of each float: equal text is
    equal bits, NaN included)."""
    out = []
    for msg in messages:
        for o in run.feed(msg):
            e = o.estimate
            cov = [float(v) for v in e.cov.ravel()]
            row = (o.entity_id, e.x, e.y, e.theta, cov, e.status.value, e.quality, o.source_seq)
            out.append(repr(row))
    out += [repr((o.entity_id, o.estimate.x, o.estimate.y)) for o in run.finish()]
    return out


def test_the_compiled_path_gives_bit_identical_estimates(small_load: Any) -> None:
    site = Site.model_validate(sl.site_document(sl.make_plan(1)))
    items = record_load(1.5, 1, t_base=1000.0)
    models: list[Any] = []
    compiled: list[Any] = []
    for _, key, payload in items:
        parsed = wire.parse_key(key)
        if parsed.channel == "odom":
            models += wire.decode_odometry(payload, robot_id=parsed.entity)
            compiled += wire.decode_queued_odometry(payload, robot_id=parsed.entity)
            assert isinstance(compiled[-1], wire.QueuedOdometry)
            continue
        ref = wire.decode_reads(payload, reader_id=parsed.entity)
        fast = wire.decode_queued_reads(payload, reader_id=parsed.entity)
        assert fast == [wire.QueuedRound.of(r) for r in ref]
        models.append(ref if wire.is_batch(payload) else ref[0])
        compiled.append(fast if wire.is_batch(payload) else fast[0])
    ref_out = _estimates(OfflineRun(site, seed=3), models)
    fast_out = _estimates(OfflineRun(site, seed=3), compiled)
    kinds = {row.split("'")[1].split("/")[0][:2] for row in ref_out}
    assert {"hf", "ob", "uh"} <= kinds, kinds  # every estimator kind of the load estimated
    assert fast_out == ref_out
