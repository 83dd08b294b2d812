"""Free TCP ports on loopback, for the processes the demo, the clients and the tests start."""

from __future__ import annotations

import errno
import random
import socket
from pathlib import Path

_EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_SPAN = 12_000
_given: set[int] = set()  # this process's answers, never handed out twice
_rng = random.SystemRandom()


def ephemeral_low() -> int:
    """The lowest port the kernel gives outgoing connections (Linux default 32768)."""
    try:
        return int(_EPHEMERAL_RANGE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago.

    It is chosen below the kernel's ephemeral range. Outgoing connections take their local
    ports from that range, so none can take this port in the seconds before the server that
    asked for it binds it (a service binds HTTP only after loading its sites). Asking the
    kernel for port 0 would return a port from that range. Such a collision failed a CI run:
    uvicorn got ``[Errno 98] address already in use``.
    """
    high = ephemeral_low()
    low = max(1024, high - _SPAN)
    for _ in range(200):
        port = _rng.randrange(low, high)
        if port in _given:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _given.add(port)
        return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # all taken: any free one
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def in_use(host: str, port: int, *, udp: bool = False) -> bool:
    """Whether another process holds ``host:port`` (TCP, or UDP): a bind with SO_REUSEADDR,
    as a server makes it, fails with EADDRINUSE. Port 0 (any free one) is never in use."""
    if port == 0:
        return False
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    kind = socket.SOCK_DGRAM if udp else socket.SOCK_STREAM
    try:
        with socket.socket(family, kind) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
    except OSError as exc:
        return exc.errno == errno.EADDRINUSE
    return False


def endpoint_in_use(endpoint: str) -> bool:
    """Whether a Zenoh listen endpoint (``tcp/127.0.0.1:7447``, ``udp/...``, ``tls/...``,
    ``quic/...``) is held by another process; False for one it cannot parse."""
    proto, _, address = endpoint.partition("/")
    address = address.split("#", 1)[0].split("?", 1)[0]
    host, _, port = address.rpartition(":")
    if proto not in ("tcp", "tls", "ws", "udp", "quic") or not port.isdigit():
        return False
    return in_use(host or "0.0.0.0", int(port), udp=proto in ("udp", "quic"))
