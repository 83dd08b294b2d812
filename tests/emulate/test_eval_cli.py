"""``rfidloc eval`` as a person first meets it: its help, its default duration."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rfidloc.evaluate import DEFAULT_MAX_DURATION_S, default_duration
from rfidloc.scenarios.schema import bundled_names, load_scenario


def test_eval_help_describes_the_verb_and_its_default_duration() -> None:
    res = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "eval", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    text = " ".join(res.stdout.split())
    assert "score every published pose against the scenario's truth" in text
    assert "partial" in text  # what a stop does
    assert f"at most {DEFAULT_MAX_DURATION_S:g}" in text


@pytest.mark.parametrize("name", bundled_names())
def test_eval_defaults_to_the_scenarios_duration_capped(name: str) -> None:
    """Without --duration: the scenario's own length, but never the demo's hour."""
    scenario = load_scenario(name)
    got = default_duration(scenario)
    assert got == min(scenario.duration_s, DEFAULT_MAX_DURATION_S)
    assert 0 < got <= DEFAULT_MAX_DURATION_S
    if scenario.duration_s > DEFAULT_MAX_DURATION_S:  # warehouse-demo: 3600 s
        assert got < scenario.duration_s
