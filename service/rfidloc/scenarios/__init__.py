"""Scenarios: a site (the service's own :class:`rfidloc.sites.Site`) plus the truth.

A scenario YAML has the site the service loads and a ``world`` section the emulators play:
robot routes (waypoints, speeds), object placements and moves, UHF tag positions, and the
noise and mismatch of the simulated hardware (the emulated world is never exactly the
estimators' model). It is validated as a whole before anything starts; errors name the
field (``world.robots[0].route.waypoints: ...``).

Bundled scenarios live in ``scenarios/data/*.yaml`` (package data); ``rfidloc scenarios``
lists them.
"""

from rfidloc.scenarios.schema import (
    FixedReaderNoise,
    HfNoise,
    Kidnap,
    KidnapPose,
    ObjectPlacement,
    ObjectTruth,
    OdometryNoise,
    RobotTruth,
    Route,
    Scenario,
    ScenarioError,
    UhfNoise,
    UhfTag,
    World,
    bundled_names,
    load_scenario,
    with_kidnap,
)

__all__ = [
    "FixedReaderNoise",
    "HfNoise",
    "Kidnap",
    "KidnapPose",
    "ObjectPlacement",
    "ObjectTruth",
    "OdometryNoise",
    "RobotTruth",
    "Route",
    "Scenario",
    "ScenarioError",
    "UhfNoise",
    "UhfTag",
    "World",
    "bundled_names",
    "load_scenario",
    "with_kidnap",
]
