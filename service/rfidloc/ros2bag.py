"""``rfidloc record --ros2-bag``: what rmw_zenoh's keys of one ROS domain carry, written as it
came (CDR) to a ROS 2 bag in MCAP (rosbags' writer), for RViz or Foxglove.

Every message on ``<domain_id>/**`` whose key is an rmw_zenoh data key of a type rosbags
knows becomes a message of its topic, stamped with its arrival (as ``ros2 bag record``
does); other keys are counted and skipped.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rfidloc import ros2
from rfidloc.sites import Ros2Distro


def record_bag(
    bag: str | Path,
    *,
    domain_id: int = 0,
    connect: Sequence[str] = (),
    zenoh_config: str | None = None,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
) -> dict[str, Any]:
    """Record until ``duration_s`` passed or ``stop`` is set; returns the messages per topic
    and the keys skipped. ``bag`` must not exist (a bag is a new folder)."""
    import zenoh
    from rosbags.rosbag2 import StoragePlugin, Writer

    from rfidloc.zenoh_config import DEFAULT_ENDPOINT, client_config

    stop = stop or threading.Event()
    inbox: queue.Queue[tuple[str, bytes, int]] = queue.Queue()
    counts: Counter[str] = Counter()
    skipped: Counter[str] = Counter()
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    conf = client_config(list(connect) or [DEFAULT_ENDPOINT], config_file=zenoh_config)
    writer.open()
    try:
        session = zenoh.open(conf)
    except BaseException:
        writer.close()
        raise
    subscriber = None
    deadline = None if duration_s is None else time.monotonic() + duration_s
    connections: dict[tuple[str, str], Any] = {}

    def write(key: str, payload: bytes, at_ns: int) -> None:
        parsed = ros2.parse_data_key(key)
        if parsed is None or parsed[0] != domain_id:
            skipped["not an rmw_zenoh data key"] += 1
            return
        _, topic, msgtype, hash_chunk = parsed
        distro: Ros2Distro = "humble" if hash_chunk == ros2.NO_HASH else "jazzy"
        store = ros2.typestore(distro)
        if msgtype not in store.fielddefs:
            skipped[f"unknown type {msgtype}"] += 1
            return
        conn = connections.get((topic, msgtype))
        if conn is None:
            conn = writer.add_connection(topic, msgtype, typestore=store)
            connections[(topic, msgtype)] = conn
        writer.write(conn, at_ns, payload)
        counts[topic] += 1

    try:
        subscriber = session.declare_subscriber(
            f"{domain_id}/**",
            lambda s: (
                inbox.put((str(s.key_expr), s.payload.to_bytes(), time.time_ns()))
                if s.kind == zenoh.SampleKind.PUT
                else None
            ),
        )
        if ready is not None:
            ready.set()
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            try:
                write(*inbox.get(timeout=0.1))
            except queue.Empty:
                continue
        while True:  # what arrived before the stop
            try:
                write(*inbox.get_nowait())
            except queue.Empty:
                break
    finally:
        if subscriber is not None:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
        session.close()
        writer.close()
    return {"bag": str(bag), "messages": dict(counts), "skipped": dict(skipped)}
