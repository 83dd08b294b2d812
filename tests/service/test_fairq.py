"""The ingress queue serves keys in turn and bounds each key's share."""

from __future__ import annotations

import queue
import threading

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
