"""The service under a warehouse's load: real processes over Zenoh on loopback.

``rfidloc bench service`` starts one ``rfidloc serve`` process with a generated site of
1,060 localised entities and then, as separate processes:

* five load generators publishing at real-time pace with ``CongestionControl.BLOCK``: two
  for 50 HF-MCL robots (8 HF readers each, one read round per reader and one odometry message
  per 50 ms), two for 900 objects of 3 tags (30 fixed readers x 4 antennas, one batch of 4
  rounds per reader per 100 ms), one for 10 UHF robots tracking 5 tags each (a full sweep of
  6 antennas x 9 power levels per 100 ms, one batch per sweep, plus odometry);
* a probe: Zenoh subscribers on a sample of pose keys (read publication to pose reception),
  and ``GET /api/v1/sites/{site}/entities/{id}/pose`` at 200 requests/s;
* 50 WebSocket clients (one asyncio process), each subscribed to the robots' poses.

The orchestrator samples the service's RSS (``/proc``) and ``/metrics`` (queue depths,
counters) every second. Run ``python -m rfidloc.bench.service_load {gen,probe,ws} ...`` only
through the orchestrator.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rfidloc.bench.common import BenchRow, Progress, row
from rfidloc.ports import free_port
from rfidloc.procs import ChildProcess, stop_all
from rfidloc.reliability.procs import Service

SITE = "bench"
N_HF_ROBOTS = 50
N_OBJECTS = 900
N_FIXED_READERS = 30
ANTENNAS_PER_FIXED_READER = 4
N_UHF_ROBOTS = 10
TAGS_PER_UHF_ROBOT = 5
HF_PERIOD_S = 0.05
OBJECT_PERIOD_S = 0.1
UHF_PERIOD_S = 0.1
#: The load generator processes: (role, part, of parts).
GENERATORS: tuple[tuple[str, int, int], ...] = (
    ("hf", 0, 2),
    ("hf", 1, 2),
    ("objects", 0, 2),
    ("objects", 1, 2),
    ("uhf", 0, 1),
)
ROLES = ("hf", "objects", "uhf")
#: The engine shards measured by :func:`rfidloc.bench.service_cpu.run_sharding` and
#: run as service instances by ``--shards``: by routing component, the fixed
#: readers' objects split in two (their generators' halves).
SHARDS = ("hf", "objects:0/2", "objects:1/2", "uhf")


def split_role(role: str) -> tuple[str, int, int]:
    """``"objects"`` -> ("objects", 0, 1); ``"objects:1/2"`` -> the second half of the
    fixed readers (the generators' ``--part 1 --parts 2`` share)."""
    name, _, share = role.partition(":")
    bad = ValueError(f"role {role!r}: one of {', '.join(ROLES)}, optionally ':PART/PARTS'")
    try:
        part, parts = (int(v) for v in share.split("/")) if share else (0, 1)
    except ValueError:
        raise bad from None
    if name not in ROLES or not 0 <= part < parts:
        raise bad
    return name, part, parts


def shard_readers(role: str, plan: Plan) -> list[str]:
    """``RFIDLOC_SHARD_READERS`` of the shard ``role`` (a :data:`SHARDS` entry): the readers
    its generators publish."""
    name, part, parts = split_role(role)
    if name != "objects":
        return [f"{name}*"]  # hf00-r0 ... or uhf0-rdr ...: no id of one is a prefix of the other's
    fixed = sorted({a[0] for a in plan.antennas})
    return [rd for i, rd in enumerate(fixed) if i % parts == part]  # as _object_ticks


QUICK_S = 10.0
FULL_S = 60.0
PROFILE_S = 20.0  # py-spy sampling of the service during the full run (0: off)
REST_RATE_HZ = 200.0
N_WS_CLIENTS = 50
#: Floor lattice of the HF robots: 60 x 60 tags at 0.1 m (100 tags/m^2, Mi's middle density).
FLOOR_N = 60
FLOOR_PITCH_M = 0.1
#: The robots' estimators run their compiled kernels (the same model; ``kernel="numpy"`` is
#: the reference the reproductions use; docs/performance.md compares both).
KERNEL = "numba"
#: Object tags (object frame): an L of 0.2 m legs, the same for every object so the matching
#: tables are shared (one cached table for the whole site).
OBJECT_TAGS = ((0.0, 0.0), (0.2, 0.0), (0.0, 0.2))

TARGETS = {
    "ingest_reads_per_s": 50_000.0,
    "drop_fraction": 0.001,
    "read_to_pose_latency_p99": 100.0,
    "rest_pose_latency_p99": 20.0,
    "ws_delay_p99": 100.0,
    "rss_peak": 1024.0,
}


FULL_LOAD = {"N_HF_ROBOTS": 50, "N_OBJECTS": 900, "N_FIXED_READERS": 30, "N_UHF_ROBOTS": 10}

#: How an HF robot's 8 readers reach the bus: ``"reader"``, 8 readers of one port, each
#: publishing its own round (8 payloads per period); ``"robot"``, the robot's computer
#: publishing one batch of the 8 rounds per period as one 8-port reader (same rounds, same
#: reads, one payload). ``--hf-readout`` picks it; docs/performance.md compares both.
HF_READOUTS = ("reader", "robot")
HF_READOUT = "reader"


def set_scale(scale: float) -> None:
    """Scale the number of robots, objects and fixed readers (rates stay the same).

    ``rfidloc bench service --scale F`` runs F times the issue's load, to find the load the
    service sustains; every process of the run applies the same scale at start-up.
    """
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"--scale must be in (0, 1], got {scale}")
    for name, full in FULL_LOAD.items():
        globals()[name] = max(1, math.ceil(full * scale))


def set_hf_readout(readout: str) -> None:
    """Choose how HF robots publish (:data:`HF_READOUTS`); every process applies the same."""
    global HF_READOUT
    if readout not in HF_READOUTS:
        raise ValueError(f"--hf-readout must be one of {', '.join(HF_READOUTS)}, got {readout!r}")
    HF_READOUT = readout


# --------------------------------------------------------------------------- the site


def hf_reader_id(robot: int, reader: int) -> str:
    """The reader id of HF reader ``reader`` (0-7) of robot ``robot`` (see :data:`HF_READOUT`)."""
    return f"hf{robot:02d}-rdr" if HF_READOUT == "robot" else f"hf{robot:02d}-r{reader}"


def hf_reader_port(reader: int) -> int:
    """The antenna port of HF reader ``reader`` (0-7) on its reader id."""
    return reader + 1 if HF_READOUT == "robot" else 1


def epc_floor(k: int) -> str:
    return f"F100{k:04X}"


def epc_object(obj: int, tag: int) -> str:
    return f"0B{obj:04X}{tag:02X}"


def epc_uhf(robot: int, tag: int) -> str:
    return f"0C{robot:02X}{tag:02X}"


@dataclass(frozen=True)
class Plan:
    """Where everything is: HF robot circle centres, antennas, objects, UHF tags."""

    hf_centres: np.ndarray  # (R, 2)
    antennas: list[tuple[str, int, float, float, float]]  # reader, port, x, y, boresight
    objects: list[tuple[int, float, float, float]]  # antenna index, x, y, heading
    uhf_tags: np.ndarray  # (R, T, 2) in each robot's frame at start


def make_plan(seed: int) -> Plan:
    """Deterministic positions for every entity of the bench site."""
    rng = np.random.default_rng([seed, 60])
    span = (FLOOR_N - 1) * FLOOR_PITCH_M
    centres = rng.uniform(1.5, span - 1.5, (N_HF_ROBOTS, 2))
    antennas = []
    for r in range(N_FIXED_READERS):
        for p in range(ANTENNAS_PER_FIXED_READER):
            antennas.append((f"fix{r:02d}", p + 1, 20.0 * r, 10.0 * p, 0.0))
    objects = []
    for o in range(N_OBJECTS):
        a = o % len(antennas)
        _, _, ax, ay, bore = antennas[a]
        d = rng.uniform(1.0, 3.0)
        phi = rng.uniform(-0.6, 0.6) + bore
        objects.append((a, ax + d * math.cos(phi), ay + d * math.sin(phi), rng.uniform(-3, 3)))
    ang = rng.uniform(-math.pi, math.pi, (N_UHF_ROBOTS, TAGS_PER_UHF_ROBOT))
    rad = rng.uniform(1.0, 4.0, (N_UHF_ROBOTS, TAGS_PER_UHF_ROBOT))
    uhf = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
    return Plan(centres, antennas, objects, uhf)


def site_document(plan: Plan) -> dict[str, Any]:
    """The bench site as a JSON-able document (validated by :class:`rfidloc.sites.Site`)."""
    from rfidloc.core import rf
    from rfidloc.core.hf import cross_layout_8

    lay = cross_layout_8()
    readers: list[dict[str, Any]] = []
    robots: list[dict[str, Any]] = []
    for i in range(N_HF_ROBOTS):
        rid = f"hf{i:02d}"
        by_reader: dict[str, list[dict[str, Any]]] = {}
        for j, (x, y) in enumerate(lay.positions_xy.tolist()):
            by_reader.setdefault(hf_reader_id(i, j), []).append(
                {
                    "port": hf_reader_port(j),
                    "pose": {"x": x, "y": y, "z": lay.antenna_height_m},
                    "detection_sphere_radius_m": lay.radius_m,
                }
            )
        readers += [
            {"id": r, "band": "hf", "robot": rid, "antennas": ants} for r, ants in by_reader.items()
        ]
        start = hf_pose(plan, i, 0)
        robots.append(
            {
                "id": rid,
                "floor_map": "floor",
                "hf_period_s": HF_PERIOD_S,
                "estimators": [
                    {
                        "kind": "hf_mcl",
                        "params": {"initial_pose": [float(v) for v in start], "kernel": KERNEL},
                    }
                ],
            }
        )
    levels = [float(p) for p in rf.POWER_LEVELS_DBM]
    for i in range(N_UHF_ROBOTS):
        rid = f"uhf{i}"
        readers.append(
            {
                "id": f"{rid}-rdr",
                "band": "uhf",
                "robot": rid,
                "power_levels_dbm": levels,
                "antennas": [
                    {"port": a + 1, "pose": {"theta": float(t), "z": 1.0}}
                    for a, t in enumerate(rf.antenna_azimuths_rad(rf.N_ANTENNAS))
                ],
            }
        )
        robots.append(
            {
                "id": rid,
                "estimators": [{"kind": "uhf_tag_pf", "params": {"kernel": KERNEL}}],
                "tracked_tags": [epc_uhf(i, t) for t in range(TAGS_PER_UHF_ROBOT)],
            }
        )
    fixed: dict[str, list[dict[str, Any]]] = {}
    for reader, port, x, y, bore in plan.antennas:
        fixed.setdefault(reader, []).append({"port": port, "pose": {"x": x, "y": y, "theta": bore}})
    readers += [{"id": r, "band": "uhf", "antennas": ants} for r, ants in fixed.items()]
    objects = [
        {
            "id": f"obj{o:03d}",
            "tags": [
                {"epc": epc_object(o, j), "x": tx, "y": ty}
                for j, (tx, ty) in enumerate(OBJECT_TAGS)
            ],
            "observed_by": {"reader": plan.antennas[a][0], "antenna": plan.antennas[a][1]},
        }
        for o, (a, _, _, _) in enumerate(plan.objects)
    ]
    return {
        "v": 1,
        "name": SITE,
        "description": "rfidloc bench service: 50 HF robots, 900 objects, 10 UHF robots",
        "readers": readers,
        "robots": robots,
        "objects": objects,
        "floor_maps": [
            {
                "id": "floor",
                "lattice": {"nx": FLOOR_N, "ny": FLOOR_N, "spacing_m": FLOOR_PITCH_M},
            }
        ],
    }


def hf_pose(plan: Plan, robot: int, k: int) -> np.ndarray:
    """Pose at tick k of HF robot ``robot``: a 1 m circle at 0.2 m/s, heading tangential."""
    w = 0.2  # rad/s on a 1 m radius
    a = w * k * HF_PERIOD_S + robot
    cx, cy = plan.hf_centres[robot]
    return np.array([cx + math.cos(a), cy + math.sin(a), a + math.pi / 2])


# --------------------------------------------------------------------------- generators


class Puts(Protocol):
    """Where a generator's payloads go (a Zenoh publisher, or a recorder)."""

    def put(self, key: str, payload: bytes) -> None: ...


class Publisher:
    """A Zenoh peer session connected to the service, one BLOCK publisher per key."""

    def __init__(self, connect: str) -> None:
        import zenoh

        from rfidloc.zenoh_config import session_config

        self._zenoh = zenoh
        self.session = zenoh.open(
            session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=connect.split(","))
        )
        deadline = time.monotonic() + 20
        while not list(self.session.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.01)
        self._pubs: dict[str, Any] = {}

    def declare(self, keys: list[str], timeout: float = 60.0) -> int:
        """Declare publishers for ``keys`` and wait until each matches the service's
        subscriber (puts on a publisher not yet matched may go nowhere); returns how many
        matched."""
        for key in keys:
            self._publisher(key)
        deadline = time.monotonic() + timeout
        pending = list(keys)
        while pending and time.monotonic() < deadline:
            pending = [k for k in pending if not self._pubs[k].matching_status.matching]
            if pending:
                time.sleep(0.05)
        return len(keys) - len(pending)

    def _publisher(self, key: str) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            z = self._zenoh
            pub = self.session.declare_publisher(
                key,
                encoding=z.Encoding.APPLICATION_JSON,
                congestion_control=z.CongestionControl.BLOCK,
            )
            self._pubs[key] = pub
        return pub

    def put(self, key: str, payload: bytes) -> None:
        """Publish on ``key`` (declared on first use)."""
        self._publisher(key).put(payload)

    def close(self) -> None:
        for p in self._pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        self.session.close()


def _dumps(doc: Any) -> bytes:
    return json.dumps(doc, separators=(",", ":")).encode()


def seq_counter() -> Callable[[str], int]:
    """``next_seq(key)``: 0, 1, 2, ... per key (a reader's or robot's seq)."""
    counters: dict[str, Iterator[int]] = {}

    def next_seq(key: str) -> int:
        return next(counters.setdefault(key, itertools.count()))

    return next_seq


def run_generator(args: argparse.Namespace) -> dict[str, Any]:
    """Publish one share of the load until ``duration`` is over; returns counts."""
    from rfidloc import wire

    plan = make_plan(args.seed)
    rng = np.random.default_rng([args.seed, 61, args.part])
    role, part, parts = args.role, args.part, args.parts
    pub = Publisher(args.connect)
    counts: dict[str, float] = dict.fromkeys(
        ("payloads", "rounds", "reads", "odometry", "late_ticks", "ticks"), 0
    )
    next_seq = seq_counter()
    tick_fn, period, keys = _tick_function(
        role, part, parts, plan, rng, pub, counts, next_seq, wire
    )
    counts["publishers_matched"] = pub.declare(keys)
    counts["publishers"] = len(keys)
    start_at = rendezvous(Path(args.out))
    while time.time() < start_at:
        time.sleep(0.001)
    t0 = time.monotonic()
    k = 0
    try:
        while True:
            due = t0 + k * period
            now = time.monotonic()
            if now - t0 >= args.duration:
                break
            if due > now:
                time.sleep(due - now)
            elif now - due > period:
                counts["late_ticks"] += 1
            tick_fn(k)
            counts["ticks"] += 1
            k += 1
        counts["elapsed_s"] = time.monotonic() - t0
        # Report, then keep the session open until the orchestrator has seen the service
        # receive everything (closing a session discards what it has not sent yet).
        Path(args.out).write_text(json.dumps(counts))
        release = Path(args.out + ".release")
        deadline = time.monotonic() + 180
        while not release.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        pub.close()
    return counts


def _tick_function(
    role: str,
    part: int,
    parts: int,
    plan: Plan,
    rng: np.random.Generator,
    pub: Puts,
    counts: dict[str, Any],
    next_seq: Any,
    wire: Any,
    clock: Any = time.time,
) -> tuple[Any, float, list[str]]:
    """The tick of one generator role; ``clock()`` gives the read times (unix seconds)."""
    if role == "hf":
        tick, keys = _hf_ticks(part, parts, plan, rng, pub, counts, next_seq, wire, clock)
        return tick, HF_PERIOD_S, keys
    if role == "objects":
        tick, keys = _object_ticks(part, parts, plan, rng, pub, counts, next_seq, wire, clock)
        return tick, OBJECT_PERIOD_S, keys
    if role == "uhf":
        tick, keys = _uhf_ticks(part, parts, plan, rng, pub, counts, next_seq, wire, clock)
        return tick, UHF_PERIOD_S, keys
    if role == "poses":
        tick, keys = _pose_ticks(part, parts, plan, pub, counts, wire, clock)
        return tick, HF_PERIOD_S, keys
    raise ValueError(role)


API_ALONE_ROWS = ("rest_pose_latency_p99", "ws_delay_p99", "rss_peak", "service_cores")
#: ``api_alone``: the pose streams the shards publish at the full load, replayed by these
#: processes straight to an API instance (no reads, no estimators).
POSE_GENERATORS: tuple[tuple[str, int, int], ...] = (("poses", 0, 2), ("poses", 1, 2))
POSE_COMPUTE_S = 0.03
"""Read-to-pose time stamped on a replayed pose (``t_update - t``), the shards' p50."""


def _pose_ticks(
    part: int,
    parts: int,
    plan: Plan,
    pub: Puts,
    counts: dict[str, Any],
    wire: Any,
    clock: Callable[[], float],
) -> tuple[Callable[[int], None], list[str]]:
    """A share of the poses the shards publish: HF robots at 20 Hz, objects at 10 Hz (all
    of them in the same tick, as their readers' rounds arrive together), the UHF robots'
    tags at 10 Hz; each stamped with the time it is sent."""
    identity = [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-3]]

    def pose(
        entity: str, kind: str, frame: str, estimator: str, x: float, y: float
    ) -> dict[str, Any]:
        return wire.PoseMessage(
            site=SITE,
            entity_id=entity,
            kind=kind,
            frame=frame,
            t=0.0,
            t_update=0.0,
            x=x,
            y=y,
            theta=0.0 if kind != "tag" else None,
            cov=identity,
            estimator=estimator,
            variant="faithful",
            status="converged",
            source_seq=0,
        ).model_dump(mode="json")  # a valid pose, as the shards publish it

    robots = [
        (
            wire.pose_key(SITE, f"hf{r:02d}"),
            pose(f"hf{r:02d}", "robot", "world", "hf_mcl", *plan.hf_centres[r].tolist()),
        )
        for r in range(N_HF_ROBOTS)
        if r % parts == part
    ]
    objects = [
        (
            wire.pose_key(SITE, f"obj{o:03d}"),
            pose(f"obj{o:03d}", "object", "world", "map_match", x, y),
        )
        for o, (_, x, y, _) in enumerate(plan.objects)
        if o % parts == part
    ]
    tags = []
    for r in range(N_UHF_ROBOTS):
        if r % parts != part:
            continue
        for t in range(TAGS_PER_UHF_ROBOT):
            robot, epc = f"uhf{r}", epc_uhf(r, t)
            entity = wire.tag_entity_id(robot, epc)
            key = wire.tag_pose_key(SITE, robot, epc)
            tags.append((key, pose(entity, "tag", f"robot/{robot}", "uhf_tag_pf", 1.0, 0.5)))

    def tick(k: int) -> None:
        due = robots + (objects + tags if k % 2 == 0 else [])
        for key, doc in due:
            now = clock()
            doc["t_update"], doc["t"], doc["source_seq"] = now, now - POSE_COMPUTE_S, k
            pub.put(key, _dumps(doc))
        counts["payloads"] += len(due)

    return tick, [key for key, _ in robots + objects + tags]


def _hf_ticks(
    part: int,
    parts: int,
    plan: Plan,
    rng: np.random.Generator,
    pub: Puts,
    counts: dict[str, Any],
    next_seq: Any,
    wire: Any,
    clock: Callable[[], float],
) -> tuple[Callable[[int], None], list[str]]:
    from rfidloc.core.hf import TagField, cross_layout_8

    lay = cross_layout_8()
    xs = np.arange(FLOOR_N) * FLOOR_PITCH_M
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    field = TagField(np.column_stack([gx.ravel(), gy.ravel()]))
    robots = [r for r in range(N_HF_ROBOTS) if r % parts == part]
    loop = round(2 * math.pi / (0.2 * HF_PERIOD_S))  # ticks per revolution
    # One revolution of detections and odometry per robot, precomputed (then repeated).
    dets: dict[int, list[list[str]]] = {}
    odo: dict[int, np.ndarray] = {}
    for r in robots:
        per_tick = []
        steps = np.zeros((loop, 3))
        for k in range(loop):
            pose = hf_pose(plan, r, k)
            found = field.detect(pose, lay)
            readers: list[list[str]] = [[] for _ in range(lay.n_readers)]
            for i, j in found:
                readers[i].append(epc_floor(j))
            per_tick.append(readers)
            nxt = hf_pose(plan, r, k + 1)
            c, s = math.cos(pose[2]), math.sin(pose[2])
            dx, dy = nxt[0] - pose[0], nxt[1] - pose[1]
            steps[k] = (c * dx + s * dy, -s * dx + c * dy, nxt[2] - pose[2])
        dets[r] = per_tick  # type: ignore[assignment]
        odo[r] = steps
    keys = {r: [wire.reads_key(SITE, hf_reader_id(r, j)) for j in range(8)] for r in robots}
    okeys = {r: wire.odom_key(SITE, f"hf{r:02d}") for r in robots}
    one_batch = HF_READOUT == "robot"

    def tick(k: int) -> None:
        for r in robots:
            now = clock()
            per_reader = dets[r][k % loop]
            batch = []
            for j in range(8):
                rid = hf_reader_id(r, j)
                epcs = per_reader[j]
                doc = {
                    "v": 1,
                    "reader_id": rid,
                    "seq": next_seq(rid),
                    "t": now,
                    "antenna": hf_reader_port(j),
                    "reads": [{"epc": e} for e in epcs],
                }
                counts["rounds"] += 1
                counts["reads"] += len(epcs)
                if one_batch:
                    batch.append(doc)
                    continue
                pub.put(keys[r][j], _dumps(doc))
                counts["payloads"] += 1
            if one_batch:
                pub.put(keys[r][0], _dumps(batch))
                counts["payloads"] += 1
            o = odo[r][k % loop] + rng.normal(0.0, 1e-3, 3)
            rid = f"hf{r:02d}"
            doc = {"v": 1, "robot_id": rid, "seq": next_seq(rid), "t": now}
            doc |= {"dx": float(o[0]), "dy": float(o[1]), "dtheta": float(o[2])}
            pub.put(okeys[r], _dumps(doc))
            counts["odometry"] += 1

    return tick, sorted({k for r in robots for k in keys[r]}) + list(okeys.values())


def _object_ticks(
    part: int,
    parts: int,
    plan: Plan,
    rng: np.random.Generator,
    pub: Puts,
    counts: dict[str, Any],
    next_seq: Any,
    wire: Any,
    clock: Callable[[], float],
) -> tuple[Callable[[int], None], list[str]]:
    from rfidloc.core.estimators.map_match import MapMatchConfig
    from rfidloc.core.pathloss import polar_from_antenna

    readers = sorted({a[0] for a in plan.antennas})
    mine = [rd for i, rd in enumerate(readers) if i % parts == part]
    by_antenna: dict[int, list[int]] = {}
    for o, (a, _, _, _) in enumerate(plan.objects):
        by_antenna.setdefault(a, []).append(o)
    path_loss = MapMatchConfig(tags_xy=OBJECT_TAGS).path_loss  # the site's (default) model
    tags = np.asarray(OBJECT_TAGS)
    mean_rss: dict[int, np.ndarray] = {}
    for o, (a, x, y, th) in enumerate(plan.objects):
        _, _, ax, ay, bore = plan.antennas[a]
        c, s = math.cos(th), math.sin(th)
        world = np.column_stack(
            [x + c * tags[:, 0] - s * tags[:, 1], y + s * tags[:, 0] + c * tags[:, 1]]
        )
        d, phi = polar_from_antenna(world, (ax, ay), bore)
        mean_rss[o] = path_loss.mean_rss_dbm(d, phi)
    plan_by_reader = {
        rd: [
            (i, plan.antennas[i][1]) for i in range(len(plan.antennas)) if plan.antennas[i][0] == rd
        ]
        for rd in mine
    }
    keys = {rd: wire.reads_key(SITE, rd) for rd in mine}

    def tick(k: int) -> None:
        for rd in mine:
            now = clock()
            batch = []
            for a, port in plan_by_reader[rd]:
                reads = []
                for o in by_antenna.get(a, []):
                    rss = mean_rss[o] + rng.normal(0.0, 1.0, 3)
                    reads += [
                        {"epc": epc_object(o, j), "rssi_dbm": round(float(v), 2)}
                        for j, v in enumerate(rss)
                    ]
                batch.append(
                    {"v": 1, "reader_id": rd, "seq": next_seq(rd), "t": now, "antenna": port}
                    | {"reads": reads}
                )
                counts["rounds"] += 1
                counts["reads"] += len(reads)
            pub.put(keys[rd], _dumps(batch))
            counts["payloads"] += 1

    return tick, list(keys.values())


def _uhf_ticks(
    part: int,
    parts: int,
    plan: Plan,
    rng: np.random.Generator,
    pub: Puts,
    counts: dict[str, Any],
    next_seq: Any,
    wire: Any,
    clock: Callable[[], float],
) -> tuple[Callable[[int], None], list[str]]:
    from rfidloc.core import rf
    from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter, UhfTagFilterConfig

    model = UhfTagFilter(UhfTagFilterConfig(), seed=0)
    levels = [float(p) for p in rf.POWER_LEVELS_DBM]
    tags = plan.uhf_tags.copy()
    robots = [r for r in range(N_UHF_ROBOTS) if r % parts == part]  # a share, like hf
    keys = {r: wire.reads_key(SITE, f"uhf{r}-rdr") for r in robots}
    okeys = {r: wire.odom_key(SITE, f"uhf{r}") for r in robots}
    turn = 0.02  # rad per tick: the robot turns slowly in place

    def tick(k: int) -> None:
        for r in robots:
            now = clock()
            need = model.required_tx_dbm(tags[r])  # (T, 6)
            batch = []
            for a in range(rf.N_ANTENNAS):
                for p in levels:
                    seen = (need[:, a] <= p) ^ (rng.random(TAGS_PER_UHF_ROBOT) < 0.05)
                    reads = [{"epc": epc_uhf(r, t)} for t in np.flatnonzero(seen).tolist()]
                    rid = f"uhf{r}-rdr"
                    batch.append(
                        {"v": 1, "reader_id": rid, "seq": next_seq(rid), "t": now}
                        | {"antenna": a + 1, "tx_power_dbm": p, "reads": reads}
                    )
                    counts["rounds"] += 1
                    counts["reads"] += len(reads)
            pub.put(keys[r], _dumps(batch))
            counts["payloads"] += 1
            rid = f"uhf{r}"
            doc = {"v": 1, "robot_id": rid, "seq": next_seq(rid), "t": now}
            doc |= {"dx": 0.0, "dy": 0.0, "dtheta": turn}
            pub.put(okeys[r], _dumps(doc))
            counts["odometry"] += 1
            c, s = math.cos(turn), math.sin(turn)  # tags seen from the turned robot frame
            x, y = tags[r, :, 0].copy(), tags[r, :, 1].copy()
            tags[r, :, 0], tags[r, :, 1] = c * x + s * y, -s * x + c * y

    return tick, list(keys.values()) + list(okeys.values())


def rendezvous(out: Path, timeout: float = 600.0) -> float:
    """Tell the orchestrator this process is set up (``OUT.ready``), then wait for the
    common start time it writes into ``OUT.go``. Slow start-ups (imports, precomputation on a
    busy machine) then cannot shift one process's load window against the others'."""
    Path(str(out) + ".ready").touch()
    go = Path(str(out) + ".go")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if go.exists():
            text = go.read_text().strip()
            if text:
                return float(text)
        time.sleep(0.02)
    raise TimeoutError("no start signal from the orchestrator")


# --------------------------------------------------------------------------- probes

_T_UPDATE = re.compile(rb'"t_update":\s*([0-9.eE+-]+)')
_T_OBS = re.compile(rb'"t":\s*([0-9.eE+-]+)')


def sample_entities() -> list[str]:
    """Entities whose poses the probe follows (a fixed sample of every kind)."""
    return [f"hf{r:02d}" for r in range(0, N_HF_ROBOTS, 10)] + [
        f"obj{o:03d}" for o in range(0, N_OBJECTS, 30)
    ]


def run_probe(args: argparse.Namespace) -> dict[str, Any]:
    """Pose latency over Zenoh (sampled keys) and REST GET .../pose at a fixed rate."""
    import httpx
    import zenoh

    from rfidloc.zenoh_config import session_config

    session = zenoh.open(
        session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=args.connect.split(","))
    )
    received: list[tuple[float, bytes]] = []
    subs = []
    keys = [f"rfid/v1/{SITE}/poses/{e}" for e in sample_entities()]
    keys.append(f"rfid/v1/{SITE}/poses/uhf0/tags/*")

    def on_sample(sample: Any) -> None:
        received.append((time.time(), sample.payload.to_bytes()))

    for key in keys:
        subs.append(session.declare_subscriber(key, on_sample))
    entities = [f"hf{r:02d}" for r in range(N_HF_ROBOTS)] + [
        f"obj{o:03d}" for o in range(N_OBJECTS)
    ]
    rest: list[float] = []
    errors = 0
    rng = np.random.default_rng(62)
    start_at = rendezvous(Path(args.out))
    while time.time() < start_at:
        time.sleep(0.001)
    t0 = time.monotonic()
    period = 1.0 / REST_RATE_HZ
    k = 0
    with httpx.Client(base_url=args.url, timeout=5.0) as client:
        while time.monotonic() - t0 < args.duration:
            due = t0 + k * period
            now = time.monotonic()
            if due > now:
                time.sleep(due - now)
            ent = entities[int(rng.integers(len(entities)))]
            a = time.perf_counter()
            try:
                r = client.get(f"/api/v1/sites/{SITE}/entities/{ent}/pose")
                if r.status_code not in (200, 404):
                    errors += 1
            except httpx.HTTPError:
                errors += 1
            rest.append(time.perf_counter() - a)
            k += 1
    elapsed = time.monotonic() - t0
    for s in subs:
        s.undeclare()
    session.close()
    lat = []
    compute = []
    for t_recv, payload in received:
        mo, mu = _T_OBS.search(payload), _T_UPDATE.search(payload)
        if mo is None or mu is None:
            continue
        t_obs, t_upd = float(mo.group(1)), float(mu.group(1))
        lat.append(t_recv - t_obs)
        compute.append(t_upd - t_obs)
    return {
        "rest_latency_s": rest,
        "rest_errors": errors,
        "rest_elapsed_s": elapsed,
        "pose_latency_s": lat,
        "pose_compute_latency_s": compute,
        "poses_sampled": len(received),
    }


def run_ws(args: argparse.Namespace) -> dict[str, Any]:
    """N WebSocket clients subscribed to the robots' poses; per-pose delay since t_update."""
    import websockets

    url = args.url.replace("http://", "ws://") + f"/api/v1/ws?site={SITE}&kinds=robot"
    delays: list[list[float]] = [[] for _ in range(N_WS_CLIENTS)]
    counts = [0] * N_WS_CLIENTS
    batches = [0] * N_WS_CLIENTS

    async def client(i: int, stop_at: float) -> None:
        async with websockets.connect(url, max_size=2**26) as ws:
            while True:
                left = stop_at - time.time()
                if left <= 0:
                    return
                try:
                    msg = await asyncio.wait_for(ws.recv(), timeout=left)
                except TimeoutError:
                    return
                now = time.time()
                data = msg.encode() if isinstance(msg, str) else msg
                head = data[:32]
                if b"snapshot" in head or b'"poses"' not in head:
                    continue
                ts = _T_UPDATE.findall(data)
                batches[i] += 1
                counts[i] += len(ts)
                delays[i].extend(now - float(t) for t in ts)

    start_at = rendezvous(Path(args.out))

    async def main() -> None:
        stop_at = start_at + args.duration
        await asyncio.gather(*(client(i, stop_at) for i in range(N_WS_CLIENTS)))

    asyncio.run(main())
    return {"delays_s": delays, "poses": counts, "batches": batches}


# --------------------------------------------------------------------------- orchestrator


def _metrics(url: str) -> dict[str, float]:
    import httpx

    text = httpx.get(f"{url}/metrics", timeout=5.0).text
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        name, _, value = line.rpartition(" ")
        with contextlib.suppress(ValueError):
            out[name] = out.get(name, 0.0) + float(value)
    return out


def _sum(m: dict[str, float], prefix: str, contains: str = "") -> float:
    return sum(v for k, v in m.items() if k.startswith(prefix) and contains in k)


def _rss_mib(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _cpu_s(pid: int) -> float:
    """User plus system CPU seconds of process ``pid`` so far (``/proc/PID/stat``)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="utf-8") as fh:
            fields = fh.read().rpartition(")")[2].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def _profile_thread(pid: int, tmp: Path, seconds: float) -> threading.Thread | None:
    """py-spy (if installed) sampling the service for ``seconds``: top functions by own time.

    Started when the load is at steady state; the result lands in ``tmp/profile.txt``.
    """
    import shutil

    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        return None

    def work() -> None:
        raw = tmp / "profile.raw"
        subprocess.run(
            [
                spy,
                "record",
                "--pid",
                str(pid),
                "--duration",
                str(int(seconds)),
                "--format",
                "raw",
                "--output",
                str(raw),
                "--rate",
                "50",
                "--nonblocking",
                "--threads",
            ],
            capture_output=True,
            check=False,
        )
        if raw.exists():
            (tmp / "profile.txt").write_text(summarise_collapsed(raw.read_text()))

    th = threading.Thread(target=work, daemon=True)
    th.start()
    return th


def summarise_collapsed(text: str, top: int = 40) -> str:
    """Own-time and inclusive-time tables from py-spy's collapsed stacks."""
    own: dict[str, float] = {}
    incl: dict[str, float] = {}
    threads: dict[str, float] = {}
    total = 0.0
    for line in text.splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack:
            continue
        count = float(n)
        total += count
        frames = stack.split(";")
        threads[frames[0]] = threads.get(frames[0], 0.0) + count
        leaf = frames[-1]
        own[leaf] = own.get(leaf, 0.0) + count
        for f in set(frames[1:]):
            incl[f] = incl.get(f, 0.0) + count
    lines = [f"samples: {total:.0f}", "", "by thread (share of samples):"]
    lines += [f"  {v / total:6.1%}  {k}" for k, v in sorted(threads.items(), key=lambda x: -x[1])]
    lines += ["", f"top {top} by own time:"]
    lines += [f"  {v / total:6.1%}  {k}" for k, v in sorted(own.items(), key=lambda x: -x[1])[:top]]
    lines += ["", f"top {top} by inclusive time:"]
    lines += [
        f"  {v / total:6.1%}  {k}" for k, v in sorted(incl.items(), key=lambda x: -x[1])[:top]
    ]
    return "\n".join(lines) + "\n"


def _instances(
    plan: Plan, shards: bool, api_alone: bool = False
) -> list[tuple[str, dict[str, str]]]:
    """(name, environment) of the service's processes: one; or (``shards``) one per
    :data:`SHARDS` entry and then the API instance, which estimates nothing and serves the
    poses the shards publish; or (``api_alone``) that API instance only."""
    api = ("api", {"RFIDLOC_SHARD_READERS": "[]", "RFIDLOC_MIRROR_POSES": "true"})
    if api_alone:
        return [api]
    if not shards:
        return [("service", {})]
    out = [
        (
            role.replace(":", "-").replace("/", "of"),
            {"RFIDLOC_SHARD_READERS": json.dumps(shard_readers(role, plan))},
        )
        for role in SHARDS
    ]
    return [*out, api]


def _engine_of(engines: dict[str, Service], role: str, part: int, parts: int) -> Service:
    """The instance a generator publishes to: the shard of its readers."""
    if len(engines) == 1:
        return next(iter(engines.values()))
    return engines[role if role != "objects" else f"objects-{part * 2 // parts}of2"]


def _merged(metrics: list[dict[str, float]]) -> dict[str, float]:
    """The instances' metrics summed sample by sample."""
    out: dict[str, float] = {}
    for m in metrics:
        for k, v in m.items():
            out[k] = out.get(k, 0.0) + v
    return out


def _ingested(m: dict[str, float]) -> float:
    """Reads and odometry payloads received (an API instance's mirrored poses excluded)."""
    return sum(
        _sum(m, "rfidloc_payloads_received_total", f'channel="{c}"') for c in ("reads", "odom")
    )


def _spawn(args: list[str], log: Path) -> ChildProcess:
    return ChildProcess([sys.executable, "-m", "rfidloc.bench.service_load", *args], log).start()


def run(
    *,
    quick: bool,
    seed: int,
    progress: Progress,
    plots_dir: Path | None,
    scale: float = 1.0,
    hf_readout: str = "reader",
    shards: bool = False,
    api_alone: bool = False,
) -> tuple[list[BenchRow], dict[str, Any], list[Path]]:
    """Start the service, the generators and the probes; measure; return rows and details.

    ``shards``: the service as the :data:`SHARDS` instances plus an API instance (REST,
    WebSocket and the probes' ``GET`` go to it); each generator publishes to its shard.
    ``api_alone``: only the API instance, with the shards' pose streams at the full load
    replayed to it (:data:`POSE_GENERATORS`): what it needs when the shards have cores of
    their own. Its read rows are empty (no reads); its REST, WebSocket and RSS rows count.
    """

    set_scale(scale)
    set_hf_readout(hf_readout)

    duration = QUICK_S if quick else FULL_S
    profile_s = 0.0 if quick else PROFILE_S
    plan = make_plan(seed)
    with tempfile.TemporaryDirectory(prefix="rfidloc-bench-") as tmp_s:
        tmp = Path(tmp_s)
        site_file = tmp / "bench-site.json"
        site_file.write_text(json.dumps(site_document(plan)))
        instances = _instances(plan, shards, api_alone)
        t_start = time.monotonic()
        named: dict[str, Service] = {}
        procs: list[ChildProcess] = []
        try:
            for name, extra in instances:
                mirror = extra.get("RFIDLOC_MIRROR_POSES") == "true"
                svc = Service(
                    db=tmp / f"{name}.sqlite3",
                    log=tmp / f"serve-{name}.log",
                    sites=[site_file],
                    env=extra
                    | {"RFIDLOC_SNAPSHOT_INTERVAL_S": "0", "RFIDLOC_WS_KEEPALIVE_S": "15"},
                    tokens=False,
                    zenoh_connect=[s.zenoh_endpoint for s in named.values()] if mirror else [],
                )
                svc.start(wait_ready=False)
                named[name] = svc
            for svc in named.values():
                svc.wait_ready(timeout=180)
            startup_s = time.monotonic() - t_start
            services = list(named.values())
            api = services[-1]  # the REST, WebSocket and /metrics of the whole site
            url = api.url
            serve = api.proc
            assert serve is not None
            engines = named if len(named) == 1 else dict(list(named.items())[:-1])
            progress(
                f"service: {len(services)} instance(s) ready in {startup_s:.1f} s "
                f"(pids {', '.join(str(s.proc.pid) for s in services if s.proc)}); "
                "starting the load"
            )
            common = ["--duration", str(duration), "--seed", str(seed), "--url", url]
            common += ["--scale", str(scale), "--hf-readout", hf_readout]
            outs: dict[str, Path] = {}
            for role, part, parts in POSE_GENERATORS if api_alone else GENERATORS:
                name = f"gen-{role}-{part}"
                outs[name] = tmp / f"{name}.json"
                cmd = ["gen", "--role", role, "--part", str(part), "--parts", str(parts)]
                cmd += ["--connect", _engine_of(engines, role, part, parts).zenoh_endpoint]
                procs.append(_spawn([*cmd, *common, "--out", str(outs[name])], tmp / f"{name}.log"))
            all_engines = ",".join(e.zenoh_endpoint for e in engines.values())  # all poses
            for what in ("probe", "ws"):
                out = tmp / f"{what}.json"
                outs[what] = out
                cmd = [what, "--connect", all_engines, *common, "--out", str(out)]
                procs.append(_spawn(cmd, tmp / f"{what}.log"))
            wait_t0 = time.monotonic()
            while not all(Path(str(v) + ".ready").exists() for v in outs.values()):
                if any(p.poll() is not None for p in procs):
                    logs = {f.name: f.read_text()[-1500:] for f in tmp.glob("*.log")}
                    raise RuntimeError(f"a load process exited during set-up: {logs}")
                if time.monotonic() - wait_t0 > 300:
                    raise RuntimeError("load processes not set up after 300 s")
                time.sleep(0.1)
            setup_s = time.monotonic() - wait_t0
            start_at = time.time() + 3.0
            for v in outs.values():
                tmp_go = Path(str(v) + ".go.tmp")
                tmp_go.write_text(repr(start_at))
                tmp_go.rename(Path(str(v) + ".go"))
            progress(f"load processes set up in {setup_s:.1f} s; load for {duration:.0f} s")
            while time.time() < start_at:
                time.sleep(0.05)

            def metrics_now() -> dict[str, float]:
                return _merged([_metrics(i.url) for i in services])

            m0 = metrics_now()
            samples = []
            t_run = time.monotonic()
            # sampled while the load runs (py-spy, when installed)
            profile = (
                _profile_thread(serve.pid, tmp, min(profile_s, duration))
                if profile_s and len(services) == 1
                else None
            )
            while time.monotonic() - t_run < duration:
                time.sleep(1.0)
                m = metrics_now()
                rss = [_rss_mib(i.proc.pid) if i.proc else math.nan for i in services]
                samples.append(
                    {
                        "t": time.monotonic() - t_run,
                        "rss_mib": sum(rss),
                        "rss_mib_by_instance": rss,
                        "cpu_s_by_instance": [
                            _cpu_s(i.proc.pid) if i.proc else math.nan for i in services
                        ],
                        "ingress": _sum(m, "rfidloc_queue_depth", 'queue="ingress"'),
                        "entities": _sum(m, "rfidloc_queue_depth", 'queue="entities"'),
                        "reads_in": _sum(m, "rfidloc_reads_received_total"),
                        "dropped": _sum(m, "rfidloc_dropped_total"),
                    }
                )
            m1 = metrics_now()
            # After the load: everything published must reach the service and be processed
            # (or counted as dropped); the generators hold their sessions open until then.
            drain_t0 = time.monotonic()
            gen_outs = [v for k, v in outs.items() if k.startswith("gen-")]
            while not all(v.exists() for v in gen_outs) and time.monotonic() - drain_t0 < 120:
                if any(p.poll() not in (None, 0) for p in procs):
                    break
                time.sleep(0.1)
            sent = sum(
                json.loads(v.read_text())[k]
                for v in gen_outs
                if v.exists()
                for k in ("payloads", "odometry")
            )

            def ingested(m: dict[str, float]) -> float:
                return _sum(m, "rfidloc_poses_mirrored_total") if api_alone else _ingested(m)

            last, stable_since = -1.0, time.monotonic()
            drain_cap = 30.0 if quick else 120.0
            while time.monotonic() - drain_t0 < drain_cap:
                m = metrics_now()
                got = ingested(m) - ingested(m0)
                idle = (
                    _sum(m, "rfidloc_queue_depth", 'queue="ingress"')
                    + _sum(m, "rfidloc_queue_depth", 'queue="entities"')
                    == 0
                )
                if got != last:
                    last, stable_since = got, time.monotonic()
                if idle and (got >= sent or time.monotonic() - stable_since > 10):
                    break
                time.sleep(0.5)
            drain_s = time.monotonic() - drain_t0
            m2 = metrics_now()
            for v in gen_outs:
                Path(str(v) + ".release").touch()
            for p in procs:
                p.wait(timeout=120)
            if profile is not None:
                profile.join(timeout=profile_s + 60)
            results = {k: json.loads(v.read_text()) for k, v in outs.items() if v.exists()}
            missing = sorted(set(outs) - set(results))
            if missing:
                logs = {p.name: p.read_text()[-1500:] for p in tmp.glob("*.log")}
                raise RuntimeError(f"load processes failed: {missing}: {logs}")
        finally:
            stop_all(procs)
            for svc in reversed(named.values()):
                svc.stop()
            keep = os.environ.get("RFIDLOC_BENCH_KEEP_LOGS")
            if keep:
                import shutil

                for f in tmp.glob("*.log"):
                    shutil.copy(f, Path(keep) / f.name)
        rows, details, plots = _report(results, samples, m0, m1, m2, duration, startup_s, drain_s)
        if api_alone:  # no reads: the REST, WebSocket and memory rows, and the poses taken
            rows = [r for r in rows if r.name in API_ALONE_ROWS]
            sent = details["published"]["payloads"]
            mirrored = _sum(m2, "rfidloc_poses_mirrored_total") - _sum(
                m0, "rfidloc_poses_mirrored_total"
            )
            dropped = _sum(m2, "rfidloc_dropped_total") - _sum(m0, "rfidloc_dropped_total")
            rows.insert(
                0,
                row(
                    "api_poses_mirrored",
                    "share",
                    "ratio",
                    mirrored / max(sent, 1),
                    1.0,
                    offered_poses_per_s=sent / duration,
                    poses_published=sent,
                    poses_mirrored=mirrored,
                    dropped=dropped,
                ),
            )
        details["scale"] = scale
        details["hf_readout"] = hf_readout
        details["instances"] = [{"name": n, "env": e} for n, e in instances]
        prof = tmp / "profile.txt"
        if prof.exists():
            details["profile_top"] = prof.read_text()[:20000]
            if plots_dir is not None:
                plots_dir.mkdir(parents=True, exist_ok=True)
                (plots_dir / "bench_service_profile.txt").write_text(prof.read_text())
        return rows, details, plots


def _report(
    results: dict[str, Any],
    samples: list[dict[str, Any]],
    m0: dict[str, float],
    m1: dict[str, float],
    m2: dict[str, float],
    duration: float,
    startup_s: float,
    drain_s: float,
) -> tuple[list[BenchRow], dict[str, Any], list[Path]]:
    gens = {k: v for k, v in results.items() if k.startswith("gen-")}
    published = {
        k: sum(g[k] for g in gens.values()) for k in ("payloads", "rounds", "reads", "odometry")
    }
    elapsed = max(g["elapsed_s"] for g in gens.values())
    reads_in = _sum(m1, "rfidloc_reads_received_total") - _sum(m0, "rfidloc_reads_received_total")
    reads_total = _sum(m2, "rfidloc_reads_received_total") - _sum(
        m0, "rfidloc_reads_received_total"
    )
    rounds_total = _sum(m2, "rfidloc_rounds_received_total") - _sum(
        m0, "rfidloc_rounds_received_total"
    )
    payloads_rx = _ingested(m2) - _ingested(m0)
    drops: dict[str, float] = {}
    for k, v in m2.items():
        if k.startswith("rfidloc_dropped_total"):
            d = v - m0.get(k, 0.0)
            if d:
                drops[k[len("rfidloc_dropped_total") :]] = d
    dropped = sum(drops.values())
    sent_payloads = published["payloads"] + published["odometry"]
    unaccounted = max(sent_payloads - payloads_rx, 0.0)
    drop_fraction = (dropped + unaccounted) / max(sent_payloads, 1)
    probe, ws = results["probe"], results["ws"]
    lat_ms = [x * 1e3 for x in probe["pose_latency_s"]]
    rest_ms = [x * 1e3 for x in probe["rest_latency_s"]]
    ws_ms = [x * 1e3 for d in ws["delays_s"] for x in d]
    rss = [s["rss_mib"] for s in samples]
    backlog = [s["ingress"] + s["entities"] for s in samples]
    half = len(backlog) // 2
    growth = (
        (np.mean(backlog[half:]) - np.mean(backlog[:half])) / (duration / 2) if half else math.nan
    )
    poses_robot = min(ws["poses"]) if ws["poses"] else 0
    cpu = np.asarray([s_["cpu_s_by_instance"] for s_ in samples], dtype=float)
    span = samples[-1]["t"] - samples[0]["t"] if len(samples) > 1 else math.nan
    cores = (cpu[-1] - cpu[0]) / span if len(samples) > 1 else np.full(cpu.shape[1:], math.nan)
    ws_dropped = _sum(m2, "rfidloc_ws_poses_dropped_total") - _sum(
        m0, "rfidloc_ws_poses_dropped_total"
    )
    t = TARGETS
    rows = [
        row(
            "ingest_reads_per_s",
            "reads_per_s",
            "reads/s",
            reads_in / duration,
            t["ingest_reads_per_s"],
            offered_reads_per_s=published["reads"] / elapsed,
            offered_rounds_per_s=published["rounds"] / elapsed,
            offered_payloads_per_s=sent_payloads / elapsed,
        ),
        row(
            "drop_fraction",
            "dropped_or_lost_share",
            "ratio",
            drop_fraction,  # 0 leaves the ratio undefined (None): nothing dropped
            t["drop_fraction"],
            lower_is_better=True,
            dropped_by_reason=drops,
            payloads_published=sent_payloads,
            payloads_received=payloads_rx,
            unaccounted_payloads=unaccounted,
            rounds_published=published["rounds"],
            rounds_accepted=rounds_total,
            reads_accepted_incl_drain=reads_total,
        ),
        row(
            "read_to_pose_latency_p99",
            "p99",
            "ms",
            _p(lat_ms, 99),
            t["read_to_pose_latency_p99"],
            lower_is_better=True,
            p50_ms=_p(lat_ms, 50),
            samples=len(lat_ms),
            compute_p99_ms=_p([x * 1e3 for x in probe["pose_compute_latency_s"]], 99),
        ),
        row(
            "ingest_backlog",
            "growth_per_s",
            "items/s",
            float(growth),
            None,
            max_items=float(max(backlog, default=0.0)),
            drain_after_load_s=drain_s,
            series=backlog,
        ),
        row(
            "rest_pose_latency_p99",
            "p99",
            "ms",
            _p(rest_ms, 99),
            t["rest_pose_latency_p99"],
            lower_is_better=True,
            p50_ms=_p(rest_ms, 50),
            requests=len(rest_ms),
            achieved_rate_hz=len(rest_ms) / probe["rest_elapsed_s"],
            errors=probe["rest_errors"],
        ),
        row(
            "ws_delay_p99",
            "p99",
            "ms",
            _p(ws_ms, 99),
            t["ws_delay_p99"],
            lower_is_better=True,
            p50_ms=_p(ws_ms, 50),
            clients=len(ws["poses"]),
            poses_min_per_client=poses_robot,
            poses_max_per_client=max(ws["poses"]) if ws["poses"] else 0,
            ws_poses_dropped=ws_dropped,
        ),
        row(
            "rss_peak",
            "max",
            "MiB",
            float(np.nanmax(rss)) if rss else math.nan,
            t["rss_peak"],
            lower_is_better=True,
            series=rss,
        ),
        row(
            "service_cores",
            "mean",
            "cores",
            float(np.sum(cores)),
            None,
            note="CPU seconds per second of the service's processes while the load ran",
            by_instance=cores.tolist(),
        ),
    ]
    details = {
        "duration_s": duration,
        "startup_s": startup_s,
        "published": published,
        "generators": gens,
        "samples": samples,
        "entities": N_HF_ROBOTS + N_OBJECTS + N_UHF_ROBOTS * TAGS_PER_UHF_ROBOT,
    }
    return rows, details, []


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="rfidloc bench service: worker processes")
    ap.add_argument("what", choices=["gen", "probe", "ws"])
    ap.add_argument("--role", choices=["hf", "objects", "uhf", "poses"])
    ap.add_argument("--part", type=int, default=0)
    ap.add_argument("--parts", type=int, default=1)
    ap.add_argument("--connect", required=True, help="Zenoh endpoints, comma-separated")
    ap.add_argument("--url", required=True)
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--hf-readout", choices=HF_READOUTS, default="reader")
    args = ap.parse_args(argv)
    set_scale(args.scale)
    set_hf_readout(args.hf_readout)
    if args.what == "gen":
        run_generator(args)
        return 0
    if args.what == "probe":
        result = run_probe(args)
    if args.what == "ws":
        result = run_ws(args)
    Path(args.out).write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
