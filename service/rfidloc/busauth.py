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
``RFIDLOC_BUS_KEY`` sign their reads and odometry too (:meth:`BusAuth.sign_input`); the
service requires it with ``RFIDLOC_REQUIRE_SIGNED_INPUTS``. Every holder of the key can sign:
HMAC authenticates the deployment, not one instance.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

_CONTEXT = b"rfidloc bus v1"


class Unauthenticated(ValueError):
    """A bus message that does not verify; the message says why (one line)."""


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
    """One instance's signer and verifier (see the module docstring); ``key`` None: open."""

    key: bytes | None
    instance: str
    max_skew_s: float = 30.0
    _seen: dict[str, float] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _keyed: tuple[bytes, Any] | None = None

    @classmethod
    def from_tokens(cls, instance: str, *tokens: str | None) -> BusAuth:
        """The key of a deployment whose tokens are ``tokens`` (None if none is set)."""
        secret = "\0".join(t or "" for t in tokens)
        key = None if not any(tokens) else hmac.new(_CONTEXT, secret.encode(), "sha256").digest()
        return cls(key, instance)

    @classmethod
    def from_settings(cls, instance: str, key: str | None, *tokens: str | None) -> BusAuth:
        """The bus key ``key`` (``RFIDLOC_BUS_KEY``) if set, else :meth:`from_tokens`."""
        if key:
            return cls(bus_key(key), instance)
        return cls.from_tokens(instance, *tokens)

    @property
    def enabled(self) -> bool:
        """Whether messages are signed and checked."""
        return self.key is not None

    @classmethod
    def from_env(cls, instance: str) -> BusAuth:
        """The signer of a reader, bridge or emulator: the key of ``RFIDLOC_BUS_KEY`` if set
        (``ValueError`` if shorter than 16 characters), else open (nothing signed)."""
        secret = os.environ.get("RFIDLOC_BUS_KEY", "").strip()
        if secret and len(secret) < 16:
            raise ValueError("RFIDLOC_BUS_KEY must be at least 16 characters")
        return cls(bus_key(secret) if secret else None, instance)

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

    def sign_input(self, key: str, payload: bytes) -> bytes | None:
        """The attachment of a read or odometry message a reader, bridge or emulator puts on
        ``key`` (None when open): as :meth:`sign_pose`, in a domain of its own (a signed pose
        does not verify as an input, nor the reverse)."""
        return self._sign_pose("input", "", key, payload)

    def verify_input(self, key: str, payload: bytes, attachment: bytes | None) -> bool:
        """Whether a read or odometry message comes from a holder of the key, signed at most
        ``max_skew_s`` ago (always, when open); :class:`Freshness` on :meth:`input_time`
        refuses one put again within that window."""
        return self.input_time(key, payload, attachment) is not None

    def input_time(self, key: str, payload: bytes, attachment: bytes | None) -> float | None:
        """:meth:`verify_input`, giving the time the message was signed (None: it does not
        verify; 0.0 when open)."""
        return self._verify_pose("input", "", key, payload, attachment)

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
