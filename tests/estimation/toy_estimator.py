"""A toy estimator kind, ``toy_mean``: the whole of what adding an estimator takes.

A robot's pose is the mean position of the floor tags its HF readers detected so far (a
crude but real estimator); the plug-in says which entities it runs (robots listing it), which
readers feed it (the robot's HF readers, the default rule), the config fields the site
determines (the floor map), and how to build its feeder. The registry test registers it.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any, Self

import numpy as np
from pydantic import BaseModel, ConfigDict

from rfidloc import wire
from rfidloc.core.types import Estimate, Status
from rfidloc.estimation.base import (
    FAITHFUL,
    EntityInfo,
    EstimatorPlugin,
    Feeder,
    Output,
    ResolvedSpec,
    Resources,
)
from rfidloc.sites import Site


class ToyConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    tags: dict[str, tuple[float, float]]
    min_reads: int = 1


class MeanOfTags:
    """The estimator: a running mean of the detected tags' positions."""

    def __init__(self, config: ToyConfig) -> None:
        self.config = config
        self.sum = np.zeros(2)
        self.n = 0
        self.t: float | None = None

    def update_observation(self, epcs: list[str], t: float) -> None:
        for epc in epcs:
            xy = self.config.tags.get(epc)
            if xy is not None:
                self.sum += xy
                self.n += 1
        self.t = t

    @property
    def status(self) -> Status:
        return Status.CONVERGED if self.n >= self.config.min_reads else Status.INITIALISING

    def estimate(self) -> Estimate:
        x, y = self.sum / max(self.n, 1)
        cov = np.diag([1.0, 1.0, 10.0])
        return Estimate(float(x), float(y), 0.0, cov, self.status, t=self.t)

    def snapshot(self) -> dict[str, Any]:
        return {"config": self.config.model_dump(), "sum": self.sum.tolist(), "n": self.n}

    @classmethod
    def restore(cls, snap: dict[str, Any]) -> Self:
        obj = cls(ToyConfig.model_validate(snap["config"]))
        obj.sum, obj.n = np.array(snap["sum"]), int(snap["n"])
        return obj


class ToyFeeder(Feeder[MeanOfTags]):
    entity_kind = "robot"

    def __init__(self, spec: ResolvedSpec, seed: int) -> None:
        super().__init__(spec, seed)
        assert isinstance(spec.config, ToyConfig)
        self.config = spec.config
        self.filter = MeanOfTags(self.config)

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        for rnd in rounds:
            self.filter.update_observation([epc for epc, _ in rnd.reads], rnd.t)
            self.last_seq = rnd.seq
            self._counted("observation")
        return {self.entity_id} if rounds else set()

    def on_odometry(self, msg: wire.Odometry) -> set[str]:
        return set()  # a mean of tags does not move

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        return [self._output(self.entity_id, "world", self.filter.estimate())]

    def entities(self) -> list[EntityInfo]:
        return [self._info(self.entity_id, self.filter.status)]

    def snapshot(self) -> dict[str, Any]:
        return {"filter": self.filter.snapshot(), "updates": self.updates}

    def restore(self, snap: dict[str, Any]) -> None:
        self.filter = MeanOfTags.restore(snap["filter"])
        self.updates = int(snap["updates"])

    def reset(self) -> None:
        self.filter = MeanOfTags(self.config)


class ToyPlugin(EstimatorPlugin[ToyConfig]):
    kind = "toy_mean"
    entity_kind = "robot"
    config_class = ToyConfig
    variants = MappingProxyType({FAITHFUL: {}, "patient": {"min_reads": 3}})
    band = "hf"

    def derive(self, site: Site, entity_id: str) -> dict[str, Any]:
        robot = site.robot(entity_id)
        assert robot is not None and robot.floor_map is not None
        fmap = site.floor_map(robot.floor_map)
        assert fmap is not None
        return {"tags": {t.epc: (t.x, t.y) for t in fmap.all_tags()}}

    def check_site(self, site: Site) -> None:
        super().check_site(site)
        for i, robot in enumerate(site.robots):
            if robot.estimator(self.kind) is not None and robot.floor_map is None:
                raise ValueError(f"robots[{i}].floor_map: required by the toy_mean estimator")

    def feeder(self, spec: ResolvedSpec, *, seed: int, resources: Resources) -> ToyFeeder:
        return ToyFeeder(spec, seed)


PLUGIN = ToyPlugin()
