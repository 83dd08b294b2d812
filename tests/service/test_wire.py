"""Wire contract v1: decoders, drop reasons, key expressions, the order guard."""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from rfidloc import wire
from rfidloc.wire import DropReason, WireError


def _round(**over: object) -> dict[str, object]:
    doc: dict[str, object] = {
        "v": 1,
        "reader_id": "uhf0",
        "seq": 7,
        "t": 1_700_000_000.25,
        "antenna": 2,
        "tx_power_dbm": 30.0,
        "reads": [{"epc": "e200abcd", "rssi_dbm": -55.5, "count": 3}],
    }
    doc.update(over)
    return doc


def _reason(payload: bytes, **kw: object) -> DropReason:
    with pytest.raises(WireError) as info:
        wire.decode_reads(payload, **kw)  # type: ignore[arg-type]
    return info.value.reason


def test_decodes_a_round_with_llrp_fields_and_normalises_the_epc() -> None:
    (rnd,) = wire.decode_reads(json.dumps(_round()).encode())
    assert rnd.reader_id == "uhf0" and rnd.antenna == 2 and rnd.tx_power_dbm == 30.0
    assert rnd.reads[0].epc == "E200ABCD"
    assert rnd.reads[0].count == 3 and rnd.reads[0].phase_rad is None


def test_a_queued_round_keeps_what_the_estimators_use() -> None:
    doc = _round(reads=[{"epc": "e200abcd", "rssi_dbm": -61.5, "count": 2}, {"epc": "E2000001"}])
    (rnd,) = wire.decode_reads(json.dumps(doc).encode())
    queued = wire.QueuedRound.of(rnd)
    assert (queued.reader_id, queued.seq, queued.t, queued.antenna, queued.tx_power_dbm) == (
        rnd.reader_id,
        rnd.seq,
        rnd.t,
        rnd.antenna,
        rnd.tx_power_dbm,
    )
    assert queued.reads == (("E200ABCD", -61.5), ("E2000001", None))
    assert queued.count == (2, 1)
    assert queued.phase_rad is None and queued.channel_mhz is None  # no read carries them


def test_a_queued_round_keeps_phase_channel_and_count_parallel_to_its_reads() -> None:
    reads = [
        {"epc": "e200abcd", "rssi_dbm": -61.5, "phase_rad": 1.25, "channel_mhz": 915.25},
        {"epc": "E2000001", "rssi_dbm": -70.0, "channel_mhz": 902.75},
    ]
    (rnd,) = wire.decode_reads(json.dumps(_round(reads=reads)).encode())
    queued = wire.QueuedRound.of(rnd)
    assert queued.reads == (("E200ABCD", -61.5), ("E2000001", -70.0))
    assert queued.phase_rad == (1.25, None)
    assert queued.channel_mhz == (915.25, 902.75)
    assert queued.count is None  # every read seen once: the default, left out
    empty = wire.QueuedRound.of(wire.ReadRound(reader_id="r", seq=1, t=1.0, antenna=1))
    assert (empty.reads, empty.phase_rad, empty.channel_mhz, empty.count) == ((), None, None, None)


def test_a_batch_is_a_list_of_rounds_and_an_empty_round_is_valid() -> None:
    rounds = wire.decode_reads(json.dumps([_round(seq=1), _round(seq=2, reads=[])]).encode())
    assert [r.seq for r in rounds] == [1, 2]
    assert rounds[1].reads == []


def test_unknown_fields_are_ignored_for_forward_compatibility() -> None:
    (rnd,) = wire.decode_reads(json.dumps(_round(vendor_extension={"x": 1})).encode())
    assert rnd.seq == 7


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xff\xfe{}", DropReason.NOT_UTF8),
        (b'{"v": 1, "reader_id": ', DropReason.MALFORMED_JSON),
        (json.dumps(_round(v=2)).encode(), DropReason.WRONG_VERSION),
        (json.dumps(_round()).replace("-55.5", "NaN").encode(), DropReason.NON_FINITE),
        (json.dumps(_round()).replace("-55.5", "-Infinity").encode(), DropReason.NON_FINITE),
        (json.dumps(_round()).replace("-55.5", "1e999").encode(), DropReason.NON_FINITE),
        (json.dumps(_round(antenna=0)).encode(), DropReason.INVALID_FIELD),
        (json.dumps(_round(reads=[{"epc": "xyz"}])).encode(), DropReason.INVALID_FIELD),
        (
            json.dumps(_round(reads=[{"epc": "abcd", "count": 0}])).encode(),
            DropReason.INVALID_FIELD,
        ),
        (json.dumps(_round(reader_id="a/b")).encode(), DropReason.INVALID_FIELD),
        (b"[]", DropReason.INVALID_FIELD),
        (b"42", DropReason.INVALID_FIELD),
    ],
)
def test_every_bad_payload_class_has_its_drop_reason(payload: bytes, reason: DropReason) -> None:
    assert _reason(payload) == reason


def test_oversized_payloads_are_refused_before_parsing() -> None:
    payload = json.dumps(_round(reads=[{"epc": "abcd"}] * 200)).encode()
    assert _reason(payload, max_bytes=1000) == DropReason.OVERSIZED
    assert wire.decode_reads(payload, max_bytes=len(payload))


def test_reader_id_must_match_the_key() -> None:
    assert _reason(json.dumps(_round()).encode(), reader_id="other") == DropReason.KEY_MISMATCH


def test_invalid_field_detail_names_the_field() -> None:
    with pytest.raises(WireError) as info:
        wire.decode_reads(json.dumps(_round(seq=-1)).encode())
    assert "seq" in info.value.detail


def test_odometry_truth_and_pose_decoders() -> None:
    odom = wire.decode_odometry(
        b'{"v":1,"robot_id":"r1","seq":3,"t":1.0,"dx":0.1,"dy":0.0,"dtheta":0.05}'
    )
    assert odom[0].dtheta == 0.05
    truth = wire.decode_truth(b'{"v":1,"entity_id":"r1","kind":"robot","t":1,"x":1,"y":2}')
    assert truth.theta is None
    with pytest.raises(WireError) as info:
        wire.decode_truth(b'{"v":1,"entity_id":"r1","kind":"robot","t":1,"x":1,"y":NaN}')
    assert info.value.reason == DropReason.NON_FINITE


def test_keys_build_and_parse() -> None:
    assert wire.reads_key("lab", "uhf0") == "rfid/v1/lab/reads/uhf0"
    assert wire.tag_pose_key("lab", "r1", "e2ab") == "rfid/v1/lab/poses/r1/tags/E2AB"
    parsed = wire.parse_key("rfid/v1/lab/odom/r1")
    assert (parsed.site, parsed.channel, parsed.entity) == ("lab", "odom", "r1")
    parsed = wire.parse_key(wire.tag_pose_key("lab", "r1", "abcd"))
    assert parsed.channel == "poses" and parsed.rest == "tags/ABCD"
    for bad in ["rfid/v2/lab/reads/x", "rfid/v1/lab/nope/x", "rfid/v1/lab/reads/x/y", "a/b"]:
        with pytest.raises(WireError):
            wire.parse_key(bad)
    with pytest.raises(WireError):
        wire.reads_key("lab", "a*b")


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None)
@given(
    seq=st.integers(0, 2**53),
    t=finite,
    antenna=st.integers(1, 64),
    power=st.none() | st.floats(-100, 100),
    reads=st.lists(
        st.builds(
            wire.TagRead,
            epc=st.from_regex(r"[0-9A-F]{4,64}", fullmatch=True),
            rssi_dbm=st.none() | st.floats(-200, 100),
            phase_rad=st.none() | st.floats(-100, 100),
            channel_mhz=st.none() | st.floats(1, 1e5),
            count=st.integers(1, 1000),
        ),
        max_size=5,
    ),
)
def test_encode_decode_round_trip(
    seq: int, t: float, antenna: int, power: float | None, reads: list[wire.TagRead]
) -> None:
    rnd = wire.ReadRound(
        reader_id="r-1", seq=seq, t=t, antenna=antenna, tx_power_dbm=power, reads=reads
    )
    assert wire.decode_reads(wire.encode(rnd)) == [rnd]
    assert wire.decode_reads(wire.encode([rnd, rnd])) == [rnd, rnd]


@settings(max_examples=60, deadline=None)
@given(
    xy=st.tuples(finite, finite),
    theta=st.none() | finite,
    cov=st.lists(finite, min_size=9, max_size=9),
    quality=st.dictionaries(st.sampled_from(["a", "b", "n_valid"]), finite, max_size=3),
)
def test_encode_pose_is_the_same_document_as_encode(
    xy: tuple[float, float], theta: float | None, cov: list[float], quality: dict[str, float]
) -> None:
    pose = wire.PoseMessage(
        site="lab",
        entity_id="obj1",
        kind="object",
        frame="world",
        t=1.5,
        t_update=2.5,
        x=xy[0],
        y=xy[1],
        theta=theta,
        cov=[cov[0:3], cov[3:6], cov[6:9]],
        estimator="map_match",
        variant="faithful",
        status="converged",
        quality=quality,
    )
    assert json.loads(wire.encode_pose(pose)) == json.loads(wire.encode(pose))
    assert wire.decode_pose(wire.encode_pose(pose)) == pose
    for field, bad in [("x", math.nan), ("t_update", math.inf), ("quality", {"a": -math.inf})]:
        with pytest.raises(ValueError, match="NaN or infinite"):
            wire.encode_pose(pose.model_copy(update={field: bad}))
    nan_cov = [list(r) for r in pose.cov]
    nan_cov[1][2] = math.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        wire.encode_pose(pose.model_copy(update={"cov": nan_cov}))


def test_order_guard_reasons_and_restart() -> None:
    guard = wire.OrderGuard(max_age_s=10, max_future_s=1, max_seq_jump=100, restart_confirm=3)
    now = 1000.0
    guard.check("r", 5, now, now)
    for seq, t, reason in [
        (5, now, DropReason.DUPLICATE),
        (4, now, DropReason.OUT_OF_ORDER),
        (9, now - 11, DropReason.STALE),
        (9, now + 2, DropReason.FUTURE),
        (106, now, DropReason.SEQ_JUMP),
        (7, now - 6, DropReason.OUT_OF_ORDER),  # seq says newer, t says older: time wins
    ]:
        with pytest.raises(WireError) as info:
            guard.check("r", seq, t, now)
        assert info.value.reason == reason
    guard.check("r", 6, now, now)
    guard.check("other", 0, now, now)  # sources are independent
    for seq in (0, 1):  # a restarted reader starts its seq over: corroborated, not believed
        with pytest.raises(WireError):
            guard.check("r", seq, now + 1, now + 1)
    guard.check("r", 2, now + 1, now + 1)  # the third in a row confirms the restart
    assert guard.restarts == 1
    guard.check("r", 3, now + 1, now + 1)


def test_one_forged_message_costs_a_real_stream_at_most_confirm_minus_one() -> None:
    confirm = 3
    # forged seq -> real messages lost: beyond the jump bound or behind, none; inside it
    # (indistinguishable from the real stream), fewer than confirm
    for forged_seq, lost in {2**62: 0, 0: 0, 50: 2, 12: 2, 10: 1}.items():
        guard = wire.OrderGuard(max_age_s=60, max_future_s=5, restart_confirm=confirm)
        now, dropped = 1000.0, 0
        for seq in range(1, 40):
            if seq == 10:
                with contextlib.suppress(WireError):
                    guard.check("r", forged_seq, now + 4.9, now)
            try:
                guard.check("r", seq, now, now)
            except WireError:
                dropped += 1
            now += 0.1
        assert dropped == lost <= confirm - 1, forged_seq
        assert guard.last_seq("r") == 39


def test_asyncapi_document_matches_the_models() -> None:
    root = Path(__file__).resolve().parents[2]
    doc = yaml.safe_load((root / "docs" / "asyncapi.yaml").read_text())
    assert doc["asyncapi"].startswith("3.")
    schemas = doc["components"]["schemas"]
    for name, model in [
        ("ReadRound", wire.ReadRound),
        ("TagRead", wire.TagRead),
        ("Odometry", wire.Odometry),
        ("Truth", wire.Truth),
        ("Pose", wire.PoseMessage),
        ("Event", wire.EventMessage),
    ]:
        js = model.model_json_schema()
        assert set(schemas[name]["properties"]) == set(model.model_fields), name
        assert set(schemas[name].get("required", [])) == set(js.get("required", [])), name
    for channel in doc["channels"].values():
        assert channel["address"].startswith(wire.PREFIX + "/{site}/")


def test_is_batch_tells_arrays_from_single_rounds() -> None:
    one = wire.encode(wire.ReadRound(reader_id="r", seq=1, t=1.0, antenna=1))
    assert not wire.is_batch(one)
    assert wire.is_batch(b"  [" + one + b"]")
    assert wire.decode_reads(b"[" + one + b"]") == wire.decode_reads(one)


@pytest.mark.parametrize(
    ("field", "text"),
    [("x", "NaN"), ("t_update", "Infinity"), ("theta", "-Infinity"), ("t", "1e999")],
)
def test_decode_pose_refuses_non_finite_numbers_in_every_float(field: str, text: str) -> None:
    """The one-pass pydantic-core parse reads NaN and Infinity; the pose decoder still
    refuses them and names the reason, in plain fields, the covariance and the quality."""
    doc = {
        "v": 1, "site": "lab", "entity_id": "box1", "kind": "object", "frame": "world",
        "t": 1.5, "t_update": 2.5, "x": 1.0, "y": 2.0, "theta": 0.1,
        "cov": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "estimator": "map_match", "variant": "faithful", "status": "converged",
        "quality": {"match_error_db": 0.5},
    }  # fmt: skip
    assert wire.decode_pose(json.dumps(doc).encode()).x == 1.0
    text_doc = json.dumps(doc).replace(f'"{field}": {json.dumps(doc[field])}', f'"{field}": {text}')
    with pytest.raises(WireError) as info:
        wire.decode_pose(text_doc.encode())
    assert info.value.reason is DropReason.NON_FINITE
    for where in ("cov", "quality"):
        bad = (
            json.dumps(doc).replace("0.5}", "NaN}")
            if where == "quality"
            else (json.dumps(doc).replace("[0.0, 1.0, 0.0]", "[0.0, Infinity, 0.0]"))
        )
        with pytest.raises(WireError) as info:
            wire.decode_pose(bad.encode())
        assert info.value.reason is DropReason.NON_FINITE, where


def test_a_replayed_batch_is_dropped_not_taken_for_a_restart() -> None:
    """Rounds accepted before, sent again (same seq and t), never form a candidate stream:
    a replay of three or more of them is not a restart; a real restart still is."""
    guard = wire.OrderGuard(max_age_s=60, max_future_s=5, restart_confirm=3)
    now = 1000.0
    accepted = [(seq, now + 0.1 * seq) for seq in range(1, 6)]
    for seq, t in accepted:
        guard.check("r", seq, t, now + 1)
    for _ in range(2):  # the whole batch again, twice
        for seq, t in accepted:
            with pytest.raises(WireError) as info:
                guard.check("r", seq, t, now + 1)
            assert info.value.reason in ("out_of_order", "duplicate")
    assert guard.restarts == 0 and guard.last_seq("r") == 5
    for seq in (0, 1, 2):  # a restarted source: seq over, its clock moved on
        with contextlib.suppress(WireError):
            guard.check("r", seq, now + 2 + 0.1 * seq, now + 3)
    assert guard.restarts == 1 and guard.last_seq("r") == 2


def test_order_guard_takes_millisecond_timestamps_as_seq_but_not_a_forged_leap() -> None:
    """A client whose seq is its clock in ms (strictly increasing, as the contract asks)
    always continues, however long it paused; a leap far beyond its time does not."""
    guard = wire.OrderGuard(max_age_s=0, max_future_s=0)
    t = 1_800_000_000.0
    guard.check("c", int(t * 1000), t, t)
    for pause in (0.5, 16.4, 300.0):
        t += pause
        guard.check("c", int(t * 1000), t, t)  # jumps of 500 to 300,000: its own clock
    with pytest.raises(WireError) as info:
        guard.check("c", 2**62, t + 4.9, t)
    assert info.value.reason == DropReason.SEQ_JUMP and "1000/s of t" in str(info.value)


def test_a_pose_document_is_the_models_dump_and_encodes_once_to_the_same_json() -> None:
    """``Output.pose_doc`` is ``PoseMessage.model_dump(mode="json")`` without the model, and
    ``Output.pose_payload`` encodes it to the document ``encode_pose`` gives, refusing NaN
    and infinities in ``x``, ``y`` and ``t_update`` as it does (the others made finite)."""
    import numpy as np

    from rfidloc.core.types import Estimate, Status
    from rfidloc.estimation.base import Output

    cov = np.eye(3) * 0.01
    cov[2, 2] = math.inf  # published as 1e9, as the model's path does
    est = Estimate(1.25, -2.5, 0.3, cov, Status.CONVERGED, t=10.5, quality={"n": 3.0})
    nan_q = Estimate(
        1.25, -2.5, math.nan, cov, Status.CONVERGED, t=math.inf, quality={"q": math.nan}
    )
    for e in (est, nan_q):
        out = Output("obj1", "object", "world", e, "map_match", "faithful", 7)
        doc, payload = out.pose_payload("lab", 11.0)
        pose = out.pose_message("lab", 11.0)
        assert doc == out.pose_doc("lab", 11.0) == pose.model_dump(mode="json")
        assert doc["cov"][2][2] == 1e9
        assert json.loads(payload) == json.loads(wire.encode_pose(pose))
        assert wire.decode_pose(payload) == pose
    assert doc["theta"] is None and doc["t"] is None and doc["quality"] == {}
    bad_x = Estimate(math.nan, 0.0, 0.0, cov, Status.LOST)
    bad_y = Estimate(0.0, -math.inf, 0.0, cov, Status.LOST)
    for bad_est, now in [(bad_x, 11.0), (bad_y, 11.0), (est, math.inf)]:
        with pytest.raises(ValueError, match="NaN or infinite"):
            Output("o", "object", "world", bad_est, "map_match", "faithful", 7).pose_payload(
                "lab", now
            )
