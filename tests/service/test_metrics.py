"""The metrics' batched observations give what one call per observation gives."""

from __future__ import annotations

from rfidloc.service.metrics import Metrics


def _samples(metrics: Metrics) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for f in metrics.registry.collect()
        for s in f.samples
        if not s.name.endswith("_created")
    }


def test_batched_observations_are_the_single_calls_counts_and_sums() -> None:
    """``observe_many`` and ``inc_many`` give the buckets, counts, sums and counter values of
    ``observe`` and ``inc`` called once each (amounts on the bounds, between them and past
    the last)."""
    amounts = [2.0**-14, 1e-4, 2.0**-12, 2.0**-12, 1e-3, 0.5, 3.0, 8.0, 0.0]
    updates = [("hf_mcl", "observation"), ("hf_mcl", "motion"), ("hf_mcl", "observation")]
    one, many = Metrics(), Metrics()
    for a in amounts:
        one.child(one.update_seconds, "hf_mcl").observe(a)
    one.child(one.estimate_seconds, "hf_mcl").observe(0.25)
    for labels in updates:
        one.child(one.updates, *labels).inc()
    many.observe_many(many.update_seconds, ("hf_mcl",), amounts[:4])
    many.observe_many(many.update_seconds, ("hf_mcl",), amounts[4:])
    many.observe_many(many.estimate_seconds, ("hf_mcl",), [0.25])
    many.observe_many(many.estimate_seconds, ("hf_mcl",), [])
    many.inc_many(many.updates, iter(updates))
    got, want = _samples(many), _samples(one)
    assert got.keys() == want.keys()
    for key, value in want.items():
        assert got[key] == value, key
    count = many.registry.get_sample_value(
        "rfidloc_estimator_update_seconds_count", {"estimator": "hf_mcl"}
    )
    assert count == len(amounts)
