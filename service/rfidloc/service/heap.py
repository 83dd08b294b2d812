"""Keep the service's long-lived heap out of Python's garbage collections.

The sites' estimators and tables live as long as the service; a full (generation 2)
collection walks all of them and stops every thread for up to 140 ms under load
(docs/performance.md). :func:`freeze` moves what exists into the collector's permanent
generation (refcounting still frees it); :func:`refreeze` runs after a site is replaced or
deleted, so that what the change left as cyclic garbage is collected once (a full pass over
the heap); a new site left none, so :func:`freeze` (a pass over what was made since the last
freeze) does; :func:`unfreeze` at shutdown.

:func:`freeze` also collects the young generation every :data:`YOUNG_THRESHOLD`
allocations instead of Python's 700: the per-message path allocates a few containers per
payload and per pose (jobs, pose documents, the history buffer), and at the default a young
or middle collection ran every few milliseconds of the bench load, each walking the poses
waiting for the history (docs/performance.md, "The engine's CPU budget").
"""

from __future__ import annotations

import gc

YOUNG_THRESHOLD = 20_000
"""Net allocations of tracked objects between two young collections (``gc.set_threshold``'s
first value; the other two stay Python's)."""

_DEFAULT_THRESHOLD = gc.get_threshold()


def freeze() -> None:
    """Collect what is not frozen yet, then keep everything alive now out of later
    collections; young collections every :data:`YOUNG_THRESHOLD` allocations."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(YOUNG_THRESHOLD, *_DEFAULT_THRESHOLD[1:])


def refreeze() -> None:
    """After a site change: collect what it left behind (one full pause), freeze again."""
    gc.unfreeze()
    freeze()


def unfreeze() -> None:
    """Make the frozen heap collectable again and Python's thresholds current (shutdown)."""
    gc.unfreeze()
    gc.set_threshold(*_DEFAULT_THRESHOLD)
