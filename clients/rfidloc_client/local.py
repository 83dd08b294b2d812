"""Run the deployment's processes locally: a Python Zenoh router standing in for ``zenohd``,
``rfidloc serve`` and emulators as child processes, with clean shutdown.

``python -m rfidloc_client.local router tcp/127.0.0.1:7447`` runs the router until SIGTERM.
Used by the tests and by anyone who wants the docker-compose topology without Docker.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Self

import httpx


def run_router(listen: Sequence[str], config_file: str | Path | None = None) -> None:
    """Serve as a Zenoh router until SIGTERM or SIGINT."""
    import zenoh

    from rfidloc.zenoh_config import router_config

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = zenoh.open(router_config(listen, config_file))
    try:
        print(f"zenoh router listening on {list(listen)}", flush=True)
        stop.wait()
    finally:
        session.close()


@dataclass
class ChildProcess:
    """A child process whose output goes to ``log``; stopped by SIGTERM, then SIGKILL."""

    argv: list[str]
    log: Path
    env: Mapping[str, str] = field(default_factory=dict)
    cwd: Path | None = None
    proc: subprocess.Popen[bytes] | None = None

    def start(self) -> Self:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with self.log.open("ab") as out:
            self.proc = subprocess.Popen(
                self.argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, **self.env},
                cwd=self.cwd,
                start_new_session=True,
            )
        return self

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM, wait, SIGKILL if needed; the exit code (None if never started)."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        return self.proc.returncode

    def output(self) -> str:
        """What the process printed so far."""
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def router_process(listen: str, log: Path, config_file: Path | None = None) -> ChildProcess:
    """The Python Zenoh router as a child process."""
    argv = [sys.executable, "-m", "rfidloc_client.local", "router", listen]
    if config_file is not None:
        argv += ["--config", str(config_file)]
    return ChildProcess(argv, log)


def serve_process(env: Mapping[str, str], log: Path, cwd: Path | None = None) -> ChildProcess:
    """``rfidloc serve`` configured by ``RFIDLOC_*`` environment variables only."""
    return ChildProcess([sys.executable, "-m", "rfidloc.cli", "serve"], log, env, cwd)


def wait_ready(url: str, timeout_s: float = 30.0, proc: ChildProcess | None = None) -> None:
    """Poll ``{url}/api/v1/ready`` until it answers 200; raise with the log if not."""
    deadline = time.monotonic() + timeout_s
    last = ""
    while time.monotonic() < deadline:
        if proc is not None and not proc.running:
            raise RuntimeError(f"process exited early:\n{proc.output()[-3000:]}")
        try:
            r = httpx.get(f"{url.rstrip('/')}/api/v1/ready", timeout=2.0)
            if r.status_code == 200:
                return
            last = r.text
        except httpx.HTTPError as exc:
            last = str(exc)
        time.sleep(0.2)
    tail = proc.output()[-3000:] if proc is not None else ""
    raise TimeoutError(f"{url} not ready after {timeout_s}s: {last}\n{tail}")


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m rfidloc_client.local")
    sub = p.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("router", help="a Zenoh router (stand-in for zenohd)")
    r.add_argument("listen", nargs="+", help="endpoints, e.g. tcp/127.0.0.1:7447")
    r.add_argument("--config", help="JSON5 router config to start from")
    args = p.parse_args(argv)
    run_router(args.listen, args.config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
