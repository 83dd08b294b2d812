"""How the instances of one deployment recognise each other on the bus (sharded service).

No client credential ever goes on the bus. The API instance authenticates a REST caller
itself, then forwards particle and action requests as Zenoh queries whose attachment is an
HMAC-SHA256 over what is forwarded (key, selector parameters, payload, time, a nonce and the
sender's instance id); the shard answers only requests that verify, are at most
``max_skew_s`` old and whose nonce it has not seen, and signs its reply (bound to the
request's nonce); the API instance serves only a reply that verifies. Shards sign every pose
they publish (attachment over the key and payload), and a mirroring API instance keeps only
poses that verify.

The service also signs its answers to pose queries (bound to the query's nonce when the
query carries a stamp, so an answer cannot be replayed to another query) and may take
stamped pose queries from key holders (:class:`rfidloc_client.zenoh_poses.ZenohPoses` given
the key): those are served in a lane of their own, whatever the unauthenticated queriers do.

The key is the deployment's bus key (``RFIDLOC_BUS_KEY``, shared with the instances and with
the consumers that verify poses), else derived (HMAC, one way) from the deployment's tokens
(``RFIDLOC_API_TOKEN``, ``RFIDLOC_READ_TOKEN``), which only the instances then know: a process
on the bus without the key can neither read it off the bus nor forge a request, a reply or a
pose. With neither set there is no key: nothing is signed or checked, and the bus is as
trusted as the host (docs/deployment.md, "Security"). Readers, bridges and emulators given
the bus key or their source key sign their reads and odometry too (:class:`InputSigner`); the
service requires it with ``RFIDLOC_REQUIRE_SIGNED_INPUTS``. Every holder of the key can sign
poses: HMAC authenticates the deployment, not one instance.

Reads and odometry are signed per source: reader ``R`` of site ``S`` signs with
:func:`source_key` of ``S/reader/R``, robot ``B`` with that of ``S/robot/B`` (HKDF-SHA256 of
the bus key, RFC 5869, info = :data:`SOURCE_INFO` + the source id), and the service derives the
key a message needs from the source its key expression names (a robot's key also signs the
reads of the readers it carries). So a holder of one source's key (``rfidloc keys derive``,
:class:`InputSigner`) cannot sign for another, and nothing on the bus reveals the bus key.

Each source's key has a generation (default 1; from generation 2 on the HKDF info ends with
``\\0`` and the number, so generation 1 is the key issued before generations): the service
takes the generation in force for each source (``RFIDLOC_SOURCE_KEY_GENERATIONS``,
:func:`parse_generations`; 0 revokes the source entirely), and a message signed with a key of
an earlier generation that verifies is :class:`RevokedKey` (a stolen reader's key in use).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, ValidationError

_CONTEXT = b"rfidloc bus v1"


SOURCE_SALT = b"rfidloc source keys v1"
"""HKDF salt of the per-source input keys."""
SOURCE_INFO = b"rfidloc input signer v1\0"
"""HKDF info label of the per-source input keys; the source id follows it."""
MAX_KEPT_SOURCES = 4096
"""Sources whose derived input key a :class:`BusAuth` keeps (the first ones seen)."""
SOURCE_KEY_PREFIX = "rfidloc-sk2"
"""How an issued source key starts: ``rfidloc-sk2:{source}:{generation}:{base64url key}``."""
SOURCE_KEY_PREFIX_V1 = "rfidloc-sk1"
"""An issued key of before generations, ``rfidloc-sk1:{source}:{base64url key}``: generation 1."""
MAX_GENERATION = 1_000_000
"""The largest generation of a source key."""
GENERATIONS_ENV = "RFIDLOC_SOURCE_KEY_GENERATIONS"
"""The setting naming each source whose key generation is not 1 (:func:`parse_generations`)."""
GENERATIONS_FILE_ENV = "RFIDLOC_SOURCE_KEY_GENERATIONS_FILE"
"""The setting naming a file of generations merged over :data:`GENERATIONS_ENV`
(:func:`read_generations_file`), which the service reads again when it changes."""


class Unauthenticated(ValueError):
    """A bus message that does not verify; the message says why (one line)."""


class WrongSigner(Unauthenticated):
    """A read or odometry message signed by a source that may not sign on its key."""


class RevokedKey(Unauthenticated):
    """A read or odometry message that verifies with a revoked key of its signer: a key of
    a generation before the one in force, or any key of a source revoked entirely."""

    def __init__(self, source: str, generation: int, current: int) -> None:
        in_force = "revoked entirely" if current == 0 else f"generation {current} in force"
        super().__init__(f"{source!r} signed with its revoked generation {generation} ({in_force})")
        self.source, self.generation, self.current = source, generation, current


def hkdf_sha256(ikm: bytes, salt: bytes, info: bytes, length: int = 32) -> bytes:
    """HKDF-SHA256 (RFC 5869): extract with ``salt``, expand with ``info`` to ``length``."""
    prk = hmac.new(salt, ikm, "sha256").digest()
    out, block = b"", b""
    for i in range(1, -(-length // 32) + 1):
        block = hmac.new(prk, block + info + bytes([i]), "sha256").digest()
        out += block
    return out[:length]


def source_key(master: bytes, source: str, generation: int = 1) -> bytes:
    """The input key of ``source`` (``S/reader/R`` or ``S/robot/B``) of ``generation`` under
    the bus key's HMAC key ``master`` (:func:`bus_key`); one way: it reveals neither
    ``master`` nor the key of another source or generation. HKDF info: :data:`SOURCE_INFO`,
    the source, and from generation 2 on ``\\0`` and the generation in decimal."""
    if not 1 <= generation <= MAX_GENERATION:
        raise ValueError(f"a key's generation is 1 to {MAX_GENERATION}, not {generation}")
    info = SOURCE_INFO + source.encode()
    if generation != 1:
        info += b"\0" + str(generation).encode()
    return hkdf_sha256(master, SOURCE_SALT, info)


def check_source(source: str) -> str:
    """``source`` if it is ``SITE/reader/ID`` or ``SITE/robot/ID`` (valid key chunks), else
    ``ValueError`` naming it."""
    from rfidloc import wire

    parts = source.split("/")
    try:
        if len(parts) != 3 or parts[1] not in ("reader", "robot"):
            raise ValueError
        wire.check_chunk(parts[0], "site")
        wire.check_chunk(parts[2], f"{parts[1]} id")
    except ValueError:
        raise ValueError(f"{source!r} is not SITE/reader/ID or SITE/robot/ID") from None
    return source


def parse_generations(
    value: str | Mapping[str, Any] | None, name: str = GENERATIONS_ENV
) -> dict[str, int]:
    """The key generation in force of each source named: ``S/reader/R=2,S/robot/B=0`` (commas
    or spaces between entries) or a JSON object; 0 revokes the source entirely, an unnamed
    source has generation 1. ``ValueError`` naming ``name`` and the bad entry."""
    if value is None:
        return {}
    pairs: list[tuple[str, Any]]
    if isinstance(value, Mapping):
        pairs = list(value.items())
    elif value.strip().startswith("{"):
        try:
            pairs = json.loads(value, object_pairs_hook=list)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{name}: not a JSON object ({exc.msg})") from None
    else:
        pairs = []
        for entry in value.replace(",", " ").split():
            source, eq, number = entry.rpartition("=")
            if not eq:
                raise ValueError(f"{name}: entry {entry!r} is not SOURCE=GENERATION")
            pairs.append((source, number))
    out: dict[str, int] = {}
    for source, raw in pairs:
        entry = f"{source}={raw}"
        try:
            check_source(str(source))
        except ValueError as exc:
            raise ValueError(f"{name}: entry {entry!r}: {exc}") from None
        generation = -1
        if isinstance(raw, int) and not isinstance(raw, bool):
            generation = raw
        elif isinstance(raw, str) and raw.strip().isdigit():
            generation = int(raw)
        if not 0 <= generation <= MAX_GENERATION:
            raise ValueError(
                f"{name}: entry {entry!r}: the generation is an integer, 0 (revoked) to "
                f"{MAX_GENERATION}"
            )
        if out.get(source, generation) != generation:
            raise ValueError(f"{name}: {source!r} is given two generations")
        out[source] = generation
    return out


def read_generations_file(path: str | os.PathLike[str]) -> dict[str, int]:
    """The generations of the file ``path``: :func:`parse_generations` syntax, one or more
    entries a line, ``#`` starting a comment, or a JSON object. ``ValueError`` naming the
    file and the bad entry, or why it cannot be read."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
        raise ValueError(f"{GENERATIONS_FILE_ENV} {path}: cannot be read ({reason})") from None
    if not text.strip().startswith("{"):
        text = "\n".join(line.partition("#")[0] for line in text.splitlines())
    return parse_generations(text, f"{GENERATIONS_FILE_ENV} {path}")


def generations_from_env(environ: Mapping[str, str] | None = None) -> dict[str, int]:
    """The generations in force by the environment: :data:`GENERATIONS_ENV`, with the file
    :data:`GENERATIONS_FILE_ENV` names merged over it (the file wins); ``ValueError`` naming
    the variable, or the file, and the bad entry."""
    env = os.environ if environ is None else environ
    generations = parse_generations(env.get(GENERATIONS_ENV))
    if path := env.get(GENERATIONS_FILE_ENV, "").strip():
        generations |= read_generations_file(path)
    return generations


def reader_source(site: str, reader_id: str) -> str:
    return f"{site}/reader/{reader_id}"


def robot_source(site: str, robot_id: str) -> str:
    return f"{site}/robot/{robot_id}"


def input_source(key: str) -> str | None:
    """The source a reads or odometry key expression names (``rfid/v1/S/reads/R``:
    ``S/reader/R``; ``rfid/v1/S/odom/B``: ``S/robot/B``), else None."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != "rfid" or parts[1] != "v1":
        return None
    kind = {"reads": "reader", "odom": "robot"}.get(parts[3])
    return None if kind is None else f"{parts[2]}/{kind}/{parts[4]}"


class IssuedKey(NamedTuple):
    """An issued source key: its source, generation and key."""

    source: str
    generation: int
    key: bytes


def format_source_key(source: str, key: bytes, generation: int = 1) -> str:
    """An issued source key as text (what ``rfidloc keys derive`` prints)."""
    encoded = base64.urlsafe_b64encode(key).decode().rstrip("=")
    return f"{SOURCE_KEY_PREFIX}:{source}:{generation}:{encoded}"


def parse_source_key(text: str) -> IssuedKey:
    """The issued source key ``text`` (``rfidloc-sk1:...``, of before generations: generation
    1); ``ValueError`` (not naming the key) if it is not one."""
    prefix, _, rest = text.strip().partition(":")
    generation = "1"
    if prefix == SOURCE_KEY_PREFIX:
        source, _, encoded = rest.rpartition(":")
        source, _, generation = source.rpartition(":")
    else:
        source, _, encoded = rest.rpartition(":")
    if (
        prefix not in (SOURCE_KEY_PREFIX, SOURCE_KEY_PREFIX_V1)
        or source.count("/") != 2
        or not encoded
    ):
        raise ValueError(
            f"not a source key ({SOURCE_KEY_PREFIX}:SITE/reader|robot/ID:GENERATION:KEY)"
        )
    if not generation.isdigit() or not 1 <= int(generation) <= MAX_GENERATION:
        raise ValueError(f"the source key's generation is not 1 to {MAX_GENERATION}")
    try:
        key = base64.urlsafe_b64decode(encoded + "=" * (-len(encoded) % 4))
    except ValueError:
        raise ValueError("the source key's key part is not base64url") from None
    if len(key) != 32:
        raise ValueError("the source key's key part is not 32 bytes")
    return IssuedKey(source, int(generation), key)


def is_source_key(text: str) -> bool:
    return text.strip().startswith((SOURCE_KEY_PREFIX + ":", SOURCE_KEY_PREFIX_V1 + ":"))


class _Stamp(BaseModel):
    """The attachment of a forwarded request."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    instance: str = Field(max_length=128)
    t: float
    nonce: str = Field(min_length=16, max_length=64)
    mac: str | None = Field(default=None, max_length=128)


class _ReplyStamp(BaseModel):
    """The attachment of a reply or a pose (``t``: when a pose or pose reply was signed)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    instance: str = Field(max_length=128)
    mac: str | None = Field(default=None, max_length=128)
    t: float | None = None


def bus_key(secret: str) -> bytes:
    """The HMAC key of a deployment's ``RFIDLOC_BUS_KEY`` (also what a consumer derives)."""
    return hmac.new(_CONTEXT, b"bus-key\0" + secret.encode(), "sha256").digest()


@dataclass
class BusAuth:
    """One instance's signer and verifier (see the module docstring); ``key`` None: open;
    ``generations``: the key generation in force of each source that is not at 1."""

    key: bytes | None
    instance: str
    max_skew_s: float = 30.0
    _seen: dict[str, float] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    generations: dict[str, int] = field(default_factory=dict)  # source -> in force (else 1)
    _keyed: tuple[bytes, Any] | None = None
    _sources: dict[tuple[str, int], Any] = field(default_factory=dict)  # its key's HMAC state

    @classmethod
    def from_tokens(cls, instance: str, *tokens: str | None) -> BusAuth:
        """The key of a deployment whose tokens are ``tokens`` (None if none is set)."""
        secret = "\0".join(t or "" for t in tokens)
        key = None if not any(tokens) else hmac.new(_CONTEXT, secret.encode(), "sha256").digest()
        return cls(key, instance)

    @classmethod
    def from_settings(
        cls,
        instance: str,
        key: str | None,
        *tokens: str | None,
        generations: Mapping[str, int] | None = None,
    ) -> BusAuth:
        """The bus key ``key`` (``RFIDLOC_BUS_KEY``) if set, else :meth:`from_tokens`;
        ``generations``: ``RFIDLOC_SOURCE_KEY_GENERATIONS``."""
        auth = cls(bus_key(key), instance) if key else cls.from_tokens(instance, *tokens)
        auth.generations = dict(generations or {})
        return auth

    @property
    def enabled(self) -> bool:
        """Whether messages are signed and checked."""
        return self.key is not None

    def _mac(self, *parts: Any) -> str:
        assert self.key is not None
        if self._keyed is None or self._keyed[0] != self.key:  # the key's HMAC state, once
            self._keyed = (self.key, hmac.new(self.key, digestmod=hashlib.sha256))
        mac = self._keyed[1].copy()
        mac.update(json.dumps(parts, separators=(",", ":"), sort_keys=True).encode())
        return mac.hexdigest()

    # ------------------------------------------------------------ forwarded requests

    def sign_request(
        self, key: str, params: dict[str, str], payload: bytes | None
    ) -> tuple[str, bytes]:
        """(nonce, attachment) of a forwarded request."""
        nonce = secrets.token_hex(16)
        t = time.time()
        mac = None
        if self.key is not None:
            mac = self._mac("req", key, params, _digest(payload), t, nonce, self.instance)
        stamp = _Stamp(instance=self.instance, t=t, nonce=nonce, mac=mac)
        return nonce, stamp.model_dump_json().encode()

    def verify_request(
        self, key: str, params: dict[str, str], payload: bytes | None, attachment: bytes | None
    ) -> str:
        """The request's nonce (to sign the reply with); ``Unauthenticated`` if it fails."""
        return self._check_request(key, params, payload, attachment).nonce

    def request_instance(
        self, key: str, params: dict[str, str], payload: bytes | None, attachment: bytes | None
    ) -> str | None:
        """The instance whose stamp a forwarded request carries if it verifies and is recent
        (its nonce is not consumed: :meth:`verify_request` does that), else None; None when
        open."""
        if self.key is None:
            return None
        try:
            return self._check_request(key, params, payload, attachment, once=False).instance
        except Unauthenticated:
            return None

    def sign_query(self, key: str) -> tuple[str, bytes]:
        """(nonce, attachment) of a key holder's pose query on ``key`` (a key expression)."""
        return self.sign_request(key, {}, None)

    def verify_query(self, key: str, attachment: bytes | None) -> tuple[str, str]:
        """(nonce, claimed instance) of a pose query a key holder stamped, at most
        ``max_skew_s`` old and not seen before; ``Unauthenticated`` otherwise (and always
        when open: an open bus has no key holders)."""
        if self.key is None:
            raise Unauthenticated("no bus key here")
        stamp = self._check_request(key, {}, None, attachment)
        return stamp.nonce, stamp.instance

    def _check_request(
        self,
        key: str,
        params: dict[str, str],
        payload: bytes | None,
        attachment: bytes | None,
        *,
        once: bool = True,
    ) -> _Stamp:
        """The stamp if it verifies and is recent (``once``: and its nonce is new, then
        consumed); ``Unauthenticated`` otherwise."""
        try:
            stamp = _Stamp.model_validate_json(attachment or b"")
        except ValidationError:
            raise Unauthenticated("no valid instance stamp in the attachment") from None
        if self.key is None:
            return stamp
        want = self._mac("req", key, params, _digest(payload), stamp.t, stamp.nonce, stamp.instance)
        if stamp.mac is None or not hmac.compare_digest(want, stamp.mac):
            raise Unauthenticated("the request's signature does not verify")
        now = time.time()
        if abs(now - stamp.t) > self.max_skew_s:
            raise Unauthenticated(f"the request is {now - stamp.t:.1f} s old")
        if not once:
            return stamp
        with self._lock:
            if stamp.nonce in self._seen:
                raise Unauthenticated("the request was replayed")
            for n in [n for n, until in self._seen.items() if until < now]:
                del self._seen[n]
            self._seen[stamp.nonce] = now + 2 * self.max_skew_s
        return stamp

    # ------------------------------------------------------------ replies

    def sign_reply(self, nonce: str, ok: bool, payload: bytes) -> bytes:
        """The attachment of a reply (``ok``) or the ``mac`` of an error reply's body."""
        mac = None if self.key is None else self._mac("rep", nonce, ok, _digest(payload))
        return _ReplyStamp(instance=self.instance, mac=mac).model_dump_json().encode()

    def verify_reply(self, nonce: str, ok: bool, payload: bytes, attachment: bytes | None) -> str:
        """The replying instance; ``Unauthenticated`` unless the reply verifies."""
        try:
            stamp = _ReplyStamp.model_validate_json(attachment or b"")
        except ValidationError:
            raise Unauthenticated("the reply carries no valid instance stamp") from None
        if self.key is not None:
            want = self._mac("rep", nonce, ok, _digest(payload))
            if stamp.mac is None or not hmac.compare_digest(want, stamp.mac):
                raise Unauthenticated(f"the reply of {stamp.instance!r} does not verify")
        return stamp.instance

    # ------------------------------------------------------------ poses

    def sign_pose(self, key: str, payload: bytes) -> bytes | None:
        """The attachment of a published pose (None when open): over the key, the payload,
        the time of signing and this instance."""
        return self._sign_pose("pose", "", key, payload)

    def verify_pose(self, key: str, payload: bytes, attachment: bytes | None) -> bool:
        """Whether a pose comes from a holder of the key, signed at most ``max_skew_s`` ago
        (always, when open); :class:`Freshness` refuses a replay within that window."""
        return self._verify_pose("pose", "", key, payload, attachment) is not None

    def pose_time(self, key: str, payload: bytes, attachment: bytes | None) -> float | None:
        """:meth:`verify_pose`, giving the time the pose was signed (None: it does not
        verify; 0.0 when open)."""
        return self._verify_pose("pose", "", key, payload, attachment)

    def sign_pose_reply(self, nonce: str, key: str, payload: bytes) -> bytes | None:
        """The attachment of one reply to a pose query whose stamp had ``nonce`` ('' for a
        query without a stamp: then only the window bounds a replay)."""
        return self._sign_pose("poseq", nonce, key, payload)

    def verify_pose_reply(
        self, nonce: str, key: str, payload: bytes, attachment: bytes | None
    ) -> bool:
        """Whether a reply to our pose query of ``nonce`` comes from a holder of the key."""
        return self._verify_pose("poseq", nonce, key, payload, attachment) is not None

    # ------------------------------------------------------------ reads and odometry

    def input_time(
        self, key: str, payload: bytes, attachment: bytes | None, signers: Sequence[str]
    ) -> float:
        """The time a read or odometry message on ``key`` was signed, if its stamp names one
        of ``signers`` (the sources that may sign on ``key``) and verifies with that source's
        key of the generation in force, at most ``max_skew_s`` ago (0.0 when open).
        :class:`WrongSigner` if it names another source, :class:`RevokedKey` if it verifies
        (and is recent) with a revoked generation of its signer's key, :class:`Unauthenticated`
        if it does not verify (or names a generation not yet in force); :class:`Freshness` on
        the time refuses one put again within the window."""
        if self.key is None:
            return 0.0
        try:
            stamp = _InputStamp.model_validate_json(attachment or b"")
        except ValidationError:
            raise Unauthenticated("no valid input stamp") from None
        if stamp.signer not in signers:
            raise WrongSigner(f"{stamp.signer!r} may not sign on {key}")
        current = self.generations.get(stamp.signer, 1)
        if current != 0 and stamp.generation > current:
            raise Unauthenticated(
                f"generation {stamp.generation} of {stamp.signer!r} is not in force ({current})"
            )
        mac = self._source_mac(stamp.signer, stamp.generation)
        mac.update(_input_parts(stamp.signer, key, payload, stamp.t, stamp.instance))
        if not hmac.compare_digest(mac.hexdigest(), stamp.mac):
            raise Unauthenticated(f"the signature of {stamp.signer!r} does not verify")
        if abs(time.time() - stamp.t) > self.max_skew_s:
            raise Unauthenticated(f"signed {time.time() - stamp.t:.1f} s ago")
        if stamp.generation != current:  # below it, or any when revoked entirely
            raise RevokedKey(stamp.signer, stamp.generation, current)
        return stamp.t

    def _source_mac(self, source: str, generation: int) -> Any:
        """A fresh HMAC state of ``source``'s input key of ``generation`` (derived once for
        generation 1 and the one in force, for at most :data:`MAX_KEPT_SOURCES` sources; any
        other each time, so stamps naming many sources or generations cannot grow the
        cache)."""
        assert self.key is not None
        kept = generation in (1, self.generations.get(source, 1))
        with self._lock:
            base = self._sources.get((source, generation)) if kept else None
            if base is None:
                secret = source_key(self.key, source, generation)
                base = hmac.new(secret, digestmod=hashlib.sha256)
                if kept and len(self._sources) < MAX_KEPT_SOURCES:
                    self._sources[source, generation] = base
        return base.copy()

    def _sign_pose(self, kind: str, nonce: str, key: str, payload: bytes) -> bytes | None:
        if self.key is None:
            return None
        t = time.time()
        mac = self._mac(kind, nonce, key, _digest(payload), t, self.instance)
        return json.dumps({"instance": self.instance, "mac": mac, "t": t}).encode()

    def _verify_pose(
        self, kind: str, nonce: str, key: str, payload: bytes, attachment: bytes | None
    ) -> float | None:
        if self.key is None:
            return 0.0
        try:
            stamp = _ReplyStamp.model_validate_json(attachment or b"")
        except ValidationError:
            return None
        if stamp.mac is None or stamp.t is None:
            return None
        want = self._mac(kind, nonce, key, _digest(payload), stamp.t, stamp.instance)
        if not hmac.compare_digest(want, stamp.mac):
            return None
        if abs(time.time() - stamp.t) > self.max_skew_s:
            return None
        return stamp.t


class _InputStamp(BaseModel):
    """The attachment of a signed read or odometry message (``generation``: of the signer's
    key; left out at 1, as publishers of before generations sign)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    instance: str = Field(max_length=128)
    signer: str = Field(max_length=256)
    t: float
    mac: str = Field(max_length=128)
    generation: int = Field(1, ge=1, le=MAX_GENERATION, strict=True)


def _input_parts(signer: str, key: str, payload: bytes, t: float, instance: str) -> bytes:
    return json.dumps(
        ["input", signer, key, _digest(payload), t, instance], separators=(",", ":")
    ).encode()


@dataclass
class InputSigner:
    """How a reader, bridge, emulator or replay signs the reads and odometry it puts
    (``keys``: source -> its key, :func:`source_key`, of generation ``generations[source]``,
    default 1; ``master``: the bus key's HMAC key, from which it derives the key of each
    source it signs for, of the generation in ``generations``: 0 signs nothing). Open
    (signs nothing) with neither."""

    instance: str
    keys: dict[str, bytes] = field(default_factory=dict)
    master: bytes | None = None
    generations: dict[str, int] = field(default_factory=dict)

    @classmethod
    def from_env(cls, instance: str) -> InputSigner:
        """``RFIDLOC_SOURCE_KEY`` (issued source keys, separated by spaces or commas) if
        set, else ``RFIDLOC_BUS_KEY`` (the bus key, or an issued source key) with the
        generations of ``RFIDLOC_SOURCE_KEY_GENERATIONS``; ``ValueError`` for a malformed
        one or a bus key shorter than 16 characters (the message names the variable, never
        the key)."""
        issued = os.environ.get("RFIDLOC_SOURCE_KEY", "").replace(",", " ").split()
        secret = os.environ.get("RFIDLOC_BUS_KEY", "").strip()
        if issued:
            return cls.of_issued(instance, issued, "RFIDLOC_SOURCE_KEY")
        if is_source_key(secret):
            return cls.of_issued(instance, [secret], "RFIDLOC_BUS_KEY")
        if secret and len(secret) < 16:
            raise ValueError("RFIDLOC_BUS_KEY must be at least 16 characters")
        generations = generations_from_env()
        return cls(instance, master=bus_key(secret) if secret else None, generations=generations)

    @classmethod
    def of_issued(cls, instance: str, issued: Iterable[str], name: str = "") -> InputSigner:
        """The signer holding the issued source keys ``issued``."""
        signer = cls(instance)
        for text in issued:
            try:
                source, generation, key = parse_source_key(text)
            except ValueError as exc:
                raise ValueError(f"{name or 'source key'}: {exc}") from None
            signer.keys[source] = key
            signer.generations[source] = generation
        return signer

    @property
    def enabled(self) -> bool:
        return self.master is not None or bool(self.keys)

    def signer_for(self, key: str, source: str | None = None) -> str | None:
        """The source this signer signs ``key`` as: ``source`` if given (a ROS 2 input's
        robot), else the one the key names; held keys first, then a robot key of the same
        site (a robot's process signs its readers' reads). None: it cannot."""
        own = source or input_source(key)
        if self.master is not None or own is None or own in self.keys:
            return own
        site = own.split("/", 1)[0]
        return next((s for s in self.keys if s.startswith(f"{site}/robot/")), None)

    def sign(self, key: str, payload: bytes, source: str | None = None) -> bytes | None:
        """The attachment of ``payload`` put on ``key`` (None when open, or when this signer
        holds no key that may sign it, or its source is revoked: the service then drops it,
        counted)."""
        signer = self.signer_for(key, source) if self.enabled else None
        if signer is None:
            return None
        generation = self.generations.get(signer, 1)
        secret = self.keys.get(signer)
        if secret is None:
            if generation == 0:
                return None
            assert self.master is not None
            secret = self.keys.setdefault(signer, source_key(self.master, signer, generation))
        t = time.time()
        mac = hmac.new(secret, _input_parts(signer, key, payload, t, self.instance), "sha256")
        stamp: dict[str, Any] = {
            "instance": self.instance,
            "signer": signer,
            "t": t,
            "mac": mac.hexdigest(),
        }
        if generation != 1:
            stamp["generation"] = generation
        return json.dumps(stamp).encode()


class Freshness:
    """Refuses a signed pose that is not newer than the last one taken on its key (a replay
    of a captured pose, within the signing window): ``take(key, t)``. Keys are forgotten
    ``window_s`` after their last pose (an older one fails the window check anyway)."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._last: dict[str, float] = {}
        self._pruned = time.time()
        self._lock = threading.Lock()

    def take(self, key: str, t: float) -> bool:
        """Whether a pose signed at ``t`` on ``key`` is newer than the last one taken."""
        with self._lock:
            last = self._last.get(key)
            if last is not None and t <= last:
                return False
            self._last[key] = t
            now = time.time()
            if now - self._pruned > self.window_s:
                keep = 2 * self.window_s
                self._last = {k: v for k, v in self._last.items() if now - v <= keep}
                self._pruned = now
            return True


def _digest(payload: bytes | None) -> str:
    return "" if payload is None else hashlib.sha256(payload).hexdigest()
