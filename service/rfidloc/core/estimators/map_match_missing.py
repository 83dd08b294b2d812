"""The map matcher over the tags that were read (``missing_tags="marginal"``; not in the paper).

Saab & Msheik's matcher (:mod:`rfidloc.core.estimators.map_match`) needs every tag of the
object in a reading (Remark 3 leaves the pose unchanged otherwise), so an object with one tag
that is never read (detuned, shadowed, beyond the reader's sensitivity) is never posed. This
variant matches a reading on the tags read in it (after Remark 1's average: a tag counts as
read when the averaging window holds one of its reads), and drops the others' terms from
eq. 14 (marginalised, missing at random)::

    E_S(k) = sqrt(sum_{j in S} (p_jk - p_hat_j)^2)        S = the tags read        (M1)

with eq. 19's threshold ``C`` for ``|S|`` tags. Every cell keeps its meaning (the pose of the
object frame), so the matcher of the tags in ``S`` is the faithful matcher of the sub-object
made of those tags (same object frame, same grid axes, the same validity set, covariance and
status tests), one per subset met, kept while the subset recurs.

Why marginalised, not censored (an unread tag's predicted RSSI below the reader's
sensitivity): a tag goes unread for reasons the RSSI model does not hold (its own detuning,
tag collisions, a deep fade on some channels), and the sensitivity itself is not calibrated,
so a censored term would pull the pose away from the tag on a wrong premise; dropping the
term only loses information.

How many tags: a pose (x, y, heading) has three unknowns and each read tag gives one RSSI, so
a pose needs at least :data:`MIN_TAGS_POSE` = 2 read tags (1 tag fixes its own range and,
through the antenna's pattern, a bearing, but the object's centre lies anywhere on a circle
about it: no pose), and ``converged`` needs :data:`MIN_TAGS_CONVERGED` = 3 (as many readings
as unknowns; the faithful tests still apply): with 2 read tags the status stays at most
``initialising``. Lost after ``lost_after_invalid`` rounds in a row without a valid match
(too few tags, or no cell within C).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Self

import numpy as np

from rfidloc.core.estimators.map_match import (
    FloatArray,
    MapMatchConfig,
    MapMatcher,
    PowerMapCache,
)
from rfidloc.core.types import Estimate, Status, decode_array, encode_array

MIN_TAGS_POSE = 2
"""Read tags below which a reading gives no pose (see the module docstring)."""
MIN_TAGS_CONVERGED = 3
"""Read tags below which a pose is never ``converged``."""


def sub_config(config: MapMatchConfig, read: Sequence[bool]) -> MapMatchConfig:
    """The faithful matcher's configuration for the sub-object of the tags ``read``.

    Same object frame (so the same poses), no averaging (done over all tags before), and the
    whole object's converged spread. Not re-validated: it may hold 2 tags (eq. 14 and 19 hold
    for any M)."""
    idx = [j for j, r in enumerate(read) if r]
    return config.model_copy(
        update={
            "tags_xy": tuple(config.tags_xy[j] for j in idx),
            "tag_epcs": None if config.tag_epcs is None else tuple(config.tag_epcs[j] for j in idx),
            "averaging_window": 1,
            "converged_xy_std_m": config.converged_xy_std,
            "missing_tags": "off",
        }
    )


class _SubMatcher(MapMatcher):
    """The faithful matcher of a sub-object, fed readings averaged over ``averaged_over``
    rounds by its :class:`MissingTagsMatcher` (which the posterior's sigma accounts for)."""

    averaged_over = 1

    def likelihood_sigma_db(self) -> float:
        cfg = self.config
        return math.sqrt(cfg.sigma_db**2 / self.averaged_over + cfg.delta_p_db**2 / 12.0)


class MissingTagsMatcher:
    """:class:`MapMatcher`'s interface over the tags read in each reading (M1)."""

    def __init__(
        self, config: MapMatchConfig, seed: int = 0, cache: PowerMapCache | None = None
    ) -> None:
        if config.phase != "off":
            raise ValueError("missing_tags: RSSI only (phase='off')")
        self.config = config
        self.seed = seed
        self._cache = cache if cache is not None else PowerMapCache(max_entries=4)
        self._subs: dict[tuple[bool, ...], _SubMatcher] = {}
        self.full = self._sub((True,) * config.n_tags)
        self._window = np.full((config.averaging_window, config.n_tags), np.nan)
        self._ptr = 0
        self._active: tuple[bool, ...] = (True,) * config.n_tags  # the last matched subset
        self._consecutive_invalid = 0
        self._n_few = 0  # rounds with fewer than MIN_TAGS_POSE tags
        self._t: float | None = None

    @property
    def power_map(self) -> Any:
        """The whole object's table (built at site load like the faithful's)."""
        return self.full.power_map

    def _sub(self, read: tuple[bool, ...], snap: dict[str, Any] | None = None) -> _SubMatcher:
        m = self._subs.get(read)
        if m is None or snap is not None:
            cfg = sub_config(self.config, read)
            m = (
                _SubMatcher(cfg, self.seed, self._cache)
                if snap is None
                else _SubMatcher.restore(snap, self._cache, config=cfg)
            )
            m.averaged_over = self.config.averaging_window
            self._subs[read] = m
        return m

    def _average(self, rssi_dbm: Sequence[float | None]) -> FloatArray:
        """Record a round; Remark 1's per-tag average over the window (NaN: not read)."""
        m = self.config.n_tags
        if len(rssi_dbm) != m:
            raise ValueError(f"expected {m} RSSI values, got {len(rssi_dbm)}")
        self._window[self._ptr] = [np.nan if v is None else float(v) for v in rssi_dbm]
        self._ptr = (self._ptr + 1) % self.config.averaging_window
        counts = np.sum(~np.isnan(self._window), axis=0)
        with np.errstate(invalid="ignore"):
            return np.where(
                counts > 0, np.nansum(self._window, axis=0) / np.maximum(counts, 1), np.nan
            )

    def update_observation(
        self, rssi_dbm: Sequence[float | None], t: float | None = None, **_: Any
    ) -> None:
        """One round (one RSSI per tag, config order; None where unread): M1 on the read tags."""
        self._t = t
        reading = self._average(rssi_dbm)
        read = tuple(bool(v) for v in np.isfinite(reading))
        if sum(read) < MIN_TAGS_POSE:
            self._n_few += 1
            self._consecutive_invalid += 1
            return
        sub = self._sub(read)
        sub.update_observation(reading[np.asarray(read)].tolist(), t)
        if sub.last_valid or self.current_pose() is None:
            self._active = read
        self._consecutive_invalid = 0 if sub.last_valid else self._consecutive_invalid + 1

    @staticmethod
    def update_many(
        matchers: Sequence[Any], readings: Sequence[Sequence[float | None]], t: Sequence[Any]
    ) -> None:
        """One ``update_observation`` each (no shared batch: the subsets differ)."""
        for m, r, ti in zip(matchers, readings, t, strict=True):
            m.update_observation(r, ti)

    def add_phases(self, phase_rad: Sequence[float | None]) -> None:
        """RSSI only: phases are ignored."""

    @property
    def n_read(self) -> int:
        """Tags in the subset of the current pose."""
        return sum(self._active)

    @property
    def last_valid(self) -> bool:
        return self._consecutive_invalid == 0 and self._subs[self._active].last_valid

    def current_pose(self) -> FloatArray | None:
        return self._subs[self._active].current_pose()

    def has_pose(self) -> bool:
        """Whether :meth:`current_pose` is not None."""
        return self._subs[self._active].has_pose()

    @property
    def status(self) -> Status:
        """The subset matcher's status, lost after ``lost_after_invalid`` rounds in a row
        without a valid match, and never converged on fewer than MIN_TAGS_CONVERGED tags."""
        sub = self._subs[self._active]
        if sub.current_pose() is None:
            return Status.INITIALISING
        if self._consecutive_invalid >= self.config.lost_after_invalid:
            return Status.LOST
        st = sub.status
        if st == Status.CONVERGED and self.n_read < MIN_TAGS_CONVERGED:
            return Status.INITIALISING
        return st

    def estimate(self) -> Estimate:
        """The subset matcher's estimate, this matcher's status, and which tags it used."""
        est = self._subs[self._active].estimate()
        quality = dict(est.quality)
        quality["n_tags_read"] = float(self.n_read)
        quality["n_too_few_tags"] = float(self._n_few)
        return Estimate(
            x=est.x,
            y=est.y,
            theta=est.theta,
            cov=est.cov,
            status=self.status,
            t=self._t,
            quality=quality,
        )

    def snapshot(self) -> dict[str, Any]:
        """JSON-serialisable state; :meth:`restore` continues bit-exactly."""
        return {
            "kind": "map_match_missing_tags",
            "config": self.config.model_dump(mode="json"),
            "seed": self.seed,
            "window": encode_array(self._window),
            "ptr": self._ptr,
            "active": "".join("1" if r else "0" for r in self._active),
            "counters": [self._consecutive_invalid, self._n_few],
            "t": self._t,
            "subs": {
                "".join("1" if r else "0" for r in k): m.snapshot() for k, m in self._subs.items()
            },
        }

    @classmethod
    def restore(cls, snap: dict[str, Any], cache: PowerMapCache | None = None) -> Self:
        obj = cls(MapMatchConfig.model_validate(snap["config"]), snap["seed"], cache)
        obj._window = decode_array(snap["window"])
        obj._ptr = int(snap["ptr"])
        obj._active = tuple(c == "1" for c in snap["active"])
        obj._consecutive_invalid, obj._n_few = (int(v) for v in snap["counters"])
        obj._t = snap["t"]
        for key, sub in snap["subs"].items():
            obj._sub(tuple(c == "1" for c in key), sub)
        obj.full = obj._subs[(True,) * obj.config.n_tags]
        return obj


def make_matcher(
    config: MapMatchConfig, seed: int = 0, cache: PowerMapCache | None = None
) -> MapMatcher | MissingTagsMatcher:
    """The matcher ``config`` asks for: the faithful one, or :class:`MissingTagsMatcher`."""
    if config.missing_tags == "marginal":
        return MissingTagsMatcher(config, seed, cache)
    return MapMatcher(config, seed, cache)


def restore_matcher(
    snap: dict[str, Any], cache: PowerMapCache | None = None
) -> MapMatcher | MissingTagsMatcher:
    """The matcher of a snapshot of either kind."""
    if snap.get("kind") == "map_match_missing_tags":
        return MissingTagsMatcher.restore(snap, cache)
    return MapMatcher.restore(snap, cache)


__all__ = [
    "MIN_TAGS_CONVERGED",
    "MIN_TAGS_POSE",
    "MissingTagsMatcher",
    "make_matcher",
    "restore_matcher",
    "sub_config",
]
