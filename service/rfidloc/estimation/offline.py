"""The estimators of a site fed in process with a time-ordered stream of wire messages.

The same feeders as the service, seeded alike, without a network, queues or clocks: each
message goes to the feeders its routing rule names as it comes, and the estimates it
changed come out at once (the service, under load, may fold several updates into one
published estimate). What the service would drop on ingest (unknown reader or robot) and
what a feeder refuses (``WireError``) is counted in :attr:`OfflineRun.drops` by reason.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, cast

from rfidloc import wire
from rfidloc.estimation import (
    Feeder,
    Output,
    Resources,
    build_feeders,
    feeders_by_antenna,
    feeders_by_robot,
    resolve_site,
)
from rfidloc.sites import Site

Round = wire.ReadRound | wire.QueuedRound
Message = Round | Sequence[Round] | wire.Motion
"""One payload: a read round, a batch of rounds (a JSON array: one UHF sweep), or odometry;
decoded models, or the compiled decoder's forms (:func:`wire.decode_queued_reads`)."""


class OfflineRun:
    """The feeders of one site, fed message by message (see the module docstring)."""

    def __init__(self, site: Site, *, seed: int = 0, resources: Resources | None = None) -> None:
        self.site = site
        self.feeders = build_feeders(resolve_site(site), seed=seed, resources=resources)
        self._by_antenna = feeders_by_antenna(site, self.feeders)
        self._by_robot = feeders_by_robot(site, self.feeders)
        self.drops: Counter[str] = Counter()

    def feed(self, message: Message) -> list[Output]:
        """Apply one message; the estimates it changed."""
        if isinstance(message, wire.Odometry | wire.QueuedOdometry):
            feeders = self._by_robot.get(message.robot_id)
            if feeders is None:
                self.drops[wire.DropReason.UNKNOWN_ROBOT.value] += 1
                return []
            return [o for f in feeders for o in self._apply(f, lambda f: f.on_odometry(message))]
        batch = not isinstance(message, wire.ReadRound | wire.QueuedRound)
        rounds = list(cast(Sequence[Round], message)) if batch else [cast(Round, message)]
        by_feeder: dict[int, tuple[Feeder[Any], list[wire.QueuedRound]]] = {}
        for rnd in rounds:
            targets = self._by_antenna.get((rnd.reader_id, rnd.antenna))
            if targets is None:
                self.drops[wire.DropReason.UNKNOWN_READER.value] += 1
                continue
            queued = rnd if isinstance(rnd, wire.QueuedRound) else wire.QueuedRound.of(rnd)
            for f in targets:
                by_feeder.setdefault(id(f), (f, []))[1].append(queued)
        return [
            o
            for f, rs in by_feeder.values()
            for o in self._apply(f, lambda f, rs=rs: f.on_rounds(rs, batch=batch))
        ]

    def _apply(self, feeder: Feeder[Any], update: Any) -> list[Output]:
        try:
            dirty: set[str] = update(feeder)
        except wire.WireError as exc:
            self.drops[exc.reason.value] += 1
            return []
        return feeder.outputs(dirty) if dirty else []

    def finish(self) -> list[Output]:
        """Close every open sampling period and sweep; their estimates."""
        return [o for f in self.feeders for o in self._apply(f, lambda f: f.tick())]


def run(site: Site, messages: Iterable[Message], *, seed: int = 0) -> Iterator[Output]:
    """Every estimate the site's estimators give on ``messages`` (time-ordered), then those
    of the periods and sweeps still open at the end."""
    offline = OfflineRun(site, seed=seed)
    for message in messages:
        yield from offline.feed(message)
    yield from offline.finish()
