"""Poses and events from the bus to webhooks and MQTT (``rfidloc forward CONFIG.yaml``).

A process of its own beside the service: it subscribes to a site's ``poses/**`` and
``events/**`` on Zenoh and delivers every message to each target, in order, through a
persistent queue per target (SQLite): a message is queued before it is tried and removed only
once the target took it, so a target that is down, or a forwarder that restarts, loses
nothing. A queue holds at most ``queue_max`` messages; past that a new message is dropped and
counted (reason ``queue_full``), as is a batch a webhook refuses with a 4xx (``rejected``).

- **Webhook**: ``POST`` of a JSON array of up to ``batch`` messages, each
  ``{"channel": "poses"|"events", "key", "message"}``, signed
  ``X-Rfidloc-Signature: sha256=HEX`` = HMAC-SHA256(secret, ``X-Rfidloc-Timestamp`` + "." +
  body). Network errors, 408, 429 and 5xx are retried with exponential backoff
  (``retry_min_s`` doubling to ``retry_max_s``); the batch stays at the head of the queue.
- **MQTT** (paho-mqtt, QoS 1): a pose on ``{prefix}/{site}/poses/{entity}``, an event on
  ``{prefix}/{site}/events/{zone}/{entity}``; with ``home_assistant``, a retained
  ``device_tracker`` discovery message per robot or object and its state (the zone it is in,
  ``home``, or ``not_home`` once lost) on ``{prefix}/{site}/state/{entity}``.

Prometheus counters per target on ``metrics_listen``: ``rfidloc_forward_delivered_total``,
``rfidloc_forward_dropped_total{reason}``, ``rfidloc_forward_retries_total`` and the gauge
``rfidloc_forward_queue_depth``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import queue
import re
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import httpx
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rfidloc import wire
from rfidloc_client._common import MQTT_PORT, host_port

log = logging.getLogger(__name__)

Channel = Literal["poses", "events"]
CHANNELS: tuple[Channel, ...] = ("poses", "events")
RETRY_STATUSES = frozenset({408, 429})


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class WebhookTarget(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_-]+$")
    url: str = Field(pattern=r"^https?://")
    secret_env: str = Field(description="environment variable holding the HMAC secret")
    channels: list[Channel] = Field(default_factory=lambda: list(CHANNELS), min_length=1)
    batch: int = Field(default=100, ge=1, le=10_000)
    timeout_s: float = Field(default=5.0, gt=0)
    retry_min_s: float = Field(default=1.0, gt=0)
    retry_max_s: float = Field(default=60.0, gt=0)


def _address(text: str, default_port: int | None, what: str) -> tuple[str, int]:
    where = host_port(text, default_port)
    if where is None:
        raise ValueError(f"{text!r} is not {what}")
    return where


class MqttTarget(_Strict):
    broker: str = Field(description="HOST or HOST:PORT (default port 1883)")
    username: str | None = None
    password_env: str | None = None
    topic_prefix: str = Field(default="rfidloc", pattern=r"^[^#+]+$")
    channels: list[Channel] = Field(default_factory=lambda: list(CHANNELS), min_length=1)
    home_assistant: bool = False
    discovery_prefix: str = "homeassistant"

    @property
    def address(self) -> tuple[str, int]:
        return _address(self.broker, MQTT_PORT, "HOST or HOST:PORT")

    @model_validator(mode="after")
    def _broker(self) -> MqttTarget:
        _ = self.address  # refused here, naming the field
        return self


class ForwardConfig(_Strict):
    site: str = Field(pattern=wire.ID_PATTERN)
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_config: str | None = None
    queue_db: str = "rfidloc-forward.sqlite3"
    queue_max: int = Field(default=100_000, ge=1)
    metrics_listen: str | None = None
    webhooks: list[WebhookTarget] = Field(default_factory=list)
    mqtt: MqttTarget | None = None

    @model_validator(mode="after")
    def _targets(self) -> ForwardConfig:
        if not self.webhooks and self.mqtt is None:
            raise ValueError("no target: give webhooks or mqtt")
        names = [w.name for w in self.webhooks]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup or "mqtt" in names:
            raise ValueError(f"webhooks: name {(dup or ['mqtt'])[0]!r} is used twice")
        if not self.zenoh_connect and self.zenoh_config is None:
            raise ValueError("zenoh_connect: give an endpoint (or zenoh_config)")
        if self.metrics_listen is not None:
            _ = self.metrics_address
        return self

    @property
    def metrics_address(self) -> tuple[str, int]:
        """``metrics_listen`` as (host, port); ``:PORT`` listens on 127.0.0.1."""
        text = str(self.metrics_listen)
        return _address("127.0.0.1" + text if text.startswith(":") else text, None, "HOST:PORT")


def load_config(path: str | Path) -> ForwardConfig:
    """The forwarder's YAML; ``ValueError`` with one line naming the field."""
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        return ForwardConfig.model_validate(doc)
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not YAML: {str(exc).splitlines()[0]}") from None
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "document"
        msg = str(err["msg"]).removeprefix("Value error, ")
        raise ValueError(f"{path}: {where}: {msg}") from None


def secret(env: str, what: str) -> str:
    """The value of environment variable ``env``; ``ValueError`` naming it when unset."""
    value = os.environ.get(env)
    if not value:
        raise ValueError(f"{what}: environment variable {env} is not set")
    return value


# ---------------------------------------------------------------- the persistent queue


class PersistentQueue:
    """Messages per target in one SQLite file, oldest first; at most ``max_rows`` each."""

    def __init__(self, path: str | Path, max_rows: int) -> None:
        self.max_rows = max_rows
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._lock = threading.Lock()
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS outbox (id INTEGER PRIMARY KEY AUTOINCREMENT, "
                "target TEXT NOT NULL, channel TEXT NOT NULL, key TEXT NOT NULL, "
                "message TEXT NOT NULL)"
            )
            self._db.execute("CREATE INDEX IF NOT EXISTS outbox_target ON outbox (target, id)")

    def put(self, target: str, channel: str, key: str, message: str) -> bool:
        """Queue one message; False (nothing queued) when the target's queue is full."""
        with self._lock:
            if self._depth(target) >= self.max_rows:
                return False
            self._db.execute(
                "INSERT INTO outbox (target, channel, key, message) VALUES (?, ?, ?, ?)",
                (target, channel, key, message),
            )
            return True

    def head(self, target: str, n: int) -> list[tuple[int, str, str, str]]:
        """The oldest ``n`` messages: (id, channel, key, message)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT id, channel, key, message FROM outbox WHERE target = ? ORDER BY id LIMIT ?",
                (target, n),
            ).fetchall()
        return [(int(i), str(c), str(k), str(m)) for i, c, k, m in rows]

    def remove(self, target: str, up_to_id: int) -> None:
        """Delete the target's messages up to ``up_to_id`` (delivered, or dropped)."""
        with self._lock:
            self._db.execute("DELETE FROM outbox WHERE target = ? AND id <= ?", (target, up_to_id))

    def depth(self, target: str) -> int:
        with self._lock:
            return self._depth(target)

    def _depth(self, target: str) -> int:
        row = self._db.execute("SELECT COUNT(*) FROM outbox WHERE target = ?", (target,)).fetchone()
        return int(row[0])

    def close(self) -> None:
        with self._lock:
            self._db.close()


# ---------------------------------------------------------------- metrics


@dataclass
class Metrics:
    """The forwarder's Prometheus metrics (its own registry)."""

    registry: Any
    delivered: Any
    dropped: Any
    retries: Any
    depth: Any

    @classmethod
    def create(cls) -> Metrics:
        from prometheus_client import CollectorRegistry, Counter, Gauge

        reg = CollectorRegistry()
        return cls(
            reg,
            Counter(
                "rfidloc_forward_delivered", "messages a target took", ["target"], registry=reg
            ),
            Counter(
                "rfidloc_forward_dropped", "messages dropped", ["target", "reason"], registry=reg
            ),
            Counter(
                "rfidloc_forward_retries", "failed delivery attempts", ["target"], registry=reg
            ),
            Gauge("rfidloc_forward_queue_depth", "messages queued", ["target"], registry=reg),
        )


# ---------------------------------------------------------------- targets


def signature(secret_value: str, timestamp: str, body: bytes) -> str:
    """``sha256=HEX`` of HMAC-SHA256(secret, timestamp + "." + body)."""
    mac = hmac.new(secret_value.encode(), timestamp.encode() + b"." + body, hashlib.sha256)
    return "sha256=" + mac.hexdigest()


class Delivery:
    """How one target takes a batch: True when taken, False to retry, or raise
    :class:`Rejected` when it refuses the batch for good."""

    name: str
    batch: int
    channels: Sequence[str]
    retry_min_s: float = 1.0
    retry_max_s: float = 60.0
    #: why the latest attempt failed
    last_error: str = ""

    def deliver(self, rows: list[tuple[int, str, str, str]]) -> bool:
        raise NotImplementedError

    def close(self) -> None:
        pass


class Rejected(Exception):
    """A target refused a batch (a 4xx): retrying cannot help."""


class WebhookDelivery(Delivery):
    def __init__(self, target: WebhookTarget) -> None:
        self.name = target.name
        self.batch = target.batch
        self.channels = target.channels
        self.retry_min_s = target.retry_min_s
        self.retry_max_s = target.retry_max_s
        self.url = target.url
        self.secret = secret(target.secret_env, f"webhooks.{target.name}.secret_env")
        self.http = httpx.Client(timeout=target.timeout_s)

    def deliver(self, rows: list[tuple[int, str, str, str]]) -> bool:
        body = (
            "["
            + ",".join(
                f'{{"channel":{json.dumps(c)},"key":{json.dumps(k)},"message":{m}}}'
                for _, c, k, m in rows
            )
            + "]"
        ).encode()
        stamp = f"{time.time():.3f}"
        headers = {
            "Content-Type": "application/json",
            "X-Rfidloc-Timestamp": stamp,
            "X-Rfidloc-Signature": signature(self.secret, stamp, body),
        }
        try:
            response = self.http.post(self.url, content=body, headers=headers)
        except httpx.HTTPError as exc:
            self.last_error = type(exc).__name__
            return False
        if response.is_success:
            return True
        if response.status_code >= 500 or response.status_code in RETRY_STATUSES:
            self.last_error = f"HTTP {response.status_code}"
            return False
        raise Rejected(f"HTTP {response.status_code}")

    def close(self) -> None:
        self.http.close()


def _ha_id(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")


class MqttDelivery(Delivery):
    def __init__(self, target: MqttTarget, site: str) -> None:
        import paho.mqtt.client as mqtt
        from paho.mqtt.enums import CallbackAPIVersion

        self.name = "mqtt"
        self.batch = 100
        self.channels = target.channels
        self.target = target
        self.site = site
        self.announced: set[str] = set()
        host, port = target.address
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"rfidloc-fwd-{site}")
        if target.username is not None:
            password = (
                None
                if target.password_env is None
                else secret(target.password_env, "mqtt.password_env")
            )
            self.client.username_pw_set(target.username, password)
        self.client.reconnect_delay_set(min_delay=1, max_delay=10)
        self.client.connect_async(host, port)
        self.client.loop_start()

    def _publish(self, topic: str, payload: str, retain: bool = False) -> bool:
        if not self.client.is_connected():
            self.last_error = "not connected to the broker"
            return False
        info = self.client.publish(topic, payload, qos=1, retain=retain)
        info.wait_for_publish(10.0)
        return bool(info.is_published())

    def _topics(self, channel: str, message: dict[str, Any]) -> list[tuple[str, str, bool]]:
        """(topic, payload, retain) for one message, discovery and state included."""
        prefix = f"{self.target.topic_prefix}/{self.site}"
        body = json.dumps(message, separators=(",", ":"))
        if channel == "poses":
            entity = str(message.get("entity_id", ""))
            out = [(f"{prefix}/poses/{entity}", body, False)]
            if self.target.home_assistant and message.get("kind") in ("robot", "object"):
                if entity not in self.announced:
                    uid = _ha_id(f"rfidloc_{self.site}_{entity}")
                    config = {
                        "name": entity,
                        "unique_id": uid,
                        "state_topic": f"{prefix}/state/{entity}",
                        "json_attributes_topic": f"{prefix}/poses/{entity}",
                        "source_type": "router",
                        "payload_home": "home",
                        "payload_not_home": "not_home",
                    }
                    topic = f"{self.target.discovery_prefix}/device_tracker/{uid}/config"
                    out.insert(0, (topic, json.dumps(config), True))
                    out.append((f"{prefix}/state/{entity}", "home", True))
                if message.get("status") == "lost":
                    out.append((f"{prefix}/state/{entity}", "not_home", True))
            return out
        # an event of no zone (appeared, lost, moved: zone null) is under "_", as on Zenoh
        entity, zone = str(message.get("entity", "")), str(message.get("zone") or wire.NO_ZONE)
        out = [(f"{prefix}/events/{zone}/{entity}", body, False)]
        if self.target.home_assistant:
            state = {"entered": zone, "dwell": zone, "exited": "home"}.get(str(message.get("type")))
            if state:
                out.append((f"{prefix}/state/{entity}", state, True))
        return out

    def deliver(self, rows: list[tuple[int, str, str, str]]) -> bool:
        for _, channel, _, text in rows:
            message = json.loads(text)
            for topic, payload, retain in self._topics(channel, message):
                if not self._publish(topic, payload, retain):
                    return False
            if channel == "poses" and self.target.home_assistant:
                self.announced.add(str(message.get("entity_id", "")))
        return True

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


# ---------------------------------------------------------------- the process


class Forwarder:
    """Zenoh subscriptions -> the persistent queue -> one delivery thread per target."""

    def __init__(self, config: ForwardConfig, deliveries: list[Delivery]) -> None:
        self.config = config
        self.deliveries = deliveries
        self.queue = PersistentQueue(config.queue_db, config.queue_max)
        self.metrics = Metrics.create()
        self.stop = threading.Event()
        self._inbox: queue.Queue[tuple[str, str, str]] = queue.Queue(100_000)
        for d in deliveries:
            self.metrics.depth.labels(d.name).set(self.queue.depth(d.name))

    def on_sample(self, channel: str, key: str, payload: bytes) -> None:
        """A Zenoh callback: hand the sample on (decoding and SQLite are not for its thread)."""
        try:
            self._inbox.put_nowait((channel, key, payload.decode("utf-8", "replace")))
        except queue.Full:
            for d in self.deliveries:
                self.metrics.dropped.labels(d.name, "backlog_full").inc()

    def ingest(self, channel: str, key: str, text: str) -> None:
        """Queue one bus message for every target that takes its channel."""
        try:
            message = json.loads(text)
            model = wire.PoseMessage if channel == "poses" else wire.EventMessage
            message = model.model_validate(message).model_dump(mode="json")
        except (ValueError, ValidationError):
            for d in self.deliveries:
                self.metrics.dropped.labels(d.name, "malformed").inc()
            return
        body = json.dumps(message, separators=(",", ":"))
        for d in self.deliveries:
            if channel not in d.channels:
                continue
            if self.queue.put(d.name, channel, key, body):
                self.metrics.depth.labels(d.name).inc()
            else:
                self.metrics.dropped.labels(d.name, "queue_full").inc()

    def run_ingest(self) -> None:
        while not self.stop.is_set():
            try:
                item = self._inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            self.ingest(*item)

    def run_delivery(self, d: Delivery) -> None:
        """Deliver the target's queue head, in order, until stopped."""
        wait, failures = d.retry_min_s, 0
        while not self.stop.is_set():
            rows = self.queue.head(d.name, d.batch)
            if not rows:
                self.stop.wait(0.05)
                continue
            try:
                taken = d.deliver(rows)
            except Rejected as exc:
                log.warning("%s refused %d messages (%s); dropped", d.name, len(rows), exc)
                self.metrics.dropped.labels(d.name, "rejected").inc(len(rows))
                taken = True
            else:
                if taken:
                    self.metrics.delivered.labels(d.name).inc(len(rows))
            if taken:
                self.queue.remove(d.name, rows[-1][0])
                self.metrics.depth.labels(d.name).set(self.queue.depth(d.name))
                if failures:
                    log.info("%s: delivering again after %d failed attempts", d.name, failures)
                failures, wait = 0, d.retry_min_s
                continue
            if not failures:
                log.warning("%s: %s; retrying with backoff", d.name, d.last_error)
            failures += 1
            self.metrics.retries.labels(d.name).inc()
            self.stop.wait(wait)
            wait = min(wait * 2.0, d.retry_max_s)

    def close(self) -> None:
        for d in self.deliveries:
            d.close()
        self.queue.close()


def run(config: ForwardConfig, stop: threading.Event | None = None) -> int:
    """Forward until SIGINT/SIGTERM (or ``stop``)."""
    import zenoh

    from rfidloc.zenoh_config import client_config
    from rfidloc_client.llrp_bridge import stop_on_signals

    deliveries: list[Delivery] = [WebhookDelivery(w) for w in config.webhooks]
    if config.mqtt is not None:
        deliveries.append(MqttDelivery(config.mqtt, config.site))
    fwd = Forwarder(config, deliveries)
    fwd.stop = stop_on_signals(stop)
    if config.metrics_listen:
        from prometheus_client import start_http_server

        host, port = config.metrics_address
        start_http_server(port, addr=host, registry=fwd.metrics.registry)
    threads = [threading.Thread(target=fwd.run_ingest, name="forward-ingest", daemon=True)]
    threads += [
        threading.Thread(target=fwd.run_delivery, args=(d,), name=f"forward-{d.name}", daemon=True)
        for d in deliveries
    ]
    session = zenoh.open(client_config(config.zenoh_connect, config_file=config.zenoh_config))
    subscribers = []
    try:
        for channel in CHANNELS:
            subscribers.append(
                session.declare_subscriber(
                    f"{wire.PREFIX}/{config.site}/{channel}/**", _callback(fwd, channel)
                )
            )
        for t in threads:
            t.start()
        log.info("forward %s: %s", config.site, ", ".join(d.name for d in deliveries))
        fwd.stop.wait()
    finally:
        for sub in subscribers:
            sub.undeclare()
        session.close()
        fwd.stop.set()
        for t in threads:
            if t.is_alive():
                t.join(5.0)
        fwd.close()
    return 0


def _callback(fwd: Forwarder, channel: str) -> Callable[[Any], None]:
    def on_sample(sample: Any) -> None:
        fwd.on_sample(channel, str(sample.key_expr), sample.payload.to_bytes())

    return on_sample


__all__ = [
    "ForwardConfig",
    "Forwarder",
    "MqttTarget",
    "PersistentQueue",
    "WebhookTarget",
    "load_config",
    "run",
    "signature",
]
