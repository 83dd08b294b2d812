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
