"""``rfidloc replay`` and ``rfidloc record``: recorded logs through the estimators, scored.

``replay LOG... --site SITE.yaml`` reads each LOG (:mod:`rfidloc.logs`), merges in the
truth of ``--truth`` (aligned by source file), groups the messages into payloads as a reader
would publish them (:func:`plan_payloads`), then either

- feeds them live into a running service: the site is applied over REST with ``clock:
  replay`` (replaced, so its estimators start fresh), every time of the log is shifted by
  whole seconds so that the first message is now, and each round and odometry message
  carries the replay's clock offset, so the service judges staleness against the replay's
  clock whatever the speed (docs/wire-contract.md, "Replay clock"); publishers block rather
  than drop (Zenoh ``CongestionControl.BLOCK``) and the replay paces itself on the service's
  progress (payloads received, its ingress and per-entity queue depths, ``/metrics``): a
  credit window of ``CREDIT_PAYLOADS`` outstanding payloads, well inside the service's
  queues (a ``clock: replay`` site sheds no queued work for its age, publishes every update
  and closes its open periods when the replay ends, ``POST /sites/{site}/close``); poses
  come back over a Zenoh subscription; or
- with ``--offline``, runs the same estimators in process on the same payloads.

With ``--truth`` the poses are scored as ``rfidloc eval`` aligns them
(:func:`rfidloc.evaluate.align`): JSON rows ``{scenario, entity, kind, metric, unit, value}``
per entity, per estimator (entity ``*``, kind the estimator) and pooled (``*``, ``*``):
``mean_pos_error`` and ``median_pos_error`` (m, converged poses), ``mean_pos_error_all`` and
``median_pos_error_all`` (m, every pose whatever its status), ``median_final_pos_error``
(m: the error of each entity's last pose whatever its status, the median over entities and
runs), ``mean_orient_error`` (deg, where an
orientation is estimated), ``converged_share`` and :mod:`rfidloc.scoring`'s rows
(``converged_in_2sigma``: the share of converged poses whose error lies inside their own
95 % ellipse).

``record SITE OUT.jsonl`` subscribes to a site's reads, odometry and truth and writes them
as JSON lines (:mod:`rfidloc.logs.jsonl`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from rfidloc import wire
from rfidloc.busauth import InputSigner
from rfidloc.estimation import plugin, routes
from rfidloc.evaluate import EntityErrors, Recorder, _row, align, pose_record
from rfidloc.logs import Log, LogItem, read_log, site_reader_id
from rfidloc.logs.jsonl import JsonlWriter
from rfidloc.logs.model import Message, message_time
from rfidloc.logs.truth import Truths, load_truth, truth_messages, with_truth
from rfidloc.scoring import StatusScore
from rfidloc.sites import Site, load_site

Progress = Callable[[str], None]

MAX_BATCH_ROUNDS = 64
MAX_BATCH_BYTES = 16_384
"""A batch stays well below the service's payload limit (256 KiB by default)."""
CREDIT_PAYLOADS = 256
"""Payloads a live replay has outstanding at most (published, not yet worked off by the
service: in flight, in its ingress queue, or jobs in its estimators' queues): well inside
the service's room per key (``ingress_max / 10``, 1,000 payloads by default) and per
estimator (``slot_queue_max``, 1,000 jobs), so none is shed for lack of room."""
POLL_S = (0.005, 0.1)
"""How often a waiting replay reads the service's progress: first after 5 ms, then half as
often again each time, at most every 0.1 s (a long estimator update is not interrupted by
scrapes: each takes the service's time)."""
DRAIN_POLL_MAX_S = 0.02
"""At the end of a replay (the queues emptying, then the periods closing) the replay reads
the progress at least this often while it sees none: the remaining work is at most a credit
window, and a 0.1 s overshoot there is a tenth of a short log's wall time."""
DRAIN_PACED_MAX_S = 0.25
"""Once two reads show the service's pace, the end of a replay waits half the time that pace
leaves for the rest (at most this long) before the next read: a few reads, each of which
costs the service about 2 ms of CPU, rather than one every 20 ms, while the overshoot stays
a fraction of what was left."""
DRAIN_TIMEOUT_S = 120.0
"""How long the end of a live replay waits for the service's queues to empty."""
SITE_LOAD_TIMEOUT_S = 300.0
"""Applying a site builds its estimators (a map matcher's power map: seconds of CPU)."""


# ---------------------------------------------------------------- payloads


@dataclass(frozen=True, slots=True)
class Payload:
    """One publication: a round, a batch of one reader's rounds, an odometry or a truth."""

    channel: Literal["reads", "odom", "truth"]
    key: str
    message: Message
    source: str

    @property
    def t(self) -> float:
        """Its time (a batch: the last round's)."""
        return message_time(self.message)


PERIOD_CLOSING = ("uhf_tag_pf",)
"""Estimators whose rounds close sweeps one by one (each closed one is a pose; a
``fixed_tag`` batch gives a pose for each period it closes)."""


def _sweeping_readers(site: Site) -> set[str]:
    """Readers feeding a UHF tag tracker: their rounds close sweeps one by one, so their
    payloads are published as the log has them, never batched (a batch is one sweep)."""
    return {
        r.id
        for r in site.readers
        for a in r.antennas
        if any(route.kind in PERIOD_CLOSING for route in routes(site, r.id, a.port))
    }


def plan_payloads(
    items: Iterable[LogItem],
    site: Site,
    *,
    max_rounds: int = MAX_BATCH_ROUNDS,
    max_bytes: int = MAX_BATCH_BYTES,
) -> list[Payload]:
    """The log's items as payloads, in order: consecutive single rounds of one reader that
    feeds no UHF sweep are batched (up to ``max_rounds`` rounds, about ``max_bytes``), since a
    batch and its rounds one by one update the other estimators alike; a log's own batches
    are kept; odometry and truth go one by one."""
    sweeping = _sweeping_readers(site)
    out: list[Payload] = []
    pending: list[wire.ReadRound] = []
    pending_bytes = 0
    pending_source = ""

    def flush() -> None:
        nonlocal pending, pending_bytes
        if pending:
            msg: Message = tuple(pending) if len(pending) > 1 else pending[0]
            key = wire.reads_key(site.name, pending[0].reader_id)
            out.append(Payload("reads", key, msg, pending_source))
        pending, pending_bytes = [], 0

    for item in items:
        msg = item.message
        if isinstance(msg, wire.ReadRound) and msg.reader_id not in sweeping:
            size = 160 + 120 * len(msg.reads)
            same = pending and pending[0].reader_id == msg.reader_id
            if not same or len(pending) >= max_rounds or pending_bytes + size > max_bytes:
                flush()
            pending.append(msg)
            pending_bytes += size
            pending_source = item.source
            continue
        flush()
        if isinstance(msg, tuple | wire.ReadRound):
            reader = msg[0].reader_id if isinstance(msg, tuple) else msg.reader_id
            out.append(Payload("reads", wire.reads_key(site.name, reader), msg, item.source))
        elif isinstance(msg, wire.Odometry):
            out.append(Payload("odom", wire.odom_key(site.name, msg.robot_id), msg, item.source))
        else:
            key = wire.truth_key(site.name, msg.entity_id)
            out.append(Payload("truth", key, msg, item.source))
    flush()
    return out


def site_facts(site: Site, payloads: Sequence[Payload]) -> dict[str, int]:
    """What the site cannot take from the log: rounds of unknown readers or antennas,
    odometry of unknown robots, and reads of EPCs no estimator of the site knows."""
    robots = {r.id for r in site.robots}
    tracks_all = any(
        not r.tracked_tags and any(plugin(e.kind).entity_kind == "tag" for e in r.estimators)
        for r in site.robots
    )
    known = {t.epc for o in site.objects for t in o.tags}
    known |= {t.epc for t in site.tags}
    known |= {e for r in site.robots for e in r.tracked_tags}
    for fmap in site.floor_maps:
        known |= {t.epc for t in fmap.tags}
    lattices = [m.lattice for m in site.floor_maps if m.lattice is not None]
    facts: Counter[str] = Counter()
    for p in payloads:
        m = p.message
        if isinstance(m, wire.Odometry):
            facts["odometry"] += 1
            if m.robot_id not in robots:
                facts["odometry_unknown_robot"] += 1
            continue
        rounds = m if isinstance(m, tuple) else (m,) if isinstance(m, wire.ReadRound) else ()
        for rnd in rounds:
            facts["rounds"] += 1
            facts["reads"] += len(rnd.reads)
            reader = site.reader(rnd.reader_id)
            if reader is None:
                facts["rounds_unknown_reader"] += 1
            elif reader.antenna(rnd.antenna) is None:
                facts["rounds_unknown_antenna"] += 1
            if not tracks_all:
                facts["reads_unknown_epc"] += len(
                    [
                        r
                        for r in rnd.reads
                        if r.epc not in known
                        and not any(lat.contains_epc(r.epc) for lat in lattices)
                    ]
                )
    return dict(sorted(facts.items()))


# ---------------------------------------------------------------- offline


def replay_offline(
    site: Site, payloads: Sequence[Payload], *, seed: int
) -> tuple[Recorder, dict[str, int]]:
    """The site's estimators in process on the payloads (:class:`rfidloc.estimation.offline.
    OfflineRun`, the service's feeders seeded alike); poses keep the log's times. Also what
    it dropped, by reason."""
    from rfidloc.estimation.offline import OfflineRun

    run = OfflineRun(site, seed=seed)
    rec = Recorder()
    for p in payloads:
        m = p.message
        if isinstance(m, wire.Truth):
            rec.add_truth(m)
            continue
        for out in run.feed(m):
            rec.add_pose(pose_record(out.pose_message(site.name, math.nan)))
    for out in run.finish():
        rec.add_pose(pose_record(out.pose_message(site.name, math.nan)))
    rec.finalise()
    return rec, dict(sorted(run.drops.items()))


# ---------------------------------------------------------------- live


@dataclass
class LiveTarget:
    """Where the running service is: its REST URL and token, its Zenoh endpoints."""

    url: str | None = None
    token: str | None = None
    connect: Sequence[str] = ()
    zenoh_config: str | None = None


def _scrape(http: Any) -> dict[str, float]:
    """The ``/metrics`` samples the replay watches, ``name{labels}`` -> value."""
    wanted = (
        "rfidloc_payloads_received_total",
        "rfidloc_queue_depth",
        "rfidloc_dropped_total",
        "rfidloc_rounds_received_total",
        "rfidloc_reads_received_total",
        "rfidloc_odometry_received_total",
        "rfidloc_poses_published_total",
    )
    out: dict[str, float] = {}
    for line in http.get("/metrics").text.splitlines():
        if line.startswith(wanted):
            name, _, value = line.rpartition(" ")
            out[name] = float(value)
    return out


class _Flow:
    """The service's progress, from ``/metrics``: how much of what was sent is not yet
    worked off (a credit window: :meth:`take` waits while ``CREDIT_PAYLOADS`` are out)."""

    def __init__(self, http: Any, site: str, credit: int = CREDIT_PAYLOADS) -> None:
        self._http = http
        self._site = site
        self.base = _scrape(http)
        self.credit = credit
        self.sent = 0
        self.waits = 0
        self.scrapes = 0
        self._known = 0.0  # the backlog at the last scrape plus what was sent since

    def received(self, now: dict[str, float]) -> float:
        keys = [
            f'rfidloc_payloads_received_total{{channel="{ch}",transport="zenoh"}}'
            for ch in ("reads", "odom")
        ]
        return sum(now.get(k, 0.0) - self.base.get(k, 0.0) for k in keys)

    def backlog(self) -> float:
        """Payloads not yet received plus work waiting in the service's queues."""
        now = _scrape(self._http)
        self.scrapes += 1
        queued = sum(
            now.get(f'rfidloc_queue_depth{{queue="{q}"}}', 0.0) for q in ("ingress", "entities")
        )
        self._known = max(0.0, self.sent - self.received(now)) + queued
        return self._known

    def take(self) -> None:
        """Count one payload about to be sent; first, while the window is full, wait until
        the service has worked off half of it."""
        if self._known + 1 > self.credit:
            self.wait_below(self.credit / 2)
        self.sent += 1
        self._known += 1

    def wait_below(
        self,
        limit: float,
        timeout_s: float | None = None,
        max_pause_s: float = POLL_S[1],
        paced_max_s: float | None = None,
    ) -> bool:
        """Block until the backlog is at most ``limit`` (False: ``timeout_s`` passed first),
        reading the progress at least every ``max_pause_s`` while it sees none, else after
        half the time the last two reads' pace leaves (at most ``paced_max_s``, by default
        ``max_pause_s``)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        pause = POLL_S[0]
        paced_max = max_pause_s if paced_max_s is None else paced_max_s
        seen: tuple[float, float] | None = None  # (time, backlog) the pace is measured from
        while (left := self.backlog()) > limit:
            now = time.monotonic()
            if deadline is not None and now > deadline:
                return False
            self.waits += 1
            if seen is None or left > seen[1]:
                seen = (now, left)
            elif left < seen[1]:  # half the time the pace leaves for the rest
                rest = (left - limit) * (now - seen[0]) / (seen[1] - left)
                pause = min(paced_max, max(POLL_S[0], 0.5 * rest))
                seen = (now, left)
            time.sleep(pause)
            pause = min(max_pause_s, 1.5 * pause)
        return True

    def delta(self, now: dict[str, float], prefix: str) -> dict[str, float]:
        """Increase since the start of every sample whose name starts with ``prefix``."""
        return {
            k: now[k] - self.base.get(k, 0.0)
            for k in sorted(now)
            if k.startswith(prefix) and now[k] - self.base.get(k, 0.0) != 0
        }


_ADAPTERS: dict[type, Any] = {}


def _encode(p: Payload, shift: float, offset: float | None) -> bytes:
    """``p`` as published: every time moved by ``shift``, the clock offset attached (not to
    truth); a batch dumped in one call."""
    msgs = p.message if isinstance(p.message, tuple) else (p.message,)
    kind = type(msgs[0])
    adapter = _ADAPTERS.get(kind)
    if adapter is None:
        from pydantic import TypeAdapter

        adapter = _ADAPTERS[kind] = TypeAdapter(list[kind])  # type: ignore[valid-type]
    attach = {} if offset is None or p.channel == "truth" else {"clock_offset_s": offset}
    moved = [m.model_copy(update={"t": m.t + shift} | attach) for m in msgs]
    text: bytes = adapter.dump_json(moved, exclude_none=True)
    return text if isinstance(p.message, tuple) else text[1:-1]


def replay_live(
    site: Site,
    payloads: Sequence[Payload],
    target: LiveTarget,
    *,
    speed: float | None,
    progress: Progress = lambda _m: None,
) -> tuple[Recorder, dict[str, Any]]:
    """Publish the payloads to a running service and collect its poses (``speed`` None: as
    fast as the service takes them). Poses come back with the log's own times."""
    import httpx
    import zenoh

    from rfidloc.zenoh_config import DEFAULT_ENDPOINT, client_config
    from rfidloc_client import ApiError, RfidlocClient

    replay_site = site.model_copy(update={"clock": "replay"})
    api = RfidlocClient(target.url, target.token, timeout_s=SITE_LOAD_TIMEOUT_S)
    raw: list[bytes] = []
    session = None
    subscriber = None
    publishers: dict[str, Any] = {}
    http = None
    facts: dict[str, Any] = {"mode": "live", "speed": "fast" if speed is None else speed}
    try:
        with contextlib.suppress(ApiError):  # a fresh start: no state of an earlier replay
            api.delete_site(site.name)
        api.put_site(replay_site)
        http = httpx.Client(base_url=api.endpoint.base_url, timeout=10.0)  # /metrics
        conf = client_config(
            list(target.connect) or [DEFAULT_ENDPOINT], config_file=target.zenoh_config
        )
        signer = InputSigner.from_env("replay")  # the sources' keys: signed inputs
        session = zenoh.open(conf)
        subscriber = session.declare_subscriber(
            f"{wire.PREFIX}/{site.name}/poses/**",
            lambda s: raw.append(s.payload.to_bytes()) if s.kind == zenoh.SampleKind.PUT else None,
        )
        for key in dict.fromkeys(p.key for p in payloads):
            publishers[key] = session.declare_publisher(
                key,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        _wait_matching([pub for k, pub in publishers.items() if "/truth/" not in k])
        time.sleep(0.3)  # our pose subscription reaches the service
        flow = _Flow(http, site.name)
        first = payloads[0].t if payloads else 0.0
        wall0 = time.time()
        shift = float(round(wall0 - first))  # whole seconds: every time difference stays exact
        facts["time_shift_s"] = shift
        clock = -math.inf
        start = time.monotonic()
        for p in payloads:
            if speed is not None:
                due = start + (p.t - first) / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if p.channel != "truth":
                flow.take()
            clock = max(clock, p.t + shift)
            body = _encode(p, shift, clock - time.time())
            publishers[p.key].put(body, attachment=signer.sign(p.key, body))
        # the queues empty (they are the whole instance's: another site's traffic could keep
        # them from it, hence the time limit), then the open periods and sweeps close, as
        # the end of an offline run closes them
        drained = flow.wait_below(0.0, DRAIN_TIMEOUT_S, DRAIN_POLL_MAX_S, DRAIN_PACED_MAX_S)
        try:
            api.close_site(site.name)
            facts["periods_closed"] = True
        except ApiError:  # a service without the call: its idle timers close them, later
            facts["periods_closed"] = False
        facts["drained"] = drained and flow.wait_below(
            0.0, DRAIN_TIMEOUT_S, DRAIN_POLL_MAX_S, DRAIN_PACED_MAX_S
        )
        wall = time.monotonic() - start
        metrics = _scrape(http)
        published = flow.delta(metrics, "rfidloc_poses_published_total").get(
            f'rfidloc_poses_published_total{{site="{site.name}"}}', 0.0
        )
        deadline = time.monotonic() + 30.0
        while len(raw) < published and time.monotonic() < deadline:
            time.sleep(0.02)
        facts |= {
            "wall_s": round(wall, 3),
            "payloads": flow.sent,
            "credit_payloads": flow.credit,
            "backpressure_waits": flow.waits,
            "progress_reads": flow.scrapes,
            "poses_published": published,
            "poses_received": len(raw),
            "service": {
                "dropped": flow.delta(metrics, "rfidloc_dropped_total"),
                "rounds_accepted": _site_delta(flow, metrics, "rounds", site.name),
                "reads_accepted": _site_delta(flow, metrics, "reads", site.name),
                "odometry_accepted": _site_delta(flow, metrics, "odometry", site.name),
            },
        }
        progress(f"[replay] {site.name}: {flow.sent} payloads in {wall:.1f} s")
    finally:
        for pub in publishers.values():
            with contextlib.suppress(Exception):
                pub.undeclare()
        if subscriber is not None:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
        api.close()
        if http is not None:
            http.close()
    rec = Recorder()
    for payload in raw:
        pose = pose_record(wire.decode_pose(payload))
        rec.add_pose(dataclasses.replace(pose, t=pose.t - shift, t_update=None))
    for p in payloads:
        if isinstance(p.message, wire.Truth):
            rec.add_truth(p.message)
    rec.finalise()
    return rec, facts


def _site_delta(flow: _Flow, metrics: dict[str, float], what: str, site: str) -> float:
    key = f'rfidloc_{what}_received_total{{site="{site}"}}'
    return metrics.get(key, 0.0) - flow.base.get(key, 0.0)


def _wait_matching(publishers: list[Any], timeout_s: float = 10.0) -> None:
    """Until every publisher has a subscriber (the service's), so no first put goes nowhere."""
    deadline = time.monotonic() + timeout_s
    for pub in publishers:
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)


# ---------------------------------------------------------------- scoring

ORIENTED_KINDS = frozenset({"robot", "object"})
"""Entity kinds whose poses estimate a heading (a tag's has none)."""


def _group_metrics(errs: Sequence[EntityErrors]) -> list[tuple[str, str, float]]:
    """(metric, unit, value) pooled over ``errs`` (the rows of the module docstring)."""
    n_poses = sum(e.n_poses for e in errs)
    n_conv = sum(e.n_converged for e in errs)
    dx = np.concatenate([np.asarray(e.dx, dtype=float) for e in errs]) if errs else np.zeros(0)
    dy = np.concatenate([np.asarray(e.dy, dtype=float) for e in errs]) if errs else np.zeros(0)
    pos = np.hypot(dx, dy)
    final = [f for e in errs for f in e.final_error]
    dtheta = [d for e in errs for d in e.dtheta]
    status = StatusScore()
    for e in errs:
        status.merge(e.score)
    rows = [
        ("n_poses", "poses", float(n_poses)),
        ("converged_share", "1", n_conv / n_poses if n_poses else math.nan),
        ("n_scored", "poses", float(pos.size)),
        ("mean_pos_error", "m", float(pos.mean()) if pos.size else math.nan),
        ("median_pos_error", "m", float(np.median(pos)) if pos.size else math.nan),
        ("median_final_pos_error", "m", float(np.median(final)) if final else math.nan),
    ]
    every = np.asarray(status.error_converged + status.error_not_converged, dtype=float)
    rows += [
        ("mean_pos_error_all", "m", float(every.mean()) if every.size else math.nan),
        ("median_pos_error_all", "m", float(np.median(every)) if every.size else math.nan),
    ]
    if dtheta or any(e.kind in ORIENTED_KINDS for e in errs):  # NaN: no converged heading
        mean = math.degrees(float(np.mean(np.abs(dtheta)))) if dtheta else math.nan
        rows.append(("mean_orient_error", "deg", mean))
    rows += [(m, "1" if m.startswith("converged_") else "m", v) for m, v in status.rows()]
    return rows


def score(
    scenario: str, aligned: dict[str, EntityErrors], estimator_of: dict[str, str]
) -> list[dict[str, Any]]:
    """Rows per entity, per estimator (entity ``*``) and pooled (``*``, ``*``)."""
    rows: list[dict[str, Any]] = []
    for name in sorted(aligned):
        e = aligned[name]
        rows += [_row(scenario, name, e.kind, *m) for m in _group_metrics([e])]
    for est in sorted(set(estimator_of.get(n, "") for n in aligned)):
        group = [e for n, e in aligned.items() if estimator_of.get(n, "") == est]
        rows += [_row(scenario, "*", est or "?", *m) for m in _group_metrics(group)]
    if aligned:
        rows += [_row(scenario, "*", "*", *m) for m in _group_metrics(list(aligned.values()))]
    return rows


def aligned_errors(rec: Recorder) -> tuple[dict[str, EntityErrors], dict[str, str]]:
    """:func:`rfidloc.evaluate.align` of a replay's poses, and each entity's estimator."""
    return align(rec, epoch=0.0, speed=1.0), {p.entity: p.estimator for p in rec.poses}


# ---------------------------------------------------------------- live against offline

SAME_POS_M = 1e-9
SAME_T_S = 1e-6
"""Live poses carry times shifted by whole seconds and back: equal to within rounding."""


def compare_poses(live: Recorder, offline: Recorder) -> dict[str, Any]:
    """A live run's poses against the offline run's, entity by entity in the order they
    were published: how many each gave, the largest position and time differences of the
    pairs, how many pairs differ in status, and whether the runs gave the same poses."""

    def by_entity(rec: Recorder) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {}
        for p in rec.poses:
            out.setdefault(p.entity, []).append(p)
        return out

    a, b = by_entity(live), by_entity(offline)
    other_counts = [e for e in sorted(set(a) | set(b)) if len(a.get(e, [])) != len(b.get(e, []))]
    pairs = [(p, q) for e in sorted(set(a) & set(b)) for p, q in zip(a[e], b[e], strict=False)]
    dpos = max((math.hypot(p.x - q.x, p.y - q.y) for p, q in pairs), default=0.0)
    dt = max((abs(p.t - q.t) for p, q in pairs), default=0.0)
    status = sum(p.status != q.status for p, q in pairs)
    return {
        "poses_live": len(live.poses),
        "poses_offline": len(offline.poses),
        "pairs": len(pairs),
        "entities_with_other_counts": other_counts,
        "max_pos_diff_m": dpos,
        "max_t_diff_s": dt,
        "status_differs": status,
        "same": not other_counts and dpos <= SAME_POS_M and dt <= SAME_T_S and status == 0,
    }


# ---------------------------------------------------------------- the command


def replay_log(
    log: Log,
    site: Site,
    truths: Truths,
    *,
    offline: bool,
    seed: int,
    speed: float | None,
    target: LiveTarget,
    compare: bool = False,
    progress: Progress = lambda _m: None,
) -> tuple[Recorder, dict[str, Any]]:
    """One log through the estimators (live or offline), with its facts for the report
    (``compare``: a live run is also run offline, :func:`compare_poses` under
    ``run.offline_check``)."""
    payloads = plan_payloads(with_truth(log, truths), site)
    facts: dict[str, Any] = {"log": log.summary(), "site": site_facts(site, payloads)}
    facts["log"]["truth"] = len(truths.items)
    facts["truth_missing_files"] = truths.missing
    t0 = time.monotonic()
    if offline:
        rec, dropped = replay_offline(site, payloads, seed=seed)
        facts["run"] = {
            "mode": "offline",
            "wall_s": round(time.monotonic() - t0, 3),
            "dropped": dropped,
        }
    else:
        rec, facts["run"] = replay_live(site, payloads, target, speed=speed, progress=progress)
        if compare:
            reference, _ = replay_offline(site, payloads, seed=seed)
            facts["run"]["offline_check"] = compare_poses(rec, reference)
    wall = facts["run"]["wall_s"]
    reads = facts["site"].get("reads", 0)
    facts["run"]["reads_per_s"] = round(reads / wall, 1) if wall > 0 else None
    facts["run"]["poses"] = len(rec.poses)
    return rec, facts


def run_replay(
    logs: Sequence[str | Path],
    site_path: str | Path,
    *,
    fmt: str | None = None,
    truth_path: str | Path | None = None,
    speed: float | None = 1.0,
    offline: bool = False,
    seed: int = 0,
    reader_id: str | None = None,
    target: LiveTarget | None = None,
    json_path: str | Path | None = None,
    compare: bool = False,
    progress: Progress = lambda _m: None,
) -> dict[str, Any]:
    """``rfidloc replay``: every LOG in turn (fresh estimators each), rows per log and, for
    several logs, pooled under scenario ``*`` (``compare``: :func:`replay_log`'s)."""
    site = load_site(site_path)
    truth_doc = load_truth(truth_path) if truth_path is not None else None
    target = target or LiveTarget()
    doc: dict[str, Any] = {"command": "rfidloc " + " ".join(sys.argv[1:]), "logs": [], "rows": []}
    pooled: dict[str, list[EntityErrors]] = {}
    pooled_est: dict[str, str] = {}
    reader_id = reader_id or site_reader_id(site)
    for path in logs:
        log = read_log(path, fmt, reader_id=reader_id)
        truths = truth_messages(truth_doc, log, site) if truth_doc else Truths([], [])
        log.notes += truths.notes + [
            f"truth: tag {epc} is no tag of site {site.name!r}: its reads feed no estimate "
            "(list it under tags: to localise it)"
            for epc in truths.unknown_tags
        ]
        progress(f"[replay] {log.name}: {log.rows} rows, {log.rounds} rounds ({log.format})")
        rec, facts = replay_log(
            log,
            site,
            truths,
            offline=offline,
            seed=seed,
            speed=speed,
            target=target,
            compare=compare and not offline,
            progress=progress,
        )
        aligned, estimator_of = aligned_errors(rec)
        doc["logs"].append(facts)
        if truth_doc is not None:
            doc["rows"] += score(log.name, aligned, estimator_of)
        for name, errs in aligned.items():
            pooled.setdefault(name, []).append(errs)
        pooled_est |= estimator_of
    if truth_doc is not None and len(logs) > 1:
        merged = {name: _merge(errs) for name, errs in pooled.items()}
        doc["rows"] += score("*", merged, pooled_est)
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        progress(f"wrote {json_path}")
    return doc


def _merge(errs: list[EntityErrors]) -> EntityErrors:
    out = EntityErrors(errs[0].entity, errs[0].kind)
    for e in errs:
        fields = ("t", "dx", "dy", "dtheta", "drange", "dbearing", "est_xy", "true_xy")
        for f in (*fields, "final_error"):
            getattr(out, f).extend(getattr(e, f))
        out.score.merge(e.score)
        out.n_poses += e.n_poses
        out.n_converged += e.n_converged
    return out


def format_report(doc: dict[str, Any]) -> str:
    """Plain text: per log what was read, applied and dropped, then the rows."""
    lines = []
    for f in doc["logs"]:
        log, site, run = f["log"], f["site"], f["run"]
        drops = log["dropped"]["counts"]
        lines.append(
            f"{log['log']} ({log['format']}): {log['rows']} rows -> {log['rounds']} rounds, "
            f"{log['reads']} reads, {log['odometry']} odometry, {log['truth']} truth; "
            f"dropped {sum(drops.values())} {drops or ''}"
        )
        extra = {k: v for k, v in site.items() if k.startswith(("rounds_", "odometry_", "reads_"))}
        if extra:
            lines.append(f"  not for this site: {extra}")
        lines += [f"  note: {note}" for note in log["notes"]]
        service = run.get("service")
        if service is not None:
            lines.append(
                f"  live ({run['speed']}): {service['rounds_accepted']:.0f} rounds and "
                f"{service['odometry_accepted']:.0f} odometry applied, service drops "
                f"{service['dropped'] or 'none'}; {run['poses_received']} poses"
            )
        lines.append(f"  {run['mode']}: {run['wall_s']} s, {run['reads_per_s']} reads/s")
        check = run.get("offline_check")
        if check is not None:
            lines.append(
                f"  offline check: {check['poses_live']} poses live, {check['poses_offline']} "
                f"offline, largest difference {check['max_pos_diff_m']:.3g} m, "
                f"{check['max_t_diff_s']:.3g} s; {'same' if check['same'] else 'NOT the same'}"
            )
    if doc["rows"]:
        lines.append(f"{'scenario':<18} {'entity':<40} {'kind':<11} {'metric':<20} {'value':>10}")
        for r in doc["rows"]:
            v = "-" if r["value"] is None else f"{r['value']:.4g}"
            lines.append(
                f"{r['scenario']:<18} {r['entity']:<40} {r['kind']:<11} {r['metric']:<20} "
                f"{v:>10} {r['unit']}"
            )
    return "\n".join(lines)


# ---------------------------------------------------------------- record


def record(
    site: str,
    out: str | Path,
    *,
    connect: Sequence[str] = (),
    zenoh_config: str | None = None,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
) -> dict[str, Any]:
    """``rfidloc record``: the site's reads, odometry and truth from the bus, as JSON lines,
    until ``duration_s`` passed or ``stop`` is set; returns counts (lines, drops by reason)."""
    import zenoh

    from rfidloc.zenoh_config import DEFAULT_ENDPOINT, client_config

    wire.check_chunk(site, "site")
    stop = stop or threading.Event()
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
    counts: Counter[str] = Counter()
    drops: Counter[str] = Counter()
    conf = client_config(list(connect) or [DEFAULT_ENDPOINT], config_file=zenoh_config)
    session = zenoh.open(conf)
    subscriber = None
    deadline = None if duration_s is None else time.monotonic() + duration_s
    try:
        subscriber = session.declare_subscriber(
            f"{wire.PREFIX}/{site}/**",
            lambda s: (
                inbox.put((str(s.key_expr), s.payload.to_bytes()))
                if s.kind == zenoh.SampleKind.PUT
                else None
            ),
        )
        if ready is not None:
            ready.set()
        with Path(out).open("wb") as fh:
            writer = JsonlWriter(fh, site=site, started=time.time())
            fh.flush()
            while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                try:
                    key, payload = inbox.get(timeout=0.1)
                except queue.Empty:
                    fh.flush()  # idle: what was recorded is on disk
                    continue
                _record_one(writer, key, payload, counts, drops)
            while True:  # what arrived before the stop
                try:
                    key, payload = inbox.get_nowait()
                except queue.Empty:
                    break
                _record_one(writer, key, payload, counts, drops)
    finally:
        if subscriber is not None:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
        session.close()
    return {"site": site, "out": str(out), "lines": dict(counts), "dropped": dict(drops)}


def record_scenario(
    scenario_ref: str, out: str | Path, *, seed: int = 1, duration_s: float | None = None
) -> dict[str, Any]:
    """``rfidloc emulate SCENARIO --log OUT.jsonl``: what the scenario's emulators would
    publish (every unit's stream merged in due order, at a fixed epoch), written as
    ``record`` writes it, without a bus; returns the same counts."""
    from rfidloc.evaluate import OFFLINE_EPOCH, merged_streams
    from rfidloc.scenarios.schema import load_scenario

    scenario = load_scenario(scenario_ref)
    duration = scenario.duration_s if duration_s is None else duration_s
    counts: Counter[str] = Counter()
    drops: Counter[str] = Counter()
    site = scenario.site.name
    with Path(out).open("wb") as fh:
        writer = JsonlWriter(fh, site=site, started=OFFLINE_EPOCH)
        for pub in merged_streams(scenario, seed=seed, epoch=OFFLINE_EPOCH, duration_s=duration):
            _record_one(writer, pub.key, pub.payload, counts, drops)
    return {"site": site, "out": str(out), "lines": dict(counts), "dropped": dict(drops)}


def _record_one(
    writer: JsonlWriter, key: str, payload: bytes, counts: Counter[str], drops: Counter[str]
) -> None:
    channel = key.split("/")[3] if key.count("/") >= 4 else ""
    if channel not in ("reads", "odom", "truth"):
        return
    try:
        if channel == "reads":
            rounds = wire.decode_reads(payload, reader_id=key.split("/")[4], max_bytes=0)
            writer.write(tuple(rounds) if wire.is_batch(payload) else rounds[0])
        elif channel == "odom":
            for msg in wire.decode_odometry(payload, robot_id=key.split("/")[4], max_bytes=0):
                writer.write(msg)
        else:
            writer.write(wire.decode_truth(payload, max_bytes=0))
    except wire.WireError as exc:
        drops[f"{channel}:{exc.reason.value}"] += 1
        return
    counts[channel] += 1
