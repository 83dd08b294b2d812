"""service.heap: the frozen start-up heap is out of full collections, and a site change
collects what it left behind."""

from __future__ import annotations

import gc
import weakref

from rfidloc.service import heap


class _Node:
    def __init__(self) -> None:
        self.me = self  # a reference cycle: only the cyclic collector frees it


def test_frozen_cycles_survive_full_collections_until_refreeze() -> None:
    try:
        node = _Node()
        ref = weakref.ref(node)
        heap.freeze()
        assert gc.get_freeze_count() > 0
        del node  # garbage now, but frozen: a full collection does not look at it
        gc.collect()
        assert ref() is not None
        heap.refreeze()  # what a site change does: collected once, the rest frozen again
        assert ref() is None
        assert gc.get_freeze_count() > 0
    finally:
        heap.unfreeze()
    assert gc.get_freeze_count() == 0


def test_freeze_collects_what_was_made_since_the_last_freeze() -> None:
    """What a new site does: the garbage made since the last freeze is collected, the frozen
    heap is not walked (its cyclic garbage waits for the next refreeze)."""
    try:
        frozen = _Node()
        frozen_ref = weakref.ref(frozen)
        heap.freeze()
        young = _Node()
        young_ref = weakref.ref(young)
        del frozen, young
        heap.freeze()
        assert young_ref() is None
        assert frozen_ref() is not None
        heap.refreeze()
        assert frozen_ref() is None
    finally:
        heap.unfreeze()


def test_freeze_collects_the_young_generation_less_often_until_unfrozen() -> None:
    before = gc.get_threshold()
    try:
        heap.freeze()
        assert gc.get_threshold() == (heap.YOUNG_THRESHOLD, *before[1:])
        assert before[0] < heap.YOUNG_THRESHOLD
    finally:
        heap.unfreeze()
    assert gc.get_threshold() == before
