"""Every fenced shell command in README.md and docs/*.md works as written.

A ``sh``/``bash`` block runs, as a bash script with ``set -e``, against ``rfidloc demo`` on
free ports (``RFIDLOC_URL`` points the client verbs at it, and the documented
http://127.0.0.1:8000 is replaced by its URL), from the repository root with the
environment's ``rfidloc`` first on PATH: it must exit 0 and print no Python traceback. A block
that cannot run here says why on the line before it::

    <!-- not run in CI: needs a Docker engine -->

Every block is still syntax-checked by bash, and every ``rfidloc ...`` command in it is parsed
by the real argument parser, so a missing required option or a renamed verb fails here.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).parents[2]
DOCUMENTED_URL = "http://127.0.0.1:8000"
FENCE = re.compile(
    r"^(?:<!-- not run in CI: (?P<reason>[^\n]*?) -->\n)?```(?P<lang>sh|bash|shell)\n"
    r"(?P<body>.*?)^```",
    re.S | re.M,
)
SEPARATORS = {";", "&&", "||", "|", "&", "(", ")", ";;"}


@dataclass(frozen=True)
class Block:
    path: Path
    line: int
    body: str
    reason: str | None

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def blocks() -> list[Block]:
    out = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text(encoding="utf-8")
        for m in FENCE.finditer(text):
            line = text.count("\n", 0, m.start("lang")) + 1
            out.append(Block(path, line, m.group("body"), m.group("reason")))
    return out


def rfidloc_commands(body: str) -> list[list[str]]:
    """The argument lists of every ``rfidloc`` command in a shell block (comments dropped,
    continuation lines joined, leading ``VAR=value`` assignments skipped)."""
    commands = []
    for line in body.replace("\\\n", " ").splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|()")
        lexer.whitespace_split = True
        lexer.commenters = "#"
        segment: list[str] = []
        for token in [*lexer, ";"]:
            if token in SEPARATORS or set(token) <= set(";&|()"):
                words = list(segment)
                while words and re.match(r"^[A-Z_][A-Z0-9_]*=", words[0]):
                    words.pop(0)
                if words and words[0] == "rfidloc":
                    commands.append(words[1:])
                segment = []
            else:
                segment.append(token)
    return commands


BLOCKS = blocks()
RUNNABLE = [b for b in BLOCKS if b.reason is None]


def test_the_docs_have_shell_blocks_and_each_not_run_says_why() -> None:
    assert RUNNABLE, "no runnable shell block found: the extraction is broken"
    for b in BLOCKS:
        if b.reason is not None:
            assert len(b.reason.split()) >= 2, f"{b.where}: say why it is not run"


class _ParserExit(Exception):
    pass


def _raise(status: int = 0, message: str | None = None) -> None:
    raise _ParserExit((message or f"exit {status}").strip())


def quiet_parser() -> argparse.ArgumentParser:
    """``rfidloc``'s parser, raising :class:`_ParserExit` instead of exiting (every verb)."""
    from rfidloc.cli import build_parser

    parser = build_parser()
    pending = [parser]
    while pending:
        p = pending.pop()
        p.exit = _raise  # type: ignore[method-assign,assignment]
        p.print_usage = lambda file=None: None  # type: ignore[method-assign,assignment]
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                pending += list(action.choices.values())
    return parser


@pytest.mark.parametrize("block", BLOCKS, ids=[b.where for b in BLOCKS])
def test_every_block_is_valid_shell_and_every_rfidloc_command_parses(block: Block) -> None:
    syntax = subprocess.run(["bash", "-n"], input=block.body, capture_output=True, text=True)
    assert syntax.returncode == 0, f"{block.where}: {syntax.stderr}"
    for argv in rfidloc_commands(block.body):
        try:
            quiet_parser().parse_args(argv)
        except _ParserExit as exc:
            pytest.fail(f"{block.where}: rfidloc {shlex.join(argv)}: {exc}")


def test_the_parser_check_catches_a_missing_required_option() -> None:
    """The check above catches what a person would hit (the README once had this line)."""
    (argv,) = rfidloc_commands("rfidloc history agv-a --format csv   # stored poses\n")
    assert argv == ["history", "agv-a", "--format", "csv"]
    with pytest.raises(_ParserExit, match="--site"):
        quiet_parser().parse_args(argv)
    assert rfidloc_commands("A=1 B='x y' rfidloc serve & rfidloc emulate s --connect e;") == [
        ["serve"],
        ["emulate", "s", "--connect", "e"],
    ]


@pytest.fixture(scope="module")
def demo_url(demo_service: str) -> str:
    """The demo once every entity has a pose (the docs' commands show them)."""
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        poses = httpx.get(f"{demo_service}/api/v1/sites/warehouse/poses", timeout=5).json()
        if {"agv-a", "agv-b"} <= {p["entity_id"] for p in poses}:
            return demo_service
        time.sleep(1)
    raise AssertionError("the demo published no robot poses in 90 s")


@pytest.mark.parametrize("block", RUNNABLE, ids=[b.where for b in RUNNABLE])
def test_runnable_blocks_run_against_the_demo(block: Block, demo_url: str) -> None:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["RFIDLOC_URL"] = demo_url
    script = "set -e\n" + block.body.replace(DOCUMENTED_URL, demo_url)
    result = subprocess.run(
        ["bash", "-c", script],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )
    assert result.returncode == 0, f"{block.where}:\n{result.stdout[-2000:]}\n{result.stderr}"
    assert "Traceback" not in result.stderr, f"{block.where}:\n{result.stderr}"
    assert result.stdout.strip(), f"{block.where}: printed nothing"
