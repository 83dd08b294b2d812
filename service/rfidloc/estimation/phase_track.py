"""``phase_track``: tags located from the phase of a robot's UHF reads along its path.

Routing: a robot's UHF readers feed it (like ``uhf_tag_pf``), and the robot's odometry moves
the dead-reckoned pose the antennas are placed at. One
:class:`~rfidloc.core.estimators.phase_track.PhaseTagLocator` per (robot, EPC); a tag is
tracked from its first read (or listed in ``robot.tracked_tags``). Reads without a phase
carry nothing for it and are counted (``reads_without_phase`` in each tag's quality).

When a tag is re-solved: rounds only add phasors; odometry re-solves every tag that got
reads since its last solve once the robot has moved ``update_min_d_m`` since then (AMCL's
``update_min_d``), and the idle timer (or the end of an offline run) re-solves the rest.

Poses: each tag in the frame of the robot's current dead-reckoned pose (``robot/{id}``), as
``uhf_tag_pf`` publishes them, so a tag's pose is scored like that filter's: against the
truth of the tag in the frame of the robot's true pose. Offsets: a reader's calibrated
``phase_offsets_rad`` are used (eq. 4 of the core module); the ``profiled`` variant ignores
them and profiles every channel's offset out (eq. 3). The ``rigid`` variant places the tags
of each of ``rigid_bodies`` (a stated layout: EPC -> offset) jointly, one translation for the
body (:mod:`rfidloc.core.estimators.phase_track_rigid`); tags on no body are solved alone.
The ``minimum_phase`` variant also keeps each aperture's RSSI and subtracts the multipath
phase it implies (eq. 7 of the core module). The ``steps`` variant fits the phase steps
between successive apertures (eq. 8: the mismatch of real tracks is close to a random walk).
Variants compose with ``+`` (``rigid+minimum_phase``, ``rigid+sandwich``, ``rigid+steps``,
``minimum_phase+steps``, ``rigid+minimum_phase+steps``, ``sandwich+steps``,
``rigid+sandwich+steps``: the named variants' overlays laid over one another).

A robot runs either this or ``uhf_tag_pf``: both publish ``{robot}/tags/{EPC}``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from rfidloc import wire
from rfidloc.core.estimators.phase_track import (
    PhaseTagLocator,
    PhaseTrackConfig,
    antenna_pose,
    compose,
    robot_frame_estimate,
)
from rfidloc.core.estimators.phase_track_rigid import RigidFit, rigid_fit
from rfidloc.core.types import Estimate
from rfidloc.estimation.base import (
    FAITHFUL,
    EntityInfo,
    EstimatorPlugin,
    Feeder,
    Output,
    ResolvedSpec,
    Resources,
    robot_antennas,
)
from rfidloc.sites import Site

VARIANTS: dict[str, dict[str, Any]] = {
    FAITHFUL: {},
    # every channel's offset profiled out, whatever the site's calibration says
    "profiled": {"use_phase_offsets": False},
    # the earlier default: no model-error floor, the posterior's covariance alone
    "unfloored": {"model_error_m": 0.0, "covariance": "posterior"},
    # the earlier jackknife variant: no floor, posterior plus block jackknife
    "jackknife_unfloored": {"model_error_m": 0.0},
    # the posterior tempered to the sandwich covariance of the fit's own autocorrelated
    # residuals (eq. 6 of the core module) in place of their AR(1) discount
    "sandwich": {"concentration": "sandwich"},
    # the tags of each of the site's rigid_bodies located jointly (phase_track_rigid, eq. R1)
    "rigid": {"rigid": True},
    # each aperture's phase corrected by the multipath phase its RSSI implies (eq. 7 of the
    # core module: a minimum-phase channel's log-amplitude and phase are a Hilbert pair)
    "minimum_phase": {"multipath": "minimum_phase"},
    # the phase steps between successive apertures fitted in place of the phase levels
    # (eq. 8 of the core module: a mismatch close to a random walk along the path)
    "steps": {"phase_model": "steps"},
}
COMPOSED = (
    "rigid+minimum_phase",
    "rigid+sandwich",
    "rigid+steps",
    "minimum_phase+steps",
    "rigid+minimum_phase+steps",
    "sandwich+steps",
    "rigid+sandwich+steps",
)
"""Variants composed of the named ones above (their overlays laid over one another, in
order): each model has its one definition there."""
VARIANTS |= {
    name: {k: v for part in name.split("+") for k, v in VARIANTS[part].items()} for name in COMPOSED
}

IDLE_SOLVE_S = 1.0
"""The idle timer re-solves tags with unsolved reads after this long without input."""


class PhaseTrackPlugin(EstimatorPlugin[PhaseTrackConfig]):
    """The plug-in of :class:`rfidloc.core.estimators.phase_track.PhaseTagLocator`."""

    kind = "phase_track"
    entity_kind = "tag"
    config_class = PhaseTrackConfig
    variants = VARIANTS
    band = "uhf"

    def derive(self, site: Site, entity_id: str) -> dict[str, Any]:
        pairs = robot_antennas(site, entity_id, "uhf")
        mounts = [{"x_m": a.pose.x, "y_m": a.pose.y, "azimuth_rad": a.pose.theta} for _, a in pairs]
        offsets: dict[str, dict[str, float]] = {}
        for i, (rid, a) in enumerate(pairs):
            reader = site.reader(rid)
            table = (reader.phase_offsets_rad or {}).get(str(a.port)) if reader else None
            if table:
                offsets[str(i)] = {str(f): float(v) for f, v in table.items()}
        derived: dict[str, Any] = {"antennas": mounts, "phase_offsets_rad": offsets}
        readers = [r for r in site.readers if r.robot == entity_id and r.band == "uhf"]
        freqs = {r.frequency_mhz for r in readers if r.frequency_mhz is not None}
        if len(freqs) == 1:
            derived["frequency_hz"] = freqs.pop() * 1e6
        return derived

    def check_site(self, site: Site) -> None:
        super().check_site(site)
        for i, robot in enumerate(site.robots):
            if robot.estimator(self.kind) is not None and robot.estimator("uhf_tag_pf"):
                raise ValueError(
                    f"robots[{i}].estimators: phase_track and uhf_tag_pf both publish "
                    f"{robot.id}/tags/EPC; run one of them per robot"
                )

    def feeder(self, spec: ResolvedSpec, *, seed: int, resources: Resources) -> PhaseTrackFeeder:
        config = spec.config
        assert isinstance(config, PhaseTrackConfig)
        if config.kernel == "numba":
            resources.get("phase_track:warm", lambda: _warm_kernels(config))
        return PhaseTrackFeeder(spec, seed)


class PhaseTrackFeeder(Feeder[Any]):
    """A robot's phase tag locator: its dead-reckoned pose and one locator per EPC."""

    entity_kind = "tag"

    def __init__(self, spec: ResolvedSpec, seed: int) -> None:
        super().__init__(spec, seed)
        assert isinstance(spec.config, PhaseTrackConfig)
        self.config: PhaseTrackConfig = spec.config
        robot = spec.site.robot(spec.entity_id)
        assert robot is not None
        self._robot = robot
        pairs = robot_antennas(spec.site, robot.id, "uhf")
        self._antenna_index = {(rid, a.port): i for i, (rid, a) in enumerate(pairs)}
        self._start()

    def _start(self) -> None:
        self.pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._where: dict[int, tuple[float, float, float]] = {}
        self._t: float | None = None
        self.locators: dict[str, PhaseTagLocator] = {}
        self._solved_at: dict[str, tuple[float, float]] = {}
        self._pending: set[str] = set()
        self._tag_seq: dict[str, int | None] = {}
        self._no_phase: dict[str, int] = {}
        self._rigid_fits: dict[int, RigidFit | None] = {}
        for epc in self._robot.tracked_tags:
            self._track(epc)

    def owns(self, entity_id: str) -> bool:
        prefix = f"{self.entity_id}/tags/"
        return entity_id.startswith(prefix) and entity_id[len(prefix) :] in self.locators

    def _track(self, epc: str) -> PhaseTagLocator | None:
        loc = self.locators.get(epc)
        if loc is None and len(self.locators) < self._robot.max_tracked_tags:
            if self._robot.tracked_tags and epc not in self._robot.tracked_tags:
                return None
            loc = PhaseTagLocator(self.config, self.seed)
            self.locators[epc] = loc
            self._tag_seq[epc] = None
            self._no_phase[epc] = 0
        return loc

    def _advance(self, t: float) -> None:
        self._t = t if self._t is None else max(self._t, t)

    def _antenna_at(self, ant: int) -> tuple[float, float, float]:
        """Antenna ``ant``'s world pose at the current dead-reckoned pose (cached until the
        odometry moves it)."""
        where = self._where.get(ant)
        if where is None:
            mount = self.config.antennas[ant] if ant < len(self.config.antennas) else {}
            where = self._where[ant] = antenna_pose(self.pose, mount)
        return where

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        new: set[str] = set()
        default_mhz = self.config.frequency_hz / 1e6
        for rnd in rounds:
            ant = self._antenna_index.get((rnd.reader_id, rnd.antenna))
            if ant is None:
                continue
            where = self._antenna_at(ant)
            groups: dict[tuple[str, float], tuple[list[float], list[int], list[float]]] = {}
            for i, epc in enumerate(rnd.epcs):
                known = epc in self.locators
                loc = self._track(epc)
                if loc is None:
                    continue
                if not known:
                    new.add(wire.tag_entity_id(self.entity_id, epc))
                phase = rnd.phase_rad[i] if rnd.phase_rad is not None else None
                if phase is None or not math.isfinite(phase):
                    self._no_phase[epc] += 1
                    continue
                ch = rnd.channel_mhz[i] if rnd.channel_mhz is not None else None
                mhz = float(ch) if ch is not None else default_mhz
                group = groups.get((epc, mhz))
                if group is None:
                    group = groups[(epc, mhz)] = ([], [], [])
                group[0].append(float(phase))
                group[1].append(rnd.count[i] if rnd.count is not None else 1)
                rssi = rnd.rssi_dbm[i]
                group[2].append(float(rssi) if rssi is not None else math.nan)
            for (epc, mhz), (phases, counts, rssis) in groups.items():
                self.locators[epc].add_reads(where, ant, mhz, phases, counts, rnd.t, rssis)
                self._pending.add(epc)
                self._tag_seq[epc] = rnd.seq
            self._advance(rnd.t)
            self.last_seq = rnd.seq
        if new:
            self._counted("observation")
        return new

    def on_odometry(self, msg: wire.Motion) -> set[str]:
        """Move the dead-reckoned pose; re-solve the tags it moved far enough from."""
        self.pose = compose(self.pose, msg.dx, msg.dy, msg.dtheta)
        self._where.clear()
        self._advance(msg.t)
        self._counted("motion")
        due = set()
        for epc in sorted(self._pending):
            last = self._solved_at.get(epc)
            moved = (
                math.inf
                if last is None
                else math.hypot(self.pose[0] - last[0], self.pose[1] - last[1])
            )
            if moved >= self.config.update_min_d_m:
                due.add(epc)
        return self._solve(due)

    def _solve(self, epcs: set[str]) -> set[str]:
        for epc in epcs:
            self.locators[epc].world_estimate()
            self._solved_at[epc] = (self.pose[0], self.pose[1])
            self._pending.discard(epc)
            for b in self._bodies_of(epc):
                self._rigid_fits.pop(b, None)
        return {wire.tag_entity_id(self.entity_id, e) for e in epcs}

    def wants_tick(self, idle_s: float) -> bool:
        return bool(self._pending) and idle_s > IDLE_SOLVE_S

    def tick(self) -> set[str]:
        return self._solve(set(self._pending))

    def _bodies_of(self, epc: str) -> list[int]:
        """The rigid bodies ``epc`` belongs to (the ``rigid`` variant; none otherwise)."""
        if not self.config.rigid:
            return []
        return [b for b, body in enumerate(self.config.rigid_bodies) if epc in body]

    def _rigid_estimate(self, epc: str) -> Estimate | None:
        """``epc`` from the joint fit of its rigid body (eq. R1), or None (not on a body, or
        fewer than two members with apertures)."""
        for b in self._bodies_of(epc):
            if b not in self._rigid_fits:
                body = self.config.rigid_bodies[b]
                members = [
                    (self.locators[e], np.asarray(o[:2], dtype=float))
                    for e, o in body.items()
                    if e in self.locators
                ]
                self._rigid_fits[b] = rigid_fit(members, self.config)
            fit = self._rigid_fits[b]
            if fit is not None:
                p = fit.t + np.asarray(self.config.rigid_bodies[b][epc][:2], dtype=float)
                own = self.locators[epc].world_estimate()[4]
                quality = {k: v for k, v in own.items() if k in ("apertures", "extent_m")}
                world = (float(p[0]), float(p[1]), fit.cov, fit.status, quality | fit.quality)
                return robot_frame_estimate(world, self.pose, None)
        return None

    def _tag_output(self, epc: str) -> Output:
        est = self._rigid_estimate(epc) or self.locators[epc].estimate(self.pose)
        quality = est.quality | {"reads_without_phase": float(self._no_phase.get(epc, 0))}
        est = dataclasses.replace(est, t=self._t, quality=quality)
        return Output(
            wire.tag_entity_id(self.entity_id, epc),
            "tag",
            f"robot/{self.entity_id}",
            est,
            self.kind,
            self.variant,
            self._tag_seq.get(epc),
        )

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        return [
            self._tag_output(epc)
            for epc in self.locators
            if entities is None or wire.tag_entity_id(self.entity_id, epc) in entities
        ]

    def entities(self) -> list[EntityInfo]:
        return [
            self._info(wire.tag_entity_id(self.entity_id, epc), loc.status)
            for epc, loc in self.locators.items()
        ]

    def snapshot(self) -> dict[str, Any]:
        return {
            "locators": {epc: loc.snapshot() for epc, loc in self.locators.items()},
            "pose": list(self.pose),
            "t": self._t,
            "solved_at": {e: list(p) for e, p in self._solved_at.items()},
            "pending": sorted(self._pending),
            "tag_seq": self._tag_seq,
            "no_phase": self._no_phase,
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        self.locators = {e: PhaseTagLocator.restore(s) for e, s in snap["locators"].items()}
        x, y, th = snap["pose"]
        self.pose = (float(x), float(y), float(th))
        self._where = {}
        self._t = snap["t"]
        self._solved_at = {e: (float(p[0]), float(p[1])) for e, p in snap["solved_at"].items()}
        self._pending = set(snap["pending"])
        self._tag_seq = dict(snap["tag_seq"])
        self._no_phase = {e: int(n) for e, n in snap["no_phase"].items()}
        self._rigid_fits = {}
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq = snap["last_seq"]

    def reset(self) -> None:
        """Forget every tag and the dead-reckoned pose."""
        self.resets += 1
        self._start()


def _warm_kernels(config: PhaseTrackConfig) -> bool:
    """Solve a throwaway tag once, so the compiled kernel is loaded (numba's cache) at site
    load, not at the first solve."""
    loc = PhaseTagLocator(config)
    for i in range(3):
        loc.add_reads((0.1 * i, 0.0, math.pi / 2), 0, config.frequency_hz / 1e6, [0.5 * i])
    loc.world_estimate()
    return True


PLUGIN = PhaseTrackPlugin()
