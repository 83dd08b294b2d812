"""Hypothesis strategies of hostile Zenoh payloads, and what the service must make of them.

Used by the CI fuzz tests (tests/reliability/) and the long run
``python -m rfidloc.reliability.fuzz_live`` (100,000 payloads). A :class:`Fuzzed` is a key
and a payload; :func:`expected_units` says how many counter increments the service owes it:
a payload that fails to decode (or whose key names an unknown site, reader or robot: dropped
before decoding) is one drop, a decodable payload
of ``k`` rounds or odometry messages is ``k`` outcomes (each accepted or dropped by reason).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Any

from hypothesis import strategies as st

from rfidloc import wire

#: Sites, readers and robots the fuzz aims at (the lab test site plus unknown ones).
SITES = ("lab", "lab", "lab", "nowhere")
READERS = ("uhf0", "hf0", "fix0", "ghost")
ROBOTS = ("r1", "r1", "ghost")
UNKNOWN_IDS = frozenset({"ghost"})
"""The readers and robots of :data:`READERS` and :data:`ROBOTS` no site has."""
LAB_EPCS = ("B0B0001", "B0B0002", "B0B0003", "F1000000", "F1000001")


@dataclass(frozen=True)
class Fuzzed:
    """One payload to publish on ``key`` (channel ``reads`` or ``odom``)."""

    channel: str
    key: str
    payload: bytes
    kind: str


def expected_units(f: Fuzzed, known_sites: set[str], max_bytes: int) -> int:
    """Counter increments owed to one payload (see the module docstring)."""
    parsed = wire.parse_key(f.key)
    if parsed.site not in known_sites or parsed.entity in UNKNOWN_IDS:
        return 1
    try:
        if f.channel == "reads":
            items: list[Any] = wire.decode_reads(
                f.payload, reader_id=parsed.entity, max_bytes=max_bytes
            )
        else:
            items = wire.decode_odometry(f.payload, robot_id=parsed.entity, max_bytes=max_bytes)
    except wire.WireError:
        return 1
    return len(items)


# ---------------------------------------------------------------- building blocks

_json_scalar = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=20),
)
json_values = st.recursive(
    _json_scalar,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)

HOSTILE_EPCS = (
    "",
    "../../etc/passwd",
    "rfid/v1/*/reads/**",
    "B0B0001\x00",
    "<script>alert(1)</script>",
    "'; DROP TABLE poses; --",
    "𝔈𝔓ℭ",
    "F" * 65,
    "0x1234",
    "12 34",
    "b0b0001",
    "ABC",
)
hostile_epcs = st.one_of(st.sampled_from(HOSTILE_EPCS), st.text(max_size=20))

_WRONG_VERSIONS = (0, 2, "1", None, 1.5, [1], -1)
_BAD_SEQS = (-1, 2**63, 2**64 + 1, "3", 1.5, None, True)
_BAD_ANTENNAS = (0, -1, 9, "1", 1.5)
#: far stamps: absolute values, or offsets from now (past and future)
_FAR_ABSOLUTE = (0.0, -1.0, 1e12)
_FAR_OFFSETS = (-1e6, -86_400.0, -120.0, 30.0, 86_400.0, 1e6)
_BIG_NUMBERS = (1e308, -1e308, 5e-324, 2**80)
_weird_numbers = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e308"])


@st.composite
def round_dicts(draw: st.DrawFn, reader: str) -> dict[str, Any]:
    """A read round, valid about half the time, else with one kind of damage."""
    n_reads = draw(st.integers(0, 3))
    doc: dict[str, Any] = {
        "v": 1,
        "reader_id": reader,
        "seq": draw(st.integers(0, 60)),
        "t": time.time() + draw(st.floats(-2.0, 1.0)),  # the draw does not depend on the clock
        "antenna": draw(st.integers(1, 2)),
        "tx_power_dbm": draw(st.sampled_from([15.0, 30.0])),
        "reads": [
            {"epc": draw(st.sampled_from(LAB_EPCS)), "rssi_dbm": draw(st.floats(-80, -30))}
            for _ in range(n_reads)
        ],
    }
    damage = draw(st.integers(0, 15))
    if damage == 0:
        doc["v"] = draw(st.sampled_from(_WRONG_VERSIONS))
    elif damage == 1:
        doc[draw(st.sampled_from(sorted(doc)))] = draw(json_values)
    elif damage == 2:
        doc["reads"].append({"epc": draw(hostile_epcs), "rssi_dbm": -50.0})
    elif damage == 3:
        if draw(st.booleans()):
            doc["t"] = draw(st.sampled_from(_FAR_ABSOLUTE))
        else:
            doc["t"] = time.time() + draw(st.sampled_from(_FAR_OFFSETS))
    elif damage == 4:
        doc["seq"] = draw(st.sampled_from(_BAD_SEQS))
    elif damage == 5:
        doc["antenna"] = draw(st.sampled_from(_BAD_ANTENNAS))
    elif damage == 6:
        doc[draw(st.text(min_size=1, max_size=6))] = draw(json_values)  # must be ignored
    elif damage == 7:
        doc["tx_power_dbm"] = draw(st.sampled_from(_BIG_NUMBERS))
    elif damage == 8:
        del doc[draw(st.sampled_from(sorted(doc)))]
    elif damage == 9 and doc["reads"]:
        doc["reads"][0]["count"] = draw(st.sampled_from([0, -1, 2**40, "2"]))
    elif damage == 10:
        doc["reader_id"] = draw(st.sampled_from((*READERS, "", "a/b", "*", "x" * 200)))
    return doc


@st.composite
def odom_dicts(draw: st.DrawFn, robot: str) -> dict[str, Any]:
    """An odometry message, valid about half the time, else with one kind of damage."""
    doc: dict[str, Any] = {
        "v": 1,
        "robot_id": robot,
        "seq": draw(st.integers(0, 60)),
        "t": time.time() + draw(st.floats(-2.0, 1.0)),
        "dx": draw(st.floats(-0.05, 0.05)),
        "dy": draw(st.floats(-0.05, 0.05)),
        "dtheta": draw(st.floats(-0.1, 0.1)),
    }
    damage = draw(st.integers(0, 7))
    if damage == 0:
        doc["v"] = draw(st.sampled_from(_WRONG_VERSIONS))
    elif damage == 1:
        doc[draw(st.sampled_from(sorted(doc)))] = draw(json_values)
    elif damage == 2:
        doc["seq"] = draw(st.sampled_from(_BAD_SEQS))
    elif damage == 3:
        doc["dx"] = draw(st.sampled_from(_BIG_NUMBERS))
    elif damage == 4:
        doc["robot_id"] = draw(st.sampled_from(ROBOTS))
    return doc


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


@st.composite
def _damage(draw: st.DrawFn, body: bytes, max_bytes: int) -> tuple[bytes, str]:
    """Return ``body`` intact or damaged in one of the ways the issue lists."""
    how = draw(
        st.sampled_from(
            ["intact"] * 6
            + ["truncated", "oversized", "nested", "non_finite", "non_utf8", "garbage", "empty"]
        )
    )
    if how == "truncated" and len(body) > 1:
        return body[: int(draw(st.floats(0, 1, exclude_max=True)) * len(body))], how
    if how == "oversized":
        pad = max_bytes + draw(st.integers(1, 2000))
        return _dumps({"v": 1, "pad": "x" * pad}), how
    if how == "nested":
        depth = draw(st.integers(200, 20_000))
        left, right = draw(st.sampled_from([("[", "]"), ('{"a":', "}")]))
        return (left * depth + "1" + right * depth).encode(), how
    if how == "non_finite":
        text = body.decode()
        for name in ("rssi_dbm", "t", "dx", "tx_power_dbm"):
            marker = f'"{name}":'
            if marker in text:
                head, _, tail = text.partition(marker)
                rest = tail.split(",", 1)
                end = "," + rest[1] if len(rest) > 1 else "}"
                text = head + marker + draw(_weird_numbers) + end
                break
        return text.encode(), how
    if how == "non_utf8":
        junk = draw(st.binary(min_size=1, max_size=8).filter(_not_utf8))
        at = int(draw(st.floats(0, 1)) * len(body))
        return body[:at] + junk + body[at:], how
    if how == "garbage":
        return draw(st.binary(max_size=200)), how
    if how == "empty":
        return draw(st.sampled_from([b"", b"[]", b"{}", b"null", b"1", b'"x"'])), how
    return body, "intact"


def _not_utf8(b: bytes) -> bool:
    try:
        b.decode("utf-8")
    except UnicodeDecodeError:
        return True
    return False


@st.composite
def fuzzed_payloads(draw: st.DrawFn, max_bytes: int) -> Fuzzed:
    """One hostile (or valid) reads or odometry payload on a v1 key."""
    site = draw(st.sampled_from(SITES))
    if draw(st.integers(0, 4)) == 0:
        robot = draw(st.sampled_from(ROBOTS))
        docs: Any = [draw(odom_dicts(robot)) for _ in range(draw(st.integers(1, 3)))]
        body = _dumps(docs if len(docs) > 1 or draw(st.booleans()) else docs[0])
        payload, how = draw(_damage(body, max_bytes))
        return Fuzzed("odom", wire.odom_key(site, robot), payload, f"odom:{how}")
    reader = draw(st.sampled_from(READERS))
    docs = [draw(round_dicts(reader)) for _ in range(draw(st.integers(1, 4)))]
    body = _dumps(docs if len(docs) > 1 or draw(st.booleans()) else docs[0])
    payload, how = draw(_damage(body, max_bytes))
    return Fuzzed("reads", wire.reads_key(site, reader), payload, f"reads:{how}")


def is_finite_tree(value: Any) -> bool:
    """True when every float inside ``value`` (dicts, lists, models' dumps) is finite."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(is_finite_tree(v) for v in value.values())
    if isinstance(value, list | tuple):
        return all(is_finite_tree(v) for v in value)
    return True
