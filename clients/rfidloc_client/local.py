"""Run the deployment's processes locally: a Python Zenoh router standing in for ``zenohd``,
``rfidloc serve`` and emulators as child processes (:class:`rfidloc.procs.ChildProcess`:
stopped by their own PID, SIGTERM then SIGKILL), with clean shutdown.

``python -m rfidloc_client.local router tcp/127.0.0.1:7447`` runs the router
(:mod:`rfidloc.zenoh_router`) until SIGINT, SIGTERM or SIGHUP.
Used by the tests and by anyone who wants the docker-compose topology without Docker.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path

from rfidloc.procs import SERVE_GRACE_S, ChildProcess, wait_ready

__all__ = ["ChildProcess", "router_process", "serve_process", "wait_ready"]


def router_process(listen: str, log: Path, config_file: Path | None = None) -> ChildProcess:
    """The Python Zenoh router (:mod:`rfidloc.zenoh_router`) as a child process."""
    argv = [sys.executable, "-m", "rfidloc.zenoh_router", listen]
    if config_file is not None:
        argv += ["--config", str(config_file)]
    return ChildProcess(argv, log)


def serve_process(env: Mapping[str, str], log: Path, cwd: Path | None = None) -> ChildProcess:
    """``rfidloc serve`` configured by ``RFIDLOC_*`` environment variables only."""
    argv = [sys.executable, "-m", "rfidloc.cli", "serve"]
    return ChildProcess(argv, log, env, cwd, grace_s=SERVE_GRACE_S)


def main(argv: list[str] | None = None) -> int:
    import argparse

    from rfidloc.zenoh_router import add_arguments, run_router

    p = argparse.ArgumentParser(prog="python -m rfidloc_client.local")
    sub = p.add_subparsers(dest="verb", required=True)
    add_arguments(sub.add_parser("router", help="a Zenoh router (stand-in for zenohd)"))
    args = p.parse_args(argv)
    run_router(args.listen, args.config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
