"""``hf_mcl``: a robot's HF floor-map Monte Carlo localisation (Mi & Takahashi).

Routing: a robot's HF readers feed its MCL. A robot's HF rounds are grouped into sampling
periods of ``robot.hf_period_s`` by their ``t``; a period closes when a round at or after
its end arrives, when odometry arrives, or when no round came for two periods (the caller's
idle tick). One period is one ``update_observation(detections)`` with (reader index, tag
index) pairs: the reader index is the position of the (reader, antenna) pair among the
robot's HF antennas in site order, the tag index the EPC's position in the robot's floor
map. EPCs not in the map are ignored (counted in the pose quality as ``unknown_epcs``).
Odometry moves the filter (eq. 1) after closing the open period, so the published pose
refers to the odometry's ``t``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rfidloc import wire
from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig, warm_kernels
from rfidloc.core.types import Estimate, FloatArray
from rfidloc.estimation.base import (
    FAITHFUL,
    EntityInfo,
    EstimatorPlugin,
    Feeder,
    Output,
    ResolvedSpec,
    Resources,
    derive_seed,
    robot_antennas,
    validated,
)
from rfidloc.sites import Site

ODOMETRY_DT_MAX_S = 5.0
"""Eq. 1's noise scales with the time since the previous odometry message when that is in
(0, ODOMETRY_DT_MAX_S] s; a longer gap (or the first message) uses the sampling period."""

_RECOVERY = {"recovery_alpha_slow": 0.001, "recovery_alpha_fast": 0.1}

VARIANTS: dict[str, dict[str, Any]] = {
    FAITHFUL: {},
    "negative": {"negative_information": True},
    "recovery": {"filter": _RECOVERY},
    "kld": {
        "filter": {
            "min_particles": 100,
            "max_particles": 1500,
            "pf_err": 0.05,
            "kld_bin_xy": 0.02,
            "kld_bin_theta": 0.1,
        }
    },
    "cluster": {"estimate_type": "best_cluster"},
    "negative+recovery": {"negative_information": True, "filter": _RECOVERY},
}
"""The named improvements over the faithful filter: negative information, augmented-MCL
recovery, KLD-adaptive particle count, the AMCL best-cluster estimate."""


class HfMclPlugin(EstimatorPlugin[HfMclConfig]):
    """The plug-in of :class:`rfidloc.core.estimators.hf_mcl.HfMcl`."""

    kind = "hf_mcl"
    entity_kind = "robot"
    config_class = HfMclConfig
    variants = VARIANTS
    band = "hf"

    def derive(self, site: Site, entity_id: str) -> dict[str, Any]:
        robot = site.robot(entity_id)
        assert robot is not None and robot.floor_map is not None
        antennas = robot_antennas(site, entity_id, "hf")
        derived: dict[str, Any] = {
            "reader_positions_m": [(a.pose.x, a.pose.y) for _, a in antennas],
            "update_period_s": robot.hf_period_s,
        }
        radii = {a.detection_sphere_radius_m for _, a in antennas if a.detection_sphere_radius_m}
        if len(radii) == 1:
            derived["detection_radius_m"] = radii.pop()
        heights = {a.pose.z for _, a in antennas if a.pose.z > 0}
        if len(heights) == 1:
            derived["reader_height_m"] = heights.pop()
        fmap = site.floor_map(robot.floor_map)
        assert fmap is not None
        zs = fmap.tag_heights()  # not all_tags(): the site's budget is checked before that
        if len(zs) == 1:
            derived["tag_height_m"] = zs.pop()
        return derived | dict(robot.motion_noise)

    def check_site(self, site: Site) -> None:
        super().check_site(site)
        for i, robot in enumerate(site.robots):
            if robot.estimator(self.kind) is not None and robot.floor_map is None:
                raise ValueError(f"robots[{i}].floor_map: required by the hf_mcl estimator")

    def feeder(self, spec: ResolvedSpec, *, seed: int, resources: Resources) -> HfMclFeeder:
        return HfMclFeeder(spec, seed, resources)


class HfMclFeeder(Feeder[HfMcl]):
    """A robot's HF floor-map MCL; rounds grouped into sampling periods (module docstring)."""

    entity_kind = "robot"

    def __init__(self, spec: ResolvedSpec, seed: int, resources: Resources) -> None:
        super().__init__(spec, seed)
        assert isinstance(spec.config, HfMclConfig)
        self.config: HfMclConfig = spec.config
        site, robot = spec.site, spec.site.robot(spec.entity_id)
        assert robot is not None and robot.floor_map is not None
        fmap = site.floor_map(robot.floor_map)
        assert fmap is not None
        tags = fmap.all_tags()
        self._tag_index = {t.epc: i for i, t in enumerate(tags)}
        self._tag_xy = np.array([(t.x, t.y) for t in tags], dtype=float)
        self._n_tags = len(tags)
        self._reader_index = {
            (rid, a.port): i for i, (rid, a) in enumerate(robot_antennas(site, robot.id, "hf"))
        }
        # a detection (reader, tag) as one int, reader * tags + tag: its order is the pairs'
        self._reader_base = {k: i * self._n_tags for k, i in self._reader_index.items()}
        self._period_s = robot.hf_period_s
        n_readers = len(self.config.reader_positions_m)
        if n_readers != len(self._reader_index):
            raise ValueError(
                f"robots.{robot.id}: {n_readers} reader positions but "
                f"{len(self._reader_index)} HF antennas"
            )
        self._period_start: float | None = None
        self._period_t: float | None = None
        self._detections: set[int] = set()  # reader * tags + tag (_reader_base)
        self._unknown_epcs = 0
        self._odom_t: float | None = None
        self._period_seq: int | None = None
        self.filter = self._new_filter(self.config)
        if self.config.compiled:
            resources.get("hf_mcl:warm", lambda: _warm_kernels(self.config, self._tag_xy))

    def _fingerprint_extra(self) -> object:
        return [self._tag_xy.tolist(), sorted(self._reader_index.values())]

    def _new_filter(self, config: HfMclConfig) -> HfMcl:
        return HfMcl(config, self._tag_xy, derive_seed(self.seed, self.key, str(self.resets)))

    def _close_period(self) -> set[str]:
        if self._period_start is None:
            return set()
        dets = self._detections
        t = self._period_t
        self._period_start, self._period_t, self._detections = None, None, set()
        self.filter.update_observation(self._pairs(dets), t=t)
        self.last_seq = self._period_seq
        self._counted("observation")
        return {self.entity_id}

    def _pairs(self, codes: set[int]) -> NDArray[np.intp]:
        """(D, 2) reader and tag indices of the detection codes, in (reader, tag) order."""
        flat: list[int] = []  # a few detections a period: Python's divmod, one array
        for code in sorted(codes):
            flat += divmod(code, self._n_tags)
        return np.array(flat, dtype=np.intp).reshape(-1, 2)

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        out: set[str] = set()
        bases, period = self._reader_base, self._period_s
        for rnd in rounds:
            base = bases.get((rnd.reader_id, rnd.antenna))
            if base is None:
                continue
            t = rnd.t
            start = self._period_start
            if start is not None and t >= start + period:
                out |= self._close_period()
                start = None
            if start is None:
                self._period_start = self._period_t = t
            elif t > self._period_t:  # type: ignore[operator]  # set with the start
                self._period_t = t
            if rnd.epcs:
                index, dets = self._tag_index, self._detections
                for epc in rnd.epcs:
                    tag = index.get(epc)
                    if tag is None:
                        self._unknown_epcs += 1
                    else:
                        dets.add(base + tag)
            self._period_seq = rnd.seq
        return out

    def on_odometry(self, msg: wire.Motion) -> set[str]:
        """Close the open period, then move (eq. 1); the state then refers to ``msg.t``."""
        out = self._close_period()
        dt = None if self._odom_t is None else msg.t - self._odom_t
        self._odom_t = msg.t
        valid_dt = dt if dt is not None and 0 < dt <= ODOMETRY_DT_MAX_S else None
        self.filter.update_motion(msg.dx, msg.dy, msg.dtheta, dt=valid_dt, t=msg.t)
        self._counted("motion")
        return out

    def wants_tick(self, idle_s: float) -> bool:
        return self._period_start is not None and idle_s > 2 * self._period_s

    def tick(self) -> set[str]:
        return self._close_period()

    def _estimate(self) -> Estimate:
        est = self.filter.estimate()
        est.quality["unknown_epcs"] = float(self._unknown_epcs)  # a copy of the filter's
        return est

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        if entities is not None and self.entity_id not in entities:
            return []
        return [self._output(self.entity_id, "world", self._estimate())]

    def entities(self) -> list[EntityInfo]:
        return [self._info(self.entity_id, self.filter.status)]

    def particles(
        self, entity_id: str, max_n: int | None
    ) -> tuple[FloatArray, FloatArray | None, FloatArray]:
        return self.filter.particles(max_n)

    def snapshot(self) -> dict[str, Any]:
        return {
            "filter": self.filter.snapshot(),
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
            "unknown_epcs": self._unknown_epcs,
            "odom_t": self._odom_t,
            "period": [
                self._period_start,
                self._period_t,
                self._period_seq,
                self._pairs(self._detections).tolist(),
            ],
        }

    def restore(self, snap: dict[str, Any]) -> None:
        self.filter = HfMcl.restore(snap["filter"])
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq, self._unknown_epcs = snap["last_seq"], int(snap["unknown_epcs"])
        self._odom_t = snap.get("odom_t")
        start, t, seq, dets = snap.get("period", [None, None, None, []])
        self._period_start, self._period_t, self._period_seq = start, t, seq
        self._detections = {int(r) * self._n_tags + int(k) for r, k in dets}

    def reset(self) -> None:
        self.resets += 1
        self._period_start, self._period_t, self._detections = None, None, set()
        self.filter = self._new_filter(self.config)

    def relocalise(self) -> None:
        """Global relocalisation: particles uniform over the map, heading uniform. The open
        sampling period is applied first, to the belief its reads belong to."""
        self._close_period()
        self.resets += 1
        self.filter = self._new_filter(self.config.model_copy(update={"initial_pose": None}))

    def initial_pose(self, x: float, y: float, theta: float, std: Sequence[float] | None) -> None:
        """Start over around (x, y, theta); refused (ValueError) off the floor map: outside
        its tags' bounding box grown by the readers' detection radius."""
        lo = self._tag_xy.min(axis=0) - self.config.detection_radius_m
        hi = self._tag_xy.max(axis=0) + self.config.detection_radius_m
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
            raise ValueError(
                f"initial_pose: ({x:g}, {y:g}) lies off the floor map "
                f"(x {lo[0]:g}..{hi[0]:g} m, y {lo[1]:g}..{hi[1]:g} m)"
            )
        update: dict[str, Any] = {"initial_pose": (x, y, theta)}
        if std is not None:
            update["initial_std"] = tuple(std)
        self._close_period()  # reads from before the pose update the belief they belong to
        self.resets += 1
        cfg = validated(HfMclConfig, self.config.model_dump() | update, "initial_pose")
        self.filter = self._new_filter(cfg)


def _warm_kernels(config: HfMclConfig, tags_xy: FloatArray) -> bool:
    """Compile (or load from numba's cache, a few seconds) every kernel the filter can call
    at site load, not during the first rounds (:func:`warm_kernels`)."""
    warm_kernels(config, tags_xy)
    return True


PLUGIN = HfMclPlugin()
