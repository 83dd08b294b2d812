"""The Zenoh side of the service: one session, subscribers, the poses queryable, liveliness.

Facts of zenoh-python this follows: the configuration comes from
:mod:`rfidloc.zenoh_config` (multicast scouting off, explicit endpoints); callbacks run on
Zenoh's threads, so they only hand the sample on (to the engine's bounded ingress queue) and
never call Zenoh; queries are handed to our own thread which replies; everything declared is
undeclared before ``session.close()`` or the process hangs at exit.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from rfidloc import wire, zenoh_config
from rfidloc.busauth import (
    BusAuth,
    Freshness,
    RevokedKey,
    Unauthenticated,
    WrongSigner,
    input_source,
    robot_source,
)
from rfidloc.ros2 import Sample, SiteRos2
from rfidloc.service.fairq import FairQueue

log = logging.getLogger(__name__)

__all__ = ["Bus", "ForwardedSource", "PoseSource", "SampleSink"]

SampleSink = Callable[[str, str, bytes], None]
"""``sink(channel, key, payload)``; must not block (it runs on a Zenoh thread)."""

BatchSink = Callable[[list[tuple[str, str, bytes]]], None]
"""``sink_many([(channel, key, payload), ...])``: the ingested samples one drain of the
ingest channel took, in arrival order; must not block."""

INGEST_CHANNEL_MAX = 1024
"""Samples Zenoh may hold for the ingest thread (beyond: Zenoh waits, as for a slow peer).
Small: a held sample can keep the whole receive batch it arrived in alive (16,384 of them
took the service's RSS up by 250 MiB at the full load); the bounded, counted buffer is the
engine's ingress queue."""
INGEST_BATCH = 256
"""Samples the ingest thread hands on at a time."""
POSE_PUBLISHERS_MAX = 20_000
"""Pose keys with a declared publisher (a put through one is 1.3-1.6x cheaper than
``session.put``); poses on further keys are put through the session."""

PoseSource = Callable[[str], list[tuple[str, bytes]]]
"""``source(selector_key)`` -> [(key, payload)] of the latest poses the selector matches."""

ForwardedSource = Callable[
    [str, str, dict[str, str], bytes | None, bytes | None],
    tuple[bool, bytes, bytes | None] | None,
]
"""``source(channel, key, parameters, payload, attachment)`` for the queries of
:data:`wire.FORWARDED_CHANNELS`: (ok, JSON, reply attachment) for an entity estimated here,
else None (:mod:`rfidloc.busauth` signs and checks both)."""

ReplyCheck = Callable[[bool, bytes, bytes | None], str | None]
"""``check(ok, payload, attachment)`` of a query's reply: None to take it, else why not."""

_QUERY_PARAMETERS = ("max", "estimator", "action")

QUERIES_MAX = 1024
"""Queries waiting for the answering thread, all sources together (beyond: queue_full), except
that a source with nothing waiting may always queue one (so a flood that fills the queue
does not refuse the next query of a source it does not own)."""
QUERY_LANE_MAX = 32
"""Queries one source may have waiting (beyond: queue_full); sources are served in turn."""
QUERY_SOURCES_MAX = 256
"""Claimed (unauthenticated) sources with a rate bucket and a lane of their own; a source
idle for :data:`QUERY_SOURCE_IDLE_S` is forgotten when room is needed, never a busy one."""
QUERY_SOURCE_IDLE_S = 300.0
"""A claimed source unheard of this long may lose its bucket to a new one."""
QUERY_NEW_SOURCES_PER_S = 2.0
"""Claimed sources admitted a second, all queriers together (bursts of
:data:`QUERY_NEW_SOURCES_BURST`): a query naming a source not admitted yet is counted in the
shared lane :data:`ANONYMOUS` unless an admission is left, so naming a new source for every
query buys nothing beyond that rate."""
QUERY_NEW_SOURCES_BURST = 8.0
QUERY_NEW_SOURCES_RESERVE = 4.0
"""Admissions kept for first contacts: a claimed source already refused once (heard, not
admitted) may take an admission only while more than this many are left, so a querier that
reuses the sources it invented cannot spend the admissions of a client new to the service."""
QUERY_HEARD_MAX = 16_384
"""Claimed sources remembered as heard and refused (least recently heard forgotten first)."""
ANONYMOUS = "-"
"""The shared lane: queries that carry no source (Zenoh ``source_info``), and those whose
claimed source was not admitted."""
KEYED = "key:"
"""Lane prefix of queries stamped with the bus key (:mod:`rfidloc.busauth`)."""


def query_source(query: zenoh.Query) -> str:
    """The Zenoh session a query says it comes from (its ``source_info``, which
    :class:`rfidloc_client.zenoh_poses.ZenohPoses` and :meth:`Bus.query` set), else
    :data:`ANONYMOUS`. Claimed by the querier, not proven: it keys fairness, not trust."""
    info = query.source_info
    return ANONYMOUS if info is None else str(info.source_id.zid)


class _Bucket:
    """A token bucket: ``rate`` a second, at most ``burst``."""

    __slots__ = ("last", "tokens")

    def __init__(self, tokens: float, now: float) -> None:
        self.tokens, self.last = tokens, now

    def take(self, rate: float, burst: float, now: float, reserve: float = 0.0) -> bool:
        """Take a token if more than ``reserve`` are left after it."""
        self.tokens = min(burst, self.tokens + (now - self.last) * rate)
        self.last = now
        if self.tokens >= 1.0 + reserve:
            self.tokens -= 1.0
            return True
        return False


class QueryRate:
    """Admission of pose queries by source: the lane a query waits in, and its rate.

    Each admitted source has a token bucket of ``rate_per_s`` queries a second, bursts of
    twice that. A claimed source (the querier's ``source_info``, not proven) is admitted only
    while :data:`QUERY_SOURCES_MAX` are not all held and a global admission bucket
    (:data:`QUERY_NEW_SOURCES_PER_S`) has a token; otherwise its query is counted in the
    shared lane :data:`ANONYMOUS`, whose bucket is one source's. So all the claimed sources a
    querier invents cost together at most :data:`ANONYMOUS`'s rate plus the admissions, and
    a source admitted before keeps its bucket. The last :data:`QUERY_NEW_SOURCES_RESERVE`
    admissions go only to sources not refused before (first contacts), so a querier cycling
    through the sources it invented leaves them to a client new to the service. Sources
    authenticated by the bus key (:data:`KEYED`) have buckets apart, outside both bounds.
    A claimed source that is a session connected to this one (a peer or client with a
    transport of its own here, :meth:`connected`; not one behind a router) needs no
    admission token: ids a querier invents have no transport, so they cannot take its
    admission, and each such session costs a real connection.
    With ``rate_per_s`` 0 nothing is rate-limited but lanes are still admitted so (they bound
    the queue, :class:`FairQueue`)."""

    def __init__(self, rate_per_s: float) -> None:
        self.rate, self.burst = rate_per_s, 2.0 * rate_per_s
        self._claimed: dict[str, _Bucket] = {}  # least recently heard first
        self._keyed: dict[str, _Bucket] = {}
        self._admit = _Bucket(QUERY_NEW_SOURCES_BURST, time.monotonic())
        self._heard: OrderedDict[str, None] = OrderedDict()  # refused, least recent first
        self._direct: set[str] = set()  # zids of the sessions with a transport to ours
        self._lock = threading.Lock()

    def connected(self, zid: str, present: bool) -> None:
        """A session with a transport to ours (peer or client, not a router) came or went."""
        with self._lock:
            if present:
                self._direct.add(zid)
            else:
                self._direct.discard(zid)

    def take(self, source: str, *, limited: bool = True) -> str | None:
        """The lane of one more query of ``source`` if it may be answered now, else None
        (``limited`` False: the lane alone, no rate)."""
        now = time.monotonic()
        with self._lock:
            if source.startswith(KEYED):
                bucket = self._keyed.get(source)
                if bucket is None:
                    bucket = self._keyed[source] = _Bucket(self.burst, now)
            else:
                bucket = self._claimed.pop(source, None)
                if bucket is None and source != ANONYMOUS and not self._admitted(source, now):
                    source = ANONYMOUS
                    bucket = self._claimed.pop(source, None)
                if bucket is None:
                    bucket = _Bucket(self.burst, now)
                self._claimed[source] = bucket  # now the most recently heard
            if self.rate <= 0 or not limited:  # lanes are still admitted as above
                bucket.last = now
                return source
            return source if bucket.take(self.rate, self.burst, now) else None

    def _admitted(self, source: str, now: float) -> bool:
        """Whether a new claimed source may have a bucket: room, and an admission token (one
        of those beyond :data:`QUERY_NEW_SOURCES_RESERVE` for a source refused before). A
        source refused is remembered as heard (:data:`QUERY_HEARD_MAX` at most)."""
        heard = self._heard
        reserve = QUERY_NEW_SOURCES_RESERVE if source in heard else 0.0
        full = len(self._claimed) >= QUERY_SOURCES_MAX
        if full:
            oldest = next(iter(self._claimed))
            admit = now - self._claimed[oldest].last >= QUERY_SOURCE_IDLE_S
        else:
            admit = True
        admit = admit and (
            source in self._direct
            or self._admit.take(QUERY_NEW_SOURCES_PER_S, QUERY_NEW_SOURCES_BURST, now, reserve)
        )
        if not admit:
            heard[source] = None
            heard.move_to_end(source)
            if len(heard) > QUERY_HEARD_MAX:
                heard.popitem(last=False)
            return False
        heard.pop(source, None)
        if full:
            del self._claimed[next(iter(self._claimed))]
        return True

    @property
    def sources(self) -> int:
        """Claimed sources holding a bucket."""
        return len(self._claimed)


def _query_parameters(query: zenoh.Query) -> dict[str, str]:
    """The parameters of a forwarded query that its stamp covers."""
    return {k: v for k in _QUERY_PARAMETERS if (v := query.parameters.get(k))}


def _query_queue() -> FairQueue[tuple[Any, str]]:
    """The queue of admitted queries (and their stamp's nonce), by lane (:class:`QueryRate`)."""
    return FairQueue(QUERIES_MAX, QUERY_LANE_MAX, first_always=True, first=KEYED)


class Bus:
    """One Zenoh session with the service's declarations."""

    def __init__(
        self,
        config: zenoh.Config,
        sink: SampleSink,
        poses: PoseSource,
        on_drop: Callable[[str, str], None] | None = None,
        accepts: Callable[[str], bool] | None = None,
        mirror_poses: bool = False,
        forwarded: ForwardedSource | None = None,
        truth: Callable[[str, bytes], None] | None = None,
        auth: BusAuth | None = None,
        sink_many: BatchSink | None = None,
        query_rate_per_s: float = 0.0,
        signed_inputs: bool = False,
        signers: Callable[[str], Sequence[str]] | None = None,
        on_revoked: Callable[[RevokedKey, str], None] | None = None,
    ) -> None:
        """``accepts(key)``: False for another instance's keys (sharded service), which are
        left unread; ``mirror_poses``: also hand other sessions' poses to ``sink``;
        ``forwarded``: answer the particles and actions queries (sharded service);
        ``truth(key, payload)``: the emulators' ground truth (setting ``ws_truth``; it never
        reaches an estimator); ``auth``: signs the poses published here and the replies to
        pose queries, checks those mirrored (an unsigned, forged or stale one is dropped,
        counted ``unauthenticated``; one put again, ``duplicate``) and the pose queries that
        carry a stamp (a key holder's: a lane of its own; one that does not verify is dropped,
        ``unauthenticated``);
        ``sink_many``: where the reads and odometry go, a batch per drain of the ingest
        channel (default: ``sink`` for each); ``query_rate_per_s``: pose queries a second one
        source may have answered (:class:`QueryRate`; the excess is dropped unanswered,
        counted ``rate_limited``). Queries wait in a :class:`FairQueue` by lane
        (:class:`QueryRate`), so one lane's backlog delays another's query by at most one
        query per busy lane, and a lane with nothing waiting always has room for one; the
        lanes of bus-key holders are served before the others; ``signed_inputs`` (with an
        ``auth`` that has a key): take only reads, odometry and ROS 2 inputs signed with the
        key of a source that may sign on their key (``signers(key)``, default the source the
        key names; :meth:`BusAuth.input_time`), the others dropped before decoding, counted on
        their channel ``wrong_signer`` (another source's signature), ``revoked_key`` (a
        revoked generation of its signer's key, also told to ``on_revoked(error, key)``) or
        ``unauthenticated`` (one signed before the last taken on its key: ``duplicate``)."""
        if signed_inputs and (auth is None or not auth.enabled):
            raise ValueError("signed inputs need a bus key")
        self._signed_inputs = auth if signed_inputs else None
        self._signers = signers or (lambda key: [s] if (s := input_source(key)) else [])
        self._on_revoked = on_revoked
        self._inputs_fresh = Freshness(auth.max_skew_s if auth is not None else 30.0)
        self._sink_many = sink_many
        self._ingest_thread: threading.Thread | None = None
        self._auth = auth
        self._mirrored = Freshness(auth.max_skew_s if auth is not None else 30.0)
        self._truth = truth
        self._forwarded = forwarded
        self._forwarded_queryables: list[Any] = []
        self._config = config
        self._accepts = accepts
        self._mirror_poses = mirror_poses
        self._on_drop = on_drop
        self._sink = sink
        self._poses = poses
        self._session: zenoh.Session | None = None
        self._subscribers: list[Any] = []
        self._queryable: Any = None
        self._tokens: dict[str, Any] = {}
        self._publishers: dict[str, Any] = {}  # pose key -> its declared publisher
        self._ros2: dict[str, tuple[list[Any], str]] = {}  # site -> subscribers, token prefix
        self._queries = _query_queue()
        self._query_rate = QueryRate(query_rate_per_s)
        self._transports: Any = None
        self._closing = False
        self._source: zenoh.SourceInfo | None = None  # what our own queries name as source
        self._query_thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.queries_answered = 0

    @property
    def auth(self) -> BusAuth | None:
        """How this instance signs and checks what it exchanges with the others."""
        return self._auth

    @property
    def is_open(self) -> bool:
        """True between :meth:`open` and :meth:`close`."""
        return self._session is not None

    def open(self) -> None:
        """Open the session and declare subscribers and the queryable."""
        self._session = zenoh.open(self._config)
        self._queries = _query_queue()
        self._closing = False
        try:
            # the sessions connected to ours: their claimed source needs no admission token
            self._transports = self._session.info.declare_transport_events_listener(
                self._on_transport, history=True
            )
            # one subscriber for reads and odometry keeps each source's order across them;
            # Zenoh's threads only queue its samples (no GIL), one thread of ours drains them
            ingest = self._session.declare_subscriber(
                wire.INGEST_KEY, zenoh.handlers.FifoChannel(INGEST_CHANNEL_MAX)
            )
            self._subscribers.append(ingest)
            self._ingest_thread = threading.Thread(
                target=self._drain_ingest, args=(ingest.handler,), name="rfidloc-ingest"
            )
            self._ingest_thread.daemon = True
            self._ingest_thread.start()
            if self._mirror_poses:  # the other instances' poses; ours are not echoed back
                self._subscribers.append(
                    self._session.declare_subscriber(
                        f"{wire.PREFIX}/*/poses/**",
                        self._on_pose_sample,
                        allowed_origin=zenoh.Locality.REMOTE,
                    )
                )
            if self._truth is not None:
                truth = self._truth
                self._subscribers.append(
                    self._session.declare_subscriber(
                        f"{wire.PREFIX}/*/truth/**",
                        lambda sample: (
                            truth(str(sample.key_expr), sample.payload.to_bytes())
                            if sample.kind == zenoh.SampleKind.PUT
                            else None
                        ),
                    )
                )
            # a reader's token appearing means its emulator/bridge (re)started: seq starts over
            self._subscribers.append(
                self._session.liveliness().declare_subscriber(
                    f"{wire.PREFIX}/*/alive/reader/*", self._make_callback("alive")
                )
            )
            self._query_thread = threading.Thread(
                target=self._answer_queries, name="rfidloc-queryable", daemon=True
            )
            self._query_thread.start()
            self._queryable = self._session.declare_queryable(
                f"{wire.PREFIX}/*/poses/**", self._on_query
            )
            if self._forwarded is not None:
                self._forwarded_queryables = [
                    self._session.declare_queryable(f"{wire.PREFIX}/*/{ch}/**", self._on_query)
                    for ch in wire.FORWARDED_CHANNELS
                ]
        except BaseException:
            self.close()
            raise

    def _on_transport(self, event: Any) -> None:
        """A Zenoh thread: a transport to another session opened or closed (routers are not
        the source of the queries they route)."""
        transport = event.transport
        if transport.whatami != zenoh.WhatAmI.ROUTER:
            present = event.kind == zenoh.SampleKind.PUT
            self._query_rate.connected(str(transport.zid), present)

    def _drain_ingest(self, handler: Any) -> None:
        """The ingest subscriber's samples, a batch at a time (what has arrived), until the
        subscriber is undeclared (its channel then closes)."""
        put = zenoh.SampleKind.PUT
        accepts = self._accepts
        signed = self._signed_inputs
        while True:
            try:
                samples = [handler.recv()]  # waits without the GIL
                while len(samples) < INGEST_BATCH:
                    more = handler.try_recv()
                    if more is None:
                        break
                    samples.append(more)
            except zenoh.ZError:  # closed: the subscriber was undeclared
                return
            batch: list[tuple[str, str, bytes]] = []
            for sample in samples:
                if sample.kind != put:
                    continue
                key = str(sample.key_expr)
                channel = wire.ingest_channel(key)
                # truth and poses also match the wildcard; other instances' keys are unread
                if channel is not None and (accepts is None or accepts(key)):
                    payload = sample.payload.to_bytes()
                    if signed is not None:
                        reason = self._unsigned(signed, key, payload, sample.attachment)
                        if reason is not None:
                            if self._on_drop is not None:
                                self._on_drop(channel, reason.value)
                            continue
                    batch.append((channel, key, payload))
            if not batch:
                continue
            try:
                if self._sink_many is not None:
                    self._sink_many(batch)
                else:
                    for item in batch:
                        self._sink(*item)
            except Exception:  # the thread outlives any one batch
                log.exception("handing %d ingested samples on failed", len(batch))

    def _unsigned(
        self,
        auth: BusAuth,
        key: str,
        payload: bytes,
        extra: Any,
        signers: Sequence[str] | None = None,
    ) -> wire.DropReason | None:
        """Why a read, odometry or ROS 2 input is not taken when inputs must be signed: a
        signature of a source not in ``signers`` (default :attr:`_signers` of the key;
        ``wrong_signer``), one of a revoked key (``revoked_key``), no valid signature
        (``unauthenticated``), or one not newer than
        the last taken on its key (``duplicate``: a captured message put again, which a
        forged restart of its reader would otherwise let past the order guard); None to take
        it."""
        try:
            t = auth.input_time(
                key,
                payload,
                None if extra is None else extra.to_bytes(),
                self._signers(key) if signers is None else signers,
            )
        except WrongSigner:
            return wire.DropReason.WRONG_SIGNER
        except RevokedKey as exc:
            if self._on_revoked is not None:
                self._on_revoked(exc, key)
            return wire.DropReason.REVOKED_KEY
        except Unauthenticated:
            return wire.DropReason.UNAUTHENTICATED
        if not self._inputs_fresh.take(key, t):
            return wire.DropReason.DUPLICATE
        return None

    def _ros2_callback(self, signers: dict[str, list[str]]) -> Callable[[zenoh.Sample], None]:
        """ROS 2 input samples to the sink as channel ``ros2``; when inputs must be signed,
        only those signed with the key of the input's robot (``signers``: key -> the robot's
        source), as a signing ROS 2 bridge forwards them (``rfidloc bridge ros2``)."""
        auth, sink = self._signed_inputs, self._sink

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
            if auth is not None:
                reason = self._unsigned(auth, key, payload, sample.attachment, signers.get(key, []))
                if reason is not None:
                    if self._on_drop is not None:
                        self._on_drop("ros2", reason.value)
                    return
            sink("ros2", key, payload)

        return on_sample

    def _on_pose_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        extra = sample.attachment
        auth = self._auth
        reason = None
        if auth is not None and auth.enabled:
            t = auth.pose_time(key, payload, None if extra is None else extra.to_bytes())
            if t is None:
                reason = wire.DropReason.UNAUTHENTICATED
            elif not self._mirrored.take(key, t):  # a captured pose put again
                reason = wire.DropReason.DUPLICATE
        if reason is not None:
            if self._on_drop is not None:
                self._on_drop("poses", reason.value)
            return
        self._sink("poses", key, payload)

    def _make_callback(self, channel: str) -> Callable[[zenoh.Sample], None]:
        sink = self._sink

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                sink(channel, str(sample.key_expr), sample.payload.to_bytes())

        return on_sample

    def _on_query(self, query: zenoh.Query) -> None:
        """A Zenoh thread: admit (stamp, lane and rate, then room in the lane) or drop at once
        (the querier then gets no reply from here); never blocks."""
        reason = None
        lane: str | None = query_source(query)
        nonce = ""
        if self._is_forwarded(query):  # checked again by the answer (busauth); no rate
            who = self._forwarding_instance(query)
            lane = KEYED + who if who is not None else lane
            lane = self._query_rate.take(lane or ANONYMOUS, limited=False)
        else:
            extra = query.attachment
            auth = self._auth
            if extra is not None and auth is not None and auth.enabled:
                try:  # a key holder's query: its own lane, its replies bound to its nonce
                    nonce, who = auth.verify_query(str(query.key_expr), extra.to_bytes())
                    lane = KEYED + who
                except Unauthenticated:
                    reason = wire.DropReason.UNAUTHENTICATED.value
            if reason is None:
                lane = self._query_rate.take(lane or ANONYMOUS)
                if lane is None:
                    reason = wire.DropReason.RATE_LIMITED.value
        if reason is None:
            try:
                self._queries.put_nowait(lane or ANONYMOUS, (query, nonce))
            except queue.Full:
                reason = wire.DropReason.QUEUE_FULL.value
        if reason is not None:
            query.drop()
            if self._on_drop is not None:
                self._on_drop("query", reason)

    def _forwarding_instance(self, query: zenoh.Query) -> str | None:
        """The instance of this deployment that sent a forwarded query, if its stamp
        verifies (its lane is then a key holder's), else None."""
        auth, extra = self._auth, query.attachment
        if auth is None or not auth.enabled or extra is None:
            return None
        body = query.payload
        return auth.request_instance(
            str(query.key_expr),
            _query_parameters(query),
            None if body is None else body.to_bytes(),
            extra.to_bytes(),
        )

    def _is_forwarded(self, query: zenoh.Query) -> bool:
        """A particles or actions query of a sharded service (authenticated, not rate-limited)."""
        parts = str(query.key_expr).split("/")
        return (
            self._forwarded is not None and len(parts) > 3 and parts[3] in wire.FORWARDED_CHANNELS
        )

    def _answer_queries(self) -> None:
        auth = self._auth if self._auth is not None and self._auth.enabled else None
        while True:
            item = self._queries.get()
            if item is None:
                return
            query, nonce = item
            self._queries.task_done()
            if self._closing:
                query.drop()
                continue
            try:
                key = str(query.key_expr)
                channel = key.split("/")[3] if key.count("/") >= 4 else ""
                if self._forwarded is not None and channel in wire.FORWARDED_CHANNELS:
                    params = _query_parameters(query)
                    body, extra = query.payload, query.attachment
                    answer = self._forwarded(
                        channel,
                        key,
                        params,
                        None if body is None else body.to_bytes(),
                        None if extra is None else extra.to_bytes(),
                    )
                    if answer is not None:
                        ok, payload, stamp = answer
                        if ok:
                            query.reply(
                                key,
                                payload,
                                encoding=zenoh.Encoding.APPLICATION_JSON,
                                attachment=stamp,
                            )
                        else:
                            query.reply_err(payload, encoding=zenoh.Encoding.APPLICATION_JSON)
                else:
                    for k, payload in self._poses(key):
                        stamp = None if auth is None else auth.sign_pose_reply(nonce, k, payload)
                        query.reply(
                            k, payload, encoding=zenoh.Encoding.APPLICATION_JSON, attachment=stamp
                        )
                self.queries_answered += 1
            except Exception:
                log.exception("answering a poses query failed")
            finally:
                query.drop()

    def publish(self, key: str, payload: bytes) -> bool:
        """Put a JSON payload for the other sessions (``Locality.REMOTE``: nothing of this
        session reads what it publishes, and the ingest subscriber's key matches a pose's,
        so a local delivery would wake the ingest thread, and its turn at the GIL, for each
        pose); False when the session is closed."""
        session = self._session
        if session is None:
            return False
        stamp = None if self._auth is None else self._auth.sign_pose(key, payload)
        try:
            publisher = self._publishers.get(key)
            if publisher is None and len(self._publishers) < POSE_PUBLISHERS_MAX:
                with self._lock:
                    if self._session is session and key not in self._publishers:
                        self._publishers[key] = session.declare_publisher(
                            key,
                            encoding=zenoh.Encoding.APPLICATION_JSON,
                            allowed_destination=zenoh.Locality.REMOTE,
                        )
                    publisher = self._publishers.get(key)
            if publisher is not None:
                publisher.put(payload, attachment=stamp)
            else:
                session.put(
                    key,
                    payload,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    attachment=stamp,
                    allowed_destination=zenoh.Locality.REMOTE,
                )
            return True
        except zenoh.ZError:
            if self._on_drop is not None:
                self._on_drop("poses", "publish_failed")
            return False

    def query(
        self,
        key: str,
        parameters: dict[str, str],
        timeout: float,
        payload: bytes | None = None,
        attachment: bytes | None = None,
        check: ReplyCheck | None = None,
    ) -> tuple[tuple[bool, bytes] | None, list[str]]:
        """The first reply to ``key?parameters`` from another session that ``check`` takes:
        (ok, payload), or None if none came within ``timeout``; and why each reply before it
        was refused (blocking: call it off the event loop)."""
        session = self._session
        if session is None:
            return None, []
        selector = zenoh.Selector(key, zenoh.Parameters(parameters))
        with self._lock:
            if self._source is None:
                self._source = zenoh_config.source_info(session, 0)
        replies = session.get(
            selector,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,  # a rogue's reply must not hide ours
            timeout=timeout,
            allowed_destination=zenoh.Locality.REMOTE,
            payload=payload,
            attachment=attachment,
            source_info=self._source,
        )
        refused: list[str] = []
        for reply in replies:
            if reply.ok is not None:
                extra = reply.ok.attachment
                answer = (
                    True,
                    reply.ok.payload.to_bytes(),
                    None if extra is None else extra.to_bytes(),
                )
            elif reply.err is not None:
                answer = (False, reply.err.payload.to_bytes(), None)
            else:
                continue
            why = None if check is None else check(*answer)
            if why is None:
                return (answer[0], answer[1]), refused
            refused.append(why)
            if self._on_drop is not None:
                self._on_drop("forwarded", wire.DropReason.UNAUTHENTICATED.value)
        return None, refused

    @property
    def session_id(self) -> str:
        """The Zenoh session id (hex), as rmw_zenoh's liveliness tokens name it."""
        if self._session is None:
            raise RuntimeError("bus not open")
        return str(self._session.zid())

    def publish_ros2(self, sample: Sample) -> bool:
        """Put a ROS 2 sample (CDR), declaring its publisher's token first if it has one."""
        session = self._session
        if session is None:
            return False
        if sample.token is not None:
            self.declare_token(sample.token)
        try:
            session.put(
                sample.key,
                sample.payload,
                encoding=zenoh.Encoding.APPLICATION_CDR,
                attachment=sample.attachment,
            )
            return True
        except zenoh.ZError:
            if self._on_drop is not None:
                self._on_drop("ros2", "publish_failed")
            return False

    def ros2_site(self, site: str, ros2: SiteRos2 | None) -> None:
        """Declare a site's ROS 2 inputs (samples go to the sink as channel ``ros2``) and
        its node's tokens, replacing those it had (its publishers' too: they come back with
        their next sample); None: undeclare them."""
        subs, prefix = self._ros2.pop(site, ([], ""))
        for sub in subs:
            _quietly(sub.undeclare)
        if prefix:
            with self._lock:
                held = [k for k in self._tokens if k.startswith(prefix)]
            for key in held:
                self.undeclare_token(key)
        session = self._session
        if ros2 is None or session is None:
            return
        inputs = ros2.inputs()
        callback = self._ros2_callback(
            {k: [robot_source(site, i.robot_id)] for k, i in inputs.items()}
        )
        subs = [session.declare_subscriber(key, callback) for key in inputs]
        for key in ros2.tokens():
            self.declare_token(key)
        self._ros2[site] = (subs, ros2.token_prefix)

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token (idempotent)."""
        with self._lock:
            if self._session is not None and key not in self._tokens:
                self._tokens[key] = self._session.liveliness().declare_token(key)

    def undeclare_token(self, key: str) -> None:
        """Undeclare a liveliness token if held."""
        with self._lock:
            token = self._tokens.pop(key, None)
        if token is not None:
            token.undeclare()

    def stop_ingress(self) -> None:
        """Undeclare the subscribers (no new samples; those already received are handed
        on first); publishing still works."""
        for sub in self._subscribers:
            _quietly(sub.undeclare)
        self._subscribers.clear()
        if self._ingest_thread is not None:
            self._ingest_thread.join(timeout=5.0)
            self._ingest_thread = None
        for subs, _ in self._ros2.values():
            for sub in subs:
                _quietly(sub.undeclare)
            subs.clear()

    def close(self) -> None:
        """Undeclare everything, then close the session. Safe to call twice."""
        self.stop_ingress()
        self._ros2.clear()  # their tokens go with the others below
        for q in (self._queryable, *self._forwarded_queryables):
            if q is not None:
                _quietly(q.undeclare)
        self._queryable, self._forwarded_queryables = None, []
        if self._transports is not None:
            _quietly(self._transports.undeclare)
            self._transports = None
        if self._query_thread is not None:
            self._closing = True  # unanswered queries are dropped (replies end with the session)
            self._queries.put_stop()
            self._query_thread.join(timeout=2.0)
            self._query_thread = None
        with self._lock:
            tokens = list(self._tokens.values())
            self._tokens.clear()
            publishers = list(self._publishers.values())
            self._publishers.clear()
        for token in tokens:
            _quietly(token.undeclare)
        for publisher in publishers:
            _quietly(publisher.undeclare)
        if self._session is not None:
            session, self._session = self._session, None
            _quietly(session.close)


def _quietly(fn: Callable[[], Any]) -> None:
    try:
        fn()
    except Exception:
        log.debug("ignored error during Zenoh shutdown", exc_info=True)
