"""Site and scenario files as a person writes them: a malformed one is one line naming the file,
line and column (syntax) or the field (schema); each command runs as a subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rfidloc.ports import free_port
from rfidloc.yamldoc import DocumentError, parse_yaml

RFIDLOC = [sys.executable, "-m", "rfidloc.cli"]

#: (file text, where the error is, what it says) of typical slips.
MALFORMED = [
    ("name: x\nreaders:\n  - id: a\n   band: uhf\n", "4:4", "expected <block end>"),
    ("name: x\nreaders: [\n  {id: a\n", "3:3", "flow mapping opened here is not closed"),
    ("name: x\n\treaders: []\n", "2:1", "found character '\\t' that cannot start any token"),
    ("name: x\nname: 'unterminated\n", "2:7", "quoted scalar opened here is not closed"),
]


def one_line(result: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.mark.parametrize(("text", "where", "says"), MALFORMED)
def test_parse_yaml_names_line_and_column(text: str, where: str, says: str) -> None:
    with pytest.raises(DocumentError) as info:
        parse_yaml(text, "site.yaml")
    message = str(info.value)
    assert message.startswith(f"site.yaml:{where}: ") and says in message
    assert "\n" not in message and "<unicode string>" not in message


def test_serve_with_a_malformed_site_file_prints_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "warehouse.yaml"
    bad.write_text(MALFORMED[0][0])
    argv = ["serve", "--site", str(bad), "--port", str(free_port()), "--db", str(tmp_path / "d")]
    result = subprocess.run([*RFIDLOC, *argv], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    line = one_line(result)
    assert line.startswith(f"rfidloc serve: {bad}:4:4: expected <block end>"), line
    assert not (tmp_path / "d").exists()


def test_serve_with_a_schema_error_prints_one_line_naming_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "warehouse.yaml"
    bad.write_text("name: x\nreaders:\n  - id: a\n    band: uhf\n")
    argv = ["serve", "--site", str(bad), "--port", str(free_port()), "--db", str(tmp_path / "d")]
    result = subprocess.run([*RFIDLOC, *argv], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert one_line(result) == f"rfidloc serve: {bad}: readers.0.antennas: Field required"


def test_emulate_with_a_malformed_scenario_file_prints_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "mine.yaml"
    bad.write_text("name: mine\nsite:\n  name: x\n   readers: []\n")
    result = subprocess.run(
        [*RFIDLOC, "emulate", str(bad)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2
    line = one_line(result)
    assert line.startswith(f"rfidloc emulate: {bad}:4:11: "), line
