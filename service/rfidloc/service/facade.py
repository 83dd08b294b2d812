"""What the API (REST, WebSocket, forwarded Zenoh queries) asks of the engine, in one place.

Latest poses, history, entities, particles and actions of a loaded site; the route handlers
call only this, never the engine's slots or feeders. Errors are :class:`FacadeError` with
the HTTP status they mean (the forwarded Zenoh answers carry the same).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from rfidloc import wire
from rfidloc.api_models import Entity, InitialPose, Particles
from rfidloc.estimation import ActionNotSupported, Feeder
from rfidloc.service.engine import Engine, SiteRuntime, Slot
from rfidloc.service.publication import PoseDoc

ACTIONS = ("initial_pose", "relocalise", "reset")

R = TypeVar("R")


class FacadeError(Exception):
    """A request the façade cannot serve; ``status`` is the HTTP status it means."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


class Facade:
    """The engine as the API sees it (see the module docstring)."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    @property
    def mirror_poses(self) -> bool:
        """Whether this instance keeps the poses other instances publish."""
        return self.engine.settings.mirror_poses

    # ------------------------------------------------------------ lookups

    def slots(self, runtime: SiteRuntime, entity_id: str, estimator: str | None) -> list[Slot]:
        """Slots of ``entity_id`` here, a robot's own before its tags (404 unknown, 421
        another instance's)."""
        found = runtime.slots_of(entity_id, estimator)
        if not found and runtime.is_foreign(entity_id, estimator):
            raise FacadeError(
                421,
                f"{entity_id!r} in site {runtime.site.name!r} is estimated by another instance "
                "(RFIDLOC_SHARD_READERS); ask that one",
            )
        if not found:
            raise FacadeError(404, f"unknown entity {entity_id!r} in site {runtime.site.name!r}")
        return found

    def elsewhere(self, runtime: SiteRuntime, entity_id: str, estimator: str | None) -> bool:
        """Another instance runs the estimator asked for, and this one none of the entity's."""
        return not runtime.slots_of(entity_id, estimator) and runtime.is_foreign(
            entity_id, estimator
        )

    def runs(self, runtime: SiteRuntime, entity_id: str, estimator: str | None) -> bool:
        """Whether this instance runs an estimator (``estimator``, else any) of the entity."""
        return bool(runtime.slots_of(entity_id, estimator))

    def n_estimators(self, runtime: SiteRuntime) -> int:
        """How many estimator slots of the site run here."""
        return len(runtime.slots)

    # ------------------------------------------------------------ poses

    def latest_poses(self, runtime: SiteRuntime, kinds: set[str] | None = None) -> list[PoseDoc]:
        """The latest pose of every entity of the site that has one (of ``kinds``)."""
        return [
            p
            for p in self.engine.latest(runtime.site.name).values()
            if kinds is None or p["kind"] in kinds
        ]

    def pose(self, runtime: SiteRuntime, entity_id: str) -> wire.PoseMessage:
        """The latest published pose, else the estimator's current estimate (not yet
        published)."""
        doc = self.engine.publication.latest_pose(runtime.site.name, entity_id)
        if doc is not None:
            return wire.PoseMessage.model_validate(doc)
        if self.mirror_poses and runtime.is_foreign(entity_id):
            raise FacadeError(
                404,
                f"no pose yet for {entity_id!r} in site {runtime.site.name!r} from the instance "
                "that estimates it",
            )
        for slot in self.slots(runtime, entity_id, None):
            outputs = self._read(runtime, slot, lambda f: f.outputs({entity_id}))
            for out in outputs:
                return out.pose_message(runtime.site.name, time.time())
        raise FacadeError(404, f"no pose yet for {entity_id!r} in site {runtime.site.name!r}")

    def robot_tags(self, runtime: SiteRuntime, robot_id: str) -> list[PoseDoc]:
        """Latest estimates of the tags a robot tracks, in the robot frame."""
        self._robot(runtime, robot_id)
        prefix = f"{robot_id}/tags/"
        return [
            p for eid, p in self.engine.latest(runtime.site.name).items() if eid.startswith(prefix)
        ]

    def robot_tag(self, runtime: SiteRuntime, robot_id: str, epc: str) -> PoseDoc:
        """Latest estimate of one tag relative to a robot."""
        self._robot(runtime, robot_id)
        doc = self.engine.publication.latest_pose(
            runtime.site.name, wire.tag_entity_id(robot_id, epc)
        )
        if doc is None:
            raise FacadeError(404, f"robot {robot_id!r} tracks no tag {epc.upper()!r}")
        return doc

    def _robot(self, runtime: SiteRuntime, robot_id: str) -> None:
        if runtime.site.robot(robot_id) is None:
            raise FacadeError(404, f"unknown robot {robot_id!r} in site {runtime.site.name!r}")

    def history_json(
        self,
        runtime: SiteRuntime,
        entity_id: str,
        *,
        t_from: float | None,
        t_to: float | None,
        limit: int,
    ) -> Iterator[list[str]]:
        """Poses of one entity, oldest first: the stored ones and those not yet written, as
        JSON texts by chunks (``Publication.history``)."""
        if not (self.mirror_poses and runtime.is_foreign(entity_id)):
            self.slots(runtime, entity_id, None)  # 404 for an unknown entity, 421 another's
        return self.engine.publication.history(
            runtime.site.name, entity_id, t_from=t_from, t_to=t_to, limit=limit
        )

    def site_history_json(
        self, runtime: SiteRuntime, *, t_from: float | None, t_to: float | None, limit: int
    ) -> Iterator[list[str]]:
        """Poses of every entity of the site, oldest first, as :meth:`history_json` gives
        one entity's."""
        return self.engine.publication.history(
            runtime.site.name, None, t_from=t_from, t_to=t_to, limit=limit
        )

    # ------------------------------------------------------------ entities

    def entities(self, runtime: SiteRuntime) -> list[Entity]:
        """Every estimated entity: kind, estimator, status, last update; with
        ``mirror_poses`` also the other instances' entities that published a pose."""
        out: list[Entity] = []
        for slot in runtime.slots.values():
            infos = self._read(runtime, slot, lambda f: f.entities())
            out += [
                Entity(
                    entity_id=i.entity_id,
                    kind=i.kind,
                    estimator=i.estimator,
                    variant=i.variant,
                    status=i.status,
                    updates=i.updates,
                    last_update=slot.last_update.get(i.counted_by),
                )
                for i in infos
            ]
        if self.mirror_poses:
            out += [
                Entity(
                    entity_id=p["entity_id"],
                    kind=p["kind"],
                    estimator=p["estimator"],
                    variant=p["variant"],
                    status=p["status"],
                    updates=None,
                    last_update=p["t_update"],
                )
                for p in self.engine.latest(runtime.site.name).values()
                if runtime.is_foreign(p["entity_id"], p["estimator"])
            ]
        return out

    def particles(
        self, runtime: SiteRuntime, entity_id: str, max_n: int, estimator: str | None
    ) -> Particles:
        """The particle set of a particle-filter estimator, evenly downsampled."""
        slot = self.slots(runtime, entity_id, estimator)[0]
        try:
            xy, theta, w = self._read(runtime, slot, lambda f: f.particles(entity_id, max_n))
        except ActionNotSupported as exc:
            raise FacadeError(409, str(exc)) from None
        except KeyError:
            raise FacadeError(
                404,
                f"no particles for {entity_id!r} from {slot.feeder.kind} (address a tag as "
                f"'{{robot}}/tags/{{epc}}')",
            ) from None
        return Particles(
            entity_id=entity_id,
            n=len(w),
            xy=[[float(a), float(b)] for a, b in xy],
            theta=None if theta is None else [float(v) for v in theta],
            w=[float(v) for v in w],
        )

    # ------------------------------------------------------------ actions

    def act(
        self,
        runtime: SiteRuntime,
        entity_id: str,
        estimator: str | None,
        name: str,
        body: InitialPose | None = None,
    ) -> list[wire.PoseMessage]:
        """Run action ``name`` on this instance's estimator of ``entity_id`` (blocking);
        the poses it gave."""
        slot = self.slots(runtime, entity_id, estimator)[0]
        call = _action(name, body)

        def run(feeder: Feeder[Any]) -> list[wire.PoseMessage]:
            target = feeder.for_entity(entity_id)
            call(target)
            return [o.pose_message(runtime.site.name, time.time()) for o in target.outputs()]

        try:
            return self.engine.run_action(
                runtime.site.name, slot.feeder.kind, slot.feeder.entity_id, run, entity_id
            )
        except ActionNotSupported as exc:
            raise FacadeError(409, str(exc)) from None
        except ValueError as exc:
            raise FacadeError(422, str(exc)) from None

    def _read(self, runtime: SiteRuntime, slot: Slot, read: Callable[[Feeder[Any]], R]) -> R:
        return self.engine.read_slot(
            runtime.site.name, slot.feeder.kind, slot.feeder.entity_id, read
        )


def _action(name: str, body: InitialPose | None) -> Callable[[Feeder[Any]], None]:
    """The feeder call of action ``name`` (:data:`ACTIONS`)."""
    if name == "initial_pose":
        if body is None:
            raise FacadeError(422, "initial_pose: a body {x, y, theta, std}")
        std: Sequence[float] | None = body.std
        return lambda f: f.initial_pose(body.x, body.y, body.theta, std)
    if name == "relocalise":
        return lambda f: f.relocalise()
    if name == "reset":
        return lambda f: f.reset()
    raise FacadeError(422, f"action: {name!r} is none of {', '.join(ACTIONS)}")
