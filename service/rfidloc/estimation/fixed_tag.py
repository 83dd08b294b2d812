"""``fixed_tag``: a tag's position from the RSSI of several fixed antennas.

Routing: every antenna of a fixed (not robot-mounted) UHF reader that a site tag lists in
``observed_by`` (all fixed UHF readers when it lists none) feeds that tag's localiser.
Reads of the tag's EPC are gathered into periods of ``period_s`` of the log's clock: a round
at or past the end of the open period closes it (one pose from its reads, one reported RSSI
per read, whatever its count) and opens the next; an idle period closes on a tick. Each
period is localised on its own (:mod:`rfidloc.core.estimators.fixed_tag`), and each closed
period is a pose: a batch of rounds that closes several publishes one pose for each. The
localisers of one engine (or offline run) share the grid tables of equal configs
(:class:`rfidloc.core.estimators.fixed_tag.GridTables`, the resource ``fixed_tag:grids``): a
replay's fresh localisers, or several tags of one layout, compute eq. 1 on a cell once.

The config the site determines: the observing antennas (pose, ``gain_offset_db``), each
reader's ``rssi_model``, the tag's ``tag_offsets_db`` entry and the search bounds.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rfidloc import wire
from rfidloc.core.estimators.fixed_tag import (
    FixedAntenna,
    FixedTagConfig,
    FixedTagLocaliser,
    GridTables,
)
from rfidloc.estimation.base import (
    FAITHFUL,
    EntityInfo,
    EstimatorPlugin,
    Feeder,
    Output,
    ResolvedSpec,
    Resources,
    derive_seed,
)
from rfidloc.sites import FixedTagSpec, ReaderSpec, Site

VARIANTS: dict[str, dict[str, Any]] = {
    FAITHFUL: {},
    "profile_offset": {"profile_offset": True},
    "student_t": {"student_nu": 4.0},
    "random_effects": {"random_effects": True},
    "random_effects+student_t": {"random_effects": True, "student_nu": 4.0},
    "residual_field": {"residual_field": True},
    "residual_field+student_t": {"residual_field": True, "student_nu": 4.0},
}
"""``profile_offset``: a common offset of every antenna's RSSI profiled out (eq. 3), for a
tag whose sensitivity offset (or the transmit power) was not calibrated. ``student_t``: the
read antennas' Gaussian replaced by Student's t of the same variance (eq. 3t), ``nu = 4``
(the robust default of Lange, Little & Taylor 1989), so that one antenna's multipath fade
at a position weighs less. ``random_effects``: eq. 2r, each antenna's position-specific
error its own random effect, its std ``antenna_sigma_sys_db`` fitted from calibration
residuals at held-out positions (``rfidloc calibrate --localise-heldout`` fits it inside each
fold; a site gives it as the tag's ``params``); ``random_effects+student_t`` both.
``residual_field``: eqs. 1f and 2f, each antenna's calibrated residual field (the site's
``antennas[j].residual_field``, written by ``rfidloc calibrate --residual-field --out``)
added to the model and its remaining variance to eq. 2; ``residual_field+student_t`` with
eq. 3t."""


def observing_readers(site: Site, tag: FixedTagSpec) -> list[ReaderSpec]:
    """The fixed UHF readers that read ``tag``, in site order."""
    listed = set(tag.observed_by)
    return [
        r
        for r in site.readers
        if r.robot is None and r.band == "uhf" and (not listed or r.id in listed)
    ]


class FixedTagPlugin(EstimatorPlugin[FixedTagConfig]):
    """The plug-in of :class:`rfidloc.core.estimators.fixed_tag.FixedTagLocaliser`."""

    kind = "fixed_tag"
    entity_kind = "tag"
    on_fixed_tags = True
    config_class = FixedTagConfig
    variants = VARIANTS

    def routes(self, site: Site, reader_id: str, antenna: int) -> list[str]:
        reader = site.reader(reader_id)
        if reader is None or reader.robot is not None or reader.band != "uhf":
            return []
        return [
            t.epc
            for t in site.tags
            if t.estimator.kind == self.kind and (not t.observed_by or reader_id in t.observed_by)
        ]

    def derive(self, site: Site, entity_id: str) -> dict[str, Any]:
        """Antennas, models, tag offset and bounds (module docstring)."""
        tag = site.tag(entity_id)
        assert tag is not None
        readers = observing_readers(site, tag)
        antennas = [
            FixedAntenna(
                reader=r.id,
                port=a.port,
                x=a.pose.x,
                y=a.pose.y,
                boresight_rad=a.boresight_rad,
                gain_offset_db=a.gain_offset_db,
                residual_field=a.residual_field,
            ).model_dump()
            for r in readers
            for a in r.antennas
        ]
        derived: dict[str, Any] = {
            "antennas": antennas,
            "models": {r.id: r.rssi_model.model_dump() for r in readers if r.rssi_model},
            "tag_offset_db": site.tag_offsets_db.get(tag.epc, 0.0),
        }
        if tag.epc in site.tag_angle_loss_db:
            derived["tag_angle_loss"] = site.tag_angle_loss_db[tag.epc].model_dump()
        if tag.epc in site.tag_patterns:
            derived["tag_pattern"] = site.tag_patterns[tag.epc].model_dump()
        if tag.bounds is not None:
            derived["bounds"] = tag.bounds
        elif antennas:
            xs = [a["x"] for a in antennas]
            ys = [a["y"] for a in antennas]
            derived["bounds"] = (min(xs), min(ys), max(xs), max(ys))
        return derived

    def check_site(self, site: Site) -> None:
        """Each tag has an observing fixed UHF reader, and its search area an extent."""
        for i, tag in enumerate(site.tags):
            if tag.estimator.kind != self.kind:
                continue
            readers = observing_readers(site, tag)
            if not readers:
                raise ValueError(f"tags[{i}].observed_by: {self.kind} needs a fixed UHF reader")
            xs = [a.pose.x for r in readers for a in r.antennas]
            ys = [a.pose.y for r in readers for a in r.antennas]
            if tag.bounds is None and (max(xs) <= min(xs) or max(ys) <= min(ys)):
                raise ValueError(
                    f"tags[{i}].bounds: the observing antennas span no area; give bounds"
                )

    def feeder(self, spec: ResolvedSpec, *, seed: int, resources: Resources) -> FixedTagFeeder:
        return FixedTagFeeder(spec, seed, resources.get("fixed_tag:grids", GridTables))


class FixedTagFeeder(Feeder[FixedTagLocaliser]):
    """One tag's localiser: its reads gathered into periods (module docstring)."""

    entity_kind = "tag"

    def __init__(self, spec: ResolvedSpec, seed: int, tables: GridTables | None = None) -> None:
        super().__init__(spec, seed)
        assert isinstance(spec.config, FixedTagConfig)
        self.config: FixedTagConfig = spec.config
        self._tables = tables
        self.epc = spec.entity_id
        self._index = {(a.reader, a.port): i for i, a in enumerate(self.config.antennas)}
        self.localiser = self._new()
        self._start: float | None = None
        self._t: float | None = None
        self._reads: list[tuple[int, float, float]] = []  # antenna index, rssi, channel
        self._seq: int | None = None  # the last round of the open period
        self._pose_seq: int | None = None  # the last round of the period the pose is of
        self._closed: list[Output] = []  # poses of the periods closed since outputs()

    def _new(self) -> FixedTagLocaliser:
        seed = derive_seed(self.seed, self.key, str(self.resets))
        return FixedTagLocaliser(self.config, seed, self._tables)

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        dirty: set[str] = set()
        for rnd in rounds:
            index = self._index.get((rnd.reader_id, rnd.antenna))
            if index is None:
                continue
            if self._start is not None and rnd.t >= self._start + self.config.period_s:
                dirty |= self._close()
            if self._start is None:
                self._start = rnd.t
            for k, (epc, rssi) in enumerate(zip(rnd.epcs, rnd.rssi_dbm, strict=True)):
                if epc != self.epc or rssi is None:
                    continue
                ch = rnd.channel_mhz[k] if rnd.channel_mhz is not None else None
                self._reads.append((index, rssi, np.nan if ch is None else ch))
            self._t, self._seq = rnd.t, rnd.seq
            self.last_seq = rnd.seq
        return dirty

    def _close(self) -> set[str]:
        """Localise the open period's reads (none: no pose) and start afresh."""
        reads, t = self._reads, self._t
        self._reads, self._start = [], None
        if not reads:
            return set()
        a = np.array(reads, dtype=float)
        self.localiser.update(a[:, 0].astype(np.int64), a[:, 1], a[:, 2], t=t)
        self._pose_seq = self._seq
        self._counted("period")
        self._closed.append(self._current())
        return {self.entity_id}

    def wants_tick(self, idle_s: float) -> bool:
        return self._start is not None and idle_s > self.config.period_s

    def tick(self) -> set[str]:
        return self._close()

    def _current(self) -> Output:
        out = self._output(self.entity_id, "world", self.localiser.estimate())
        return dataclasses.replace(out, source_seq=self._pose_seq)

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        """The poses of the periods closed since the last call, in order (none closed: the
        latest, if any)."""
        if entities is not None and self.entity_id not in entities:
            return []
        closed, self._closed = self._closed, []
        if closed:
            return closed
        return [self._current()] if self.localiser.current() is not None else []

    def entities(self) -> list[EntityInfo]:
        return [self._info(self.entity_id, self.localiser.status)]

    def snapshot(self) -> dict[str, Any]:
        return {
            "localiser": self.localiser.snapshot(),
            "start": self._start,
            "t": self._t,
            "seq": [self._seq, self._pose_seq],
            "reads": [[a, r, None if c != c else c] for a, r, c in self._reads],
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        self.localiser = FixedTagLocaliser.restore(snap["localiser"], self._tables)
        self._start, self._t = snap["start"], snap["t"]
        self._seq, self._pose_seq = snap["seq"]
        self._reads = [
            (int(a), float(r), np.nan if c is None else float(c)) for a, r, c in snap["reads"]
        ]
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq = snap["last_seq"]

    def reset(self) -> None:
        """Forget the pose and the open period."""
        self.resets += 1
        self.localiser = self._new()
        self._closed = []
        self._reads, self._start, self._t = [], None, None
        self._seq = self._pose_seq = None


PLUGIN = FixedTagPlugin()
