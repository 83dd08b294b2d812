"""A scenario as streams of wire-contract v1 messages, one stream per emulator process.

Units (one emulator process each): every robot with all its readers (odometry, HF rounds,
UHF sweeps, truth of the robot and of the UHF tags it may see), and every fixed reader
(RSSI rounds of its antennas, truth of the objects it observes). A stream is a pure function
of (scenario, unit, seed, epoch): message ``t`` stamps are ``epoch + simulated seconds``, the
simulated time at which the message is due is carried beside it for pacing.

Rates follow the hardware: a robot steps every ``step_s`` (Mi: 50 ms) with one odometry
message and one round per HF antenna; a UHF reader sweeps every antenna x power level every
``uhf_sweep_period_s`` (Deyle: 50-100 ms) as one batch (the adapter's sweep); a fixed antenna
runs ``read_rate_hz`` inventory rounds per second (Saab: about 100).

Every read carries its round-trip phase and channel (:mod:`rfidloc.sim.phase`): UHF sweeps
through the complex sum of the true direct and bounce paths, fixed antennas through the
direct path (their world has no multipath model), each with per-antenna and per-channel
offsets drawn per reader (``rng("phase-offsets", reader)``) and phase noise from the unit's
own phase generator (``rng("phase", unit)``), so every other draw is as without phase.
Readers stay on one channel: the site's ``frequency_mhz`` or 915 MHz.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from rfidloc import wire
from rfidloc.core import rf
from rfidloc.core.hf import ReaderLayout, TagField
from rfidloc.core.pathloss import PathLossModel
from rfidloc.scenarios.schema import RobotTruth, Scenario
from rfidloc.sim import phase as sim_phase
from rfidloc.sim.floor import detect, installed_tags
from rfidloc.sim.motion import noisy_odometry, relative_motion, to_robot_frame
from rfidloc.sim.rssi import Channel, world_tags
from rfidloc.sim.uhf import TrueAntenna, sweep_reads, true_antennas
from rfidloc.sites import ReaderSpec

#: How often truth of static things (UHF tags, objects between moves) is repeated, s.
TRUTH_REPEAT_S = 0.5


def _crc(text: str) -> int:
    return zlib.crc32(text.encode())


@dataclass(frozen=True)
class Publication:
    """One message due at simulated time ``sim_t`` (seconds since the scenario start)."""

    sim_t: float
    key: str
    payload: bytes
    channel: str


@dataclass(frozen=True)
class Unit:
    """One emulator process: a robot with its readers, or a fixed reader."""

    name: str
    kind: str  # "robot" | "fixed"
    entity: str  # robot id or reader id
    readers: tuple[str, ...]


def units(scenario: Scenario) -> list[Unit]:
    """The processes a scenario needs, in a stable order."""
    site = scenario.site
    out = [
        Unit(
            f"robot-{r.id}",
            "robot",
            r.id,
            tuple(rd.id for rd in site.readers if rd.robot == r.id),
        )
        for r in site.robots
    ]
    observed = {o.observed_by.reader for o in site.objects}
    out += [
        Unit(f"reader-{rd.id}", "fixed", rd.id, (rd.id,))
        for rd in site.readers
        if rd.robot is None and rd.id in observed
    ]
    return out


def default_path_loss() -> PathLossModel:
    """The map matcher's default model (what an object without ``path_loss`` is matched to)."""
    from rfidloc.core.estimators.map_match import MapMatchConfig

    factory = MapMatchConfig.model_fields["path_loss"].default_factory
    assert factory is not None
    return factory()  # type: ignore[call-arg]


class WorldModel:
    """The scenario's shared physical world (hardware errors drawn once per seed)."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        self.scenario = scenario
        self.seed = seed
        self.site = scenario.site

    def rng(self, *parts: str) -> np.random.Generator:
        """A generator for one named part of the world, independent of the others."""
        return np.random.default_rng([self.seed, *(_crc(p) for p in parts)])

    @cached_property
    def floors(self) -> dict[str, tuple[list[str], TagField]]:
        """Per floor map: EPCs (map order) and the tag field as installed (jittered)."""
        out = {}
        z_of = {}
        for fmap in self.site.floor_maps:
            tags = fmap.all_tags()
            nominal = np.array([(t.x, t.y) for t in tags], dtype=float)
            z_of[fmap.id] = tags[0].z if tags else 0.0
            actual = installed_tags(
                nominal, self.scenario.world.hf.install_jitter_m, self.rng("floor", fmap.id)
            )
            out[fmap.id] = ([t.epc for t in tags], TagField(actual, z_of[fmap.id]))
        return out

    def hf_layout(self, reader: ReaderSpec) -> ReaderLayout:
        """A HF reader's antennas as a detection layout (robot frame)."""
        hf = self.scenario.world.hf
        ants = reader.antennas
        radius = hf.radius_m
        if radius is None:
            radii = {a.detection_sphere_radius_m for a in ants}
            if len(radii) != 1 or None in radii:
                raise ValueError(
                    f"world.hf.radius_m: reader {reader.id} gives no single "
                    "detection_sphere_radius_m"
                )
            radius = float(next(iter(radii)))  # type: ignore[arg-type]
        heights = {a.pose.z for a in ants}
        return ReaderLayout(
            name=reader.id,
            positions_xy=np.array([(a.pose.x, a.pose.y) for a in ants], dtype=float),
            antenna_size_m=0.0,
            antenna_height_m=float(max(heights)),
            centre_depth_m=hf.centre_depth_m,
            radius_m=radius,
        )

    def uhf_hardware(self, reader: ReaderSpec) -> list[TrueAntenna]:
        """A UHF reader's true antennas (nominal pattern or the site's, perturbed)."""
        u = self.scenario.world.uhf
        nominal = next((a.pattern for a in reader.antennas if a.pattern is not None), None)
        return true_antennas(
            self.rng("uhf-hardware", reader.id),
            [a.pose.theta for a in reader.antennas],
            heights_m=[a.pose.z if a.pose.z > 0 else 1.0 for a in reader.antennas],
            ripple_db=u.pattern_ripple_db,
            gain_offset_db=u.antenna_gain_offset_db,
            pointing_error_deg=u.pointing_error_deg,
            offsets_xy=[(a.pose.x, a.pose.y) for a in reader.antennas],
            nominal=nominal,
        )

    def phase_offsets(self, reader: ReaderSpec) -> tuple[np.ndarray, float, float]:
        """A reader's true phase offsets: per antenna (site order), for its channel, and the
        channel (MHz)."""
        rng = self.rng("phase-offsets", reader.id)
        ants = sim_phase.offsets_rad(rng, len(reader.antennas))
        chan = float(sim_phase.offsets_rad(rng, 1)[0])
        mhz = reader.frequency_mhz if reader.frequency_mhz else rf.FREQUENCY_HZ / 1e6
        return ants, chan, float(mhz)

    @cached_property
    def uhf_thresholds_dbm(self) -> np.ndarray:
        """Each world UHF tag's true power-up threshold (nominal plus its own spread)."""
        spread = self.scenario.world.uhf.threshold_spread_db
        return np.array(
            [
                rf.TAG_THRESHOLD_DBM + self.rng("uhf-tag", t.epc).normal(0.0, spread)
                for t in self.scenario.world.uhf_tags
            ]
        )

    def object_path_loss(self, object_id: str) -> PathLossModel:
        """The true path loss seen by an object's tags."""
        fixed = self.scenario.world.fixed
        if fixed.true_path_loss is not None:
            return fixed.true_path_loss
        obj = self.site.object(object_id)
        assert obj is not None
        return obj.path_loss if obj.path_loss is not None else default_path_loss()


def stream(
    scenario: Scenario, unit: Unit, *, seed: int, epoch: float, duration_s: float | None = None
) -> Iterator[Publication]:
    """Every message of one unit, in due order, up to ``duration_s`` (default: the scenario's)."""
    world = WorldModel(scenario, seed)
    duration = scenario.duration_s if duration_s is None else duration_s
    if unit.kind == "robot":
        yield from _robot_stream(world, unit, epoch, duration)
    else:
        yield from _fixed_stream(world, unit, epoch, duration)


def _truth(
    site: str, entity: str, kind: str, t: float, x: float, y: float, th: float | None
) -> tuple[str, bytes]:
    msg = wire.Truth(entity_id=entity, kind=kind, t=t, x=x, y=y, theta=th)  # type: ignore[arg-type]
    return wire.truth_key(site, entity), wire.encode(msg)


def _robot_stream(
    world: WorldModel, unit: Unit, epoch: float, duration: float
) -> Iterator[Publication]:
    sc, site = world.scenario, world.site
    robot = site.robot(unit.entity)
    assert robot is not None
    truth: RobotTruth = sc.robot_truth(robot.id)
    route = sc.truth_route(robot.id)  # truth jumps at kidnaps; odometry does not
    rng = world.rng("unit", unit.name)
    phase_rng = world.rng("phase", unit.name)
    readers = [site.reader(r) for r in unit.readers]
    hf_readers = [r for r in readers if r is not None and r.band == "hf"]
    uhf_readers = [r for r in readers if r is not None and r.band == "uhf"]
    seqs = dict.fromkeys(unit.readers, 0)
    floor = world.floors[robot.floor_map] if robot.floor_map and hf_readers else None
    layouts = {r.id: world.hf_layout(r) for r in hf_readers}
    hardware = {r.id: world.uhf_hardware(r) for r in uhf_readers}
    phase_offsets = {r.id: world.phase_offsets(r) for r in uhf_readers}
    tags = sc.world.uhf_tags
    tag_xy = np.array([(t.x, t.y) for t in tags], dtype=float).reshape(-1, 2)
    tag_z = np.array([t.z for t in tags], dtype=float)
    u = sc.world.uhf
    step = truth.step_s
    sweep_every = max(1, round(truth.uhf_sweep_period_s / step))
    repeat_every = max(1, round(TRUTH_REPEAT_S / step))
    n_steps = int(duration / step + 1e-9)
    prev = route.odometry_pose_at(0.0)
    odom_seq = 0
    for k in range(n_steps + 1):
        sim_t = k * step
        t = epoch + sim_t
        pose = route.pose_at(sim_t)
        wheels = route.odometry_pose_at(sim_t)
        if k > 0:
            dx, dy, dth = noisy_odometry(
                rng,
                relative_motion(prev, wheels),
                step,
                trans_std_per_s=truth.odometry.trans_std_per_s,
                trans_std_frac=truth.odometry.trans_std_frac,
                rot_std_per_s=truth.odometry.rot_std_per_s,
                rot_std_frac=truth.odometry.rot_std_frac,
            )
            odo = wire.Odometry(robot_id=robot.id, seq=odom_seq, t=t, dx=dx, dy=dy, dtheta=dth)
            odom_seq += 1
            yield Publication(sim_t, wire.odom_key(site.name, robot.id), wire.encode(odo), "odom")
        prev = wheels
        key, payload = _truth(site.name, robot.id, "robot", t, *map(float, pose))
        yield Publication(sim_t, key, payload, "truth")
        if floor is not None:
            epcs, field = floor
            for r in hf_readers:
                det = detect(
                    field,
                    pose,
                    layouts[r.id],
                    miss_probability=sc.world.hf.miss_probability,
                    rng=rng,
                )
                by_ant: dict[int, list[wire.TagRead]] = {}
                for ai, ti in det:
                    by_ant.setdefault(ai, []).append(wire.TagRead(epc=epcs[ti]))
                rounds = []
                for ai, ant in enumerate(r.antennas):
                    rounds.append(
                        wire.ReadRound(
                            reader_id=r.id,
                            seq=seqs[r.id],
                            t=t,
                            antenna=ant.port,
                            reads=by_ant.get(ai, []),
                        )
                    )
                    seqs[r.id] += 1
                yield Publication(
                    sim_t, wire.reads_key(site.name, r.id), wire.encode(rounds), "reads"
                )
        if uhf_readers and tags and k % sweep_every == 0:
            rel = to_robot_frame(pose, tag_xy)
            if k % (sweep_every * repeat_every) == 0:
                for tg in tags:
                    ent = wire.tag_entity_id(robot.id, tg.epc)
                    key, payload = _truth(site.name, ent, "tag", t, tg.x, tg.y, None)
                    yield Publication(sim_t, key, payload, "truth")
            for r in uhf_readers:
                ant_idx, tx, read = sweep_reads(
                    rng,
                    hardware[r.id],
                    rel,
                    tag_z,
                    world.uhf_thresholds_dbm,
                    power_levels_dbm=r.power_levels_dbm,
                    ceiling_m=u.ceiling_m,
                    shadowing_db=u.shadowing_db,
                    reflection_loss_db=u.reflection_loss_db,
                    cable_loss_db=r.cable_loss_db
                    if r.cable_loss_db is not None
                    else rf.CABLE_LOSS_DB,
                    frequency_hz=(r.frequency_mhz * 1e6) if r.frequency_mhz else rf.FREQUENCY_HZ,
                )
                ant_off, chan_off, mhz = phase_offsets[r.id]
                phases = sim_phase.sweep_phases(
                    phase_rng,
                    hardware[r.id],
                    rel,
                    tag_z,
                    ant_idx,
                    read,
                    antenna_offsets_rad=ant_off,
                    channel_offset_rad=chan_off,
                    ceiling_m=u.ceiling_m,
                    reflection_loss_db=u.reflection_loss_db,
                    frequency_hz=mhz * 1e6,
                    noise_std_rad=u.phase_noise_std_rad,
                )
                rounds = []
                for n in range(tx.size):
                    rounds.append(
                        wire.ReadRound(
                            reader_id=r.id,
                            seq=seqs[r.id],
                            t=t,
                            antenna=r.antennas[int(ant_idx[n])].port,
                            tx_power_dbm=float(tx[n]),
                            reads=[
                                wire.TagRead(
                                    epc=tags[j].epc,
                                    phase_rad=float(phases[n, j]),
                                    channel_mhz=mhz,
                                )
                                for j in np.flatnonzero(read[n])
                            ],
                        )
                    )
                    seqs[r.id] += 1
                yield Publication(
                    sim_t, wire.reads_key(site.name, r.id), wire.encode(rounds), "reads"
                )


def _fixed_stream(
    world: WorldModel, unit: Unit, epoch: float, duration: float
) -> Iterator[Publication]:
    sc, site = world.scenario, world.site
    reader = site.reader(unit.entity)
    assert reader is not None
    fixed = sc.world.fixed
    rng = world.rng("unit", unit.name)
    phase_rng = world.rng("phase", unit.name)
    ant_off, chan_off, mhz = world.phase_offsets(reader)
    wavelength = sim_phase.wavelength_m(mhz * 1e6)
    # per antenna: its channel and the objects in front of it
    plan = []
    for ant in reader.antennas:
        objs = [
            o
            for o in site.objects
            if o.observed_by.reader == reader.id and o.observed_by.antenna == ant.port
        ]
        if not objs:
            continue
        channels = [
            Channel(
                model=world.object_path_loss(o.id),
                sigma_db=fixed.sigma_db,
                delta_p_db=fixed.delta_p_db,
                antenna_xy=(ant.pose.x, ant.pose.y),
                boresight_rad=ant.pose.theta,
            )
            for o in objs
        ]
        plan.append((reader.antennas.index(ant), ant, objs, channels))
    period = 1.0 / fixed.read_rate_hz
    repeat_every = max(1, round(TRUTH_REPEAT_S / period))
    n_rounds = int(duration / period + 1e-9)
    seq = 0
    current: dict[str, int] = {}
    for k in range(n_rounds + 1):
        sim_t = k * period
        t = epoch + sim_t
        for ai, ant, objs, channels in plan:
            reads: list[wire.TagRead] = []
            for obj, ch in zip(objs, channels, strict=True):
                placements = sc.object_truth(obj.id).placements
                idx = max(i for i, p in enumerate(placements) if p.t_s <= sim_t + 1e-9)
                p = placements[idx]
                if current.get(obj.id) != idx or k % repeat_every == 0:
                    current[obj.id] = idx
                    key, payload = _truth(site.name, obj.id, "object", t, p.x, p.y, p.theta)
                    yield Publication(sim_t, key, payload, "truth")
                offsets = tuple((tg.x, tg.y) for tg in obj.tags)
                xy = world_tags(offsets, np.array([[p.x, p.y, p.theta]]))[0]
                dist, phi = ch.polar(xy)
                rss = ch.sample(ch.mean_rss(xy), rng)
                phase = sim_phase.reported_phase(
                    phase_rng,
                    4.0 * np.pi * dist / wavelength,
                    ant_off[ai] + chan_off,
                    fixed.phase_noise_std_rad,
                )
                for tg, value, ang, ph in zip(obj.tags, rss, phi, phase, strict=True):
                    if abs(ang) < np.pi / 2 and value >= fixed.sensitivity_dbm:
                        reads.append(
                            wire.TagRead(
                                epc=tg.epc,
                                rssi_dbm=float(value),
                                phase_rad=float(ph),
                                channel_mhz=mhz,
                            )
                        )
            rnd = wire.ReadRound(reader_id=reader.id, seq=seq, t=t, antenna=ant.port, reads=reads)
            seq += 1
            yield Publication(
                sim_t, wire.reads_key(site.name, reader.id), wire.encode(rnd), "reads"
            )
