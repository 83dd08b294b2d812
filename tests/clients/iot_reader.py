"""A stand-in for an Impinj R700's IoT Device Interface event stream, over real HTTP.

:class:`IotStreamServer` serves ``GET /api/v1/data/stream`` on 127.0.0.1 (free port) with
HTTP basic auth, as newline-delimited JSON in the reader's event format (``timestamp``,
``hostname``, ``eventType``, ``tagInventoryEvent`` with ``epcHex``, ``antennaPort``,
``peakRssiCdbm``, ``frequency`` in kHz, ``phaseAngle`` in degrees, ``transmitPowerCdbm``,
``lastSeenTime``), plus blank keepalives and the malformed lines a test asks for. The events
are synthetic: a fixed set of tags read round-robin. ``drop_after`` closes the first
connection abruptly after that many events, as a reader that reboots would.
"""

from __future__ import annotations

import base64
import json
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

STREAM_PATH = "/api/v1/data/stream"


@dataclass(frozen=True)
class SyntheticTag:
    epc: str
    antenna: int
    rssi_dbm: float
    phase_deg: float
    frequency_khz: int


def iot_event(tag: SyntheticTag, t: float, hostname: str = "impinj-14-0a-2b") -> dict:  # type: ignore[type-arg]
    stamp = datetime.fromtimestamp(t, UTC).isoformat().replace("+00:00", "Z")
    return {
        "timestamp": stamp,
        "hostname": hostname,
        "eventType": "tagInventory",
        "tagInventoryEvent": {
            "epcHex": tag.epc,
            "antennaPort": tag.antenna,
            "peakRssiCdbm": round(tag.rssi_dbm * 100),
            "frequency": tag.frequency_khz,
            "phaseAngle": tag.phase_deg,
            "transmitPowerCdbm": 3000,
            "lastSeenTime": stamp,
        },
    }


@dataclass
class IotStreamServer:
    tags: list[SyntheticTag]
    period_s: float = 0.05
    drop_after: int | None = None
    #: lines sent once, early in the first connection (malformed events, status events)
    extra_lines: list[str] = field(default_factory=list)
    user: str = "root"
    password: str = "impinj"
    connections: int = 0
    refused: int = 0
    events_sent: int = 0
    _server: ThreadingHTTPServer | None = None
    _stop: threading.Event = field(default_factory=threading.Event)

    @property
    def url(self) -> str:
        assert self._server is not None
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}"

    def start(self) -> IotStreamServer:
        owner = self
        expected = "Basic " + base64.b64encode(f"{self.user}:{self.password}".encode()).decode()

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: object) -> None:
                pass

            def do_GET(self) -> None:
                if self.path != STREAM_PATH:
                    self.send_error(404)
                    return
                if self.headers.get("Authorization") != expected:
                    owner.refused += 1
                    self.send_response(401)
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                owner.connections += 1
                first = owner.connections == 1
                self.send_response(200)
                self.send_header("Content-Type", "application/x-ndjson")
                self.send_header("Transfer-Encoding", "chunked")
                self.end_headers()
                sent = 0
                lines = list(owner.extra_lines) if first else []
                try:
                    while not owner._stop.is_set():
                        if first and owner.drop_after is not None and sent >= owner.drop_after:
                            self.close_connection = True
                            return  # no terminating chunk: the stream breaks mid-way
                        if lines:
                            body = lines.pop(0)
                        elif sent % 7 == 3:
                            body = ""  # keepalive
                        else:
                            tag = owner.tags[owner.events_sent % len(owner.tags)]
                            body = json.dumps(iot_event(tag, time.time()))
                            owner.events_sent += 1
                        sent += 1
                        data = (body + "\n").encode()
                        self.wfile.write(f"{len(data):x}\r\n".encode() + data + b"\r\n")
                        self.wfile.flush()
                        time.sleep(owner.period_s)
                except (BrokenPipeError, ConnectionResetError):
                    return

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
