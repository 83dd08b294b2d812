"""``rfidloc forward``: poses and events from a real Zenoh bus to a real webhook server and a
real MQTT broker (amqtt), with the forwarder a real child process."""

from __future__ import annotations

import hashlib
import hmac
import json
import re
import sys
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
import zenoh

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.procs import ChildProcess, wait_for
from rfidloc.zenoh_config import session_config

SECRET = "s3cret-for-the-test"
SITE = "warehouse"


class Hook:
    """A webhook target on 127.0.0.1:``port`` that can be down (not listening) and come up;
    it keeps every POST it answered 200 to, with its headers."""

    def __init__(self) -> None:
        self.port = free_port()
        self.posts: list[tuple[dict[str, str], bytes]] = []
        self._server: ThreadingHTTPServer | None = None
        self._lock = threading.Lock()

    def up(self) -> None:
        hook = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:
                pass

            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers.get("Content-Length") or 0))
                with hook._lock:
                    hook.posts.append((dict(self.headers), body))
                self.send_response(200)
                self.send_header("Content-Length", "0")
                self.end_headers()

        self._server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    def down(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def messages(self) -> list[dict[str, Any]]:
        with self._lock:
            return [m for _, body in self.posts for m in json.loads(body)]


@pytest.fixture
def bus() -> Iterator[tuple[zenoh.Session, str]]:
    """A Zenoh peer on loopback that the forwarder connects to; the test publishes on it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(session_config(mode="peer", listen=[endpoint]))
    try:
        yield session, endpoint
    finally:
        session.close()


def _pose(i: int, entity: str = "agv-a", status: wire.PoseStatus = "converged") -> bytes:
    now = time.time()
    pose = wire.PoseMessage(
        site=SITE, entity_id=entity, kind="robot", frame="world", t=now, t_update=now,
        x=1.0 + 0.1 * i, y=2.0, theta=0.5, cov=[[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.001]],
        estimator="hf_mcl", variant="faithful", status=status, source_seq=i,
    )  # fmt: skip
    return pose.model_dump_json().encode()


def _event(
    i: int, kind: wire.EventType = "entered", zone: str = "dock", entity: str = "agv-a"
) -> bytes:
    pose = wire.PoseMessage.model_validate_json(_pose(i, entity))
    event = wire.EventMessage(
        id=f"ev-{i}", site=SITE, type=kind, t=pose.t_update, entity=entity, kind="robot",
        zone=zone, probability=0.97, pose=pose,
    )  # fmt: skip
    return event.model_dump_json().encode()


def _forwarder(tmp: Path, endpoint: str, hook: Hook | None, **extra: Any) -> ChildProcess:
    metrics_port = free_port()
    doc: dict[str, Any] = {
        "site": SITE,
        "zenoh_connect": [endpoint],
        "queue_db": str(tmp / "queue.sqlite3"),
        "metrics_listen": f"127.0.0.1:{metrics_port}",
        **extra,
    }
    if hook is not None:
        url = f"http://127.0.0.1:{hook.port}/rfid"
        doc["webhooks"] = [
            {"name": "wms", "url": url, "secret_env": "WMS_SECRET", "retry_min_s": 0.2,
             "retry_max_s": 1.0}
        ]  # fmt: skip
    config = tmp / "forward.yaml"
    config.write_text(yaml.safe_dump(doc))
    proc = ChildProcess(
        [sys.executable, "-m", "rfidloc.cli", "forward", str(config)],
        log=tmp / "forward.log",
        env={"WMS_SECRET": SECRET},
    )
    proc.metrics_url = f"http://127.0.0.1:{metrics_port}/metrics"  # type: ignore[attr-defined]
    return proc


def _metric(proc: ChildProcess, name: str, **labels: str) -> float:
    try:
        text = httpx.get(proc.metrics_url, timeout=2.0).text  # type: ignore[attr-defined]
    except httpx.HTTPError:
        return -1.0
    want = ",".join(f'{k}="{v}"' for k, v in sorted(labels.items()))  # as exposed: by name
    m = re.search(rf"^{name}\{{{want}\}} (\S+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


def _ready(proc: ChildProcess, starts: int = 1) -> None:
    """Wait for the forwarder's ``starts``-th start (its log is appended to)."""
    wait_for(lambda: (proc.log or Path()).read_text().count("forward warehouse:") >= starts,
             30.0, what="the forwarder subscribed")  # fmt: skip
    time.sleep(0.5)  # the subscription reaches the peer


def _signed(headers: dict[str, str], body: bytes) -> bool:
    stamp = headers["X-Rfidloc-Timestamp"].encode()
    mac = hmac.new(SECRET.encode(), stamp + b"." + body, hashlib.sha256).hexdigest()
    return hmac.compare_digest(headers["X-Rfidloc-Signature"], f"sha256={mac}")


def test_a_webhook_down_and_a_forwarder_restart_lose_nothing(
    tmp_path: Path, bus: tuple[zenoh.Session, str]
) -> None:
    """Poses published while the target is down are queued on disk; the forwarder is
    stopped and started again; when the target comes up it gets all of them, in order,
    each POST signed, and the queue drains."""
    session, endpoint = bus
    hook = Hook()
    fwd = _forwarder(tmp_path, endpoint, hook).start()
    try:
        _ready(fwd)
        for i in range(10):
            session.put(wire.pose_key(SITE, "agv-a"), _pose(i))
        wait_for(lambda: _metric(fwd, "rfidloc_forward_queue_depth", target="wms") == 10, 20.0,
                 what="10 queued")  # fmt: skip
        assert fwd.stop() == 0
        fwd.start()
        _ready(fwd, starts=2)
        for i in range(10, 15):
            session.put(wire.pose_key(SITE, "agv-a"), _pose(i))
        session.put(wire.pose_key(SITE, "agv-a"), b"{torn")  # counted, not forwarded
        wait_for(lambda: _metric(fwd, "rfidloc_forward_queue_depth", target="wms") == 15, 20.0,
                 what="15 queued across the restart")  # fmt: skip
        hook.up()
        wait_for(lambda: len(hook.messages()) >= 15, 30.0, what="every pose delivered")
        wait_for(lambda: _metric(fwd, "rfidloc_forward_queue_depth", target="wms") == 0, 10.0,
                 what="the queue drained")  # fmt: skip
        assert _metric(fwd, "rfidloc_forward_delivered_total", target="wms") == 15
        assert _metric(fwd, "rfidloc_forward_dropped_total", target="wms", reason="malformed") == 1
        assert _metric(fwd, "rfidloc_forward_retries_total", target="wms") >= 1
    finally:
        code = fwd.stop()
        hook.down()
    messages = hook.messages()
    assert [m["message"]["source_seq"] for m in messages] == list(range(15))
    assert {m["channel"] for m in messages} == {"poses"}
    assert all(_signed(h, b) for h, b in hook.posts)
    assert code == 0 and "Traceback" not in (tmp_path / "forward.log").read_text()


def test_a_full_queue_drops_new_messages_and_counts_them(
    tmp_path: Path, bus: tuple[zenoh.Session, str]
) -> None:
    session, endpoint = bus
    hook = Hook()  # never up
    fwd = _forwarder(tmp_path, endpoint, hook, queue_max=3).start()
    try:
        _ready(fwd)
        for i in range(5):
            session.put(f"{wire.PREFIX}/{SITE}/events/dock/agv-a", _event(i))
        wait_for(
            lambda: (
                _metric(fwd, "rfidloc_forward_dropped_total", target="wms", reason="queue_full")
                == 2
            ),
            20.0,
            what="two dropped",
        )
        assert _metric(fwd, "rfidloc_forward_queue_depth", target="wms") == 3
    finally:
        fwd.stop()


@pytest.mark.long  # 40 s; the quick form is the down-and-restart test above
def test_a_webhook_down_for_30_s_receives_every_event_afterwards_in_order(
    tmp_path: Path, bus: tuple[zenoh.Session, str]
) -> None:
    session, endpoint = bus
    hook = Hook()
    fwd = _forwarder(tmp_path, endpoint, hook).start()
    try:
        _ready(fwd)
        t_end = time.monotonic() + 30.0
        i = 0
        while time.monotonic() < t_end:
            session.put(f"{wire.PREFIX}/{SITE}/events/dock/agv-a", _event(i))
            i += 1
            time.sleep(0.5)
        hook.up()
        for j in range(i, i + 5):
            session.put(f"{wire.PREFIX}/{SITE}/events/dock/agv-a", _event(j))
        wait_for(lambda: len(hook.messages()) >= i + 5, 60.0, what="every event delivered")
    finally:
        fwd.stop()
        hook.down()
    assert [m["message"]["id"] for m in hook.messages()] == [f"ev-{k}" for k in range(i + 5)]


def test_mqtt_topics_and_home_assistant_discovery(
    tmp_path: Path, bus: tuple[zenoh.Session, str]
) -> None:
    """A pose and an event reach the documented topics on a real broker; the robot gets a
    retained device_tracker discovery message and its state follows the zone events."""
    pytest.importorskip("amqtt")
    import paho.mqtt.client as mqtt
    from mqtt_broker import MqttBroker
    from paho.mqtt.enums import CallbackAPIVersion

    session, endpoint = bus
    broker = MqttBroker(tmp_path).start()
    got: list[tuple[str, str, bool]] = []
    lock = threading.Lock()

    def on_message(_c: Any, _u: Any, msg: Any) -> None:
        with lock:
            got.append((msg.topic, msg.payload.decode(), bool(msg.retain)))

    listener = mqtt.Client(CallbackAPIVersion.VERSION2)
    listener.on_message = on_message
    listener.connect("127.0.0.1", broker.port)
    listener.subscribe("#", qos=1)
    listener.loop_start()
    target = {"broker": f"127.0.0.1:{broker.port}", "home_assistant": True}
    fwd = _forwarder(tmp_path, endpoint, None, mqtt=target).start()
    try:
        _ready(fwd)
        session.put(wire.pose_key(SITE, "agv-a"), _pose(0))
        wait_for(lambda: _metric(fwd, "rfidloc_forward_delivered_total", target="mqtt") == 1,
                 20.0, what="the pose published")  # fmt: skip

        def topics() -> list[str]:
            with lock:
                return [t for t, _, _ in got]

        session.put(f"{wire.PREFIX}/{SITE}/events/dock/agv-a", _event(1))
        no_zone = json.loads(_event(2, kind="appeared")) | {"zone": None}
        session.put(f"{wire.PREFIX}/{SITE}/events/_/agv-a", json.dumps(no_zone).encode())
        # poses and events are separate subscriptions, unordered between them: the lost
        # pose goes out once both events have been forwarded
        wait_for(lambda: topics().count("rfidloc/warehouse/events/_/agv-a") == 1
                 and topics().count("rfidloc/warehouse/state/agv-a") == 2, 20.0,
                 what="both events")  # fmt: skip
        session.put(wire.pose_key(SITE, "agv-a"), _pose(2, status="lost"))

        wait_for(lambda: topics().count("rfidloc/warehouse/poses/agv-a") == 2, 20.0,
                 what="both poses")  # fmt: skip
    finally:
        fwd.stop()
        listener.loop_stop()
        listener.disconnect()
        broker.stop()
    with lock:
        seen = list(got)
    config = [json.loads(p) for t, p, _ in seen
              if t == "homeassistant/device_tracker/rfidloc_warehouse_agv_a/config"]  # fmt: skip
    assert len(config) == 1
    assert config[0]["state_topic"] == "rfidloc/warehouse/state/agv-a"
    assert config[0]["json_attributes_topic"] == "rfidloc/warehouse/poses/agv-a"
    states = [p for t, p, _ in seen if t == "rfidloc/warehouse/state/agv-a"]
    assert states == ["home", "dock", "not_home"]
    events = [json.loads(p) for t, p, _ in seen if t == "rfidloc/warehouse/events/dock/agv-a"]
    assert [e["id"] for e in events] == ["ev-1"]
    zoneless = [json.loads(p) for t, p, _ in seen if t == "rfidloc/warehouse/events/_/agv-a"]
    assert [e["id"] for e in zoneless] == ["ev-2"]
    poses = [json.loads(p) for t, p, _ in seen if t == "rfidloc/warehouse/poses/agv-a"]
    assert [p["source_seq"] for p in poses] == [0, 2]


def test_config_errors_are_one_line_naming_the_field(tmp_path: Path) -> None:
    cases = {
        "site: warehouse\nzenoh_connect: [tcp/127.0.0.1:1]\n": "no target",
        "site: warehouse\nzenoh_connect: [tcp/127.0.0.1:1]\nwebhooks:\n"
        "- {name: a, url: 'ftp://x', secret_env: S}\n": "webhooks.0.url",
        "site: warehouse\nzenoh_connect: [tcp/127.0.0.1:1]\nwebhooks:\n"
        "- {name: a, url: 'http://x', secret_env: RFIDLOC_TEST_UNSET}\n": "RFIDLOC_TEST_UNSET",
    }
    for i, (text, needle) in enumerate(cases.items()):
        path = tmp_path / f"f{i}.yaml"
        path.write_text(text)
        import subprocess

        out = subprocess.run([sys.executable, "-m", "rfidloc.cli", "forward", str(path)],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr
