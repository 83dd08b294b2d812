"""Scenario schema, bundled scenarios and the simulated streams (no network)."""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest
import yaml

from rfidloc import wire
from rfidloc.scenarios.schema import (
    ScenarioError,
    bundled_names,
    load_scenario,
    parse_scenario,
    scenario_text,
)
from rfidloc.sim.motion import RouteDriver
from rfidloc.sim.world import stream, units


def _doc(name: str) -> dict:
    return yaml.safe_load(scenario_text(name)[0])


def test_bundled_scenarios_validate_and_cover_the_three_kinds() -> None:
    names = bundled_names()
    assert {"warehouse-demo", "deyle-room", "saab-section6", "mi-8reader"} <= set(names)
    demo = load_scenario("warehouse-demo")
    assert demo.kinds() == ["hf_mcl", "uhf_tag_pf", "map_match"]
    assert sum(1 for r in demo.site.robots if r.estimator("hf_mcl")) >= 2
    assert len(demo.site.objects) >= 3
    uhf = [r for r in demo.site.robots if r.estimator("uhf_tag_pf")]
    assert len(uhf) == 1 and len(uhf[0].tracked_tags) >= 2


def test_cli_lists_scenarios() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "scenarios"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    for name in bundled_names():
        assert name in out.stdout
    assert "hf_mcl,uhf_tag_pf,map_match" in out.stdout


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["world"]["robots"][0]["route"].update(speed_m_s=-1), "speed_m_s"),
        (lambda d: d["world"]["robots"][0].update(id="ghost"), "world.robots[0].id"),
        (lambda d: d["world"]["objects"].pop(0), "world.objects"),
        (lambda d: d["world"].update(colour="red"), "world.colour"),
        (lambda d: d["site"]["robots"][0].update(floor_map="nowhere"), "floor_map"),
        (lambda d: d["world"]["objects"][0]["placements"][0].update(t_s=3.0), "placements[0].t_s"),
    ],
)
def test_a_bad_scenario_names_the_field(edit, field: str) -> None:
    doc = copy.deepcopy(_doc("warehouse-demo"))
    edit(doc)
    with pytest.raises(ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario(doc)


def test_emulate_refuses_a_bad_scenario_before_starting(tmp_path) -> None:
    doc = _doc("mi-8reader")
    doc["world"]["robots"][0]["step_s"] = 0.1  # differs from the site's HF period
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "emulate", str(path), "--connect", "tcp/127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "world.robots[0].step_s" in out.stderr


def test_route_driver_keeps_speed_and_closes_the_loop() -> None:
    d = RouteDriver([(0.0, 0.0), (2.0, 0.0), (2.0, 1.0)], 0.5, 1.0, loop=True)
    assert d.pose_at(2.0)[:2] == pytest.approx((1.0, 0.0))
    p0, p1 = d.pose_at(0.0), d.pose_at(d.lap_s)
    assert p1 == pytest.approx(p0, abs=1e-9)
    # one lap: 2 + 1 + sqrt(5) m at 0.5 m/s plus three turns at 1 rad/s
    assert d.lap_s > (3 + 5**0.5) / 0.5


def _messages(name: str, seed: int, seconds: float) -> list[tuple[float, str, bytes]]:
    sc = load_scenario(name)
    out = []
    for u in units(sc):
        out += [
            (p.sim_t, p.key, p.payload)
            for p in stream(sc, u, seed=seed, epoch=1e9, duration_s=seconds)
        ]
    return out


def test_streams_are_deterministic_by_seed_and_follow_the_rates() -> None:
    a = _messages("warehouse-demo", 3, 2.0)
    assert a == _messages("warehouse-demo", 3, 2.0)
    assert a != _messages("warehouse-demo", 4, 2.0)
    sc = load_scenario("warehouse-demo")
    odom = [m for m in a if m[1] == wire.odom_key(sc.site.name, "agv-a")]
    assert len(odom) == 40  # every 50 ms over 2 s
    sweeps = [m for m in a if m[1] == wire.reads_key(sc.site.name, "uhf-c-reader")]
    assert len(sweeps) == 21  # every 100 ms, t = 0 included
    rounds = wire.decode_reads(sweeps[5][2])
    assert len(rounds) == 6 * 9
    assert {r.tx_power_dbm for r in rounds} == set(sc.site.reader("uhf-c-reader").power_levels_dbm)
    seqs = [r.seq for m in sweeps for r in wire.decode_reads(m[2])]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    dock = [wire.decode_reads(m[2]) for m in a if m[1].endswith("/reads/dock-reader")]
    rssi = [rd.rssi_dbm for rs in dock for r in rs for rd in r.reads]
    assert rssi and all(v == round(v) for v in rssi)  # quantised to Delta P = 1 dB
    hf = [wire.decode_reads(m[2]) for m in a if m[1].endswith("/reads/hf-a-readers")]
    assert all(len(rs) == 8 for rs in hf)
    assert any(r.reads for rs in hf for r in rs)  # the floor lattice is being detected
