"""The ingress queue serves keys in turn and bounds each key's share."""

from __future__ import annotations

import queue
import threading
import time

import pytest

from rfidloc.service.fairq import FairQueue


def test_keys_are_served_in_turn_and_fifo_within_a_key() -> None:
    q: FairQueue[str] = FairQueue(maxsize=100, per_key_max=50)
    for i in range(4):
        q.put_nowait("flood", f"f{i}")
    q.put_nowait("real", "r0")
    q.put_nowait("real", "r1")
    got = [q.get() for _ in range(6)]
    assert got == ["f0", "r0", "f1", "r1", "f2", "f3"]
    assert q.qsize() == 0


def test_a_key_past_its_share_or_the_total_is_refused() -> None:
    q: FairQueue[int] = FairQueue(maxsize=3, per_key_max=2)
    q.put_nowait("a", 1)
    q.put_nowait("a", 2)
    with pytest.raises(queue.Full):
        q.put_nowait("a", 3)
    q.put_nowait("b", 1)
    with pytest.raises(queue.Full):
        q.put_nowait("c", 1)  # the total
    assert q.unfinished_tasks == 3


def test_stop_is_served_after_the_items_and_wakes_a_waiting_get() -> None:
    q: FairQueue[int] = FairQueue(maxsize=10, per_key_max=10)
    got: list[int | None] = []
    t = threading.Thread(target=lambda: got.extend([q.get(), q.get()]))
    t.start()
    q.put_nowait("a", 7)
    q.put_stop()
    t.join(5)
    assert got == [7, None]


def test_a_key_with_nothing_waiting_may_always_put_one_and_first_keys_go_first() -> None:
    """The pose queryable's queue: a flood that fills it does not refuse another lane's next
    query, and the lanes of bus-key holders are served before the others."""
    q: FairQueue[str] = FairQueue(maxsize=3, per_key_max=3, first_always=True, first="key:")
    for i in range(3):
        q.put_nowait("flood", f"f{i}")
    with pytest.raises(queue.Full):
        q.put_nowait("flood", "f3")
    q.put_nowait("known", "k0")  # over the total, but its lane held nothing
    with pytest.raises(queue.Full):
        q.put_nowait("known", "k1")
    q.put_nowait("key:consumer", "c0")
    assert [q.get() for _ in range(5)] == ["c0", "f0", "k0", "f1", "f2"]


def test_invented_sources_share_one_lane_and_admitted_ones_keep_theirs() -> None:
    """QueryRate: sources are admitted at QUERY_NEW_SOURCES_PER_S (bursts of 8); a query
    naming a source not admitted is counted in the shared lane, whose rate bounds them all;
    a source admitted before keeps its own lane and rate; key holders are apart."""
    from rfidloc.service.bus import ANONYMOUS, QUERY_NEW_SOURCES_BURST, QueryRate

    rate = QueryRate(10.0)
    assert rate.take("known") == "known"
    lanes = [rate.take(f"forged{i}") for i in range(1000)]
    admitted = [lane for lane in lanes if lane not in (None, ANONYMOUS)]
    # the burst of admissions (one spent on "known"), give or take the refill meanwhile
    assert QUERY_NEW_SOURCES_BURST - 1 <= len(admitted) <= QUERY_NEW_SOURCES_BURST + 1
    shared = [lane for lane in lanes if lane == ANONYMOUS]
    assert 20 <= len(shared) <= 22  # the shared lane's burst (twice the rate)
    assert rate.take("known") == "known"  # its own bucket, untouched by the flood
    assert rate.take("key:consumer") == "key:consumer"
    assert rate.sources <= QUERY_NEW_SOURCES_BURST + 2


def test_a_connected_session_is_admitted_during_a_first_pass_of_invented_sources() -> None:
    """QueryRate: while a flood names a never-seen source in every query (each is a first
    contact, and it takes every admission as it refills), a source that is a session
    connected to the service is still admitted, to a lane of its own; once its transport
    closes it needs an admission token like any other."""
    from rfidloc.service.bus import ANONYMOUS, QueryRate

    rate = QueryRate(10.0)
    flood = [rate.take(f"forged{i}") for i in range(1000)]
    assert sum(1 for lane in flood if lane not in (None, ANONYMOUS)) <= 10
    rate.connected("client-a", True)
    rate.connected("client-b", True)
    rate.take("forged-more")
    assert rate.take("client-a") == "client-a"  # no admission token was left
    rate.connected("client-b", False)
    for i in range(20):  # whatever refilled meanwhile goes to the flood
        rate.take(f"forged-again{i}")
    assert rate.take("client-b") in (None, ANONYMOUS)
    assert rate.take("client-a") == "client-a"  # admitted: keeps its lane


def test_sources_refused_before_leave_the_last_admissions_to_a_first_contact() -> None:
    """QueryRate: a flood cycling through the sources it invented spends the admissions on
    its first pass; on the next pass its sources, refused once, may not take the last
    QUERY_NEW_SOURCES_RESERVE admissions, so a source never heard before is admitted."""
    from rfidloc.service.bus import ANONYMOUS, QUERY_NEW_SOURCES_RESERVE, QueryRate

    rate = QueryRate(10.0)
    forged = [f"forged{i}" for i in range(200)]
    first = [rate.take(s) for s in forged]
    refused = [s for s, lane in zip(forged, first, strict=True) if lane in (None, ANONYMOUS)]
    assert len(refused) >= 190
    time.sleep(0.6)  # about one admission refilled (2 a second), fewer than the reserve
    assert QUERY_NEW_SOURCES_RESERVE >= 2
    again = [rate.take(s) for s in refused]
    assert all(lane in (None, ANONYMOUS) for lane in again)  # the reserve is not theirs
    assert rate.take("newcomer") == "newcomer"  # a first contact takes one
