"""A Python Zenoh router standing in for ``zenohd`` (neither on PyPI nor in Debian).

``python -m rfidloc.zenoh_router tcp/127.0.0.1:7447 [--config FILE]`` listens there (only)
until SIGINT, SIGTERM or SIGHUP; ``python -m rfidloc_client.local router`` is the same. It
imports only Zenoh and :mod:`rfidloc.zenoh_config`, so it starts in a fraction of a second
(a router restart in the fault tests is timed).
"""

from __future__ import annotations

import argparse
import signal
import threading
from collections.abc import Sequence
from pathlib import Path


def run_router(listen: Sequence[str], config_file: str | Path | None = None) -> None:
    """Serve as a Zenoh router until SIGINT, SIGTERM or SIGHUP."""
    import zenoh

    from rfidloc.zenoh_config import router_config

    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, lambda *_: stop.set())
    session = zenoh.open(router_config(listen, config_file))
    try:
        print(f"zenoh router listening on {list(listen)}", flush=True)
        stop.wait()
    finally:
        session.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The router's command-line arguments."""
    parser.add_argument("listen", nargs="+", help="endpoints, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--config", help="JSON5 router config to start from")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rfidloc.zenoh_router")
    add_arguments(parser)
    args = parser.parse_args(argv)
    run_router(args.listen, args.config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
