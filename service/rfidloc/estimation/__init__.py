"""The estimation layer: estimator plug-ins, their registry, and how a site feeds them.

Pure Python above the core (:mod:`rfidloc.core`) and the site document
(:mod:`rfidloc.sites`), below the service: no threads, no Zenoh, no HTTP, no clocks. One
module per estimator kind exports one :class:`~rfidloc.estimation.base.EstimatorPlugin`
(``PLUGIN``); :data:`ESTIMATORS` maps each kind name to it. Adding an estimator is one
module and one line in ``_BUILT_IN`` (or :func:`register` at run time).

The site document validates estimator kinds and calls each plug-in's site checks through
this registry, importing it only when it validates (this package imports :mod:`rfidloc.sites`
at import time, never the other way round).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from types import MappingProxyType
from typing import Any

from rfidloc.estimation import fixed_tag, hf_mcl, map_match, uhf_tag_pf
from rfidloc.estimation.base import (
    FAITHFUL,
    ActionNotSupported,
    EntityInfo,
    EntityKind,
    EstimatorPlugin,
    Feeder,
    Output,
    ResolvedSpec,
    Resources,
    Route,
    overlay,
    validated,
)
from rfidloc.sites import EstimatorSpec, Site

__all__ = [
    "ESTIMATORS",
    "FAITHFUL",
    "ActionNotSupported",
    "EntityInfo",
    "EntityKind",
    "EstimatorPlugin",
    "Feeder",
    "Output",
    "ResolvedSpec",
    "Resources",
    "Route",
    "build_feeders",
    "check_site",
    "feeders_by_antenna",
    "feeders_by_robot",
    "plugin",
    "register",
    "registered",
    "resolve_site",
    "routes",
]

_BUILT_IN: tuple[EstimatorPlugin[Any], ...] = (
    hf_mcl.PLUGIN,
    uhf_tag_pf.PLUGIN,
    map_match.PLUGIN,
    fixed_tag.PLUGIN,
)

_REGISTRY: dict[str, EstimatorPlugin[Any]] = {p.kind: p for p in _BUILT_IN}

ESTIMATORS: Mapping[str, EstimatorPlugin[Any]] = MappingProxyType(_REGISTRY)
"""Estimator kind name -> plug-in, in registration order (a read-only view)."""


def register(estimator: EstimatorPlugin[Any]) -> None:
    """Add a plug-in to :data:`ESTIMATORS` (before the sites that use it are loaded)."""
    if estimator.kind in _REGISTRY and _REGISTRY[estimator.kind] is not estimator:
        raise ValueError(f"estimator kind {estimator.kind!r} is registered already")
    if FAITHFUL not in estimator.variants:
        raise ValueError(f"{estimator.kind}: variants must include {FAITHFUL!r}")
    _REGISTRY[estimator.kind] = estimator


@contextmanager
def registered(estimator: EstimatorPlugin[Any]) -> Iterator[EstimatorPlugin[Any]]:
    """:func:`register` for the duration of a ``with`` block."""
    register(estimator)
    try:
        yield estimator
    finally:
        _REGISTRY.pop(estimator.kind, None)


def plugin(kind: str) -> EstimatorPlugin[Any]:
    """The plug-in of ``kind``; ValueError naming the known kinds otherwise."""
    found = _REGISTRY.get(kind)
    if found is None:
        raise ValueError(f"unknown estimator {kind!r}; known: {', '.join(_REGISTRY)}")
    return found


def check_site(site: Site) -> None:
    """Every check of the plug-ins the site uses (ValueError naming the site field)."""
    for kind in dict.fromkeys(spec.kind for _, _, spec in site.estimator_specs()):
        plugin(kind).check_site(site)


def routes(site: Site, reader_id: str, antenna: int) -> list[Route]:
    """Estimators fed by one antenna of one reader, by every plug-in's routing rule."""
    reader = site.reader(reader_id)
    if reader is None or reader.antenna(antenna) is None:
        return []
    return [
        Route(kind, entity)
        for kind, p in _REGISTRY.items()
        for entity in p.routes(site, reader_id, antenna)
    ]


def resolve_site(site: Site) -> list[ResolvedSpec]:
    """Validate every estimator config the site implies; errors name the site field.

    A config is the fields the site determines (the plug-in's ``derive``), under the
    variant's overlay (a site variant's ``params``, else the plug-in's built-in variant of
    that name), under the entity's own ``params``.
    """
    out: list[ResolvedSpec] = []
    for where, entity_id, spec in site.estimator_specs():
        est = plugin(spec.kind)
        fields = _fields(site, est, entity_id, spec, where)
        config = validated(est.config_class, fields, f"{where}.params")
        out.append(ResolvedSpec(spec.kind, entity_id, spec.variant, config, site))
    return out


def _fields(
    site: Site, est: EstimatorPlugin[Any], entity_id: str, spec: EstimatorSpec, where: str
) -> dict[str, Any]:
    variant = site.variant(spec.variant)
    if variant is not None:
        preset: Mapping[str, Any] = variant.params
    elif spec.variant in est.variants:
        preset = est.variants[spec.variant]
    else:
        raise ValueError(
            f"{where}.variant: unknown variant {spec.variant!r} (not a site variant and not "
            f"one of {spec.kind}'s: {', '.join(est.variants)})"
        )
    return overlay(est.derive(site, entity_id), preset, spec.params)


def build_feeders(
    specs: Sequence[ResolvedSpec], *, seed: int, resources: Resources | None = None
) -> list[Feeder[Any]]:
    """The feeders of resolved estimators (each plug-in builds those of its kind)."""
    res = resources if resources is not None else Resources()
    by_kind: dict[str, list[ResolvedSpec]] = {}
    for spec in specs:
        by_kind.setdefault(spec.kind, []).append(spec)
    return [
        f
        for kind, group in by_kind.items()
        for f in plugin(kind).feeders(group, seed=seed, resources=res)
    ]


def feeders_by_antenna(
    site: Site, feeders: Iterable[Feeder[Any]]
) -> dict[tuple[str, int], list[Feeder[Any]]]:
    """(reader, antenna) -> the distinct feeders its rounds go to, in route order (every
    antenna of the site has an entry, empty when it feeds nothing)."""
    owner = {(f.kind, e): f for f in feeders for e in f.routed_entities()}
    table: dict[tuple[str, int], list[Feeder[Any]]] = {}
    for reader in site.readers:
        for antenna in reader.antennas:
            found = (
                owner.get((r.kind, r.entity_id)) for r in routes(site, reader.id, antenna.port)
            )
            table[(reader.id, antenna.port)] = list(
                {id(f): f for f in found if f is not None}.values()
            )
    return table


def feeders_by_robot(site: Site, feeders: Iterable[Feeder[Any]]) -> dict[str, list[Feeder[Any]]]:
    """Robot id -> its feeders (the ones its odometry goes to)."""
    robots = {r.id for r in site.robots}
    out: dict[str, list[Feeder[Any]]] = {}
    for f in feeders:
        if f.entity_id in robots:
            out.setdefault(f.entity_id, []).append(f)
    return out
