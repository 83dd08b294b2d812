"""End-to-end evaluation: emulators and the service as real processes over Zenoh, measured.

``rfidloc eval SCENARIO`` starts ``rfidloc serve`` (the scenario's site, a fresh SQLite file,
a free HTTP port and Zenoh port) and ``rfidloc emulate SCENARIO`` connected to it, subscribes
to ``rfid/v1/{site}/poses/**`` and ``.../truth/**`` as a Zenoh client, and aligns every pose
with the truth at the pose's observation time ``t`` (robots: the truth sample at ``t``;
objects: the placement in force at ``t``; tags: the tag's world position in the robot frame of
the robot's true pose at ``t``).

The offline run is the same estimators, in process, on the same messages: the very streams
the emulators publish (:mod:`rfidloc.sim.world`, same seed and epoch) merged in due order and
fed to the estimation layer's feeders (:mod:`rfidloc.estimation.offline`, same seed), without
a network. The end-to-end figures should match it; a difference is what the network path
costs (lost or reordered messages, sweeps and periods closed by the idle timer). Under load
the service folds queued updates into one published estimate, so the comparison
(``comparison``) takes the offline poses at the same (entity, t) as the published ones;
``comparison_all_offline_poses`` compares with every offline pose.

Metrics (the reproductions' names): ``mean_abs_x``, ``mean_abs_y``, ``mean_pos_error``,
``std_pos_error``, ``mean_orient_error`` (robots, objects), ``mean_range_error``,
``mean_bearing_error`` (tags, Deyle Table I), over the poses the estimator reported as
converged; ``converged_share`` (share of poses whose status was converged, after the first
pose); the status rows of :mod:`rfidloc.scoring` over every pose with a truth
(``converged_in_2sigma``, ``converged_heading_in_2sigma``, ``mean_pos_error_converged``,
``mean_pos_error_not_converged``); ``read_to_pose_latency_p50/_p95/_p99``: pose
publication wall time (``t_update``) minus the wall time at which the newest read it used
was due for publication (``t``, mapped back from simulated time when ``--speed`` is not 1),
in milliseconds.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
from bisect import bisect_right
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rfidloc import wire
from rfidloc.core.angles import angle_diff
from rfidloc.scenarios.schema import Scenario, load_scenario
from rfidloc.scoring import StatusScore
from rfidloc.sim.motion import to_robot_frame, to_world_frame
from rfidloc.sim.world import Publication, stream, units

Progress = Callable[[str], None]

#: Simulated t = 0 lies this far after the emulators are started, so that every emulator
#: process is up and connected before its first message is due (a late start would show
#: up as read-to-pose latency).
EPOCH_DELAY_S = 6.0


@dataclass
class PoseRecord:
    """One received pose (what the evaluation needs of a :class:`wire.PoseMessage`)."""

    entity: str
    kind: str
    t: float
    t_update: float | None
    x: float
    y: float
    theta: float | None
    range_m: float | None
    bearing_rad: float | None
    status: str
    estimator: str = ""
    cov: tuple[float, ...] | None = None
    """The pose's 3x3 covariance, row-major, as published (in its own frame)."""


@dataclass
class Recorder:
    """Truth and poses of one run, aligned on demand."""

    truth: dict[str, list[tuple[float, float, float, float | None]]] = field(default_factory=dict)
    poses: list[PoseRecord] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    _times: dict[str, list[float]] = field(default_factory=dict, repr=False)

    def add_truth(self, msg: wire.Truth) -> None:
        """Remember one truth sample."""
        with self.lock:
            self.truth.setdefault(msg.entity_id, []).append((msg.t, msg.x, msg.y, msg.theta))

    def add_pose(self, rec: PoseRecord) -> None:
        """Remember one pose."""
        with self.lock:
            self.poses.append(rec)

    def truth_at(self, entity: str, t: float) -> tuple[float, float, float | None] | None:
        """The latest truth sample of ``entity`` at or before ``t`` (None before the first)."""
        samples = self.truth.get(entity)
        if not samples:
            return None
        ts = self._times.get(entity)
        if ts is None or len(ts) != len(samples):
            ts = self._times[entity] = [s[0] for s in samples]
        i = bisect_right(ts, t + 1e-6) - 1
        if i < 0:
            return None
        return samples[i][1], samples[i][2], samples[i][3]

    def finalise(self) -> None:
        """Sort truth by time (arrival order may interleave)."""
        with self.lock:
            for samples in self.truth.values():
                samples.sort(key=lambda s: s[0])
            self._times.clear()


def pose_record(msg: wire.PoseMessage) -> PoseRecord:
    """The fields of a pose message the evaluation keeps."""
    return PoseRecord(
        msg.entity_id,
        msg.kind,
        float(msg.t) if msg.t is not None else math.nan,
        msg.t_update,
        msg.x,
        msg.y,
        msg.theta,
        msg.range_m,
        msg.bearing_rad,
        msg.status,
        msg.estimator,
        tuple(v for row in msg.cov for v in row),
    )


# ---------------------------------------------------------------- offline library run


def merged_streams(
    scenario: Scenario, *, seed: int, epoch: float, duration_s: float
) -> Iterable[Publication]:
    """Every unit's stream merged in due order (ties keep unit order: heapq.merge is stable)."""
    streams = [
        stream(scenario, u, seed=seed, epoch=epoch, duration_s=duration_s) for u in units(scenario)
    ]
    return heapq.merge(*streams, key=lambda p: p.sim_t)


def offline_run(
    scenario: Scenario, *, seed: int, epoch: float, duration_s: float, service_seed: int
) -> Recorder:
    """The same estimators (the estimation layer's feeders, seeded alike) on the same
    messages (:func:`rfidloc.estimation.offline.run`)."""
    from rfidloc.estimation import offline

    site = scenario.site
    rec = Recorder()

    def messages() -> Iterator[offline.Message]:
        for pub in merged_streams(scenario, seed=seed, epoch=epoch, duration_s=duration_s):
            if pub.channel == "truth":
                rec.add_truth(wire.decode_truth(pub.payload))
            elif pub.channel == "odom":
                yield from wire.decode_odometry(pub.payload)
            else:
                reader = wire.parse_key(pub.key).entity
                rounds = wire.decode_reads(pub.payload, reader_id=reader)
                yield rounds if len(rounds) > 1 else rounds[0]  # an array of more is a sweep

    for out in offline.run(site, messages(), seed=service_seed):
        rec.add_pose(pose_record(out.pose_message(site.name, math.nan)))
    rec.finalise()
    return rec


# ---------------------------------------------------------------- metrics


@dataclass
class EntityErrors:
    """Aligned errors of one entity."""

    entity: str
    kind: str
    t: list[float] = field(default_factory=list)
    dx: list[float] = field(default_factory=list)
    dy: list[float] = field(default_factory=list)
    dtheta: list[float] = field(default_factory=list)
    drange: list[float] = field(default_factory=list)
    dbearing: list[float] = field(default_factory=list)
    est_xy: list[tuple[float, float]] = field(default_factory=list)
    true_xy: list[tuple[float, float]] = field(default_factory=list)
    n_poses: int = 0
    n_converged: int = 0
    latency_s: list[float] = field(default_factory=list)
    #: Every pose with a truth and a covariance, by status (:mod:`rfidloc.scoring`).
    score: StatusScore = field(default_factory=StatusScore)
    #: The position error of the entity's last pose with a truth, whatever its status (one
    #: per run; several when runs are pooled).
    final_error: list[float] = field(default_factory=list)


def _score(e: EntityErrors, p: PoseRecord, dx: float, dy: float, dtheta: float | None) -> None:
    """Add one pose to its entity's status score (poses without a covariance are not); it is
    the entity's last pose so far."""
    e.final_error[:] = [math.hypot(dx, dy)]
    if p.cov is not None:
        e.score.add(p.status, (dx, dy), np.asarray(p.cov).reshape(3, 3), dtheta)


def align(rec: Recorder, *, epoch: float, speed: float) -> dict[str, EntityErrors]:
    """Per entity: errors of the converged poses against the truth at each pose's ``t``,
    and every pose's error against its covariance (``score``)."""
    out: dict[str, EntityErrors] = {}
    for p in rec.poses:
        if not math.isfinite(p.t):
            continue
        e = out.setdefault(p.entity, EntityErrors(p.entity, p.kind))
        e.n_poses += 1
        if p.t_update is not None and math.isfinite(p.t_update):
            due_wall = epoch + (p.t - epoch) / speed
            e.latency_s.append(p.t_update - due_wall)
        converged = p.status == "converged"
        e.n_converged += converged
        if p.kind == "tag" and "/tags/" in p.entity:  # relative to a robot
            robot = p.entity.split("/tags/")[0]
            tag = rec.truth_at(p.entity, p.t)
            pose = rec.truth_at(robot, p.t)
            if tag is None or pose is None or pose[2] is None:
                continue
            rel = to_robot_frame(np.array(pose), np.array(tag[:2]))
            _score(e, p, p.x - float(rel[0]), p.y - float(rel[1]), None)
            if not converged:
                continue
            r_true = float(math.hypot(rel[0], rel[1]))
            b_true = float(math.atan2(rel[1], rel[0]))
            r_est = p.range_m if p.range_m is not None else math.hypot(p.x, p.y)
            b_est = p.bearing_rad if p.bearing_rad is not None else math.atan2(p.y, p.x)
            e.t.append(p.t)
            e.dx.append(p.x - float(rel[0]))
            e.dy.append(p.y - float(rel[1]))
            e.drange.append(r_est - r_true)
            e.dbearing.append(float(angle_diff(b_est, b_true)))
            world = to_world_frame(np.array(pose), np.array([p.x, p.y]))
            e.est_xy.append((float(world[0]), float(world[1])))
            e.true_xy.append((tag[0], tag[1]))
        else:
            truth = rec.truth_at(p.entity, p.t)
            if truth is None:
                continue
            dtheta = None
            if p.theta is not None and truth[2] is not None:
                dtheta = float(angle_diff(p.theta, truth[2]))
            _score(e, p, p.x - truth[0], p.y - truth[1], dtheta)
            if not converged:
                continue
            e.t.append(p.t)
            e.dx.append(p.x - truth[0])
            e.dy.append(p.y - truth[1])
            if p.theta is not None and truth[2] is not None:
                e.dtheta.append(float(angle_diff(p.theta, truth[2])))
            e.est_xy.append((p.x, p.y))
            e.true_xy.append((truth[0], truth[1]))
    return out


def _mean_abs(v: list[float]) -> float:
    return float(np.mean(np.abs(v))) if v else math.nan


def entity_metrics(e: EntityErrors) -> list[tuple[str, str, float]]:
    """(metric, unit, value) of one entity."""
    rows: list[tuple[str, str, float]] = []
    pos = np.hypot(np.asarray(e.dx), np.asarray(e.dy))
    rows.append(("converged_share", "1", e.n_converged / e.n_poses if e.n_poses else math.nan))
    rows.append(("n_poses", "poses", float(e.n_poses)))
    if e.kind == "tag":
        rows.append(("mean_range_error", "m", _mean_abs(e.drange)))
        rows.append(("mean_bearing_error", "deg", math.degrees(_mean_abs(e.dbearing))))
        rows.append(("mean_pos_error", "m", float(pos.mean()) if pos.size else math.nan))
    else:
        scale, unit = (1000.0, "mm") if e.kind == "robot" else (100.0, "cm")
        rows.append(("mean_abs_x", unit, scale * _mean_abs(e.dx)))
        rows.append(("mean_abs_y", unit, scale * _mean_abs(e.dy)))
        rows.append(("mean_pos_error", unit, scale * float(pos.mean()) if pos.size else math.nan))
        rows.append(("std_pos_error", unit, scale * float(pos.std()) if pos.size else math.nan))
        rows.append(("mean_orient_error", "deg", math.degrees(_mean_abs(e.dtheta))))
    scale, unit = {"robot": (1000.0, "mm"), "object": (100.0, "cm")}.get(e.kind, (1.0, "m"))
    for metric, value in e.score.rows(scale):
        rows.append((metric, "1" if metric.startswith("converged_") else unit, value))
    if e.latency_s:
        lat = 1000.0 * np.asarray(e.latency_s)
        for q in (50, 95, 99):
            rows.append((f"read_to_pose_latency_p{q}", "ms", float(np.percentile(lat, q))))
    return rows


def kind_metrics(errs: list[EntityErrors], kind: str) -> list[tuple[str, str, float]]:
    """The same metrics pooled over every entity of one kind."""
    pooled = EntityErrors(f"all {kind}s", kind)
    for e in errs:
        for name in ("t", "dx", "dy", "dtheta", "drange", "dbearing", "latency_s"):
            getattr(pooled, name).extend(getattr(e, name))
        pooled.n_poses += e.n_poses
        pooled.n_converged += e.n_converged
        pooled.score.merge(e.score)
    return [r for r in entity_metrics(pooled) if r[0] != "n_poses"]


def metric_rows(scenario: str, aligned: dict[str, EntityErrors]) -> list[dict[str, Any]]:
    """JSON rows ``{scenario, entity, kind, metric, unit, value}``: per entity, then per kind."""
    rows = []
    for name in sorted(aligned):
        e = aligned[name]
        for metric, unit, value in entity_metrics(e):
            rows.append(_row(scenario, e.entity, e.kind, metric, unit, value))
    for kind in ("robot", "object", "tag"):
        errs = [e for e in aligned.values() if e.kind == kind]
        if errs:
            for metric, unit, value in kind_metrics(errs, kind):
                rows.append(_row(scenario, f"all {kind}s", kind, metric, unit, value))
    return rows


def _row(
    scenario: str, entity: str, kind: str, metric: str, unit: str, value: float
) -> dict[str, Any]:
    return {
        "scenario": scenario,
        "entity": entity,
        "kind": kind,
        "metric": metric,
        "unit": unit,
        "value": None if not math.isfinite(value) else round(float(value), 6),
    }


# ---------------------------------------------------------------- the live run


def collect_live(
    scenario_ref: str,
    scenario: Scenario,
    *,
    duration_s: float,
    speed: float,
    seed: int,
    service_seed: int,
    workdir: Path,
    progress: Progress,
) -> tuple[Recorder, float, dict[str, Any]]:
    """Run service + emulators as processes, record poses and truth over Zenoh.

    Returns the recorder, the epoch used, and run facts (drops, message counts). A stop
    signal (Ctrl-C, SIGTERM, SIGHUP) stops the children; once the emulators had started, what
    was received so far is returned (``facts["stopped_by"]``, ``facts["simulated_s"]``),
    before that :class:`rfidloc.procs.Stopped` is raised.
    """
    from rfidloc.procs import Stopped

    raw: list[tuple[str, bytes, float]] = []
    facts: dict[str, Any] = {}
    epoch: float | None = None

    def started(at: float) -> None:
        nonlocal epoch
        epoch = at

    try:
        _run_live(
            scenario_ref,
            scenario,
            duration_s,
            speed,
            service_seed,
            seed,
            workdir,
            progress,
            raw,
            facts,
            started,
        )
    except Stopped as stopped:
        if epoch is None:
            raise
        facts["stopped_by"] = stopped.name
        facts["simulated_s"] = round(min(max(0.0, (time.time() - epoch) * speed), duration_s), 1)
    assert epoch is not None
    rec = Recorder()
    n_pose = n_truth = 0
    for key, payload, _arrival in list(raw):
        if "/truth/" in key:
            rec.add_truth(wire.decode_truth(payload))
            n_truth += 1
        else:
            rec.add_pose(pose_record(wire.decode_pose(payload)))
            n_pose += 1
    rec.finalise()
    facts.update({"poses_received": n_pose, "truth_received": n_truth})
    return rec, epoch, facts


def _run_live(
    scenario_ref: str,
    scenario: Scenario,
    duration_s: float,
    speed: float,
    service_seed: int,
    seed: int,
    workdir: Path,
    progress: Progress,
    raw: list[tuple[str, bytes, float]],
    facts: dict[str, Any],
    started: Callable[[float], None],
) -> None:
    """Service and emulators under one supervisor; received samples appended to ``raw``;
    ``started(epoch)`` once the emulators are started."""
    import httpx
    import zenoh

    from rfidloc.demo import STOP_GRACE_S, emulate_command, scenario_service
    from rfidloc.procs import ChildProcess, Supervisor
    from rfidloc.zenoh_config import client_config

    # a stop signal (Ctrl-C, SIGTERM, SIGHUP) raises Stopped here: the children are stopped
    with Supervisor() as children:
        service = scenario_service(
            scenario,
            workdir,
            seed=service_seed,
            accept_any_time=speed != 1.0,
            log=workdir / "serve.log",
            instance_prefix="eval",
        )
        children.start(service)
        service.wait_ready()
        session = zenoh.open(client_config([service.zenoh_endpoint]))
        subs: list[Any] = []
        try:
            site = scenario.site.name

            def on_sample(sample: zenoh.Sample) -> None:  # Zenoh thread: hand on only
                if sample.kind == zenoh.SampleKind.PUT:
                    raw.append((str(sample.key_expr), sample.payload.to_bytes(), time.time()))

            for key in (f"{wire.PREFIX}/{site}/poses/**", f"{wire.PREFIX}/{site}/truth/**"):
                subs.append(session.declare_subscriber(key, on_sample))
            time.sleep(0.5)
            epoch = time.time() + EPOCH_DELAY_S
            cmd = emulate_command(
                scenario_ref,
                service.zenoh_endpoint,
                speed=speed,
                duration_s=duration_s,
                seed=seed,
                epoch=epoch,
            )
            progress(f"[eval] {scenario.name}: {duration_s:g} s simulated at speed {speed:g}")
            emulators = children.start(
                ChildProcess(cmd, log=workdir / "emulate.log", grace_s=STOP_GRACE_S)
            )
            started(epoch)
            limit = EPOCH_DELAY_S + duration_s / speed + 60.0
            try:
                emulators.wait(timeout=limit)
            except subprocess.TimeoutExpired:
                progress("[eval] emulators overran; stopping them")
            facts["emulate_exit"] = emulators.poll()
            if emulators.poll() not in (None, 0):
                progress(f"[eval] rfidloc emulate failed:\n{emulators.output()[-2000:]}")
            # let the service drain what is queued (it keeps up or the latencies will show it)
            last = len(raw)
            for _ in range(50):
                time.sleep(0.2)
                if len(raw) == last:
                    break
                last = len(raw)
            try:
                m = httpx.get(f"{service.url}/metrics", timeout=5.0).text
                wanted = (
                    "rfidloc_dropped",
                    "rfidloc_payloads_received",
                    "rfidloc_rounds_received",
                    "rfidloc_estimator_updates_total",
                )
                facts["service_metrics"] = {
                    line.rsplit(" ", 1)[0]: float(line.rsplit(" ", 1)[1])
                    for line in m.splitlines()
                    if line.startswith(wanted) and not line.split("{")[0].endswith("_created")
                }
            except Exception as exc:  # metrics are a diagnostic, not the result
                facts["service_metrics"] = f"unavailable: {exc}"
        finally:
            for s in subs:
                with contextlib.suppress(Exception):
                    s.undeclare()
            with contextlib.suppress(Exception):
                session.close()


def same_times(offline: Recorder, live: Recorder) -> Recorder:
    """The offline poses at the (entity, t) of the poses the live run published.

    Under load the engine folds queued updates into one estimate, so the live run publishes
    a subset of the offline run's poses; comparing like with like takes the same subset.
    """
    wanted = {(p.entity, round(p.t, 6)) for p in live.poses}
    out = Recorder(truth=offline.truth)
    out.poses = [p for p in offline.poses if (p.entity, round(p.t, 6)) in wanted]
    return out


def compare(e2e: list[dict[str, Any]], offline: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Accuracy metrics side by side with the relative difference (e2e / offline - 1)."""
    accuracy = (
        *("mean_abs_x", "mean_abs_y", "mean_pos_error", "mean_orient_error"),
        *("mean_range_error", "mean_bearing_error", "converged_share"),
    )
    off = {(r["entity"], r["metric"]): r["value"] for r in offline}
    out = []
    for r in e2e:
        if r["metric"] not in accuracy:
            continue
        o = off.get((r["entity"], r["metric"]))
        rel = None
        if o not in (None, 0) and r["value"] is not None:
            rel = round(r["value"] / o - 1.0, 4)
        out.append(
            {
                "scenario": r["scenario"],
                "entity": r["entity"],
                "kind": r["kind"],
                "metric": r["metric"],
                "unit": r["unit"],
                "e2e": r["value"],
                "offline": o,
                "rel_diff": rel,
            }
        )
    return out


def run_eval(
    scenario_ref: str,
    *,
    duration_s: float | None = None,
    speed: float = 1.0,
    seed: int = 1,
    json_path: Path | None = None,
    plots_dir: Path | None = None,
    offline: bool = True,
    live: bool = True,
    progress: Progress = lambda _m: None,
) -> int:
    """``rfidloc eval``: the live run, the offline run, rows, comparison, plots.

    Without ``live`` only the offline run is made (at a fixed epoch, so it repeats exactly)
    and its rows are the document's rows.
    """
    scenario = load_scenario(scenario_ref)
    duration = default_duration(scenario) if duration_s is None else duration_s
    service_seed = seed
    if not live:
        return _run_offline_only(scenario, duration, seed, json_path, progress)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="rfidloc-eval-") as tmp:
        rec, epoch, facts = collect_live(
            scenario_ref,
            scenario,
            duration_s=duration,
            speed=speed,
            seed=seed,
            service_seed=service_seed,
            workdir=Path(tmp),
            progress=progress,
        )
    wall_live = time.monotonic() - t0
    stopped = facts.get("stopped_by")
    rows = metric_rows(scenario.name, align(rec, epoch=epoch, speed=speed))
    doc: dict[str, Any] = {
        "scenario": scenario.name,
        "seed": seed,
        "speed": speed,
        "duration_s": duration,
        "command": "rfidloc " + " ".join(sys.argv[1:]),
        "facts": facts | {"wall_s_live": round(wall_live, 1)},
        "rows": rows,
    }
    if stopped:  # what was received until the stop: no offline run, no plots
        doc["partial"] = True
        print(format_rows(doc))
        _write_json(doc, json_path, progress)
        progress(
            f"rfidloc eval: stopped by {stopped} after {facts['simulated_s']:g} of {duration:g} s "
            "simulated; partial results above"
        )
        return 128 + int(signal.Signals[stopped])
    off_rec = None
    if offline:
        t1 = time.monotonic()
        off_rec = offline_run(
            scenario, seed=seed, epoch=epoch, duration_s=duration, service_seed=service_seed
        )
        doc["facts"]["wall_s_offline"] = round(time.monotonic() - t1, 1)
        off_rows = metric_rows(scenario.name, align(off_rec, epoch=epoch, speed=speed))
        doc["offline_rows"] = off_rows
        matched = same_times(off_rec, rec)
        doc["offline_same_t_rows"] = metric_rows(
            scenario.name, align(matched, epoch=epoch, speed=speed)
        )
        doc["comparison"] = compare(rows, doc["offline_same_t_rows"])
        doc["comparison_all_offline_poses"] = compare(rows, off_rows)
    print(format_rows(doc))
    if plots_dir is not None:
        plots_dir.mkdir(parents=True, exist_ok=True)
        doc["plots"] = [str(p) for p in plot_run(scenario.name, rec, off_rec, epoch, plots_dir)]
    _write_json(doc, json_path, progress)
    return 0


#: ``rfidloc eval``'s simulated seconds when ``--duration`` is not given: the scenario's own,
#: at most this (the paper scenarios' full length; the demo's hour is for watching).
DEFAULT_MAX_DURATION_S = 120.0


def default_duration(scenario: Scenario) -> float:
    """Simulated seconds of an evaluation without ``--duration``."""
    return min(scenario.duration_s, DEFAULT_MAX_DURATION_S)


def _write_json(doc: dict[str, Any], json_path: Path | None, progress: Progress) -> None:
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        progress(f"wrote {json_path}")


#: The epoch of an offline-only evaluation (any fixed value: the run then repeats exactly).
OFFLINE_EPOCH = 1_700_000_000.0


def _run_offline_only(
    scenario: Scenario, duration: float, seed: int, json_path: Path | None, progress: Progress
) -> int:
    """The offline run alone: the same estimators in process, no service, no network."""
    t0 = time.monotonic()
    rec = offline_run(
        scenario, seed=seed, epoch=OFFLINE_EPOCH, duration_s=duration, service_seed=seed
    )
    doc: dict[str, Any] = {
        "scenario": scenario.name,
        "seed": seed,
        "speed": 1.0,
        "duration_s": duration,
        "command": "rfidloc " + " ".join(sys.argv[1:]),
        "facts": {"live": False, "wall_s_offline": round(time.monotonic() - t0, 1)},
        "rows": metric_rows(scenario.name, align(rec, epoch=OFFLINE_EPOCH, speed=1.0)),
    }
    print(format_rows(doc))
    _write_json(doc, json_path, progress)
    return 0


def format_rows(doc: dict[str, Any]) -> str:
    """A plain-text table of the rows (with the offline value when there is one)."""
    off = {(r["entity"], r["metric"]): r["value"] for r in doc.get("offline_same_t_rows", [])}
    lines = [f"end-to-end evaluation: {doc['scenario']} (seed {doc['seed']}, speed {doc['speed']})"]
    if doc["facts"].get("live") is False:
        lines.append(f"{'entity':<28} {'metric':<28} {'offline':>12} {'':>12}  unit")
    else:
        lines.append(f"{'entity':<28} {'metric':<28} {'e2e':>12} {'offline':>12}  unit")
        lines.append("(offline: the library run's poses at the same observation times)")
    for r in doc["rows"]:
        o = off.get((r["entity"], r["metric"]))
        v = "-" if r["value"] is None else f"{r['value']:.4g}"
        ov = "-" if o is None else f"{o:.4g}"
        lines.append(f"{r['entity']:<28} {r['metric']:<28} {v:>12} {ov:>12}  {r['unit']}")
    return "\n".join(lines)


def plot_run(
    name: str, rec: Recorder, off: Recorder | None, epoch: float, plots_dir: Path
) -> list[Path]:
    """Trajectories against truth, error over time, error CDFs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    aligned = align(rec, epoch=epoch, speed=1.0)
    off_aligned = align(off, epoch=epoch, speed=1.0) if off is not None else {}
    paths: list[Path] = []
    fig, ax = plt.subplots(figsize=(8, 7))
    robots = sorted({e.entity.split("/tags/")[0] for e in aligned.values() if e.kind == "tag"})
    for r in robots:  # the route of a tag-tracking robot, for orientation
        tr = np.asarray([s_[1:3] for s_ in rec.truth.get(r, [])]).reshape(-1, 2)
        ax.plot(tr[:, 0], tr[:, 1], "k-", lw=0.6, alpha=0.5, label=f"{r} route")
    for e in aligned.values():
        est, tru = np.asarray(e.est_xy).reshape(-1, 2), np.asarray(e.true_xy).reshape(-1, 2)
        if not est.size:
            continue
        (line,) = ax.plot(est[:, 0], est[:, 1], ".", ms=1.5, alpha=0.6, label=e.entity)
        if e.kind == "robot":
            ax.plot(tru[:, 0], tru[:, 1], "-", lw=2.5, alpha=0.35, color=line.get_color())
        else:
            ax.plot(tru[:, 0], tru[:, 1], "*", ms=12, mec="k", color=line.get_color())
    ax.set_title(f"{name}: estimates (dots) vs truth (robots: line, objects/tags: star), world")
    ax.set_aspect("equal")
    ax.legend(fontsize=7, markerscale=4, loc="best")
    fig.tight_layout()
    p = plots_dir / f"e2e_{name}_trajectories.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for e in aligned.values():
        err = np.hypot(np.asarray(e.dx), np.asarray(e.dy))
        t = np.asarray(e.t) - epoch
        axes[0].plot(t, err, lw=0.8, label=e.entity)
        axes[1].plot(np.sort(err), np.linspace(0, 1, err.size), lw=1.2, label=f"{e.entity} e2e")
        o = off_aligned.get(e.entity)
        if o is not None:
            oerr = np.sort(np.hypot(np.asarray(o.dx), np.asarray(o.dy)))
            axes[1].plot(oerr, np.linspace(0, 1, oerr.size), "--", lw=0.8, color="grey")
    axes[0].set_xlabel("simulated time (s)")
    axes[0].set_ylabel("position error (m)")
    axes[0].set_yscale("log")
    axes[0].set_title("error over time (converged poses)")
    axes[1].set_xlabel("position error (m)")
    axes[1].set_ylabel("CDF")
    axes[1].set_xscale("log")
    axes[1].set_title("error CDF: end-to-end (colour) vs offline (grey dashed)")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    p = plots_dir / f"e2e_{name}_errors.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def results_markdown(docs: list[dict[str, Any]], json_dir: str) -> str:
    """docs/results-e2e.md from ``rfidloc eval --json`` documents (one per scenario)."""
    lines = [
        "# End-to-end results: emulators -> Zenoh -> service -> poses",
        "",
        "Every figure below comes from the `rfidloc eval` runs listed with it (real processes:",
        "`rfidloc serve` and one emulator process per robot/fixed reader, Zenoh on loopback).",
        "`offline` is the in-process library run of the same estimators (the estimation",
        "layer's feeders) on the same simulated messages (same scenario, seed and epoch),",
        "taken at the same observation times as the published poses; `rel` = e2e / offline - 1.",
        f"JSON documents: `{json_dir}`. Metrics are over the poses reported converged.",
        "",
    ]
    for doc in docs:
        f = doc["facts"]
        lines += [
            f"## {doc['scenario']}",
            "",
            f"Rerun: `rfidloc eval {doc['scenario']} --duration {doc['duration_s']:g} "
            f"--seed {doc['seed']} --json {json_dir}/{doc['scenario']}.json --plots {json_dir}` "
            f"({doc['duration_s']:g} s simulated at speed {doc['speed']:g}; live wall time "
            f"{f.get('wall_s_live', '?')} s, offline {f.get('wall_s_offline', '?')} s; "
            f"poses received {f.get('poses_received')}).",
            "",
            "| entity | metric | unit | e2e | offline | rel |",
            "|---|---|---|---:|---:|---:|",
        ]
        for c in doc.get("comparison", []):
            if c["metric"] == "converged_share" and not c["entity"].startswith("all "):
                continue
            e2e = "-" if c["e2e"] is None else f"{c['e2e']:.4g}"
            off = "-" if c["offline"] is None else f"{c['offline']:.4g}"
            rel = "-" if c["rel_diff"] is None else f"{100 * c['rel_diff']:+.1f} %"
            lines.append(f"| {c['entity']} | {c['metric']} | {c['unit']} | {e2e} | {off} | {rel} |")
        lat = [
            r
            for r in doc["rows"]
            if r["entity"].startswith("all ") and r["metric"].startswith("read_to_pose")
        ]
        if lat:
            lines += ["", "| kind | read-to-pose latency p50 / p95 / p99 (ms) |", "|---|---|"]
            for kind in ("robot", "object", "tag"):
                vals = [r["value"] for r in lat if r["kind"] == kind]
                if len(vals) == 3:
                    lines.append(f"| {kind} | " + " / ".join(f"{v:.0f}" for v in vals) + " |")
        lines.append("")
    return "\n".join(lines)
