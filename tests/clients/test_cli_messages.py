"""What a person sees from the client verbs: one line per expected failure, the exit status,
the hint; the live table's connection state; a frame column; a truncated history said so.

Each command runs as a subprocess (``python -m rfidloc.cli``), as a person would run it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from support import YARD

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc_client.cli_verbs import (
    EXIT_REFUSED,
    EXIT_UNREACHABLE,
    EXIT_USAGE,
    pose_table,
)

RFIDLOC = [sys.executable, "-m", "rfidloc.cli"]


def rfidloc(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*RFIDLOC, *argv], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


def one_line_error(result: subprocess.CompletedProcess[str], status: int) -> str:
    """The single stderr line of a failed command (no stack trace), after checking its status."""
    assert "Traceback" not in result.stderr, result.stderr
    assert result.returncode == status, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


NO_SERVICE_VERBS = [
    ["poses"],
    ["poses", "--site", "yard"],
    ["sites", "list"],
    ["sites", "get", "yard"],
    ["sites", "apply", str(YARD)],  # validated locally first, then sent
    ["history", "crate", "--site", "yard"],
    ["history", "crate", "--site", "yard", "--format", "json"],
    ["poses", "--watch", "--idle-exit", "0.5"],
]


@pytest.mark.parametrize("argv", NO_SERVICE_VERBS, ids=" ".join)
def test_no_service_is_one_line_with_the_hint(argv: list[str]) -> None:
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    line = one_line_error(rfidloc(*argv, "--url", url), EXIT_UNREACHABLE)
    verb = " ".join(a for a in argv[:2] if not a.startswith("-") and a != "crate")
    assert line.startswith(f"rfidloc {verb}: no service at {url} (connection refused)"), line
    assert "is `rfidloc serve` or `make demo` running? pass --url" in line


def test_refusals_name_what_is_wrong_and_list_the_valid_names(fed_service) -> None:
    url = fed_service.url
    line = one_line_error(rfidloc("poses", "--site", "nosuch", "--url", url), EXIT_REFUSED)
    assert line == "rfidloc poses: unknown site 'nosuch' (sites: yard) [HTTP 404]"
    line = one_line_error(rfidloc("sites", "get", "nosuch", "--url", url), EXIT_REFUSED)
    assert line == "rfidloc sites get: unknown site 'nosuch' (sites: yard) [HTTP 404]"
    line = one_line_error(rfidloc("history", "nosuch", "--site", "yard", "--url", url), 1)
    assert line.startswith("rfidloc history: unknown entity 'nosuch' in site 'yard'")
    assert "(entities: bot, crate, pallet)" in line
    line = one_line_error(rfidloc("history", "crate", "--site", "nosuch", "--url", url), 1)
    assert "unknown site 'nosuch' (sites: yard)" in line
    # the REST answer behind --kinds refuses unknown kinds too, naming the valid ones
    r = httpx.get(f"{url}/api/v1/sites/yard/poses", params={"kinds": "object,robots"})
    assert r.status_code == 422
    assert r.json()["detail"] == "kinds: unknown kind 'robots'; choose from robot, object, tag"
    # and so does the WebSocket
    from websockets.sync.client import connect

    ws_url = url.replace("http", "ws") + "/api/v1/ws?kinds=robots"
    with connect(ws_url, open_timeout=10) as ws:
        first = json.loads(ws.recv(timeout=10))
    assert first == {"type": "error", "detail": r.json()["detail"]}


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["poses", "--kinds", "robots"], "unknown kind 'robots': choose from robot, object, tag"),
        (["poses", "--kinds", "object,tags"], "unknown kind 'tags': choose from robot, object"),
        (["history", "a", "--site", "s", "--from", "yesterday"], "'yesterday' is neither unix"),
        (["history", "a", "--site", "s", "--to", "noon"], "'noon' is neither unix seconds"),
        (["history", "a", "--site", "s", "--limit", "0"], "--limit: 0 must be at least 1"),
        (["history", "a", "--site", "s", "--format", "xml"], "(choose from 'csv', 'json')"),
        (["sites", "get", "s", "--format", "toml"], "(choose from 'yaml', 'json')"),
        (["sites", "remove"], "(choose from 'list', 'get', 'apply')"),
        (["bridge", "llrp", "h", "--site", "s", "--reader-id", "r", "--region", "mars"], "fcc"),
    ],
)
def test_enumerated_options_refuse_unknown_values(argv: list[str], says: str) -> None:
    result = rfidloc(*argv, "--url", f"http://127.0.0.1:{free_port()}")
    assert result.returncode == EXIT_USAGE and "Traceback" not in result.stderr
    assert says in result.stderr.splitlines()[-1], result.stderr


def test_invalid_site_file_is_refused_before_anything_is_sent(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nreaders:\n  - id: a\n   band: uhf\n")
    line = one_line_error(rfidloc("sites", "apply", str(bad)), EXIT_USAGE)
    assert line.startswith(f"rfidloc sites apply: {bad}:4:4: ")
    missing = tmp_path / "nofile.yaml"
    line = one_line_error(rfidloc("sites", "apply", str(missing)), EXIT_USAGE)
    assert line == f"rfidloc sites apply: {missing}: No such file or directory"


def test_watch_shows_connecting_and_the_retry_state_until_ctrl_c() -> None:
    url = f"http://127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [*RFIDLOC, "poses", "--watch", "--url", url],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines: list[str] = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any("attempt 3 failed" in x for x in lines):
            line = proc.stdout.readline()  # type: ignore[union-attr]
            if not line:
                break
            lines.append(line.replace(CLEAR, ""))
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    ws = url.replace("http", "ws") + "/api/v1/ws"
    assert lines[0].strip() == f"connecting to {ws} ... (Ctrl-C stops)"
    assert any(
        x.startswith(f"connecting to {ws}: attempt 2 failed (") and "retrying in " in x
        for x in lines
    ), lines
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert out.split()[:2] == ["site", "entity"]  # Ctrl-C: the (empty) table, then exit 0


CLEAR = "\x1b[H\x1b[2J"


def test_poses_table_has_a_frame_column(fed_service) -> None:
    result = rfidloc("poses", "--site", "yard", "--url", fed_service.url)
    assert result.returncode == 0, result.stderr
    header, _, *rows = result.stdout.splitlines()
    assert header.split()[:5] == ["site", "entity", "kind", "status", "frame"]
    assert rows and all(r.split()[4] == "world" for r in rows)
    tag = wire.PoseMessage(
        site="lab",
        entity_id="scout/tags/E2000000000000000000000001",
        kind="tag",
        frame="robot/scout",
        t=1.0,
        t_update=1.0,
        x=1.5,
        y=-0.5,
        theta=None,
        cov=[[0.01, 0, 0], [0, 0.01, 0], [0, 0, 1e9]],
        estimator="uhf_tag_pf",
        variant="faithful",
        status="converged",
    )
    table = pose_table([tag], now=2.0).splitlines()
    assert "robot/scout" in table[2].split() and tag.entity_id in table[2].split()
    assert table[0].index("frame") == table[2].index("robot/scout")  # aligned under its header


def test_history_says_when_it_stops_at_the_limit(fed_service) -> None:
    url = fed_service.url
    for fmt, body_lines in (("csv", 1 + 3), ("json", 3)):
        result = rfidloc("history", "crate", "--site", "yard", "--limit", "3", "--format", fmt,
                         "--url", url)  # fmt: skip
        assert result.returncode == 0, result.stderr
        assert len(result.stdout.splitlines()) == body_lines
        line = one_line_error(result, 0)
        assert line.startswith("rfidloc history: the first 3 poses only (oldest first)")
        assert "pass --from " in line and "or a larger --limit" in line
    everything = rfidloc("history", "crate", "--site", "yard", "--limit", "100000", "--url", url)
    assert everything.returncode == 0 and everything.stderr == ""


def test_help_is_plain_text() -> None:
    """No reST markup (double backticks) in any verb's --help."""
    from rfidloc.cli import build_parser

    parser = build_parser()
    verbs = parser._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    main = rfidloc("--help")
    assert main.returncode == 0 and "``" not in main.stdout
    assert main.stdout.splitlines()[2].startswith("rfidloc: networked RFID localisation")
    for name, sub in verbs.items():
        assert "``" not in sub.format_help(), name


def test_skip_reasons_are_printed_under_q(tmp_path: Path) -> None:
    """``make test`` runs ``pytest -q``: a skipped test (no Chromium) still says why."""
    root = Path(__file__).parents[2]
    test = tmp_path / "test_skips.py"
    test.write_text("import pytest\n\ndef test_x():\n    pytest.skip('needs chromium here')\n")
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-c", str(root / "pyproject.toml"), str(test)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert "1 skipped" in result.stdout
    assert "SKIPPED" in result.stdout and "needs chromium here" in result.stdout
