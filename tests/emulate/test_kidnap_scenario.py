"""The kidnapped robot in the simulated world: ``world.kidnaps`` and ``rfidloc emulate
--kidnap-at/--kidnap-to`` (no network; the real-process test is tests/reliability/test_kidnap.py).
"""

from __future__ import annotations

import argparse
import copy
import math
import subprocess
import sys

import pytest
import yaml

from rfidloc import wire
from rfidloc.emulate.options import (
    KidnapOption,
    add_kidnap_args,
    kidnap_from_args,
    load_with_kidnap,
)
from rfidloc.emulate.supervisor import unit_command
from rfidloc.scenarios.schema import (
    ScenarioError,
    load_scenario,
    parse_scenario,
    scenario_text,
    with_kidnap,
)
from rfidloc.sim.world import stream, units

AT_S, TO = 20.0, (1.21, 1.52, 0.0)


def _doc() -> dict:
    return yaml.safe_load(scenario_text("mi-8reader")[0])


def _by_channel(scenario, seconds: float) -> dict[str, list]:
    unit = units(scenario)[0]
    out: dict[str, list] = {"odom": [], "truth": [], "reads": []}
    for p in stream(scenario, unit, seed=3, epoch=0.0, duration_s=seconds):
        out[p.channel].append((p.sim_t, p.payload))
    return out


def test_truth_jumps_odometry_does_not_and_reads_follow_the_truth() -> None:
    plain = load_scenario("mi-8reader")
    kid = with_kidnap(plain, at_s=AT_S, to=TO)
    a, b = _by_channel(plain, 22.0), _by_channel(kid, 22.0)
    # the wheels do not feel the jump: the odometry stream is byte-identical
    assert a["odom"] == b["odom"]
    before = [m for m in b["truth"] if m[0] < AT_S]
    assert before == [m for m in a["truth"] if m[0] < AT_S]
    jumped = wire.decode_truth(next(p for t, p in b["truth"] if t >= AT_S))
    assert (jumped.x, jumped.y, jumped.theta) == pytest.approx(TO, abs=1e-9)
    prev = wire.decode_truth([p for t, p in b["truth"] if t < AT_S][-1])
    assert math.hypot(jumped.x - prev.x, jumped.y - prev.y) > 1.0
    # after the jump the robot keeps driving its route's motion (0.1 m/s), from the new pose
    later = wire.decode_truth([p for t, p in b["truth"] if t <= AT_S + 1.0 + 1e-9][-1])
    assert math.hypot(later.x - jumped.x, later.y - jumped.y) == pytest.approx(0.1, abs=1e-6)
    # reads: identical before the jump, from the new place after it
    assert [m for m in b["reads"] if m[0] < AT_S] == [m for m in a["reads"] if m[0] < AT_S]
    epcs = {
        r.epc
        for t, p in b["reads"]
        if AT_S <= t < AT_S + 1.0
        for rnd in wire.decode_reads(p)
        for r in rnd.reads
    }
    tags = {t.epc: (t.x, t.y) for t in kid.site.floor_maps[0].all_tags()}
    assert epcs
    assert all(math.hypot(tags[e][0] - TO[0], tags[e][1] - TO[1]) < 0.35 for e in epcs)


def test_a_kidnap_in_the_file_equals_the_command_line_one() -> None:
    doc = _doc()
    doc["world"]["kidnaps"] = [
        {"robot": "mi", "at_s": AT_S, "to": {"x": TO[0], "y": TO[1], "theta": TO[2]}}
    ]
    from_file = parse_scenario(doc)
    from_cli = load_with_kidnap("mi-8reader", KidnapOption(AT_S, TO))
    assert _by_channel(from_file, 21.0) == _by_channel(from_cli, 21.0)


@pytest.mark.parametrize(
    ("kidnap", "message"),
    [
        ({"robot": "ghost", "at_s": 5, "to": {"x": 1, "y": 1}}, r"world.kidnaps\[0\].robot"),
        ({"robot": "mi", "at_s": -1, "to": {"x": 1, "y": 1}}, r"world.kidnaps.0.at_s"),
        ({"robot": "mi", "at_s": 500, "to": {"x": 1, "y": 1}}, r"world.kidnaps\[0\].at_s"),
        ({"robot": "mi", "at_s": 5, "to": {"x": 9, "y": 1}}, r"world.kidnaps\[0\].to: .* off"),
        ({"robot": "mi", "at_s": 5, "to": {"x": 2.9, "y": 2.9}}, r"route leaves floor map"),
        ({"robot": "mi", "at_s": 5, "to": {"x": "nan", "y": 1}}, r"world.kidnaps.0.to.x"),
        ({"robot": "mi", "at_s": 5, "to": {"x": 1}}, r"world.kidnaps.0.to.y"),
    ],
)
def test_a_bad_kidnap_names_the_field(kidnap: dict, message: str) -> None:
    doc = copy.deepcopy(_doc())
    doc["world"]["kidnaps"] = [kidnap]
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(doc)


def test_kidnaps_of_one_robot_must_be_in_time_order() -> None:
    doc = _doc()
    k = {"robot": "mi", "to": {"x": TO[0], "y": TO[1], "theta": TO[2]}}
    doc["world"]["kidnaps"] = [{**k, "at_s": 20}, {**k, "at_s": 10}]
    with pytest.raises(ScenarioError, match=r"world.kidnaps\[1\].at_s: .*increasing"):
        parse_scenario(doc)


def test_the_option_reaches_every_unit_and_bad_options_are_refused() -> None:
    opt = KidnapOption(AT_S, TO, "mi")
    cmd = unit_command(
        "mi-8reader", "robot-mi", epoch=0.0, seed=1, speed=1.0, duration_s=None, connect=[]
    )
    assert "--kidnap-at" not in cmd
    cmd = unit_command(
        "mi-8reader",
        "robot-mi",
        epoch=0.0,
        seed=1,
        speed=1.0,
        duration_s=None,
        connect=[],
        kidnap=opt,
    )
    ap = argparse.ArgumentParser()
    add_kidnap_args(ap)
    args, _ = ap.parse_known_args(cmd)
    assert kidnap_from_args(args) == opt  # the unit parses back exactly what was asked


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--kidnap-at", "5", "--kidnap-to", "1,2"], "--kidnap-to: expected X,Y,THETA"),
        (["--kidnap-at", "5", "--kidnap-to", "1,2,inf"], "--kidnap-to: expected X,Y,THETA"),
        (["--kidnap-at", "-5", "--kidnap-to", "1,1,0"], "world.kidnaps.0.at_s"),
        (["--kidnap-at", "5", "--kidnap-to", "8,1,0"], "off floor map"),
        (["--kidnap-to", "1,1,0"], "--kidnap-at: --kidnap-at and --kidnap-to go together"),
    ],
)
def test_emulate_refuses_a_bad_kidnap_before_starting(flags: list[str], message: str) -> None:
    cmd = [sys.executable, "-m", "rfidloc.cli", "emulate", "mi-8reader"]
    out = subprocess.run(
        [*cmd, "--connect", "tcp/127.0.0.1:9", *flags],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert message in out.stderr


def test_a_kidnap_of_one_of_several_robots_must_name_it() -> None:
    demo = load_scenario("warehouse-demo")
    with pytest.raises(ScenarioError, match="--kidnap-robot"):
        with_kidnap(demo, at_s=5.0, to=(1.5, 1.5, 0.0))
    # put down where it already is: valid, and the truth is unchanged
    here = tuple(float(v) for v in demo.truth_route("agv-a").pose_at(5.0))
    same = with_kidnap(demo, at_s=5.0, to=here, robot="agv-a")
    assert same.world.kidnaps[0].robot == "agv-a"
    route = same.truth_route("agv-a")
    for t in (4.0, 5.0, 9.0):
        assert route.pose_at(t) == pytest.approx(demo.truth_route("agv-a").pose_at(t), abs=1e-9)
