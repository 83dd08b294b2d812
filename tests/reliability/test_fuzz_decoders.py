"""Property-based fuzzing of every Zenoh payload decoder in :mod:`rfidloc.wire`.

A decoder either returns messages that satisfy the contract (finite numbers, valid ids,
upper-case hex EPCs, v1) or raises :class:`WireError` with a drop reason; nothing else.
"""

from __future__ import annotations

import json
import re
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rfidloc import wire
from rfidloc.reliability.fuzz import fuzzed_payloads, is_finite_tree, json_values

MAX = 20_000
FUZZ = settings(max_examples=250, deadline=None, suppress_health_check=list(HealthCheck))
ID = re.compile(wire.ID_PATTERN)
EPC = re.compile(r"^[0-9A-F]{4,64}$")


def _decode_any(decoder: Any, payload: bytes, **kw: Any) -> Any:
    try:
        return decoder(payload, max_bytes=MAX, **kw)
    except wire.WireError as exc:
        assert isinstance(exc.reason, wire.DropReason)
        return exc


@FUZZ
@given(fuzzed_payloads(MAX))
def test_reads_and_odometry_decoders_return_valid_messages_or_a_reason(f: Any) -> None:
    parsed = wire.parse_key(f.key)
    if f.channel == "reads":
        out = _decode_any(wire.decode_reads, f.payload, reader_id=parsed.entity)
        if not isinstance(out, wire.WireError):
            assert out, "an empty batch must be refused"
            for rnd in out:
                assert rnd.v == 1 and rnd.reader_id == parsed.entity and rnd.seq >= 0
                assert rnd.antenna >= 1 and ID.match(rnd.reader_id)
                assert all(EPC.match(r.epc) and r.count >= 1 for r in rnd.reads)
                assert is_finite_tree(rnd.model_dump())
                # what we accept we can re-encode, and it decodes to the same round
                assert wire.decode_reads(wire.encode(rnd))[0] == rnd
    else:
        out = _decode_any(wire.decode_odometry, f.payload, robot_id=parsed.entity)
        if not isinstance(out, wire.WireError):
            assert all(m.robot_id == parsed.entity and is_finite_tree(m.model_dump()) for m in out)
    if len(f.payload) > MAX:
        assert isinstance(out, wire.WireError) and out.reason == wire.DropReason.OVERSIZED


@FUZZ
@given(st.one_of(st.binary(max_size=300), json_values.map(lambda v: json.dumps(v).encode())))
def test_truth_pose_and_json_decoders_never_raise_anything_else(payload: bytes) -> None:
    for decoder in (wire.decode_truth, wire.decode_pose, wire.parse_json):
        out = _decode_any(decoder, payload)
        if not isinstance(out, wire.WireError):
            assert is_finite_tree(out if decoder is wire.parse_json else out.model_dump())


@FUZZ
@given(st.text(max_size=120))
def test_key_parser_refuses_anything_but_v1_keys(key: str) -> None:
    try:
        parsed = wire.parse_key(key)
    except wire.WireError as exc:
        assert exc.reason == wire.DropReason.BAD_KEY
        return
    assert key.startswith("rfid/v1/") and ID.match(parsed.site) and ID.match(parsed.entity)


@FUZZ
@given(
    st.lists(st.tuples(st.sampled_from("ab"), st.integers(0, 30), st.floats(0, 100)), max_size=60)
)
def test_order_guard_accepts_only_a_continuing_seq_or_a_corroborated_restart(
    events: list[tuple[str, int, float]],
) -> None:
    guard = wire.OrderGuard(
        max_age_s=0,
        max_future_s=0,
        max_seq_jump=5,
        restart_confirm=2,
        time_slack_s=5.0,
        seq_jump_per_s=0.0,
    )
    last: dict[str, tuple[int, float]] = {}
    previous: dict[str, tuple[int, float]] = {}  # the source's previous message, accepted or not
    for source, seq, t in events:
        prev_msg = previous.get(source)
        previous[source] = (seq, t)
        try:
            guard.check(source, seq, t, now=0.0)
        except wire.WireError as exc:
            prev = last[source]
            assert not (0 < seq - prev[0] <= 5 and t >= prev[1] - 5.0)
            assert exc.reason in (
                wire.DropReason.DUPLICATE,
                wire.DropReason.OUT_OF_ORDER,
                wire.DropReason.SEQ_JUMP,
            )
            continue
        if source in last:
            continues = 0 < seq - last[source][0] <= 5 and t >= last[source][1] - 5.0
            # else a restart: this message continues the one just before it (dropped)
            assert continues or (
                prev_msg is not None and 0 < seq - prev_msg[0] <= 5 and t >= prev_msg[1] - 5.0
            )
        last[source] = (seq, t)


def test_deeply_nested_and_non_finite_payloads_have_their_reasons() -> None:
    deep = b"[" * 100_000 + b"]" * 100_000
    assert _decode_any(wire.decode_reads, deep).reason == wire.DropReason.OVERSIZED
    deep = b"[" * 9000 + b"]" * 9000
    assert _decode_any(wire.decode_reads, deep).reason == wire.DropReason.MALFORMED_JSON
    nan = b'{"v":1,"reader_id":"a","seq":1,"t":NaN,"antenna":1}'
    assert _decode_any(wire.decode_reads, nan).reason == wire.DropReason.NON_FINITE
    big = b'{"v":1,"reader_id":"a","seq":1,"t":1e999,"antenna":1}'
    assert _decode_any(wire.decode_reads, big).reason == wire.DropReason.NON_FINITE
    v2 = b'{"v":2,"reader_id":"a","seq":1,"t":1,"antenna":1}'
    assert _decode_any(wire.decode_reads, v2).reason == wire.DropReason.WRONG_VERSION
    bad = b'{"v":1,"reader_id":"a","seq":1,"t":1,"antenna":1,"reads":[{"epc":"../x"}]}'
    out = _decode_any(wire.decode_reads, bad)
    assert out.reason == wire.DropReason.INVALID_FIELD and "epc" in out.detail


def _outcome(decode: Any, payload: bytes, **kw: Any) -> Any:
    try:
        return decode(payload, max_bytes=MAX, **kw)
    except wire.WireError as exc:
        return exc.reason


@FUZZ
@given(fuzzed_payloads(MAX))
def test_the_compiled_decoders_give_the_models_rounds_and_every_reason(f: Any) -> None:
    """What the compiled (msgspec) pass gives, the pydantic decoders give too: the same
    queued rounds, or the same drop reason (odometry payloads too, read as rounds)."""
    parsed = wire.parse_key(f.key)
    fast = _outcome(wire.decode_queued_reads, f.payload, reader_id=parsed.entity)
    ref = _outcome(wire.decode_reads, f.payload, reader_id=parsed.entity)
    if isinstance(ref, list):
        ref = [wire.QueuedRound.of(r) for r in ref]
    assert fast == ref


@FUZZ
@given(fuzzed_payloads(MAX))
def test_the_compiled_odometry_decoder_gives_the_models_messages_and_every_reason(f: Any) -> None:
    """The compiled odometry pass gives the model's messages (as structs) or the same drop
    reason (reads payloads too, read as odometry)."""
    parsed = wire.parse_key(f.key)
    fast = _outcome(wire.decode_queued_odometry, f.payload, robot_id=parsed.entity)
    ref = _outcome(wire.decode_odometry, f.payload, robot_id=parsed.entity)
    if isinstance(ref, list):
        ref = [wire.QueuedOdometry.of(m) for m in ref]
    assert fast == ref


def test_the_compiled_decoders_refuse_what_the_models_refuse_at_their_edges() -> None:
    """Python's ``$`` matches before a final newline; numbers past float range; the lax
    forms pydantic takes (a numeric string, 5.0 for an int) are taken alike."""
    base = {"v": 1, "reader_id": "hf0", "seq": 1, "t": 1.0, "antenna": 1}
    cases = [
        {**base, "reader_id": "hf0\n"},
        {**base, "reads": [{"epc": "ABCD\n"}]},
        {**base, "reads": [{"epc": "ABCD,1234"}, {"epc": "abcd"}]},
        {**base, "reads": [{"epc": "abcd"}, {"epc": "E200"}]},
        {**base, "t": "1e400"},
        {**base, "seq": 5.0},
        {**base, "t": "2.5"},
        {**base, "reads": [{"epc": "abcd", "rssi_dbm": -50, "phase_rad": 1}]},
    ]
    for doc in cases:
        payload = json.dumps(doc).encode()
        fast = _outcome(wire.decode_queued_reads, payload)
        ref = _outcome(wire.decode_reads, payload)
        if isinstance(ref, list):
            ref = [wire.QueuedRound.of(r) for r in ref]
        assert fast == ref, doc
    odom = {"v": 1, "robot_id": "r1", "seq": 1, "t": 1.0, "dx": 0.1, "dy": 0.0, "dtheta": 0.0}
    for doc in (
        {**odom, "robot_id": "r1\n"},
        {**odom, "dx": 1000.5},
        {**odom, "seq": 5.0},
        {**odom, "dx": "0.5"},
        {**odom, "t": 1e308 * 10},
        {**odom, "v": 2},
    ):
        payload = json.dumps(doc).encode()
        fast = _outcome(wire.decode_queued_odometry, payload)
        ref = _outcome(wire.decode_odometry, payload)
        if isinstance(ref, list):
            ref = [wire.QueuedOdometry.of(m) for m in ref]
        assert fast == ref, doc
    big = json.dumps(base).replace('"t": 1.0', '"t": 1e400').encode()
    assert _outcome(wire.decode_queued_reads, big) == wire.DropReason.NON_FINITE
