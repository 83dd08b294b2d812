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


# ------------------------------------------------------------------ samples and reference

ROOT = Path(__file__).parents[2]
EXAMPLES = ROOT / "examples" / "sites"
SITE_FORMAT = ROOT / "docs" / "site-format.md"


def _kinds(path: Path) -> set[str]:
    from rfidloc.estimation import resolve_site
    from rfidloc.sites import load_site

    return {spec.kind for spec in resolve_site(load_site(path))}  # builds every config


def test_every_example_site_loads_and_builds_its_estimators() -> None:
    files = sorted(EXAMPLES.glob("*.yaml"))
    assert files
    for path in files:
        assert _kinds(path), path


def test_there_is_a_minimal_example_site_per_estimator_kind() -> None:
    from rfidloc.estimation import ESTIMATORS

    single = {}
    for path in sorted(EXAMPLES.glob("*.yaml")):
        kinds = _kinds(path)
        if len(kinds) == 1:
            single.setdefault(kinds.pop(), path)
    missing = set(ESTIMATORS) - set(single)
    assert not missing, f"examples/sites/ needs a minimal site for {sorted(missing)}"


def test_the_warehouse_example_is_the_demo_site() -> None:
    from rfidloc.scenarios.schema import load_scenario
    from rfidloc.sites import load_site

    assert load_site(EXAMPLES / "warehouse.yaml") == load_scenario("warehouse-demo").site


def test_site_format_reference_is_generated_from_the_schema() -> None:
    from rfidloc import site_format

    result = subprocess.run(
        [sys.executable, "-m", "rfidloc.site_format", "-"], capture_output=True, text=True
    )
    assert result.returncode == 0 and "Traceback" not in result.stderr
    assert result.stdout == site_format.document()
    assert SITE_FORMAT.read_text(encoding="utf-8") == result.stdout, (
        f"docs/site-format.md is out of date: run {site_format.COMMAND}"
    )


def test_site_format_reference_lists_every_field_with_its_unit_and_constraints() -> None:
    from rfidloc.site_format import reachable_models, unit_of
    from rfidloc.sites import Site

    text = SITE_FORMAT.read_text(encoding="utf-8")
    for model in reachable_models(Site):
        section = text.split(f"### {model.__name__}\n", 1)[1].split("\n### ", 1)[0]
        for name, field in model.model_fields.items():
            row = next((ln for ln in section.splitlines() if ln.startswith(f"| `{name}` |")), None)
            assert row is not None, f"{model.__name__}.{name} missing"
            cells = [c.strip() for c in row.split(" | ")]
            assert cells[3] == unit_of(name)
            if field.description:
                assert cells[5].rstrip(" |").endswith(field.description.split()[-1])
    lattice = text.split("### Lattice\n", 1)[1].split("\n### ", 1)[0]
    assert "| `nx` | integer | **required** |  | >= 1 |" in lattice
    assert "| `spacing_m` | number or null | unset | m | > 0 |" in lattice
