"""Sharding: which of a site's estimators this instance runs (``RFIDLOC_SHARD_READERS``).

Several instances split a site's estimators by the readers that feed them: an estimator is
the instance's whose globs (fnmatch) match the first, sorted, of its readers (an estimator
no reader feeds goes by its entity id). Each instance builds only its own estimators and
leaves the reads of readers and the odometry of robots that feed none of them to the
others (:attr:`Share.foreign_keys`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from fnmatch import fnmatchcase

from rfidloc import wire
from rfidloc.estimation import ESTIMATORS, ResolvedSpec, routes
from rfidloc.sites import Site

ALL = ("*",)
"""The globs of an instance that runs every estimator (not sharded)."""


@dataclass(frozen=True)
class Share:
    """This instance's share of a site."""

    specs: list[ResolvedSpec]
    """The estimators it runs."""
    foreign: dict[str, set[str]] = field(default_factory=dict)
    """Entity -> the kinds of its estimators another instance runs."""
    foreign_keys: frozenset[str] = frozenset()
    """Ingest keys (reads of a reader, odometry of a robot) feeding none of its estimators."""

    def is_foreign(self, entity_id: str, kind: str | None = None) -> bool:
        """Whether another instance runs an estimator (``kind``, else any) of ``entity_id``
        (a robot's ``{robot}/tags/{EPC}`` go with its tag estimator)."""
        root, tags, _ = entity_id.partition("/tags/")
        kinds = self.foreign.get(root, set())
        if tags and kind is None:
            return any(ESTIMATORS[k].entity_kind == "tag" for k in kinds if k in ESTIMATORS)
        return bool(kinds) if kind is None else kind in kinds


def share(site: Site, specs: Sequence[ResolvedSpec], globs: Sequence[str]) -> Share:
    """The share of ``specs`` whose first (sorted) reader matches one of ``globs``."""
    if tuple(globs) == ALL:
        return Share(list(specs))
    readers_of: dict[tuple[str, str], set[str]] = {}
    for reader in site.readers:
        for antenna in reader.antennas:
            for route in routes(site, reader.id, antenna.port):
                readers_of.setdefault((route.kind, route.entity_id), set()).add(reader.id)

    def mine(kind: str, entity: str) -> bool:
        first = min(readers_of.get((kind, entity), {entity}))
        return any(fnmatchcase(first, g) for g in globs)

    owned = [sp for sp in specs if mine(sp.kind, sp.entity_id)]
    foreign: dict[str, set[str]] = {}
    for sp in specs:
        if not mine(sp.kind, sp.entity_id):
            foreign.setdefault(sp.entity_id, set()).add(sp.kind)
    feeds_here: dict[str, bool] = {}  # a reader feeding no estimator at all stays ours
    for (kind, entity), readers in readers_of.items():
        for reader_id in readers:
            feeds_here[reader_id] = feeds_here.get(reader_id, False) or mine(kind, entity)
    robots_here: dict[str, bool] = {}
    for sp in specs:
        if site.robot(sp.entity_id) is not None:
            here = mine(sp.kind, sp.entity_id)
            robots_here[sp.entity_id] = robots_here.get(sp.entity_id, False) or here
    foreign_keys = frozenset(
        [wire.reads_key(site.name, r) for r, here in feeds_here.items() if not here]
        + [wire.odom_key(site.name, r) for r, here in robots_here.items() if not here]
    )
    return Share(owned, foreign, foreign_keys)
