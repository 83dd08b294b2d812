"""Keep the service's long-lived heap out of Python's full garbage collections.

The sites' estimators and tables live as long as the service; a full (generation 2)
collection walks all of them and stops every thread for up to 140 ms under load
(docs/performance.md). :func:`freeze` moves what exists into the collector's permanent
generation (refcounting still frees it); :func:`refreeze` runs after a site is replaced or
deleted, so that what the change left as cyclic garbage is collected once (a full pass over
the heap); a new site left none, so :func:`freeze` (a pass over what was made since the last
freeze) does; :func:`unfreeze` at shutdown.
"""

from __future__ import annotations

import gc


def freeze() -> None:
    """Collect what is not frozen yet, then keep everything alive now out of later
    collections."""
    gc.collect()
    gc.freeze()


def refreeze() -> None:
    """After a site change: collect what it left behind (one full pause), freeze again."""
    gc.unfreeze()
    freeze()


def unfreeze() -> None:
    """Make the frozen heap collectable again (shutdown)."""
    gc.unfreeze()
