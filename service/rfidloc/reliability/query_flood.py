"""A querier that forges its source: pose queries without pause, each naming another source.

    python -m rfidloc.reliability.query_flood ENDPOINT SECONDS IDS

Makes ``IDS`` distinct Zenoh session ids (throwaway sessions that open nowhere), connects a
peer to ``ENDPOINT`` (multicast off), prints ``ready``, then for ``SECONDS`` sends queries on
``rfid/v1/lab/poses/**`` naming those ids in turn as the query's ``source_info`` (replies go to
a callback: it never waits for them), and prints the queries sent and the queries answered.
SIGTERM stops it early (it still prints).
"""

from __future__ import annotations

import signal
import sys
import time

import zenoh

from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config

SELECTOR = "rfid/v1/lab/poses/**"


def forged_ids(n: int) -> list[zenoh.EntityGlobalId]:
    """``n`` entity ids of distinct sessions (zenoh-python cannot make one from bytes)."""
    ids = []
    for _ in range(n):
        session = zenoh.open(session_config(listen=[], connect=[]))
        try:
            querier = session.declare_querier(SELECTOR)
            ids.append(querier.id)
            querier.undeclare()
        finally:
            session.close()
    return ids


def main(argv: list[str] | None = None) -> int:
    endpoint, seconds, n_ids = (argv if argv is not None else sys.argv[1:])[:3]
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    ids = forged_ids(int(n_ids))
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[endpoint])
    session = zenoh.open(conf)
    answered: set[int] = set()
    sent = 0
    try:
        time.sleep(0.5)
        print("ready", flush=True)
        end = time.monotonic() + float(seconds)
        while time.monotonic() < end:

            def on_reply(_reply: zenoh.Reply, i: int = sent) -> None:
                answered.add(i)

            session.get(
                SELECTOR,
                on_reply,
                timeout=10.0,
                source_info=zenoh.SourceInfo(ids[sent % len(ids)], sent),
            )
            sent += 1
    except KeyboardInterrupt:
        pass
    finally:
        time.sleep(1.0)  # the last replies
        print(sent, len(answered), flush=True)
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
