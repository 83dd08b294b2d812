"""Log readers on small synthetic logs: every format, the archive and folder forms, the guess,
every drop reason, and the truth files aligned by source file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import synthetic as syn
import yaml

from rfidloc import wire
from rfidloc.logs import LogError, read_log, write_jsonl
from rfidloc.logs.tabular import SYNTHETIC_EPOCH
from rfidloc.logs.truth import object_pose, truth_messages, with_truth
from rfidloc.sites import Site


def _rounds(log):
    return [r for item in log.items for r in item.rounds()]


def test_rfid_locate_folder_is_ordered_in_time_and_converted(tmp_path: Path) -> None:
    starts = syn.rfid_locate_test(tmp_path / "Test6")
    log = read_log(tmp_path / "Test6")
    assert log.format == "rfid-locate" and log.drops.total == 0
    assert log.ignored == ["Test6/readme.md"]
    # files ordered by their first time (named out of time order), rows sorted within a run
    assert [s.name for s in log.sources] == [
        "Test6/(1,2).csv",
        "Test6/(2,1).csv",
        "Test6/(1,1).csv",
    ]
    times = [item.t for item in log.items]
    assert times == sorted(times) and len(times) == 36
    rounds = _rounds(log)
    assert [r.seq for r in rounds] == list(range(1, 37))
    first = rounds[0]
    assert first.antenna == 1 and first.reader_id == "reader"
    read = first.reads[0]
    assert read.epc == syn.EPCS[0]  # lower case in the file, upper case on the wire
    assert read.phase_rad == pytest.approx(512 * 2 * math.pi / 4096)
    assert read.channel_mhz == pytest.approx(902.75 + 0.5 * 10)  # channel index 11
    assert read.rssi_dbm == -41.0
    assert log.sources[0].t_first == pytest.approx(starts["(1,2).csv"][2], abs=1e-6)


def test_archive_and_folder_give_the_same_log(tmp_path: Path) -> None:
    syn.rfid_locate_test(tmp_path / "Test6")
    archive = syn.tar_xz(tmp_path / "Test6", tmp_path / "Test6.tar.xz")
    a, b = read_log(archive), read_log(tmp_path / "Test6")
    assert a.name == b.name == "Test6"
    assert [i.message for i in a.items] == [i.message for i in b.items]
    assert [i.source for i in a.items] == [i.source for i in b.items]
    single = read_log(tmp_path / "Test6" / "(2,1).csv")
    assert single.sources[0].name == "Test6/(2,1).csv" and single.rounds == 12


def test_distance_test_reads_bytes_literal_epcs_unix_times_and_ignores_the_reader(
    tmp_path: Path,
) -> None:
    syn.rfid_locate_distances(tmp_path / "Test12")
    log = read_log(tmp_path / "Test12")
    assert log.format == "rfid-locate"
    rounds = _rounds(log)
    assert {r.reads[0].epc for r in rounds} == {syn.EPCS[1]}
    assert {r.reader_id for r in rounds} == {"reader"}
    assert rounds[0].t == pytest.approx(1_760_000_050.0)
    assert rounds[1].reads[0].channel_mhz == pytest.approx(903.25)
    forced = read_log(tmp_path / "Test12", reader_id="r420")
    assert {r.reader_id for r in _rounds(forced)} == {"r420"}


def test_adarf_synthesises_times_and_odometry_from_the_track_position(tmp_path: Path) -> None:
    syn.adarf_experiment(tmp_path / "exp1", apertures=3, rows=6)
    log = read_log(tmp_path / "exp1")
    assert log.format == "adarf" and log.drops.total == 0
    odom = [i.message for i in log.items if i.channel == "odom"]
    assert [o.robot_id for o in odom] == ["track"] * 3
    assert [o.dx for o in odom] == pytest.approx([0.02, 0.02, 0.02])  # from x = 0
    assert [o.t for o in odom] == [SYNTHETIC_EPOCH + k for k in range(3)]  # dwell 1 s
    # each aperture's odometry comes before its rounds, which keep file order inside it
    assert [i.channel for i in log.items[:7]] == ["odom"] + ["reads"] * 6
    rounds = _rounds(log)
    assert all(SYNTHETIC_EPOCH + 1 < r.t < SYNTHETIC_EPOCH + 2 for r in rounds[6:12])
    assert rounds[0].reads[0].channel_mhz == pytest.approx(920.625)
    assert all(0 <= r.reads[0].phase_rad < 2 * math.pi for r in rounds)


def test_sllurp_log_csv(tmp_path: Path) -> None:
    log = read_log(syn.sllurp_log(tmp_path / "run" / "log.csv"))
    assert log.format == "sllurp-csv"
    rounds = _rounds(log)
    assert {r.reader_id for r in rounds} == {"192.0.2.7:5084"}
    assert [r.antenna for r in rounds] == [1, 2, 1, 2, 1]
    assert rounds[0].reads[0].epc == syn.EPCS[2] and rounds[0].reads[0].rssi_dbm == -60.0


def test_speedway_connect_json_counts_heartbeats(tmp_path: Path) -> None:
    log = read_log(syn.speedway_connect(tmp_path / "sc" / "out.json"))
    assert log.format == "speedway-connect"
    rounds = _rounds(log)
    assert [r.reads[0].epc for r in rounds] == [syn.EPCS[1], syn.EPCS[0], syn.EPCS[2]]
    assert rounds[2].reader_id == "SpeedwayR-1" and rounds[2].t == pytest.approx(1749860155.0)
    assert rounds[0].t == pytest.approx(1749860154.25)
    assert log.drops.counts == {"not_a_tag_report": 1}


def test_impinj_iot_converts_units(tmp_path: Path) -> None:
    log = read_log(syn.impinj_iot(tmp_path / "iot" / "events.jsonl"))
    assert log.format == "impinj-iot"
    a, b = _rounds(log)
    assert a.reader_id == "impinj-1" and a.tx_power_dbm == pytest.approx(30.0)
    assert a.reads[0].rssi_dbm == pytest.approx(-56.5)
    assert a.reads[0].channel_mhz == pytest.approx(915.25)
    assert a.reads[0].phase_rad == pytest.approx(math.pi / 2)
    assert a.t == pytest.approx(1749859200.75)  # lastSeenTime wins over the event time
    assert b.reads[0].epc == syn.EPCS[1] and b.reads[0].phase_rad == pytest.approx(math.pi / 2)
    assert log.drops.counts == {"not_a_tag_report": 1}


def test_jsonl_round_trip_keeps_batches_seq_and_sources(tmp_path: Path) -> None:
    syn.rfid_locate_test(tmp_path / "Test6")
    log = read_log(tmp_path / "Test6")
    sweep = tuple(
        wire.ReadRound(reader_id="u", seq=s, t=2e9 + s, antenna=s, tx_power_dbm=20.0)
        for s in (1, 2)
    )
    items = [*log.items, type(log.items[0])(sweep, "Test6/extra")]
    path = tmp_path / "rec.jsonl"
    write_jsonl(path, items, site="lab")
    back = read_log(path)
    assert back.format == "jsonl" and back.drops.total == 0
    assert [i.message for i in back.items] == [i.message for i in items]
    assert [i.source for i in back.items] == [i.source for i in items]
    assert isinstance(back.items[-1].message, tuple)


def test_jsonl_drops_each_bad_line_by_reason(tmp_path: Path) -> None:
    good = wire.encode(wire.ReadRound(reader_id="r", seq=1, t=1.7e9, antenna=1)).decode()
    lines = [
        '{"channel": "meta", "format": "rfidloc-jsonl"}',
        f'{{"channel": "reads", "message": {good}}}',
        '{"channel": "reads", "message": ',
        '{"channel": "reads", "message": {"v": 1, "reader_id": "r", "seq": 2, "t": NaN, '
        '"antenna": 1}}',
        good.replace('"v":1', '"v":2').join(['{"channel": "reads", "message": ', "}"]),
        '{"channel": "reads", "message": {"v": 1, "reader_id": "r", "seq": 3, "t": 1, '
        '"antenna": 0}}',
        f'{{"channel": "poses", "message": {good}}}',
    ]
    path = tmp_path / "bad.jsonl"
    path.write_bytes(("\n".join(lines) + "\n").encode() + b'{"channel": "\xff"}\n')
    log = read_log(path)
    assert log.rounds == 1
    assert log.drops.counts == {
        "malformed_json": 1,
        "non_finite": 1,
        "wrong_version": 1,
        "invalid_field": 1,
        "unknown_channel": 1,
        "not_utf8": 1,
    }
    assert "bad.jsonl line 3" in log.drops.examples["malformed_json"][0]


def test_each_malformed_row_reason_is_counted_with_its_line(tmp_path: Path) -> None:
    head = "timestamp,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency\n"
    rows = [
        "2025-01-01T00:00:01,1,-50,abcd1234,100,1,0",  # good
        "2025-01-01T00:00:02,1,-50,abcd1234,100,1",  # a field short
        "2025-01-01T00:00:03,x,-50,abcd1234,100,1,0",  # antenna not a number
        "yesterday,1,-50,abcd1234,100,1,0",  # not a time
        "2025-01-01T00:00:05,1,-50,,100,1,0",  # no EPC
        "2025-01-01T00:00:06,1,-50,xyz!,100,1,0",  # EPC not hex
        "2025-01-01T00:00:07,0,-50,abcd1234,100,1,0",  # antenna 0
        "2025-01-01T00:00:08,1,nan,abcd1234,100,1,0",  # not finite
        "2025-01-01T00:00:09,1,-50,abcd1234,100,99,0",  # channel outside the hop table
    ]
    syn.write(tmp_path / "T" / "a.csv", head + "\n".join(rows) + "\n")
    log = read_log(tmp_path / "T")
    assert log.rounds == 1 and log.rows == len(rows)
    assert log.drops.counts == {"malformed_row": 4, "invalid_field": 3, "non_finite": 1}
    assert any("T/a.csv line 3" in e for e in log.drops.examples["malformed_row"])


def test_the_guess_and_its_errors(tmp_path: Path) -> None:
    syn.write(tmp_path / "x" / "a.csv", "when,what\n1,2\n")
    with pytest.raises(LogError, match=r"cannot guess the CSV format .*--format"):
        read_log(tmp_path / "x")
    syn.write(tmp_path / "y" / "a.bin", "data")
    with pytest.raises(LogError, match="no data file"):
        read_log(tmp_path / "y")
    syn.write(tmp_path / "z" / "a.json", '{"hello": 1}\n')
    with pytest.raises(LogError, match="cannot guess the JSON format"):
        read_log(tmp_path / "z")
    with pytest.raises(LogError, match="format 'nope'"):
        read_log(tmp_path / "z", "nope")
    syn.write(tmp_path / "w" / "a.csv", "t,epc,rssi_dbm\n1.7e9,abcd,-60\n")
    generic = read_log(tmp_path / "w")
    assert generic.format == "csv" and _rounds(generic)[0].reads[0].rssi_dbm == -60.0
    with pytest.raises(LogError, match=r"column 'timestamp' \(time\) is not in the header"):
        read_log(tmp_path / "w", "sllurp-csv")


def test_a_csv_format_written_in_yaml_overrides_a_preset(tmp_path: Path) -> None:
    syn.write(
        tmp_path / "l" / "a.csv",
        "when;tag;power;deg;khz\n1000;abcd01;-5000;90;902750\n2000;abcd02;-5100;180;903250\n",
    )
    fmt = {
        "name": "mine",
        "delimiter": ";",
        "columns": {
            "epc": "tag",
            "time": "when",
            "rssi": "power",
            "phase": "deg",
            "frequency": "khz",
        },
        "time_unit": "unix_ms",
        "rssi_unit": "cdbm",
        "phase_unit": "deg",
        "frequency_unit": "khz",
        "reader_id": "mine",
        "antenna": 2,
    }
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(fmt))
    log = read_log(tmp_path / "l", str(tmp_path / "mine.yaml"))
    r = _rounds(log)[1]
    assert (r.reader_id, r.antenna, r.t) == ("mine", 2, 2.0)
    assert r.reads[0].rssi_dbm == -51.0 and r.reads[0].phase_rad == pytest.approx(math.pi)
    assert r.reads[0].channel_mhz == pytest.approx(903.25)
    (tmp_path / "over.yaml").write_text(yaml.safe_dump({"preset": "rfid-locate", "dwell": 1}))
    with pytest.raises(LogError, match=r"over\.yaml"):
        read_log(tmp_path / "l", str(tmp_path / "over.yaml"))


# ---------------------------------------------------------------- truth


def test_rfid_locate_truth_aligns_each_file_with_its_position(tmp_path: Path) -> None:
    starts = syn.rfid_locate_test(tmp_path / "Test6")
    doc = {
        "tests": {
            "Test6": {
                "tag": {"epc": syn.EPCS[0]},
                "files": [{"file": n, "x": x, "y": y} for n, (x, y, _) in starts.items()],
            }
        }
    }
    log = read_log(tmp_path / "Test6")
    truths = truth_messages(doc, log)
    assert truths.missing == []
    by_t = {round(i.t, 3): (i.message.x, i.message.y) for i in truths.items}
    assert by_t == {round(t, 3): (x, y) for x, y, t in starts.values()}
    assert {i.message.entity_id for i in truths.items} == {syn.EPCS[0]}
    # a JSON-lines copy of the log keeps the sources, hence the same truth epochs
    write_jsonl(tmp_path / "copy.jsonl", log.items)
    copy = truth_messages(doc, read_log(tmp_path / "copy.jsonl"))
    assert [i.message for i in copy.items] == [i.message for i in truths.items]
    merged = with_truth(log, truths)
    assert merged[0].channel == "truth" and len(merged) == len(log.items) + 3
    # every round's latest truth is the one of its own file
    current = {}
    for item in merged:
        if item.channel == "truth":
            current = {"source": item.source}
        else:
            assert item.source == current["source"]


def test_distance_truth_lies_along_the_site_antenna_boresight(tmp_path: Path) -> None:
    syn.rfid_locate_distances(tmp_path / "Test12")
    log = read_log(tmp_path / "Test12")
    doc = {
        "tests": {
            "Test12": {
                "tag": {"epc": syn.EPCS[1]},
                "antenna": {"port": 1},
                "files": [
                    {"file": "1ft.csv", "distance_m": 0.3048},
                    {"file": "2ft.csv", "distance_m": 0.6096},
                ],
            }
        }
    }
    site = Site.model_validate(
        {
            "name": "ceiling",
            "readers": [
                {
                    "id": "reader",
                    "antennas": [{"port": 1, "pose": {"x": 1.0, "y": 2.0, "theta": math.pi / 2}}],
                }
            ],
        }
    )
    pos = [(i.message.x, i.message.y) for i in truth_messages(doc, log, site).items]
    assert pos == [pytest.approx((1.0, 2.3048)), pytest.approx((1.0, 2.6096))]
    plain = [(i.message.x, i.message.y) for i in truth_messages(doc, log).items]
    assert plain == [pytest.approx((0.3048, 0.0)), pytest.approx((0.6096, 0.0))]


def test_adarf_truth_gives_the_robot_per_aperture_the_tags_and_the_site_object(
    tmp_path: Path,
) -> None:
    syn.adarf_experiment(tmp_path / "exp1", apertures=3)
    archive = syn.tar_xz(tmp_path / "exp1", tmp_path / "exp1.tar.xz")
    log = read_log(archive)
    site = Site.model_validate(
        {
            "name": "adarf",
            "readers": [
                {"id": "reader", "robot": "cart", "antennas": [{"port": 1}]},
                {"id": "fixed", "antennas": [{"port": 1}]},
            ],
            "robots": [{"id": "cart", "estimators": [{"kind": "uhf_tag_pf"}]}],
            "objects": [
                {
                    "id": "line",
                    "observed_by": {"reader": "fixed", "antenna": 1},
                    "tags": [{"epc": e, "x": 0.2 * i, "y": 0.0} for i, e in enumerate(syn.EPCS)],
                }
            ],
        }
    )
    truths = truth_messages(syn.adarf_truth("exp1"), log, site)
    by_entity: dict[str, list] = {}
    for item in truths.items:
        by_entity.setdefault(item.message.entity_id, []).append(item.message)
    robot = by_entity["cart"]
    assert [(m.x, m.theta) for m in robot] == [
        (pytest.approx(0.02 * (k + 1)), 0.0) for k in range(3)
    ]
    assert [m.t for m in robot] == [s.t_first for s in log.sources]
    assert {f"cart/tags/{e}" for e in syn.EPCS} <= set(by_entity) and set(syn.EPCS) <= set(
        by_entity
    )
    (line,) = by_entity["line"]
    assert (line.x, line.y, line.theta) == (
        pytest.approx(0.1),
        pytest.approx(0.5),
        pytest.approx(0.0),
    )


def test_object_pose_recovers_a_rotation_and_shift() -> None:
    frame = [(0.0, 0.0), (0.3, 0.0), (0.0, 0.2)]
    c, s = math.cos(0.7), math.sin(0.7)
    world = [(1.0 + c * x - s * y, -2.0 + s * x + c * y) for x, y in frame]
    assert object_pose(frame, world) == pytest.approx((1.0, -2.0, 0.7))


def test_generic_truth_by_file_time_and_start(tmp_path: Path) -> None:
    syn.rfid_locate_test(tmp_path / "Test6")
    log = read_log(tmp_path / "Test6")
    doc = {
        "truth": [
            {"entity": "a", "kind": "tag", "x": 1, "y": 2, "file": "(2,1).csv"},
            {"entity": "b", "kind": "robot", "x": 0, "y": 0, "theta": 1.0, "t": 123.0},
            {"entity": "c", "kind": "object", "x": 3, "y": 4, "theta": 0.0},
            {"entity": "d", "kind": "tag", "x": 0, "y": 0, "file": "(9,9).csv"},
        ]
    }
    truths = truth_messages(doc, log)
    t = {i.message.entity_id: i.t for i in truths.items}
    spans = {s.name: s.t_first for s in log.sources}
    assert t == {"a": spans["Test6/(2,1).csv"], "b": 123.0, "c": log.items[0].t}
    assert truths.missing == ["(9,9).csv"]
    with pytest.raises(LogError, match=r"truth: truth\.0\.kind"):
        truth_messages({"truth": [{"entity": "a", "kind": "car", "x": 1, "y": 2}]}, log)


def test_a_truth_file_of_no_known_layout_is_refused(tmp_path: Path) -> None:
    from rfidloc.logs.truth import load_truth

    (tmp_path / "t.json").write_text(json.dumps({"positions": []}))
    with pytest.raises(LogError, match="none of the layouts"):
        load_truth(tmp_path / "t.json")
