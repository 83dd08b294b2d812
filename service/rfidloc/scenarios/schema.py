"""The scenario document: ``site`` (the service's schema, imported) + ``world`` (the truth)."""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rfidloc.core.pathloss import PathLossModel
from rfidloc.sites import FloorMap, Site
from rfidloc.wire import Epc, Identifier
from rfidloc.yamldoc import DocumentError, parse_yaml, validate_document

if TYPE_CHECKING:
    from rfidloc.sim.motion import KidnappedRoute


class ScenarioError(ValueError):
    """A scenario that cannot run; the message starts with the offending field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Route(_Strict):
    """A polyline the robot drives at ``speed_m_s``, turning in place at the waypoints."""

    waypoints: list[tuple[float, float]] = Field(min_length=2)
    speed_m_s: float = Field(gt=0, le=5.0)
    turn_rate_rad_s: float = Field(0.5, gt=0, le=10.0)
    loop: bool = Field(True, description="drive back to the first waypoint and start over")
    start_delay_s: float = Field(0.0, ge=0, description="stand still this long first")

    @model_validator(mode="after")
    def _no_zero_segments(self) -> Self:
        for i in range(len(self.waypoints) - 1):
            (ax, ay), (bx, by) = self.waypoints[i], self.waypoints[i + 1]
            if math.hypot(bx - ax, by - ay) < 1e-9:
                raise ValueError(f"waypoints[{i + 1}]: repeats waypoint {i}")
        return self


class OdometryNoise(_Strict):
    """Error of the odometry the robot reports, per step ``dt`` with travel ``d``, turn ``a``.

    std of dx, dy: ``trans_std_per_s * dt + trans_std_frac * d``; std of dtheta:
    ``rot_std_per_s * dt + rot_std_frac * |a|`` (Mi eq. 1's sigma * dt, Deyle's fraction).
    """

    trans_std_per_s: float = Field(0.0, ge=0)
    trans_std_frac: float = Field(0.0, ge=0)
    rot_std_per_s: float = Field(0.0, ge=0)
    rot_std_frac: float = Field(0.0, ge=0)


class RobotTruth(_Strict):
    """A site robot's true motion and the rates of what it publishes."""

    id: Identifier
    route: Route
    odometry: OdometryNoise = Field(default_factory=OdometryNoise)
    step_s: float = Field(
        0.05, gt=0, le=1.0, description="odometry (and HF round) period, s (Mi: 50 ms)"
    )
    uhf_sweep_period_s: float = Field(
        0.1, ge=0.05, le=1.0, description="one 6x9 UHF sweep this often (Deyle: 50-100 ms)"
    )


class ObjectPlacement(_Strict):
    """From ``t_s`` on, the object's pivot (tag 1) is at (x, y) with heading ``theta``."""

    t_s: float = Field(ge=0)
    x: float
    y: float
    theta: float = 0.0


class ObjectTruth(_Strict):
    """A site object's placements over time (a move is a new placement)."""

    id: Identifier
    placements: list[ObjectPlacement] = Field(min_length=1)

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.placements[0].t_s != 0.0:
            raise ValueError("placements[0].t_s: the first placement must be at t_s = 0")
        for i in range(1, len(self.placements)):
            if self.placements[i].t_s <= self.placements[i - 1].t_s:
                raise ValueError(f"placements[{i}].t_s: placements must be in increasing time")
        return self


class UhfTag(_Strict):
    """A UHF tag in the world (Deyle: on a shelf or desk)."""

    epc: Epc
    x: float
    y: float
    z: float = Field(1.0, ge=0)


class HfNoise(_Strict):
    """HF floor-tag world: detection sphere (Mi eq. 5) and installation error of the tags."""

    centre_depth_m: float = Field(0.024, ge=0, description="h_c below the antenna")
    radius_m: float | None = Field(None, gt=0, description="None: the site antenna's radius")
    install_jitter_m: float = Field(0.0, ge=0, description="tag placement error std (Sec. 6)")
    miss_probability: float = Field(0.0, ge=0, lt=1, description="a detection is missed")


class UhfNoise(_Strict):
    """The true UHF world's departures from Deyle's model (as in the reproduction)."""

    ceiling_m: float = Field(2.85, gt=0)
    threshold_spread_db: float = Field(1.5, ge=0)
    shadowing_db: float = Field(2.0, ge=0)
    pattern_ripple_db: float = Field(1.0, ge=0)
    antenna_gain_offset_db: float = Field(0.5, ge=0)
    pointing_error_deg: float = Field(3.0, ge=0)
    reflection_loss_db: float = Field(2.0, ge=0)
    phase_noise_std_rad: float = Field(
        0.1, ge=0, description="reader phase noise per read (rfidloc.sim.phase)"
    )


class FixedReaderNoise(_Strict):
    """A fixed antenna's RSSI world (Saab eq. 3): shadowing, resolution, true pattern."""

    sigma_db: float = Field(1.0, ge=0, description="log-normal shadowing std")
    delta_p_db: float = Field(1.0, ge=0, description="reader RSSI resolution Delta P")
    true_path_loss: PathLossModel | None = Field(
        None, description="the world's path loss; None: the object's site model"
    )
    read_rate_hz: float = Field(100.0, gt=0, le=1000, description="inventory rounds per second")
    sensitivity_dbm: float = Field(-90.0, description="weaker tags are not reported")
    phase_noise_std_rad: float = Field(
        0.1, ge=0, description="reader phase noise per read (rfidloc.sim.phase)"
    )


class KidnapPose(_Strict):
    """Where a kidnapped robot is put down (world frame, metres and radians)."""

    x: float = Field(allow_inf_nan=False)
    y: float = Field(allow_inf_nan=False)
    theta: float = Field(0.0, allow_inf_nan=False)


class Kidnap(_Strict):
    """At ``at_s`` the robot's true pose jumps to ``to`` while its odometry does not show it.

    After the jump the robot keeps driving its route, rigidly moved so that the route's pose
    at ``at_s`` lands on ``to`` (:class:`rfidloc.sim.motion.KidnappedRoute`).
    """

    robot: Identifier
    at_s: float = Field(ge=0, allow_inf_nan=False, description="simulated seconds")
    to: KidnapPose


class World(_Strict):
    """The truth the emulators play."""

    robots: list[RobotTruth] = Field(default_factory=list)
    kidnaps: list[Kidnap] = Field(default_factory=list, description="teleports of robots")
    objects: list[ObjectTruth] = Field(default_factory=list)
    uhf_tags: list[UhfTag] = Field(default_factory=list)
    hf: HfNoise = Field(default_factory=HfNoise)
    uhf: UhfNoise = Field(default_factory=UhfNoise)
    fixed: FixedReaderNoise = Field(default_factory=FixedReaderNoise)


class Scenario(_Strict):
    """A whole scenario."""

    name: Identifier
    description: str = ""
    duration_s: float = Field(gt=0, le=24 * 3600)
    site: Site
    world: World

    @model_validator(mode="after")
    def _cross_check(self) -> Self:
        site, world = self.site, self.world
        truths = {r.id for r in world.robots}
        for i, r in enumerate(world.robots):
            if site.robot(r.id) is None:
                raise ValueError(f"world.robots[{i}].id: {r.id!r} is not a robot of the site")
            if [x.id for x in world.robots].count(r.id) > 1:
                raise ValueError(f"world.robots[{i}].id: {r.id!r} is listed twice")
            spec = site.robot(r.id)
            assert spec is not None
            has_hf = any(rd.band == "hf" for rd in site.readers if rd.robot == r.id)
            if has_hf and abs(r.step_s - spec.hf_period_s) > 1e-9:
                raise ValueError(
                    f"world.robots[{i}].step_s: {r.step_s} differs from the site's "
                    f"hf_period_s {spec.hf_period_s}"
                )
        for i, robot in enumerate(site.robots):
            if robot.id not in truths:
                raise ValueError(
                    f"world.robots: site robot {robot.id!r} (site.robots[{i}]) has no route"
                )
        objects = {o.id for o in world.objects}
        for i, o in enumerate(world.objects):
            if site.object(o.id) is None:
                raise ValueError(f"world.objects[{i}].id: {o.id!r} is not an object of the site")
        for i, obj in enumerate(site.objects):
            if obj.id not in objects:
                raise ValueError(
                    f"world.objects: site object {obj.id!r} (site.objects[{i}]) has no placement"
                )
        self._check_kidnaps()
        epcs = [t.epc for t in world.uhf_tags]
        for i, e in enumerate(epcs):
            if epcs.index(e) != i:
                raise ValueError(f"world.uhf_tags[{i}].epc: {e} is listed twice")
        uhf_robots = [r.id for r in site.robots if r.estimator("uhf_tag_pf") is not None]
        if uhf_robots and not world.uhf_tags:
            raise ValueError(f"world.uhf_tags: robot {uhf_robots[0]!r} tracks UHF tags; list some")
        for rd in site.readers:
            if rd.band == "uhf" and rd.robot is not None and not rd.power_levels_dbm:
                raise ValueError(f"site.readers: UHF reader {rd.id!r} needs power_levels_dbm")
        return self

    def _check_kidnaps(self) -> None:
        """Each kidnap names a robot of the world, happens in the run, in time order per
        robot, and puts the robot (and the rest of its route) on its floor map."""
        previous: dict[str, float] = {}
        for i, k in enumerate(self.world.kidnaps):
            field = f"world.kidnaps[{i}]"
            truth = next((r for r in self.world.robots if r.id == k.robot), None)
            if truth is None:
                raise ValueError(f"{field}.robot: {k.robot!r} is not a robot of the world")
            if k.at_s >= self.duration_s:
                raise ValueError(
                    f"{field}.at_s: {k.at_s} is not before the end of the run "
                    f"(duration_s {self.duration_s})"
                )
            if k.at_s <= previous.get(k.robot, -1.0):
                raise ValueError(f"{field}.at_s: kidnaps of {k.robot!r} must be in increasing time")
            previous[k.robot] = k.at_s
        for truth in self.world.robots:
            spec = self.site.robot(truth.id)
            fmap = self.site.floor_map(spec.floor_map) if spec and spec.floor_map else None
            if fmap is None:
                continue
            lo, hi = floor_bounds(fmap)
            route = self.truth_route(truth.id)
            for i, k in enumerate(self.world.kidnaps):
                if k.robot != truth.id:
                    continue
                field = f"world.kidnaps[{i}].to"
                if not (lo[0] <= k.to.x <= hi[0] and lo[1] <= k.to.y <= hi[1]):
                    raise ValueError(
                        f"{field}: ({k.to.x}, {k.to.y}) is off floor map {fmap.id!r} "
                        f"(x {lo[0]:g}..{hi[0]:g}, y {lo[1]:g}..{hi[1]:g})"
                    )
                end = next(
                    (
                        n.at_s
                        for n in self.world.kidnaps[i + 1 :]
                        if n.robot == truth.id and n.at_s > k.at_s
                    ),
                    self.duration_s,
                )
                for t in route.corner_times(k.at_s, end):
                    x, y, _ = route.pose_at(t)
                    if not (
                        lo[0] - 1e-9 <= x <= hi[0] + 1e-9 and lo[1] - 1e-9 <= y <= hi[1] + 1e-9
                    ):
                        raise ValueError(
                            f"{field}: after the kidnap the route leaves floor map {fmap.id!r} "
                            f"at t = {t:.2f} s ({x:.2f}, {y:.2f})"
                        )

    # ------------------------------------------------------------ views

    def kinds(self) -> list[str]:
        """Estimator kinds the scenario exercises, in a stable order."""
        kinds = {k for k, _ in self.site.estimator_entities()}
        return [k for k in ("hf_mcl", "uhf_tag_pf", "map_match") if k in kinds]

    def robot_truth(self, robot_id: str) -> RobotTruth:
        """The world entry of a site robot."""
        return next(r for r in self.world.robots if r.id == robot_id)

    def truth_route(self, robot_id: str) -> KidnappedRoute:
        """A robot's true motion: its route with its kidnaps (odometry never sees these)."""
        from rfidloc.sim.motion import KidnappedRoute, RouteDriver

        route = self.robot_truth(robot_id).route
        driver = RouteDriver(
            route.waypoints,
            route.speed_m_s,
            route.turn_rate_rad_s,
            loop=route.loop,
            start_delay_s=route.start_delay_s,
        )
        kidnaps = [
            (k.at_s, (k.to.x, k.to.y, k.to.theta))
            for k in self.world.kidnaps
            if k.robot == robot_id
        ]
        return KidnappedRoute(driver, kidnaps)

    def object_truth(self, object_id: str) -> ObjectTruth:
        """The world entry of a site object."""
        return next(o for o in self.world.objects if o.id == object_id)


def floor_bounds(fmap: FloorMap) -> tuple[np.ndarray, np.ndarray]:
    """(min x, min y), (max x, max y) of a floor map's tags: where a robot can be put down."""
    xy = np.array([(t.x, t.y) for t in fmap.all_tags()], dtype=float)
    return xy.min(axis=0), xy.max(axis=0)


def with_kidnap(
    scenario: Scenario, *, at_s: float, to: tuple[float, float, float], robot: str | None = None
) -> Scenario:
    """``scenario`` with one more kidnap (``rfidloc emulate --kidnap-at/--kidnap-to``),
    validated like a kidnap written in the file; ``robot`` may be left out when the world has
    exactly one robot."""
    if robot is None:
        ids = [r.id for r in scenario.world.robots]
        if len(ids) != 1:
            raise ScenarioError(
                f"--kidnap-robot: the scenario has {len(ids)} robots ({', '.join(ids)}); "
                "say which one"
            )
        robot = ids[0]
    doc = scenario.model_dump(mode="json")
    x, y, theta = to
    doc["world"]["kidnaps"].append(
        {"robot": robot, "at_s": at_s, "to": {"x": x, "y": y, "theta": theta}}
    )
    return parse_scenario(doc, source=f"{scenario.name} + kidnap")


def parse_scenario(doc: Any, *, source: str = "scenario") -> Scenario:
    """Validate a parsed document; raise :class:`ScenarioError` naming the field."""
    return validate_document(Scenario, doc, source, "a scenario", ScenarioError)


def _data_dir() -> Any:
    return resources.files("rfidloc.scenarios") / "data"


def bundled_names() -> list[str]:
    """Names of the bundled scenarios (file stems in ``scenarios/data``)."""
    return sorted(
        p.name.removesuffix(".yaml") for p in _data_dir().iterdir() if p.name.endswith(".yaml")
    )


def scenario_text(name_or_path: str | Path) -> tuple[str, str]:
    """(YAML text, source label) of a bundled name or a file path."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml", ".json") or path.exists():
        if not path.is_file():
            raise ScenarioError(f"{path}: no such scenario file")
        return path.read_text(encoding="utf-8"), str(path)
    name = str(name_or_path)
    if name not in bundled_names():
        raise ScenarioError(
            f"{name}: not a bundled scenario ({', '.join(bundled_names())}) nor a file"
        )
    return (_data_dir() / f"{name}.yaml").read_text(encoding="utf-8"), name


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a bundled scenario by name, or a YAML file by path."""
    text, source = scenario_text(name_or_path)
    try:
        doc = parse_yaml(text, source)
    except DocumentError as exc:
        raise ScenarioError(str(exc)) from None
    return parse_scenario(doc, source=source)


def site_yaml(scenario: Scenario) -> str:
    """The scenario's site as the YAML ``rfidloc serve --site`` loads."""
    return yaml.safe_dump(scenario.site.model_dump(mode="json", exclude_none=True), sort_keys=False)
