"""What a site document costs in memory, estimated without building it.

A site is budgeted as a whole (``RFIDLOC_SITE_MAX_BYTES``): every floor map's tags (explicit
and lattice, counted, not generated), every object's tags, and every estimator's largest
particle set (each ``max_particles`` in its validated config). The per-item figures are
upper-end measurements on this code: a generated lattice tag held about 610 B (1,000,000
tags: about 610 MB), a particle a few float64 fields plus the resampling copies.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pydantic import BaseModel

from rfidloc.estimation.base import ResolvedSpec
from rfidloc.sites import Site

TAG_BYTES = 640
"""Bytes per floor or object tag held (a generated lattice tag measured about 610 B)."""
PARTICLE_BYTES = 96
"""Bytes per particle: x, y, theta, weight as float64 and the resampling copies."""


@dataclass(frozen=True)
class Cost:
    """One field of a site document and its estimated bytes."""

    field: str
    what: str
    n_bytes: int


def _max_particles(config: BaseModel) -> int:
    """The sum of every ``max_particles`` in a config and its nested models."""
    total = 0
    for name in type(config).model_fields:
        value = getattr(config, name)
        if name == "max_particles" and isinstance(value, int):
            total += value
        elif isinstance(value, BaseModel):
            total += _max_particles(value)
    return total


def site_costs(site: Site, resolved: Sequence[ResolvedSpec]) -> list[Cost]:
    """The site's costs per field, largest first; ``resolved`` is ``resolve_site(site)``."""
    out: list[Cost] = []
    for i, fm in enumerate(site.floor_maps):
        n = len(fm.tags) + (fm.lattice.nx * fm.lattice.ny if fm.lattice else 0)
        out.append(Cost(f"floor_maps[{i}]", f"{n:,} tags", n * TAG_BYTES))
    for i, obj in enumerate(site.objects):
        out.append(Cost(f"objects[{i}].tags", f"{len(obj.tags):,} tags", len(obj.tags) * TAG_BYTES))
    for (where, _, _), spec in zip(site.estimator_specs(), resolved, strict=True):
        n = _max_particles(spec.config)
        if n:
            out.append(Cost(f"{where}.params", f"{n:,} particles", n * PARTICLE_BYTES))
    return sorted(out, key=lambda c: -c.n_bytes)


def check_budget(site: Site, resolved: Sequence[ResolvedSpec], max_bytes: int) -> int:
    """The site's estimated bytes; ValueError naming the largest field and the estimate
    when over ``max_bytes`` (0: no limit)."""
    costs = site_costs(site, resolved)
    total = sum(c.n_bytes for c in costs)
    if max_bytes > 0 and total > max_bytes:
        top = costs[0]
        raise ValueError(
            f"{top.field}: the site is estimated at {_size(total)}, over the budget of "
            f"{_size(max_bytes)} (RFIDLOC_SITE_MAX_BYTES); the largest part is {top.field} "
            f"({top.what}, {_size(top.n_bytes)})"
        )
    return total


def _size(n: int) -> str:
    """``n`` bytes in MiB, or KiB below 1 MiB."""
    return f"{n / 2**20:,.0f} MiB" if n >= 2**20 else f"{n / 2**10:,.1f} KiB"
