"""Sites: list, read, create or replace, delete."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Path, Response, status
from fastapi.concurrency import run_in_threadpool

from rfidloc.api_models import (
    FloorDisc,
    FloorPlanInfo,
    Problem,
    SiteClosed,
    SiteList,
    SitePut,
    SiteSummary,
)
from rfidloc.core.estimators.hf_mcl import HfMclConfig
from rfidloc.estimation import ResolvedSpec, resolve_site
from rfidloc.floorplan import FloorPlanImage
from rfidloc.service import heap
from rfidloc.service.api.deps import EngineDep, Reader, SiteDep, State, Writer
from rfidloc.service.facade import Facade
from rfidloc.sites import Site
from rfidloc.wire import ID_PATTERN

router = APIRouter(prefix="/sites", tags=["sites"])

SiteName = Annotated[str, Path(pattern=ID_PATTERN, description="site name (a key chunk)")]
NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"model": Problem}}


def _summary(site: Site, n_entities: int) -> SiteSummary:
    return SiteSummary(
        name=site.name,
        description=site.description,
        readers=len(site.readers),
        robots=len(site.robots),
        objects=len(site.objects),
        entities=n_entities,
    )


def floor_discs(resolved: Iterable[ResolvedSpec]) -> list[FloorDisc]:
    """Each HF robot's detection disc in the tag plane, from its validated MCL config."""
    return [
        FloorDisc(
            robot_id=spec.entity_id,
            radius_m=config.horizontal_radius_m,
            sphere_radius_m=config.detection_radius_m,
            antenna_height_m=config.reader_height_m,
            centre_depth_m=config.detection_centre_depth_m,
            tag_height_m=config.tag_height_m,
        )
        for spec in resolved
        if isinstance(config := spec.config, HfMclConfig)
    ]


@router.get("", response_model=SiteList, dependencies=[Reader])
def list_sites(engine: EngineDep) -> SiteList:
    """Every loaded site."""
    out = []
    for name in engine.site_names():
        runtime = engine.site(name)
        if runtime is not None:
            out.append(_summary(runtime.site, Facade(engine).n_estimators(runtime)))
    return SiteList(sites=out)


@router.get("/{site}", response_model=Site, responses=NOT_FOUND, dependencies=[Reader])
def get_site(runtime: SiteDep) -> Site:
    """The site document."""
    return runtime.site


@router.put(
    "/{site}",
    response_model=SitePut,
    responses={422: {"model": Problem}, 401: {"model": Problem}, 413: {"model": Problem}},
    dependencies=[Writer],
)
async def put_site(site: SiteName, doc: Annotated[Site, Body()], engine: EngineDep) -> SitePut:
    """Create or replace a site; estimators whose config is unchanged keep their state.

    The answer says what the service derived from the document (each HF robot's detection
    disc in the tag plane) and names any deprecated field it uses. Rules the schema cannot
    state answer 422 naming the field: the document's ``name`` is the path's site, a
    lattice holds at most 1,000,000 tags, an EPC appears once per floor map, and the
    estimators' own site checks (e.g. a UHF sweep needs a transmit power)."""
    if doc.name != site:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"name: the document names site {doc.name!r} but the path says {site!r}",
        )
    if doc.floor_plan is not None:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            "floor_plan: only a site file loaded at start-up (--site) can name an image; "
            "a document sent over the API cannot make the service read files",
        )
    try:
        created = await run_in_threadpool(engine.put_site, doc)
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    discs = await run_in_threadpool(lambda: floor_discs(resolve_site(doc)))
    # a replaced site's estimators are frozen garbage now: one full collection frees them; a
    # new site replaced nothing, so collecting what was made since the last freeze will do
    await run_in_threadpool(heap.freeze if created else heap.refreeze)
    runtime = engine.site(site)
    n = Facade(engine).n_estimators(runtime) if runtime else 0
    return SitePut(
        name=site, created=created, entities=n, floor_discs=discs, notes=doc.deprecations()
    )


def _plan(runtime: SiteDep, state: State) -> FloorPlanImage:
    plan = state.floor_plans.get(runtime.site.name)
    if plan is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"site {runtime.site.name!r} has no floor plan"
        )
    return plan


@router.get(
    "/{site}/floor-plan",
    response_model=FloorPlanInfo,
    responses=NOT_FOUND,
    dependencies=[Reader],
)
def floor_plan(runtime: SiteDep, state: State) -> FloorPlanInfo:
    """Where the site's floor plan lies in the site frame, and its image's URL."""
    plan = _plan(runtime, state)
    return FloorPlanInfo(
        url="floor-plan.png",
        width_px=plan.width_px,
        height_px=plan.height_px,
        resolution_m=plan.resolution_m,
        origin=plan.origin,
        opacity=plan.opacity,
    )


@router.get(
    "/{site}/floor-plan.png",
    response_class=Response,
    responses=NOT_FOUND | {200: {"content": {"image/png": {}}}},
    dependencies=[Reader],
)
def floor_plan_png(runtime: SiteDep, state: State) -> Response:
    """The site's floor plan image (PNG; an occupancy map in RViz's greys)."""
    return Response(_plan(runtime, state).png, media_type="image/png")


@router.delete(
    "/{site}",
    status_code=204,
    responses=NOT_FOUND | {401: {"model": Problem}},
    dependencies=[Writer],
)
async def delete_site(site: SiteName, engine: EngineDep) -> None:
    """Delete a site with its history and snapshots."""
    if not await run_in_threadpool(engine.delete_site, site):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"unknown site {site!r}")
    await run_in_threadpool(heap.refreeze)


@router.post(
    "/{site}/close",
    status_code=202,
    response_model=SiteClosed,
    responses=NOT_FOUND | {401: {"model": Problem}},
    dependencies=[Writer],
)
async def close_site(site: SiteName, engine: EngineDep) -> SiteClosed:
    """Close every open sampling period and sweep once the work queued before has run, as
    the estimators' idle timers would (a replay's end: a site with ``clock: replay`` has no
    idle timer, docs/replay.md); their poses are published as usual."""
    try:
        n = await run_in_threadpool(engine.close_site, site)
    except KeyError:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"unknown site {site!r}") from None
    return SiteClosed(name=site, estimators=n)
