"""``uhf_tag_pf``: the tags a robot tracks with its UHF readers (Deyle, Kemp & Reynolds).

Routing: a robot's UHF readers feed its tag tracker. Rounds are grouped into sweeps. A
JSON-array batch is one sweep. Single rounds accumulate until odometry arrives, an
(antenna, power) pair repeats, every (antenna x power level) pair the site lists has been
tried, or ``robot.sweep_period_s`` passed; then every tracked tag's filter gets the whole
sweep, read or not (a round that saw nothing informs every tracked tag). One filter per
(robot, EPC); a tag is tracked from its first read (or listed in ``robot.tracked_tags``).
The "phase" variant also hands each filter the phase and channel of its tag's reads.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rfidloc import wire
from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter, UhfTagFilterConfig, warm_kernels
from rfidloc.core.types import FloatArray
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
)
from rfidloc.sites import Site

VARIANTS: dict[str, dict[str, Any]] = {
    FAITHFUL: {},
    # KLD-adaptive particle count (Fox 2003) via AMCL settings. Chosen once, on a pilot
    # simulation (seed 100, not the reported seed): at most 1000 particles (the faithful
    # count), at least 20; 1 m histogram cells (the size of a converged posterior, cf.
    # ``converged_std_m``), pf_err = 0.15, pf_z = 0.99; and resampling only when the
    # effective sample size falls below N/2, because resampling a few dozen particles after
    # every sweep lets the cloud drift (genetic drift) along the weakly observed range axis.
    "kld": {
        "particles": {
            "min_particles": 20,
            "max_particles": 1000,
            "pf_err": 0.15,
            "pf_z": 0.99,
            "kld_bin_xy": 1.0,
        },
        "resample_min_ess_fraction": 0.5,
    },
    # Phase differences between successive looks on one antenna and channel, with the
    # odometry-predicted antenna displacement (P1-P2 of the core module), on top of eq. 2.
    "phase": {"phase": "difference"},
    # the same from the first sweep, with eq. 2 tempered (phase_read_weight): the phase then
    # also shapes the convergence; 0.3 chosen on 5 of the Deyle reproduction's 20 repeats
    "phase+tempered": {"phase": "difference", "phase_when": "always", "phase_read_weight": 0.3},
    # Phase from the first sweep, widened per particle by mu's variation over its share of
    # the cloud (P3: no stripes picked between sparse particles), and the tag's power-up
    # threshold a per-particle nuisance (Sens): eq. 2 keeps its bearing information (which
    # antennas read, and at which power relative to each other) but no longer fixes the
    # range through an unknown tag sensitivity; the phase's range then prevails. 2 dB: the
    # spread of inlay sensitivities and orientations, chosen on principle, not fitted.
    # P4: each look scored given the window of the antenna's earlier looks on that channel
    # (the offset marginalised), from the first sweep, with P3's per-particle widening
    "phase+aperture": {
        "phase": "aperture",
        "phase_when": "always",
        "phase_particle_spacing": True,
    },
    "phase+sensitivity": {
        "phase": "difference",
        "phase_when": "always",
        "phase_particle_spacing": True,
        "sensitivity_std_db": 2.0,
    },
    # phase+sensitivity with 4000 particles instead of 1000 (4x the cost per sweep): the
    # state is now 3-D (position and threshold offset) and P3 lets the phase act as soon as
    # the cloud is dense enough, so a denser cloud keeps the right range among its particles.
    # 4000 chosen on repeats 0-4 of the Deyle reproduction (1000 / 2000 / 4000 compared).
    "phase+sensitivity+4k": {
        "phase": "difference",
        "phase_when": "always",
        "phase_particle_spacing": True,
        "sensitivity_std_db": 2.0,
        "particles": {"min_particles": 4000, "max_particles": 4000},
    },
    # phase+sensitivity+4k whose particles start over a disc of 12 m radius instead of the
    # 20 m square: the square's half side (10 m) leaves out the tags first read 10-11 m away
    # (no particle starts there, and the alias behind the robot wins), while its corners
    # (14 m) and a larger disc add far range the weak reads cannot rule out (the sensitivity
    # nuisance lets a far particle explain them, and the estimate errs outwards). 12 m
    # chosen on repeats 0-4 of the Deyle reproduction (against 13 m and a prior uniform in
    # range to 13.3 m, the model's read range at 30 dBm).
    "phase+sensitivity+disc": {
        "phase": "difference",
        "phase_when": "always",
        "phase_particle_spacing": True,
        "sensitivity_std_db": 2.0,
        "particles": {"min_particles": 4000, "max_particles": 4000},
        "init_shape": "disc",
        "init_size_m": 24.0,
    },
}


class UhfTagPfPlugin(EstimatorPlugin[UhfTagFilterConfig]):
    """The plug-in of :class:`rfidloc.core.estimators.uhf_tag_pf.UhfTagFilter`."""

    kind = "uhf_tag_pf"
    entity_kind = "tag"
    config_class = UhfTagFilterConfig
    variants = VARIANTS
    band = "uhf"

    def derive(self, site: Site, entity_id: str) -> dict[str, Any]:
        robot = site.robot(entity_id)
        assert robot is not None
        mounts = []
        for _, a in robot_antennas(site, entity_id, "uhf"):
            m: dict[str, Any] = {"azimuth_rad": a.boresight_rad, "x_m": a.pose.x, "y_m": a.pose.y}
            if a.pose.z > 0:
                m["height_m"] = a.pose.z
            if a.pattern is not None:
                m["pattern"] = a.pattern.model_dump()
            mounts.append(m)
        derived: dict[str, Any] = {"antennas": mounts}
        readers = [r for r in site.readers if r.robot == entity_id and r.band == "uhf"]
        losses = {r.cable_loss_db for r in readers if r.cable_loss_db is not None}
        if len(losses) == 1:
            derived["cable_loss_db"] = losses.pop()
        freqs = {r.frequency_mhz for r in readers if r.frequency_mhz is not None}
        if len(freqs) == 1:
            derived["frequency_hz"] = freqs.pop() * 1e6
        return derived | dict(robot.motion_noise)

    def needs_tx_power(self, site: Site, reader_id: str, antenna: int) -> bool:
        """A sweep needs each round's transmit power unless the reader has only one."""
        reader = site.reader(reader_id)
        return (
            bool(self.routes(site, reader_id, antenna))
            and reader is not None
            and len(reader.power_levels_dbm) != 1
        )

    def feeder(self, spec: ResolvedSpec, *, seed: int, resources: Resources) -> UhfTagsFeeder:
        return UhfTagsFeeder(spec, seed, resources)


class UhfTagsFeeder(Feeder[UhfTagFilter]):
    """A robot's UHF tag tracker: one Deyle filter per tracked EPC; rounds grouped in sweeps."""

    entity_kind = "tag"

    def __init__(self, spec: ResolvedSpec, seed: int, resources: Resources) -> None:
        super().__init__(spec, seed)
        assert isinstance(spec.config, UhfTagFilterConfig)
        self.config: UhfTagFilterConfig = spec.config
        site, robot = spec.site, spec.site.robot(spec.entity_id)
        assert robot is not None
        self._robot = robot
        pairs = robot_antennas(site, robot.id, "uhf")
        self._antenna_index = {(rid, a.port): i for i, (rid, a) in enumerate(pairs)}
        self._levels: dict[str, list[float]] = {
            r.id: list(r.power_levels_dbm)
            for r in site.readers
            if r.robot == robot.id and r.band == "uhf"
        }
        self._sweep_size = (
            sum(len(self._levels[rid]) for rid, _ in pairs if self._levels[rid]) or None
        )
        self.filters: dict[str, UhfTagFilter] = {}
        self._tag_seq: dict[str, int | None] = {}
        self._attempts: list[tuple[int, float, frozenset[str]]] = []
        # per attempt: EPC -> (phase rad, channel MHz) of the reads that carried a phase
        self._phases: list[dict[str, tuple[float, float | None]]] = []
        self._sweep_t: float | None = None
        self._sweep_started = 0.0
        for epc in robot.tracked_tags:
            self._track(epc)
        if self.config.compiled:
            resources.get("uhf_tag_pf:warm", lambda: _warm_kernels(self.config))

    def owns(self, entity_id: str) -> bool:
        prefix = f"{self.entity_id}/tags/"
        return entity_id.startswith(prefix) and entity_id[len(prefix) :] in self.filters

    def _track(self, epc: str) -> UhfTagFilter | None:
        f = self.filters.get(epc)
        if f is None and len(self.filters) < self._robot.max_tracked_tags:
            f = UhfTagFilter(self.config, derive_seed(self.seed, self.key, epc, str(self.resets)))
            self.filters[epc] = f
            self._tag_seq[epc] = None
        return f

    def _close_sweep(self) -> set[str]:
        if not self._attempts:
            return set()
        attempts, self._attempts = self._attempts, []
        phases, self._phases = self._phases, []
        use_phase = self.config.phase != "off" and any(phases)
        ant = np.array([a for a, _, _ in attempts], dtype=np.intp)
        tx = np.array([p for _, p, _ in attempts], dtype=float)
        seen = frozenset[str]().union(*(s for _, _, s in attempts))
        if not self._robot.tracked_tags:
            for epc in sorted(seen):
                self._track(epc)
        touched = []
        n = len(attempts)
        read_at: dict[str, list[int]] = {}  # per EPC, the attempts that read it
        for i, (_, _, s) in enumerate(attempts):
            for epc in s:
                read_at.setdefault(epc, []).append(i)
        for epc, f in self.filters.items():
            read = np.zeros(n, dtype=bool)
            read[read_at.get(epc, [])] = True
            if use_phase:
                looks = [p.get(epc) for p in phases]
                phi = np.array([np.nan if k is None else k[0] for k in looks])
                chan = np.array([np.nan if k is None or k[1] is None else k[1] for k in looks])
                f.update_observation(
                    ant, tx, read, t=self._sweep_t, phase_rad=phi, channel_mhz=chan
                )
            else:
                f.update_observation(ant, tx, read, t=self._sweep_t)
            if epc in seen:
                self._tag_seq[epc] = self.last_seq
            touched.append(epc)
        if touched:
            self._counted("observation")
        return {wire.tag_entity_id(self.entity_id, epc) for epc in touched}

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        out: set[str] = set()
        for rnd in rounds:
            ant = self._antenna_index.get((rnd.reader_id, rnd.antenna))
            if ant is None:
                continue
            power = rnd.tx_power_dbm
            levels = self._levels.get(rnd.reader_id, [])
            if power is None:
                if len(levels) != 1:
                    raise wire.WireError(
                        wire.DropReason.INVALID_FIELD,
                        f"tx_power_dbm: required for UHF reader {rnd.reader_id}",
                    )
                power = levels[0]
            if not batch and (
                any(a == ant and p == power for a, p, _ in self._attempts)  # repeated
                or (  # overdue
                    self._robot.sweep_period_s > 0
                    and self._attempts
                    and self._sweep_t is not None
                    and rnd.t - self._sweep_started >= self._robot.sweep_period_s
                )
            ):
                out |= self._close_sweep()
            if not self._attempts:
                self._sweep_started = rnd.t
            self._attempts.append((ant, float(power), frozenset(rnd.epcs)))
            self._phases.append(_round_phases(rnd) if self.config.phase != "off" else {})
            self._sweep_t = rnd.t
            self.last_seq = rnd.seq
            if not batch and self._sweep_size and len(self._attempts) >= self._sweep_size:
                out |= self._close_sweep()
        if batch:
            out |= self._close_sweep()
        return out

    def on_odometry(self, msg: wire.Motion) -> set[str]:
        """Close the open sweep, then move every tag; their states refer to ``msg.t``."""
        out = self._close_sweep()
        for f in self.filters.values():
            f.update_motion(msg.dx, msg.dy, msg.dtheta, t=msg.t)
        self._counted("motion")
        return out

    def wants_tick(self, idle_s: float) -> bool:
        period = self._robot.sweep_period_s
        return bool(self._attempts) and period > 0 and idle_s > period

    def tick(self) -> set[str]:
        return self._close_sweep()

    def _tag_output(self, epc: str) -> Output:
        return Output(
            wire.tag_entity_id(self.entity_id, epc),
            "tag",
            f"robot/{self.entity_id}",
            self.filters[epc].estimate(),
            self.kind,
            self.variant,
            self._tag_seq.get(epc),
        )

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        return [
            self._tag_output(epc)
            for epc in self.filters
            if entities is None or wire.tag_entity_id(self.entity_id, epc) in entities
        ]

    def entities(self) -> list[EntityInfo]:
        return [
            self._info(wire.tag_entity_id(self.entity_id, epc), f.status)
            for epc, f in self.filters.items()
        ]

    def particles(
        self, entity_id: str, max_n: int | None
    ) -> tuple[FloatArray, FloatArray | None, FloatArray]:
        epc = entity_id.rsplit("/", 1)[-1]
        if epc not in self.filters:
            raise KeyError(entity_id)
        return self.filters[epc].particles(max_n)

    def snapshot(self) -> dict[str, Any]:
        return {
            "filters": {epc: f.snapshot() for epc, f in self.filters.items()},
            "tag_seq": self._tag_seq,
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
            "sweep": {
                "attempts": [[a, p, sorted(seen)] for a, p, seen in self._attempts],
                "phases": [{epc: [phi, ch] for epc, (phi, ch) in p.items()} for p in self._phases],
                "t": self._sweep_t,
                "started": self._sweep_started,
            },
        }

    def restore(self, snap: dict[str, Any]) -> None:
        self.filters = {epc: UhfTagFilter.restore(s) for epc, s in snap["filters"].items()}
        self._tag_seq = dict(snap["tag_seq"])
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq = snap["last_seq"]
        sweep = snap.get("sweep", {"attempts": [], "t": None, "started": 0.0})
        self._attempts = [(int(a), float(p), frozenset(seen)) for a, p, seen in sweep["attempts"]]
        self._phases = [
            {epc: (float(phi), None if ch is None else float(ch)) for epc, (phi, ch) in p.items()}
            for p in sweep.get("phases", [{} for _ in self._attempts])
        ]
        self._sweep_t, self._sweep_started = sweep["t"], float(sweep["started"])

    def reset(self) -> None:
        """Forget every tag hypothesis: filters start over from the uniform prior."""
        self.resets += 1
        self._attempts, self._phases = [], []
        self.filters, self._tag_seq = {}, {}
        for epc in self._robot.tracked_tags:
            self._track(epc)


def _round_phases(rnd: wire.QueuedRound) -> dict[str, tuple[float, float | None]]:
    """EPC -> (phase, channel) of a round's reads that carry a phase."""
    if rnd.phase_rad is None:
        return {}
    chans = rnd.channel_mhz if rnd.channel_mhz is not None else (None,) * len(rnd.epcs)
    return {
        epc: (float(phi), ch)
        for epc, phi, ch in zip(rnd.epcs, rnd.phase_rad, chans, strict=True)
        if phi is not None
    }


def _warm_kernels(config: UhfTagFilterConfig) -> bool:
    """Compile (or load) every kernel the filter can call at site load (:func:`warm_kernels`)."""
    warm_kernels(config)
    return True


PLUGIN = UhfTagPfPlugin()
