"""Request and response bodies of the REST API (the pose itself is ``wire.PoseMessage``).

The wire contract (:mod:`rfidloc.wire`) and pydantic only: clients import this module without
the estimation core (no scipy).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat

from rfidloc.wire import DropReason, EntityKind, Identifier


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Health(_Body):
    status: Literal["ok"] = "ok"
    version: str


class Ready(_Body):
    ready: bool
    engine: bool
    zenoh: bool | None = Field(description="None when Zenoh is disabled")
    storage: bool = Field(
        True, description="False while SQLite writes fail (poses are kept in memory meanwhile)"
    )
    storage_error: str | None = Field(None, description="the last SQLite failure, if failing")
    storage_mode: Literal["read-write", "read-only", "memory"] = Field(
        "read-write",
        description="how the database opened: read-only (or memory) when it could not be "
        "written at start-up (a full disk); the service then runs in memory",
    )
    sites: list[str]
    instance: str = Field(
        "rfidloc",
        description="this service's instance id (RFIDLOC_INSTANCE): a supervisor that started "
        "it with a unique one knows that the service answering is its own",
    )
    zenoh_id: str | None = Field(
        None,
        description="the Zenoh session id of this instance (None: Zenoh disabled or closed): a "
        "Zenoh client can take pose query replies from this session only "
        "(rfidloc_client ZenohPoses.latest(trusted=...))",
    )


class SiteSummary(_Body):
    name: str
    description: str
    readers: int
    robots: int
    objects: int
    entities: int


class SiteList(_Body):
    sites: list[SiteSummary]


class FloorDisc(_Body):
    """Where an HF robot's readers detect floor tags: the disc the detection sphere (Mi eq. 5)
    cuts in the tag plane, radius sqrt(R^2 - (h_a - h_c - z_tag)^2), as its MCL uses it."""

    robot_id: str
    radius_m: float = Field(description="radius of the detection disc in the tag plane")
    sphere_radius_m: float = Field(description="R, the detection sphere's radius")
    antenna_height_m: float = Field(description="h_a, the antennas' height above the floor")
    centre_depth_m: float = Field(description="h_c, the sphere centre's depth below h_a")
    tag_height_m: float = Field(description="z_tag, the floor tags' height")

    def text(self) -> str:
        """One line for a person."""
        mm = 1000.0
        return (
            f"{self.robot_id}: HF floor disc radius {self.radius_m * mm:.1f} mm (detection "
            f"sphere R {self.sphere_radius_m * mm:.1f} mm centred "
            f"{self.centre_depth_m * mm:.1f} mm below antennas at "
            f"{self.antenna_height_m * mm:.1f} mm, tags at {self.tag_height_m * mm:.1f} mm)"
        )


class SitePut(_Body):
    name: str
    created: bool
    entities: int
    floor_discs: list[FloorDisc] = Field(
        default_factory=list, description="each HF robot's detection disc, derived from the site"
    )
    notes: list[str] = Field(
        default_factory=list, description="deprecated field names the document uses"
    )


class FloorPlanInfo(_Body):
    """Where the site's floor plan image lies in the site frame (docs/maps.md)."""

    url: str = Field(description="the PNG")
    width_px: int
    height_px: int
    resolution_m: PositiveFloat = Field(description="metres per pixel")
    origin: tuple[float, float, float] = Field(
        description="[x, y, yaw] of the image's lower-left pixel corner, site frame"
    )
    opacity: float


class SiteClosed(_Body):
    name: str
    estimators: int = Field(description="estimators asked to close their open period or sweep")


class Entity(_Body):
    entity_id: str
    kind: str
    estimator: str
    variant: str
    status: str
    updates: int | None = Field(
        description="updates applied here; null for another instance's entity (mirror_poses)"
    )
    last_update: float | None


class EntityList(_Body):
    site: str
    entities: list[Entity]


class Particles(_Body):
    entity_id: str
    n: int
    xy: list[list[float]]
    theta: list[float] | None
    w: list[float]


class InitialPose(_Body):
    """A known pose (site frame) to restart around; finite numbers only, on the entity's
    map (the estimator refuses a pose off it with 422)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    x: float = Field(description="m, site frame")
    y: float = Field(description="m, site frame")
    theta: float = Field(0.0, description="rad")
    std: tuple[PositiveFloat, PositiveFloat, PositiveFloat] | None = Field(
        None, description="spread (m, m, rad), each > 0; None: the estimator's default"
    )


class RoundDrop(_Body):
    index: int
    reason: DropReason
    detail: str


class ReadsAccepted(_Body):
    accepted: int
    dropped: list[RoundDrop]


class Problem(_Body):
    detail: str | list[dict[str, object]] | dict[str, object]


WS_MAX_FILTER_ITEMS = 10_000
"""Most entity ids one WebSocket filter may list."""


class WsFilterSpec(_Body):
    """Which poses a WebSocket client wants: one site (``None``: every site), the entities
    (``robot``, ``object`` or ``{robot}/tags/{EPC}`` ids) and kinds it lists (empty or
    ``None``: every one). The query of ``/api/v1/ws`` (comma-separated lists) and the
    ``subscribe`` message are validated by it; an invalid one changes nothing."""

    site: Identifier | None = None
    entities: list[Annotated[str, Field(min_length=1, max_length=300)]] | None = Field(
        None, max_length=WS_MAX_FILTER_ITEMS
    )
    kinds: list[EntityKind] | None = Field(None, max_length=3)
    events: bool | None = Field(
        None,
        description='also the zone and entity events (``{"type": "events"}`` messages) '
        "of the entities and kinds the filter selects",
    )
    zones: list[Identifier] | None = Field(
        None, max_length=WS_MAX_FILTER_ITEMS, description="events of these zones only"
    )


class WsSubscribe(WsFilterSpec):
    """The client's message ``{"type": "subscribe", ...}``: omitted keys keep their value."""

    type: Literal["subscribe"]


class ZoneProperties(_Body):
    """A zone's settings (site document ``zones[]``) and who is inside it now."""

    name: str
    kind: Literal["area", "dock_door", "shelf"]
    dwell_s: float | None
    exit_delay_s: float
    p_in: float
    p_out: float
    occupants: list[str] = Field(description="entities inside it now (entered, not exited)")


class ZoneFeature(_Body):
    """One zone as a GeoJSON Feature (``id``: the zone id)."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: dict[str, object] = Field(description="GeoJSON Polygon or MultiPolygon, site m")
    properties: ZoneProperties


class ZoneCollection(_Body):
    """A site's zones as a GeoJSON FeatureCollection. Coordinates are site metres in the
    site's world frame (``crs: local``), not RFC 7946's WGS84."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    crs: Literal["local"] = "local"
    site: Identifier
    features: list[ZoneFeature]
