"""free_port: below the ephemeral range (no outgoing connection can take it), bindable, and
never handed out twice by one process."""

from __future__ import annotations

import socket

from rfidloc.ports import ephemeral_low, free_port


def test_free_ports_are_below_the_ephemeral_range_distinct_and_bindable() -> None:
    ports = [free_port() for _ in range(200)]
    assert len(set(ports)) == len(ports)
    assert all(1024 <= p < ephemeral_low() for p in ports)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", ports[-1]))
        s.listen()
        with socket.create_connection(("127.0.0.1", ports[-1]), timeout=5) as c:
            assert c.getsockname()[1] >= ephemeral_low()  # the client's side: ephemeral
