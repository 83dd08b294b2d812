"""Fixtures of the client tests: one real service fed by a real Zenoh publisher."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from support import LiveService, ObjectFeeder, live_service, poses_now

from rfidloc.procs import wait_for


@pytest.fixture(scope="module")
def fed_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """The yard site served on free ports, objects moving, both objects matched (a pose
    whose last round passed eq. 19; with one antenna a triangle's status is rarely
    converged, so readiness is the match, not the status)."""
    tmp = tmp_path_factory.mktemp("svc")
    with live_service(tmp) as svc:
        feeder = ObjectFeeder([svc.zenoh_endpoint], svc.site).start()
        try:
            wait_for(
                lambda: (
                    [p["quality"].get("last_valid") for p in poses_now(svc.url, "yard").values()]
                    == [1.0, 1.0]
                ),
                30.0,
                what="both objects matched",
            )
            yield svc
        finally:
            feeder.stop()
