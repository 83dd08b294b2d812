"""``rfidloc replay`` live against a real service on loopback, and offline: the same poses;
``rfidloc record`` of the replayed stream gives the log back (synthetic logs)."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest
from service_support import WRITE_TOKEN, Server

from rfidloc import wire
from rfidloc.logs import LogItem, read_log, write_jsonl
from rfidloc.logs.truth import truth_messages, with_truth
from rfidloc.replay import (
    LiveTarget,
    aligned_errors,
    compare_poses,
    plan_payloads,
    record,
    replay_live,
    replay_offline,
    run_replay,
    score,
)
from rfidloc.sites import Site

EPCS = ["B0B0001", "B0B0002", "B0B0003"]
TAG = "E2001234"
T0 = 1_700_000_000.0


def _site() -> Site:
    return Site.model_validate(
        {
            "v": 1,
            "name": "replaylab",
            "readers": [
                {"id": "fix0", "antennas": [{"port": 1, "pose": {"z": 1.0}}]},
                {
                    "id": "uhf0",
                    "robot": "r1",
                    "power_levels_dbm": [15.0, 30.0],
                    "antennas": [
                        {"port": 1, "pose": {"z": 1.0}},
                        {"port": 2, "pose": {"theta": 3.14159, "z": 1.0}},
                    ],
                },
            ],
            "robots": [
                {
                    "id": "r1",
                    "estimators": [
                        {
                            "kind": "uhf_tag_pf",
                            "params": {"particles": {"min_particles": 200, "max_particles": 200}},
                        }
                    ],
                }
            ],
            "objects": [
                {
                    "id": "box",
                    "tags": [
                        {"epc": EPCS[0], "x": 0.0, "y": 0.0},
                        {"epc": EPCS[1], "x": 0.8, "y": 0.0},
                        {"epc": EPCS[2], "x": 0.0, "y": 0.8},
                    ],
                    "observed_by": {"reader": "fix0", "antenna": 1},
                    "path_loss": {"p_r_d0_dbm": -40.0, "d0_m": 1.0, "q": 2.0},
                    "estimator": {"kind": "map_match", "params": {"q_levels": 24}},
                }
            ],
        }
    )


def _log(path: Path, n: int = 60) -> Path:
    """A made-up log: the box's tags read by fix0 (RSSI falling with distance), the robot's
    sweeps of one tag with odometry between them, a few rounds of a reader the site lacks,
    and truth for the box and the tag."""
    rng = np.random.default_rng(5)
    box = (1.5, 0.5)
    items: list[LogItem] = [
        LogItem(
            wire.Truth(entity_id="box", kind="object", t=T0, x=box[0], y=box[1], theta=0.0), "log/a"
        ),
        LogItem(wire.Truth(entity_id="r1/tags/" + TAG, kind="tag", t=T0, x=2.0, y=0.0), "log/a"),
        LogItem(wire.Truth(entity_id="r1", kind="robot", t=T0, x=0.0, y=0.0, theta=0.0), "log/a"),
    ]
    seq = {"fix0": 0, "uhf0": 0, "ghost": 0, "odom": 0}
    for k in range(n):
        t = T0 + 0.1 * (k + 1)
        reads = []
        for epc, (ox, oy) in zip(EPCS, [(0, 0), (0.8, 0), (0, 0.8)], strict=True):
            d = math.hypot(box[0] + ox, box[1] + oy)
            rssi = -40.0 - 20.0 * math.log10(d) + float(rng.normal(0, 1.0))
            reads.append(wire.TagRead(epc=epc, rssi_dbm=round(rssi * 2) / 2, count=2))
        seq["fix0"] += 1
        items.append(
            LogItem(
                wire.ReadRound(reader_id="fix0", seq=seq["fix0"], t=t, antenna=1, reads=reads),
                "log/a",
            )
        )
        for ant in (1, 2):
            for power in (15.0, 30.0):
                seq["uhf0"] += 1
                seen = ant == 1 and (power == 30.0 or k % 3 == 0)
                rnd = wire.ReadRound(
                    reader_id="uhf0",
                    seq=seq["uhf0"],
                    t=t + 0.01 * ant,
                    antenna=ant,
                    tx_power_dbm=power,
                    reads=[wire.TagRead(epc=TAG, rssi_dbm=-60.0, phase_rad=1.0)] if seen else [],
                )
                items.append(LogItem(rnd, "log/a"))
        if k < n - 1:  # the log ends with a sweep
            seq["odom"] += 1
            odom = wire.Odometry(
                robot_id="r1", seq=seq["odom"], t=t + 0.05, dx=0.02, dy=0.0, dtheta=0.0
            )
            items.append(LogItem(odom, "log/a"))
        if k % 20 == 0:
            seq["ghost"] += 1
            items.append(
                LogItem(
                    wire.ReadRound(reader_id="ghost", seq=seq["ghost"], t=t + 0.06, antenna=1),
                    "log/a",
                )
            )
    write_jsonl(path, items, site="replaylab")
    return path


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _log(tmp_path_factory.mktemp("replay") / "lab.jsonl")


def _target(server: Server) -> LiveTarget:
    return LiveTarget(url=server.url, token=WRITE_TOKEN, connect=[server.zenoh_endpoint])


def test_live_fast_replay_applies_every_round_and_gives_the_offline_poses(
    server: Server, synthetic_log: Path
) -> None:
    site = _site()
    log = read_log(synthetic_log)
    payloads = plan_payloads(log.items, site)
    live, facts = replay_live(site, payloads, _target(server), speed=None)
    offline, offline_drops = replay_offline(site, payloads, seed=0)
    assert offline_drops == {"unknown_reader": 3}
    service = facts["service"]
    rounds = log.rounds
    ghost = sum(1 for r in (r for i in log.items for r in i.rounds()) if r.reader_id == "ghost")
    # every round applied, at any speed: the only drops are the reader the site lacks
    assert service["rounds_accepted"] == rounds - ghost
    assert service["odometry_accepted"] == 59
    assert service["dropped"] == {
        'rfidloc_dropped_total{channel="reads",reason="unknown_reader"}': float(ghost)
    }
    assert facts["poses_received"] == facts["poses_published"] > 0
    # a replay site publishes every update (none folded): the offline poses, in order
    check = compare_poses(live, offline)
    assert check["same"], check
    assert check["poses_live"] == check["poses_offline"] == check["pairs"] == len(offline.poses)
    assert {p.estimator for p in live.poses} == {"map_match", "uhf_tag_pf"}
    last_live = {p.entity: p for p in live.poses}
    last_offline = {p.entity: p for p in offline.poses}
    for entity, p in last_live.items():
        o = last_offline[entity]
        assert (p.t, p.x, p.y, p.theta, p.status, p.cov) == (
            o.t,
            o.x,
            o.y,
            o.theta,
            o.status,
            o.cov,
        )


def test_record_of_a_live_replay_gives_the_log_back(
    server: Server, synthetic_log: Path, tmp_path: Path
) -> None:
    site = _site()
    log = read_log(synthetic_log)
    truths = truth_messages(
        {"truth": [{"entity": "box", "kind": "object", "x": 1.5, "y": 0.5, "theta": 0.0}]}, log
    )
    payloads = plan_payloads(with_truth(log, truths), site)
    stop, ready = threading.Event(), threading.Event()
    out = tmp_path / "rec.jsonl"
    summary: dict = {}
    th = threading.Thread(
        target=lambda: summary.update(
            record("replaylab", out, connect=[server.zenoh_endpoint], stop=stop, ready=ready)
        )
    )
    th.start()
    try:
        assert ready.wait(20)
        _, facts = replay_live(site, payloads, _target(server), speed=None)
    finally:
        stop.set()
        th.join(30)
    back = read_log(out)
    assert summary["dropped"] == {} and back.drops.total == 0
    shift = facts["time_shift_s"]

    def key(message: object, shift: float) -> str:
        """A payload's messages as JSON, times moved back by ``shift``, no clock offset."""
        msgs = message if isinstance(message, tuple) else (message,)
        back = []
        for m in msgs:
            update: dict[str, object] = {"t": m.t - shift}
            if not isinstance(m, wire.Truth):
                update["clock_offset_s"] = None
            back.append(m.model_copy(update=update).model_dump())
        return json.dumps(back)

    sent = sorted(key(p.message, 0.0) for p in payloads)
    got = sorted(key(i.message, shift) for i in back.items)
    assert got == sent  # batches, seqs, times, reads and truth, as published


def test_offline_replay_scores_against_the_truth(synthetic_log: Path, tmp_path: Path) -> None:
    site_path = tmp_path / "site.yaml"
    site_path.write_text(json.dumps(_site().model_dump(mode="json")))
    truth = tmp_path / "truth.json"
    truth.write_text(
        json.dumps(
            {
                "truth": [
                    {"entity": "box", "kind": "object", "x": 1.5, "y": 0.5, "theta": 0.0},
                    {"entity": "r1", "kind": "robot", "x": 0.0, "y": 0.0, "theta": 0.0},
                    {"entity": f"r1/tags/{TAG}", "kind": "tag", "x": 2.0, "y": 0.0},
                ]
            }
        )
    )
    doc = run_replay(
        [synthetic_log], site_path, truth_path=truth, offline=True, json_path=tmp_path / "out.json"
    )
    rows = {(r["entity"], r["kind"], r["metric"]): r for r in doc["rows"]}
    assert set(rows) >= {
        ("*", "map_match", m)
        for m in (
            "mean_pos_error",
            "median_pos_error",
            "mean_orient_error",
            "converged_share",
            "converged_in_2sigma",
        )
    }
    assert ("*", "*", "mean_pos_error") in rows and rows[("*", "map_match", "n_poses")]["value"] > 0
    assert all(r["unit"] == "m" for r in doc["rows"] if r["metric"].endswith("pos_error"))
    facts = doc["logs"][0]
    assert facts["site"]["rounds_unknown_reader"] == 3 and facts["log"]["dropped"]["counts"] == {}
    assert json.loads((tmp_path / "out.json").read_text())["rows"] == doc["rows"]


def test_score_counts_converged_poses_inside_their_two_sigma_ellipse() -> None:
    from rfidloc.evaluate import PoseRecord, Recorder

    rec = Recorder()
    rec.add_truth(wire.Truth(entity_id="o", kind="object", t=0.0, x=0.0, y=0.0, theta=0.0))
    for i, (x, var) in enumerate([(0.1, 0.01), (0.5, 0.01), (0.5, 1.0), (0.0, 0.01)]):
        status = "converged" if i < 3 else "initialising"
        rec.add_pose(
            PoseRecord(
                "o",
                "object",
                float(i + 1),
                None,
                x,
                0.0,
                0.2,
                None,
                None,
                status,
                "map_match",
                (var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 0.04),  # row-major x, y, theta
            )
        )
    rec.finalise()
    rows = {r["metric"]: r["value"] for r in score("s", *aligned_errors(rec)) if r["entity"] == "o"}
    # errors 0.1 (1 sigma), 0.5 (5 sigma), 0.5 (0.5 sigma): two of three inside 2 sigma
    assert rows["converged_in_2sigma"] == pytest.approx(2 / 3)
    assert rows["converged_share"] == pytest.approx(3 / 4)
    assert rows["median_pos_error"] == pytest.approx(0.5)
    assert rows["median_final_pos_error"] == pytest.approx(0.0)  # the last pose, not converged
    # every pose whatever its status: errors 0.1, 0.5, 0.5, 0.0
    assert rows["mean_pos_error_all"] == pytest.approx(0.275)
    assert rows["median_pos_error_all"] == pytest.approx(0.3)
    assert rows["mean_orient_error"] == pytest.approx(math.degrees(0.2))


def test_a_paced_replay_is_neither_stale_nor_future(server: Server, synthetic_log: Path) -> None:
    site = _site()
    log = read_log(synthetic_log)
    _, facts = replay_live(site, plan_payloads(log.items, site), _target(server), speed=20.0)
    service = facts["service"]
    assert facts["speed"] == 20.0
    assert service["rounds_accepted"] == log.rounds - 3  # the 3 rounds of the unknown reader
    assert set(service["dropped"]) == {
        'rfidloc_dropped_total{channel="reads",reason="unknown_reader"}'
    }


def test_other_experiments_of_the_shared_layouts_replay_live_as_offline(
    server: Server, tmp_path: Path
) -> None:
    """Made-up experiments of the two datasets' layouts (tests/logs/synthetic.py: a 3 x 3
    grid with one antenna silent, six apertures with a tag never read and a stray file)
    with the example sites as shipped: live ``--fast`` gives the offline poses."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "logs"))
    import synthetic as syn

    root = Path(__file__).resolve().parents[2] / "examples" / "sites"
    grid = tmp_path / "TestG"
    tests = {
        "TestG": syn.locate_like(
            grid, [(x, y) for x in (2, 3, 5) for y in (2, 4, 5)], ports=(1, 3, 4), unix=True
        )
    }
    (tmp_path / "g.json").write_text(json.dumps({"tests": tests}))
    track = tmp_path / "181299-01-50-8"
    exps = {track.name: syn.adarf_like(track, apertures=6, unread=(syn.ADARF_EPCS[0],))}
    (track / "7.csv").write_bytes(b"")
    (tmp_path / "a.json").write_text(json.dumps({"experiments": exps}))
    for log, site, truth in ((grid, "rfid-locate", "g"), (track, "adarf", "a")):
        doc = run_replay(
            [log],
            root / f"{site}.yaml",
            truth_path=tmp_path / f"{truth}.json",
            speed=None,
            target=_target(server),
            compare=True,
        )
        (facts,) = doc["logs"]
        check = facts["run"]["offline_check"]
        assert check["same"] and check["poses_live"] > 0, check
        assert facts["run"]["service"]["rounds_accepted"] == facts["log"]["rounds"]
        assert doc["rows"]
