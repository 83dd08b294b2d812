"""The kidnap option of ``rfidloc emulate`` and of its unit processes.

``--kidnap-at SECONDS --kidnap-to X,Y,THETA [--kidnap-robot ID]`` adds one kidnap to the
scenario (:func:`rfidloc.scenarios.schema.with_kidnap`), validated exactly like a
``world.kidnaps`` entry written in the file: the robot's truth jumps, its odometry does not.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

from rfidloc.scenarios.schema import Scenario, ScenarioError, load_scenario, with_kidnap


@dataclass(frozen=True)
class KidnapOption:
    """One kidnap given on the command line."""

    at_s: float
    to: tuple[float, float, float]
    robot: str | None = None

    def argv(self) -> list[str]:
        """The same option as command-line arguments (passed on to the unit processes)."""
        out = ["--kidnap-at", repr(self.at_s), "--kidnap-to", ",".join(map(repr, self.to))]
        return out + (["--kidnap-robot", self.robot] if self.robot else [])


def parse_pose(text: str) -> tuple[float, float, float]:
    """``"X,Y,THETA"`` (metres, metres, radians) as three finite floats."""
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ScenarioError(f"--kidnap-to: expected X,Y,THETA (three finite numbers), got {text!r}")
    x, y, theta = values
    return x, y, theta


def add_kidnap_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--kidnap-at``, ``--kidnap-to`` and ``--kidnap-robot`` to ``parser``."""
    g = parser.add_argument_group("kidnapped robot (truth jumps, odometry does not)")
    g.add_argument("--kidnap-at", type=float, metavar="SECONDS", help="simulated time of the jump")
    g.add_argument("--kidnap-to", metavar="X,Y,THETA", help="world pose the robot is put down at")
    g.add_argument("--kidnap-robot", metavar="ID", help="which robot (needed if several)")


def kidnap_from_args(args: argparse.Namespace) -> KidnapOption | None:
    """The kidnap asked for, or None; both ``--kidnap-at`` and ``--kidnap-to`` are needed."""
    at, to, robot = args.kidnap_at, args.kidnap_to, args.kidnap_robot
    if at is None and to is None:
        if robot is not None:
            raise ScenarioError("--kidnap-robot: needs --kidnap-at and --kidnap-to")
        return None
    if at is None or to is None:
        missing = "--kidnap-at" if at is None else "--kidnap-to"
        raise ScenarioError(f"{missing}: --kidnap-at and --kidnap-to go together")
    return KidnapOption(float(at), parse_pose(to), robot)


def load_with_kidnap(scenario_ref: str, kidnap: KidnapOption | None) -> Scenario:
    """The validated scenario, with the command-line kidnap added when there is one."""
    scenario = load_scenario(scenario_ref)
    if kidnap is None:
        return scenario
    return with_kidnap(scenario, at_s=kidnap.at_s, to=kidnap.to, robot=kidnap.robot)
