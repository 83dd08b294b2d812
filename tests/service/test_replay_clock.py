"""A site loaded for a replay (``clock: replay``) judges freshness against the replay clock a
round declares; any other site ignores the declaration (real server, REST)."""

from __future__ import annotations

import time

import httpx
import pytest
from service_support import WRITE, Server

from rfidloc import wire


def _site(name: str, clock: str) -> dict[str, object]:
    return {
        "v": 1,
        "name": name,
        "clock": clock,
        "readers": [{"id": "fix0", "antennas": [{"port": 1}]}],
    }


def _post(http: httpx.Client, site: str, t: float, seq: int, offset: float | None) -> str | None:
    """The drop reason of one round, or None when it was accepted."""
    rnd = wire.ReadRound(reader_id="fix0", seq=seq, t=t, antenna=1, reads=[], clock_offset_s=offset)
    r = http.post(f"/api/v1/sites/{site}/reads", content=wire.encode(rnd), headers=WRITE)
    if r.status_code == 202:
        return None
    assert r.status_code == 422, r.text
    return r.json()["detail"]["reason"]


@pytest.mark.parametrize("clock", ["replay", "wall"])
def test_only_a_replay_site_takes_the_declared_clock(
    server: Server, http: httpx.Client, clock: str
) -> None:
    name = f"clock-{clock}"
    assert http.put(f"/api/v1/sites/{name}", json=_site(name, clock), headers=WRITE).is_success
    try:
        now = time.time()
        hour_ago = now - 3600.0
        # an hour-old log replayed now: its clock is an hour behind wall time
        old = _post(http, name, hour_ago, 1, offset=-3600.0)
        # a replay running ahead of wall time (a fast replay) is not from the future
        ahead = _post(http, name, now + 600.0, 2, offset=600.0)
        # without a declaration the wall clock applies, on either site
        plain = _post(http, name, hour_ago + 1.0, 3, offset=None)
        if clock == "replay":
            assert (old, ahead, plain) == (None, None, "stale")
        else:  # a normal site ignores what a stream declares
            assert (old, ahead, plain) == ("stale", "future", "stale")
    finally:
        http.delete(f"/api/v1/sites/{name}", headers=WRITE)
