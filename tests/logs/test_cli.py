"""The ``replay`` and ``record`` verbs: arguments, errors named, an offline run end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import synthetic as syn
import yaml

from rfidloc.cli import build_parser, main
from rfidloc.logs import FORMATS


def _site(path: Path) -> Path:
    site = {
        "v": 1,
        "name": "grid",
        "readers": [{"id": "reader", "antennas": [{"port": p} for p in (1, 2, 3)]}],
    }
    path.write_text(yaml.safe_dump(site))
    return path


def test_replay_help_names_every_format() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "verb")
    replay = sub.choices["replay"]  # type: ignore[index]
    (fmt,) = [a for a in replay._actions if a.dest == "format"]
    assert all(name in fmt.help for name in FORMATS)


def test_offline_replay_reports_what_it_read_and_what_the_site_lacks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    syn.rfid_locate_test(tmp_path / "Test6")
    out = tmp_path / "out.json"
    args = ["replay", str(tmp_path / "Test6"), "--site", str(_site(tmp_path / "s.yaml"))]
    assert main([*args, "--offline", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    (facts,) = doc["logs"]
    assert facts["log"]["rounds"] == 36 and facts["log"]["dropped"]["counts"] == {}
    assert facts["site"]["rounds_unknown_antenna"] == 9  # antenna 4 is not in the site
    assert facts["run"]["mode"] == "offline"
    assert "Test6 (rfid-locate): 36 rows -> 36 rounds" in capsys.readouterr().out


def test_bad_input_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    syn.write(tmp_path / "x" / "a.csv", "when,what\n1,2\n")
    site = str(_site(tmp_path / "s.yaml"))
    assert main(["replay", str(tmp_path / "x"), "--site", site, "--offline"]) == 2
    assert "cannot guess the CSV format" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "none"), "--site", site, "--offline"]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["record", "not/a/site", str(tmp_path / "r.jsonl"), "--duration", "0"]) == 2
    assert "is not a single key chunk" in capsys.readouterr().err
