"""Wire contract v1: the messages on the bus, their key expressions and their decoders.

One definition shared by the service, the emulators and the clients. The reference text is
``docs/wire-contract.md``. Payloads are UTF-8 JSON (encoding ``application/json``).

Compatibility rule: v1 consumers ignore unknown fields, so new optional fields may be added
within v1; renaming or removing a field is v2 (a different ``v`` and key prefix).

Every decoder raises :class:`WireError` carrying a :class:`DropReason`, so a consumer can
count each dropped payload by why it was dropped.
"""

from __future__ import annotations

import json
import math
import operator
import re
import sys
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, Any, Literal, TypeVar

import msgspec
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    TypeAdapter,
    ValidationError,
)

WIRE_VERSION = 1
PREFIX = "rfid/v1"
ENCODING = "application/json"
DEFAULT_MAX_PAYLOAD_BYTES = 256 * 1024

#: An id that is a single key-expression chunk: no ``/``, wildcards or Zenoh verbatim chars.
ID_PATTERN = r"^[A-Za-z0-9_.:-]{1,128}$"
#: An EPC: 4 to 64 hexadecimal digits (upper or lower case; normalised to upper case).
EPC_PATTERN = r"^[0-9A-Fa-f]{4,64}$"

Identifier = Annotated[str, StringConstraints(pattern=ID_PATTERN)]
Epc = Annotated[str, StringConstraints(pattern=EPC_PATTERN, to_upper=True)]

_ID_RE = re.compile(ID_PATTERN)


class DropReason(StrEnum):
    """Why an incoming payload was dropped (the label of the drop counter)."""

    NOT_UTF8 = "not_utf8"
    MALFORMED_JSON = "malformed_json"
    OVERSIZED = "oversized"
    WRONG_VERSION = "wrong_version"
    NON_FINITE = "non_finite"
    INVALID_FIELD = "invalid_field"
    KEY_MISMATCH = "key_mismatch"
    UNKNOWN_SITE = "unknown_site"
    UNKNOWN_READER = "unknown_reader"
    UNKNOWN_ROBOT = "unknown_robot"
    UNKNOWN_ANTENNA = "unknown_antenna"
    BAD_KEY = "bad_key"
    OUT_OF_ORDER = "out_of_order"
    SEQ_JUMP = "seq_jump"
    DUPLICATE = "duplicate"
    STALE = "stale"
    FUTURE = "future"
    QUEUE_FULL = "queue_full"
    ESTIMATOR_ERROR = "estimator_error"
    OTHER_INSTANCE = "other_instance"
    UNAUTHENTICATED = "unauthenticated"
    WRONG_SIGNER = "wrong_signer"
    REVOKED_KEY = "revoked_key"
    RATE_LIMITED = "rate_limited"


class WireError(ValueError):
    """A payload that breaks the contract; ``reason`` says how, ``detail`` says where."""

    def __init__(self, reason: DropReason, detail: str = "") -> None:
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason
        self.detail = detail


class _Message(BaseModel):
    """Base of every v1 message: unknown fields are ignored (forward compatible)."""

    model_config = ConfigDict(extra="ignore", frozen=True)


ClockOffset = Annotated[
    float | None,
    Field(
        ge=-1e10,
        le=1e10,
        description="replays only: the sender's replay clock minus its wall clock when it "
        "published (s); a site with clock 'replay' judges freshness against it, others ignore it",
    ),
]
"""A round's or odometry's declared replay clock offset (docs/wire-contract.md)."""


class TagRead(_Message):
    """One tag seen in one inventory round (LLRP TagReportData)."""

    epc: Epc = Field(description="EPC as hex digits (LLRP EPC-96 / EPCData)")
    rssi_dbm: float | None = Field(
        default=None, ge=-200.0, le=100.0, description="LLRP PeakRSSI, dBm"
    )
    phase_rad: float | None = Field(
        default=None, ge=-100.0, le=100.0, description="LLRP RFPhaseAngle, radians"
    )
    channel_mhz: float | None = Field(
        default=None, gt=0.0, le=100_000.0, description="carrier frequency, MHz"
    )
    count: int = Field(default=1, ge=1, description="LLRP TagSeenCount within the round")


class ReadRound(_Message):
    """One inventory round of one antenna; ``reads`` may be empty (nothing seen is news)."""

    v: Literal[1] = 1
    reader_id: Identifier
    seq: int = Field(ge=0, description="per reader, strictly increasing")
    t: float = Field(description="unix seconds when the round ended")
    antenna: int = Field(ge=1, description="LLRP AntennaID (port number, from 1)")
    tx_power_dbm: float | None = Field(
        default=None,
        ge=-100.0,
        le=100.0,
        description="transmit power of the round (UHF power sweeps need it)",
    )
    reads: list[TagRead] = Field(default_factory=list)
    clock_offset_s: ClockOffset = None


class QueuedRound(msgspec.Struct, frozen=True, gc=False):
    """A validated :class:`ReadRound` as it waits in an estimator's queue: the fields the
    estimators use, the reads as columns (one entry per read, in the payload's order; no
    object per read), 6-13x less memory than the models it comes from
    (docs/reliability.md, "Soak result").

    ``epcs`` (upper case) and ``rssi_dbm`` always have one entry per read; ``phase_rad``,
    ``channel_mhz`` and ``count`` are each None as a whole when no read of the round carries
    it (``count``: when every read has the default count 1), so rounds without phase stay
    compact."""

    reader_id: str
    seq: int
    t: float
    antenna: int
    tx_power_dbm: float | None
    epcs: tuple[str, ...]
    """Each read's EPC, upper case."""
    rssi_dbm: tuple[float | None, ...]
    """Each read's ``rssi_dbm``."""
    phase_rad: tuple[float | None, ...] | None = None
    channel_mhz: tuple[float | None, ...] | None = None
    count: tuple[int, ...] | None = None
    clock_offset_s: float | None = None
    """The round's declared replay clock offset (what ``ReadRound.clock_offset_s`` is)."""

    @property
    def reads(self) -> tuple[tuple[str, float | None], ...]:
        """``(EPC, rssi_dbm)`` of each read (built when asked; the queue holds columns)."""
        return tuple(zip(self.epcs, self.rssi_dbm, strict=True))

    @classmethod
    def of(cls, rnd: ReadRound) -> QueuedRound:
        """The queued form of ``rnd``."""
        reads = rnd.reads
        phases = [r.phase_rad for r in reads]
        channels = [r.channel_mhz for r in reads]
        counts = [r.count for r in reads]
        return cls(
            rnd.reader_id,
            rnd.seq,
            rnd.t,
            rnd.antenna,
            rnd.tx_power_dbm,
            tuple([r.epc for r in reads]),
            tuple([r.rssi_dbm for r in reads]),
            tuple(phases) if any(p is not None for p in phases) else None,
            tuple(channels) if any(c is not None for c in channels) else None,
            tuple(counts) if any(c != 1 for c in counts) else None,
            rnd.clock_offset_s,
        )


class Odometry(_Message):
    """Motion since the previous message, in the robot frame at the previous pose."""

    v: Literal[1] = 1
    robot_id: Identifier
    seq: int = Field(ge=0)
    t: float
    dx: float = Field(ge=-1000.0, le=1000.0, description="metres")
    dy: float = Field(ge=-1000.0, le=1000.0, description="metres")
    dtheta: float = Field(ge=-1000.0, le=1000.0, description="radians")
    clock_offset_s: ClockOffset = None


EntityKind = Literal["robot", "object", "tag"]


class Truth(_Message):
    """Ground truth published by emulators for evaluation only (world frame)."""

    v: Literal[1] = 1
    entity_id: str = Field(min_length=1, max_length=300)
    kind: EntityKind
    t: float
    x: float
    y: float
    theta: float | None = None


PoseStatus = Literal["initialising", "converged", "ambiguous", "lost"]


class PoseMessage(_Message):
    """A pose published by the service on ``poses/{entity}`` or ``poses/{robot}/tags/{epc}``."""

    v: Literal[1] = 1
    site: Identifier
    entity_id: str = Field(description="robot or object id, or '{robot_id}/tags/{epc}'")
    kind: EntityKind
    frame: str = Field(description="'world' or 'robot/{robot_id}'")
    t: float | None = Field(description="time of the newest observation used")
    t_update: float = Field(description="wall clock when computed (unix seconds)")
    x: float
    y: float
    theta: float | None
    cov: list[list[float]] = Field(description="3x3 covariance over x, y, theta")
    range_m: float | None = None
    bearing_rad: float | None = None
    estimator: str
    variant: str
    status: PoseStatus
    quality: dict[str, float] = Field(default_factory=dict)
    source_seq: int | None = Field(default=None, description="seq of the newest input used")


EventType = Literal["entered", "exited", "dwell", "moved", "appeared", "lost"]


class EventMessage(_Message):
    """An event published by the service on ``events/{zone}/{entity}`` (``{zone}`` is ``_``
    for events of no zone: appeared, lost, moved); docs/zones.md."""

    v: Literal[1] = 1
    id: str = Field(description="unique id of the event")
    site: Identifier
    type: EventType
    t: float = Field(description="t_update of the pose that caused it (unix seconds)")
    entity: str = Field(description="robot or object id, or a tag's EPC")
    kind: EntityKind
    zone: str | None = Field(description="the zone (entered, exited, dwell), else null")
    zone_kind: str | None = None
    probability: float | None = Field(
        description="entered, exited, dwell: probability that the entity is inside the zone; "
        "moved: chi-square(2) probability of the displacement; appeared, lost: null"
    )
    duration_s: float | None = Field(
        default=None, description="dwell, exited: how long the entity had been inside"
    )
    distance_m: float | None = Field(default=None, description="moved: how far its mean moved")
    pose: PoseMessage = Field(description="the pose that caused the event")


# ---------------------------------------------------------------- key expressions


def check_chunk(value: str, what: str) -> str:
    """Return ``value`` if it is a valid single key chunk, else raise ``WireError(bad_key)``."""
    if not _ID_RE.match(value):
        raise WireError(DropReason.BAD_KEY, f"{what} {value!r} is not a single key chunk")
    return value


def reads_key(site: str, reader_id: str) -> str:
    """``rfid/v1/{site}/reads/{reader_id}``."""
    return f"{PREFIX}/{check_chunk(site, 'site')}/reads/{check_chunk(reader_id, 'reader_id')}"


def odom_key(site: str, robot_id: str) -> str:
    """``rfid/v1/{site}/odom/{robot_id}``."""
    return f"{PREFIX}/{check_chunk(site, 'site')}/odom/{check_chunk(robot_id, 'robot_id')}"


def truth_key(site: str, entity_id: str) -> str:
    """``rfid/v1/{site}/truth/{entity_id}`` (entity_id may be ``{robot}/tags/{epc}``)."""
    return f"{PREFIX}/{check_chunk(site, 'site')}/truth/{entity_id}"


def pose_key(site: str, entity_id: str) -> str:
    """``rfid/v1/{site}/poses/{entity_id}`` for robots and objects."""
    return f"{PREFIX}/{check_chunk(site, 'site')}/poses/{check_chunk(entity_id, 'entity_id')}"


NO_ZONE = "_"
"""The ``{zone}`` chunk of an event of no zone."""


def event_key(site: str, zone: str | None, entity: str) -> str:
    """``rfid/v1/{site}/events/{zone}/{entity}`` (``{zone}`` ``_`` for none)."""
    check_chunk(site, "site")
    return f"{PREFIX}/{site}/events/{check_chunk(zone or NO_ZONE, 'zone')}/{entity}"


#: Queries a sharded instance answers for the estimators it runs, on behalf of the others:
#: ``GET .../particles`` (selector parameters ``max``, ``estimator``) and the actions
#: (``action``, ``estimator``; ``initial_pose`` carries its body as the query payload). The
#: attachment is the asking instance's signed stamp, never a client's token; an error reply
#: is ``{"body": "{\"status\", \"detail\"}", "stamp": ...}`` (:mod:`rfidloc.busauth`).
FORWARDED_CHANNELS = ("particles", "actions")


def forwarded_key(site: str, channel: str, entity_id: str) -> str:
    """``rfid/v1/{site}/{particles|actions}/{entity_id}`` (see :data:`FORWARDED_CHANNELS`)."""
    check_chunk(site, "site")
    if channel not in FORWARDED_CHANNELS:
        raise ValueError(f"channel: {channel!r} is none of {FORWARDED_CHANNELS}")
    return f"{PREFIX}/{site}/{channel}/{entity_id}"


def tag_entity_id(robot_id: str, epc: str) -> str:
    """Entity id of a tag estimated relative to a robot: ``{robot_id}/tags/{EPC}``."""
    return f"{robot_id}/tags/{epc.upper()}"


def tag_pose_key(site: str, robot_id: str, epc: str) -> str:
    """``rfid/v1/{site}/poses/{robot_id}/tags/{epc}``."""
    check_chunk(robot_id, "robot_id")
    return f"{PREFIX}/{check_chunk(site, 'site')}/poses/{tag_entity_id(robot_id, epc)}"


def alive_service_key(site: str, instance: str) -> str:
    """Liveliness token of a service instance."""
    return f"{PREFIX}/{check_chunk(site, 'site')}/alive/service/{check_chunk(instance, 'instance')}"


def alive_service_id_key(site: str, instance: str, zid: str) -> str:
    """Liveliness token naming the Zenoh session of a service instance:
    ``rfid/v1/{site}/alive/service/{instance}/{zid}``. A pose query's replies are taken only
    from the sessions that hold one for the pose's site (``rfidloc_client.zenoh_poses``)."""
    return f"{alive_service_key(site, instance)}/{check_chunk(zid, 'zid')}"


def parse_alive_service_id(key: str) -> tuple[str, str, str] | None:
    """(site, instance, zid) of an :func:`alive_service_id_key`, else None."""
    parts = key.split("/")
    if len(parts) != 7 or "/".join(parts[:2]) != PREFIX or parts[3:5] != ["alive", "service"]:
        return None
    return parts[2], parts[5], parts[6]


def alive_reader_key(site: str, reader_id: str) -> str:
    """Liveliness token an emulator or bridge declares per reader."""
    return f"{PREFIX}/{check_chunk(site, 'site')}/alive/reader/{check_chunk(reader_id, 'reader')}"


#: The channels the service ingests, and the one wildcard key it subscribes to for all of them.
INGEST_CHANNELS: frozenset[str] = frozenset({"reads", "odom"})
INGEST_KEY = f"{PREFIX}/*/*/*"


def ingest_channel(key: str) -> str | None:
    """The ingested channel a key ``rfid/v1/{site}/{channel}/{id}`` belongs to, else None.

    Reads and odometry share one subscriber so that a source's messages keep the order it
    published them in: Zenoh delivers two subscribers' samples on different threads, and a
    sweep could otherwise be applied before the odometry that preceded it.
    """
    parts = key.split("/")
    if len(parts) == 5 and parts[3] in INGEST_CHANNELS:
        return parts[3]
    return None


Channel = Literal["reads", "odom", "truth", "poses", "alive"]


@dataclass(frozen=True)
class ParsedKey:
    """A v1 key expression split into its parts."""

    site: str
    channel: Channel
    entity: str
    rest: str = ""


def parse_key(key: str) -> ParsedKey:
    """Split ``rfid/v1/{site}/{channel}/{id}[/...]``; raise ``WireError(bad_key)`` otherwise."""
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != "rfid" or parts[1] != "v1":
        raise WireError(DropReason.BAD_KEY, f"not a v1 key: {key!r}")
    site, channel, rest = parts[2], parts[3], parts[4:]
    check_chunk(site, "site")
    if channel not in ("reads", "odom", "truth", "poses", "alive") or not rest:
        raise WireError(DropReason.BAD_KEY, f"unknown channel in {key!r}")
    if channel in ("reads", "odom") and len(rest) != 1:
        raise WireError(DropReason.BAD_KEY, f"{channel} key takes one id: {key!r}")
    check_chunk(rest[0], "id")
    return ParsedKey(site, channel, rest[0], "/".join(rest[1:]))  # type: ignore[arg-type]


# ---------------------------------------------------------------- decoding


def _reject_constant(name: str) -> float:
    raise WireError(DropReason.NON_FINITE, f"JSON constant {name} is not allowed")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise WireError(DropReason.NON_FINITE, f"number {text} overflows to infinity")
    return value


def _bounded_bytes(payload: bytes | str, max_bytes: int) -> bytes:
    """The payload as bytes, refused (``oversized``) above ``max_bytes`` (0: no limit)."""
    raw = payload.encode("utf-8") if isinstance(payload, str) else bytes(payload)
    if max_bytes > 0 and len(raw) > max_bytes:
        raise WireError(DropReason.OVERSIZED, f"{len(raw)} bytes > limit {max_bytes}")
    return raw


def parse_json(payload: bytes | str, *, max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> Any:
    """Strict JSON: size limit, UTF-8, no NaN/Infinity, no numbers that overflow."""
    raw = _bounded_bytes(payload, max_bytes)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise WireError(DropReason.NOT_UTF8, str(exc)) from None
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except WireError:
        raise
    except (json.JSONDecodeError, RecursionError) as exc:
        raise WireError(DropReason.MALFORMED_JSON, str(exc)) from None


def _check_version(obj: Any) -> None:
    if isinstance(obj, dict) and "v" in obj and obj["v"] != WIRE_VERSION:
        raise WireError(DropReason.WRONG_VERSION, f"v={obj['v']!r}, this is v{WIRE_VERSION}")


M = TypeVar("M", bound=_Message)


def _validate(model: type[M], obj: Any) -> M:
    _check_version(obj)
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or model.__name__
        raise WireError(DropReason.INVALID_FIELD, f"{where}: {first['msg']}") from None


_LIST_ADAPTERS: dict[type[BaseModel], TypeAdapter[Any]] = {}


def _t_is_finite(msg: Any) -> bool:
    """A round's or odometry message's one unconstrained float, ``t``, is finite."""
    return math.isfinite(msg.t)


def _parse_fast(
    model: type[M], raw: bytes, finite: Callable[[M], bool] = _t_is_finite
) -> list[M] | None:
    """Parse and validate in one pass in pydantic-core (no Python objects in between).

    None when the fast path refuses anything, so that the strict path
    (:func:`parse_json` then :func:`_validate`) names the precise drop reason; what the fast
    path accepts, the strict path accepts too (pydantic-core reads ``NaN`` and ``Infinity``
    into unconstrained floats, so ``finite`` checks those of ``model``).
    """
    try:
        if is_batch(raw):
            adapter = _LIST_ADAPTERS.get(model)
            if adapter is None:
                adapter = _LIST_ADAPTERS.setdefault(model, TypeAdapter(list[model]))  # type: ignore[valid-type]
            msgs: list[M] = adapter.validate_json(raw)
        else:
            msgs = [model.model_validate_json(raw)]
    except (ValidationError, ValueError, RecursionError):
        return None
    if not all(map(finite, msgs)):
        return None
    return msgs


def _decode_batch(
    model: type[M], payload: bytes | str, id_field: str, key_id: str | None, max_bytes: int
) -> list[M]:
    """One message (object) or a batch (array) of ``model``, each carrying the key's id."""
    raw = _bounded_bytes(payload, max_bytes)
    msgs = _parse_fast(model, raw)
    if msgs is None:
        obj = parse_json(raw, max_bytes=max_bytes)
        items = obj if isinstance(obj, list) else [obj]
        msgs = [_validate(model, item) for item in items]
    if not msgs:
        raise WireError(DropReason.INVALID_FIELD, "empty batch")
    if key_id is not None:
        for m in msgs:
            if getattr(m, id_field) != key_id:
                raise WireError(
                    DropReason.KEY_MISMATCH,
                    f"{id_field} {getattr(m, id_field)!r} on key of {key_id!r}",
                )
    return msgs


def decode_reads(
    payload: bytes | str,
    *,
    reader_id: str | None = None,
    max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES,
) -> list[ReadRound]:
    """One round (object) or a batch (array) of rounds; ``reader_id`` is the key's id."""
    return _decode_batch(ReadRound, payload, "reader_id", reader_id, max_bytes)


# The compiled decoder (msgspec): one pass from JSON bytes to validated structs, with the
# bounds of the models above (``t`` finite included); what is left is checked once per
# payload, not per round: the id pattern (each round's id must equal the key's), and all
# the EPCs of the payload in one regular-expression match, upper-cased in one call and
# sliced into each round's column (msgspec's per-string pattern check took 80 % of the
# time of a 96-read payload). What it refuses goes to the pydantic decoders, which accept
# the lax forms it refuses (a numeric string, ``5.0`` for an int) and name the drop reason
# of the rest.
_MS_FINITE = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
_MS_CLOCK = Annotated[float, msgspec.Meta(ge=-1e10, le=1e10)] | None
_ID_FULL = re.compile(ID_PATTERN.removeprefix("^").removesuffix("$"))
_EPC_CHARS = EPC_PATTERN.removeprefix("^").removesuffix("$")
_EPCS_FULL = re.compile(f"{_EPC_CHARS}(?:,{_EPC_CHARS})*")
"""EPCs joined by commas (a comma inside one is caught by counting the commas)."""


class _MsTagRead(msgspec.Struct, gc=False):
    epc: str
    rssi_dbm: Annotated[float, msgspec.Meta(ge=-200.0, le=100.0)] | None = None
    phase_rad: Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)] | None = None
    channel_mhz: Annotated[float, msgspec.Meta(gt=0.0, le=100_000.0)] | None = None
    count: Annotated[int, msgspec.Meta(ge=1)] = 1


class _MsReadRound(msgspec.Struct, kw_only=True, gc=False):
    v: Literal[1] = 1
    reader_id: str
    seq: Annotated[int, msgspec.Meta(ge=0)]
    t: _MS_FINITE
    antenna: Annotated[int, msgspec.Meta(ge=1)]
    tx_power_dbm: Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)] | None = None
    reads: list[_MsTagRead] = []
    clock_offset_s: _MS_CLOCK = None


class QueuedOdometry(msgspec.Struct, kw_only=True, frozen=True, gc=False):
    """A validated :class:`Odometry` as the compiled decoder gives it (the same fields and
    bounds; what the estimators and the engine read of it)."""

    v: Literal[1] = 1
    robot_id: str
    seq: Annotated[int, msgspec.Meta(ge=0)]
    t: _MS_FINITE
    dx: Annotated[float, msgspec.Meta(ge=-1000.0, le=1000.0)]
    dy: Annotated[float, msgspec.Meta(ge=-1000.0, le=1000.0)]
    dtheta: Annotated[float, msgspec.Meta(ge=-1000.0, le=1000.0)]
    clock_offset_s: _MS_CLOCK = None

    @classmethod
    def of(cls, msg: Odometry) -> QueuedOdometry:
        """The compiled decoder's form of ``msg``."""
        return cls(
            robot_id=msg.robot_id,
            seq=msg.seq,
            t=msg.t,
            dx=msg.dx,
            dy=msg.dy,
            dtheta=msg.dtheta,
            clock_offset_s=msg.clock_offset_s,
        )


Motion = Odometry | QueuedOdometry
"""Odometry as the estimators take it: the model, or the compiled decoder's struct."""

_EPC, _RSSI, _PHASE, _CHANNEL, _COUNT = (
    operator.attrgetter(f) for f in ("epc", "rssi_dbm", "phase_rad", "channel_mhz", "count")
)
_MS_ROUND = msgspec.json.Decoder(_MsReadRound)
_MS_ROUNDS = msgspec.json.Decoder(list[_MsReadRound])
_MS_ODOM = msgspec.json.Decoder(QueuedOdometry)
_MS_ODOMS = msgspec.json.Decoder(list[QueuedOdometry])

_S = TypeVar("_S", bound=msgspec.Struct)


def _ms_decode(
    payload: bytes,
    one: msgspec.json.Decoder[_S],
    many: msgspec.json.Decoder[list[_S]],
    max_bytes: int,
) -> list[_S] | None:
    """The payload's structs (a batch or one), or None when the compiled pass refuses it."""
    if max_bytes > 0 and len(payload) > max_bytes:
        return None
    try:  # msgspec skips unknown fields without checking their UTF-8: decode first
        text = payload.decode("utf-8")
        return many.decode(text) if is_batch(text) else [one.decode(text)]
    except (msgspec.DecodeError, ValueError, RecursionError):
        return None


def _ids_valid(ids: list[str], key_id: str | None) -> bool:
    """Each id is the key's (when given) and a single key chunk (checked once per id)."""
    if key_id is not None:
        return ids.count(key_id) == len(ids) and _ID_FULL.fullmatch(key_id) is not None
    return all(_ID_FULL.fullmatch(i) for i in set(ids))


def _queued(msgs: list[_MsReadRound], payload: bytes) -> list[QueuedRound] | None:
    """The queued rounds of a compiled decoder's rounds, or None when an EPC is invalid:
    the EPCs of all rounds checked, upper-cased and split in one pass each. An optional
    field whose name is nowhere in the payload (and no escape sequence is, which could
    spell it) is carried by no read."""
    reads = msgs[0].reads if len(msgs) == 1 else [x for r in msgs for x in r.reads]
    n = len(reads)
    if not n:  # most rounds of HF readers: nothing seen
        return [_round(r, (), (), None, None, None) for r in msgs]
    joined = ",".join(map(_EPC, reads))
    if joined.count(",") != n - 1 or _EPCS_FULL.fullmatch(joined) is None:
        return None
    epcs = joined.upper().split(",")
    rssi = list(map(_RSSI, reads))
    # the optional columns only where some read carries them (map, count: no Python loop)
    # searching the bytes costs more than a few reads' attributes: only for many reads
    scan = n <= 8 or b"\\" in payload
    phases = channels = counts = None
    if scan or b'"phase_rad"' in payload:
        col = list(map(_PHASE, reads))
        phases = None if col.count(None) == n else col
    if scan or b'"channel_mhz"' in payload:
        col = list(map(_CHANNEL, reads))
        channels = None if col.count(None) == n else col
    if scan or b'"count"' in payload:
        counted = list(map(_COUNT, reads))
        counts = None if counted.count(1) == n else counted
    if len(msgs) == 1:
        return [
            _round(
                msgs[0],
                tuple(epcs),
                tuple(rssi),
                None if phases is None else tuple(phases),
                None if channels is None else tuple(channels),
                None if counts is None else tuple(counts),
            )
        ]
    out = []
    k = 0
    for r in msgs:
        end = k + len(r.reads)
        out.append(
            _round(
                r,
                tuple(epcs[k:end]),
                tuple(rssi[k:end]),
                None if phases is None else _column(phases, k, end, None),
                None if channels is None else _column(channels, k, end, None),
                None if counts is None else _column(counts, k, end, 1),
            )
        )
        k = end
    return out


def _round(
    r: _MsReadRound,
    epcs: tuple[str, ...],
    rssi: tuple[float | None, ...],
    phases: tuple[float | None, ...] | None,
    channels: tuple[float | None, ...] | None,
    counts: tuple[int, ...] | None,
) -> QueuedRound:
    """The queued round of the compiled decoder's ``r`` with its reads' columns."""
    return QueuedRound(
        r.reader_id,
        r.seq,
        r.t,
        r.antenna,
        r.tx_power_dbm,
        epcs,
        rssi,
        phases,
        channels,
        counts,
        r.clock_offset_s,
    )


def _column(values: list[Any], start: int, end: int, default: Any) -> tuple[Any, ...] | None:
    """One round's slice of an optional column; None when all of it is ``default`` (as
    :meth:`QueuedRound.of`)."""
    part = values[start:end]
    return None if part.count(default) == len(part) else tuple(part)


def decode_queued_reads(
    payload: bytes,
    *,
    reader_id: str | None = None,
    max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES,
) -> list[QueuedRound]:
    """:func:`decode_reads` straight to the queued form: one compiled pass (msgspec) from
    the bytes to :class:`QueuedRound` s, no model in between; anything it refuses takes
    :func:`decode_reads`, so every accepted round and every drop reason is the same."""
    msgs = _ms_decode(payload, _MS_ROUND, _MS_ROUNDS, max_bytes)
    if msgs and _ids_valid([m.reader_id for m in msgs], reader_id):
        rounds = _queued(msgs, payload)
        if rounds is not None:
            return rounds
    return [
        QueuedRound.of(r) for r in decode_reads(payload, reader_id=reader_id, max_bytes=max_bytes)
    ]


def decode_queued_odometry(
    payload: bytes,
    *,
    robot_id: str | None = None,
    max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES,
) -> list[QueuedOdometry]:
    """:func:`decode_odometry` in one compiled pass (msgspec) to :class:`QueuedOdometry`;
    anything it refuses takes :func:`decode_odometry`, so every accepted message and every
    drop reason is the same."""
    msgs = _ms_decode(payload, _MS_ODOM, _MS_ODOMS, max_bytes)
    if msgs and _ids_valid([m.robot_id for m in msgs], robot_id):
        return msgs
    return [
        QueuedOdometry.of(m)
        for m in decode_odometry(payload, robot_id=robot_id, max_bytes=max_bytes)
    ]


def is_batch(payload: bytes | str) -> bool:
    """Whether a (decodable) reads payload is a JSON array, i.e. a batch (one UHF sweep)."""
    head = payload.lstrip()[:1]
    return head in (b"[", "[")


def decode_odometry(
    payload: bytes | str, *, robot_id: str | None = None, max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES
) -> list[Odometry]:
    """One odometry message or a batch (array) of them."""
    return _decode_batch(Odometry, payload, "robot_id", robot_id, max_bytes)


def decode_truth(payload: bytes | str, *, max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> Truth:
    """One truth message."""
    return _validate(Truth, parse_json(payload, max_bytes=max_bytes))


def decode_pose(payload: bytes | str, *, max_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> PoseMessage:
    """One pose message (what clients of the service receive); one pydantic-core pass
    (:func:`_parse_fast`), the strict path naming the reason of a refusal."""
    raw = _bounded_bytes(payload, max_bytes)
    poses = None if is_batch(raw) else _parse_fast(PoseMessage, raw, _pose_is_finite)
    if poses:
        return poses[0]
    return _validate(PoseMessage, parse_json(raw, max_bytes=max_bytes))


def _pose_is_finite(pose: PoseMessage) -> bool:
    """Every float of a pose is finite (none of them is constrained)."""
    values = [pose.t_update, pose.x, pose.y, *(v for row in pose.cov for v in row)]
    values += [v for v in (pose.t, pose.theta, pose.range_m, pose.bearing_rad) if v is not None]
    values += pose.quality.values()
    return all(map(math.isfinite, values))


def encode(message: _Message | Sequence[_Message]) -> bytes:
    """UTF-8 JSON of one message or a batch, without NaN (the encoders' side of the contract)."""
    if isinstance(message, _Message):
        return encode_json(message.model_dump(mode="json"))
    return encode_json([m.model_dump(mode="json") for m in message])


def encode_pose(pose: PoseMessage) -> bytes:
    """UTF-8 JSON of one pose, the same document as :func:`encode` gives, by pydantic-core's
    serialiser (about 4x faster than ``json.dumps`` for a pose); ``ValueError`` on NaN or
    infinities."""
    optional = (pose.t, pose.theta, pose.range_m, pose.bearing_rad)
    values = [pose.x, pose.y, pose.t_update, *(v for v in optional if v is not None)]
    values += [c for row in pose.cov for c in row] + list(pose.quality.values())
    if not all(map(math.isfinite, values)):
        raise ValueError(f"pose of {pose.entity_id}: a number is NaN or infinite")
    return pose.model_dump_json().encode("utf-8")


_MS_ENCODER = msgspec.json.Encoder()


def encode_pose_doc(doc: dict[str, Any]) -> bytes:
    """UTF-8 JSON of a pose document (``PoseMessage.model_dump(mode="json")``) whose numbers
    are all finite, by msgspec's compiled encoder: ``Output.pose_payload``, its one caller,
    makes them so and refuses NaN and infinities in ``x``, ``y`` and ``t_update``, as
    :func:`encode_pose` does."""
    return _MS_ENCODER.encode(doc)


def encode_json(body: Any) -> bytes:
    """UTF-8 JSON of a message already dumped to JSON types (``model_dump(mode="json")``);
    ``ValueError`` on NaN or infinities."""
    return json.dumps(body, allow_nan=False, separators=(",", ":")).encode("utf-8")


# ---------------------------------------------------------------- ordering and freshness


@dataclass
class _SourceState:
    seq: int
    t: float
    run: int = 1
    """Candidate stream only: how many consecutive messages continued it."""


DEFAULT_MAX_SEQ_JUMP = 10_000
SEQ_JUMP_PER_S = 1000.0
"""How far a seq may also advance per second of the source's own time: a millisecond
timestamp used as ``seq`` (strictly increasing, as the contract asks) always continues."""
DEFAULT_RESTART_CONFIRM = 3
REPLAY_MEMORY = 64
"""Accepted (seq, t) pairs remembered per source: one of them again is a replay."""
DEFAULT_TIME_SLACK_S = 5.0


class OrderGuard:
    """Per-source ordering and freshness: ``duplicate``, ``out_of_order``, ``seq_jump``,
    ``stale``, ``future``.

    A message *continues* a source's stream when its ``seq`` is above the last accepted one
    by at most ``max_seq_jump`` plus ``seq_jump_per_s`` (:data:`SEQ_JUMP_PER_S`) per second
    its ``t`` advanced,
    and its ``t`` is not more than ``time_slack_s`` older than
    the last accepted ``t`` (where seq and time disagree, time wins: the message is out of
    order). A continuing message is accepted. Anything else (a seq at or below the last, a
    jump beyond ``max_seq_jump``, a seq step back in time) is dropped (``duplicate``,
    ``out_of_order``, ``seq_jump``) but remembered as the start of a *candidate* stream: when
    ``restart_confirm`` consecutive messages continue the candidate (no accepted message in
    between), the source restarted (or the accepted stream was a forgery) and the candidate
    becomes the accepted stream. A message equal in ``seq`` and ``t`` to one of the last
    :data:`REPLAY_MEMORY` accepted is a replay: dropped, and never part of a candidate (a
    replayed batch is not taken for a restart). So one forged message, whatever its seq
    and ``t``, can cost a real stream at most ``restart_confirm - 1`` messages, and a
    restarted source (seq from 0) loses its first ``restart_confirm - 1`` messages unless
    its liveliness token told us first (:meth:`forget_source`). ``t`` older than
    ``now - max_age_s`` is stale, newer than ``now + max_future_s`` is from the future (0
    disables either check). ``now`` is passed in, so the guard has no clock of its own.
    """

    def __init__(
        self,
        *,
        max_age_s: float = 60.0,
        max_future_s: float = 5.0,
        max_seq_jump: int = DEFAULT_MAX_SEQ_JUMP,
        restart_confirm: int = DEFAULT_RESTART_CONFIRM,
        time_slack_s: float = DEFAULT_TIME_SLACK_S,
        seq_jump_per_s: float = SEQ_JUMP_PER_S,
    ) -> None:
        if max_seq_jump < 1 or restart_confirm < 1 or time_slack_s < 0 or seq_jump_per_s < 0:
            raise ValueError(
                "max_seq_jump and restart_confirm >= 1, time_slack_s and seq_jump_per_s >= 0"
            )
        self.seq_jump_per_s = seq_jump_per_s
        self.max_age_s = max_age_s
        self.max_future_s = max_future_s
        self.max_seq_jump = max_seq_jump
        self.restart_confirm = restart_confirm
        self.time_slack_s = time_slack_s
        self._last: dict[str, _SourceState] = {}
        self._candidate: dict[str, _SourceState] = {}
        self._seen: dict[str, deque[tuple[int, float]]] = {}
        self.restarts = 0

    def _continues(self, state: _SourceState, seq: int, t: float) -> bool:
        in_order = t >= state.t - self.time_slack_s
        return in_order and 0 < seq - state.seq <= self._jump_bound(state, t)

    def _jump_bound(self, state: _SourceState, t: float) -> float:
        return self.max_seq_jump + self.seq_jump_per_s * max(0.0, t - state.t)

    def check(self, source: str, seq: int, t: float, now: float) -> None:
        """Accept (and remember) or raise ``WireError`` with the reason."""
        if self.max_age_s > 0 and t < now - self.max_age_s:
            raise WireError(DropReason.STALE, f"{source}: t={t:.3f} older than {self.max_age_s}s")
        if self.max_future_s > 0 and t > now + self.max_future_s:
            raise WireError(DropReason.FUTURE, f"{source}: t={t:.3f} ahead of now={now:.3f}")
        last = self._last.get(source)
        seen = self._seen.get(source)
        if seen is None:
            seen = self._seen[source] = deque(maxlen=REPLAY_MEMORY)
        if last is None or (  # self._continues(last, seq, t), inline: this runs per round
            t >= last.t - self.time_slack_s
            and 0 < seq - last.seq <= self.max_seq_jump + self.seq_jump_per_s * max(0.0, t - last.t)
        ):
            if last is None:
                self._last[source] = _SourceState(seq, t)
            else:  # in place: this runs per round
                last.seq, last.t = seq, t
            if self._candidate:
                self._candidate.pop(source, None)
            seen.append((seq, t))
            return
        if (seq, t) in seen:  # accepted before, again: never a restart, and it breaks a run
            self._candidate.pop(source, None)
            raise WireError(
                DropReason.DUPLICATE if seq == last.seq else DropReason.OUT_OF_ORDER,
                f"{source}: seq {seq} at t={t:.3f} was accepted before (a replay)",
            )
        cand = self._candidate.get(source)
        if cand is not None and self._continues(cand, seq, t):
            cand.seq, cand.t, cand.run = seq, t, cand.run + 1
        else:
            cand = self._candidate[source] = _SourceState(seq, t)
        if cand.run >= self.restart_confirm:
            self.restarts += 1
            self._last[source] = _SourceState(seq, t)
            del self._candidate[source]
            seen.append((seq, t))
            return
        if seq == last.seq:
            raise WireError(DropReason.DUPLICATE, f"{source}: seq {seq} again")
        if seq - last.seq > (bound := self._jump_bound(last, t)):
            raise WireError(
                DropReason.SEQ_JUMP,
                f"{source}: seq {seq} jumps {seq - last.seq} past {last.seq} (> {bound:.0f}: "
                f"{self.max_seq_jump} + {self.seq_jump_per_s:.0f}/s of t; accepted once "
                f"{self.restart_confirm} in a row continue)",
            )
        if seq > last.seq:
            raise WireError(
                DropReason.OUT_OF_ORDER,
                f"{source}: seq {seq} after {last.seq} but t={t:.3f} is "
                f"{last.t - t:.3f}s older than the last accepted",
            )
        raise WireError(DropReason.OUT_OF_ORDER, f"{source}: seq {seq} after {last.seq}")

    def last_seq(self, source: str) -> int | None:
        """The last accepted seq of ``source`` (None when unknown)."""
        last = self._last.get(source)
        return None if last is None else last.seq

    def forget_source(self, source: str) -> None:
        """Forget exactly one source (its next seq is accepted whatever it is)."""
        self._last.pop(source, None)
        self._candidate.pop(source, None)
        self._seen.pop(source, None)

    def forget(self, prefix: str = "") -> None:
        """Forget the sources whose name starts with ``prefix`` (all by default)."""
        for table in (self._last, self._candidate, self._seen):
            for key in [k for k in table if k.startswith(prefix)]:
                del table[key]
