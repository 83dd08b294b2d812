"""How the instances of one deployment recognise each other on the bus (sharded service).

No client credential ever goes on the bus. The API instance authenticates a REST caller
itself, then forwards particle and action requests as Zenoh queries whose attachment is an
HMAC-SHA256 over what is forwarded (key, selector parameters, payload, time, a nonce and the
sender's instance id); the shard answers only requests that verify, are at most
``max_skew_s`` old and whose nonce it has not seen, and signs its reply (bound to the
request's nonce); the API instance serves only a reply that verifies. Shards sign every pose
they publish (attachment over the key and payload), and a mirroring API instance keeps only
poses that verify.

The key is derived (HMAC, one way) from the deployment's tokens (``RFIDLOC_API_TOKEN``,
``RFIDLOC_READ_TOKEN``), which every instance of one deployment shares: a process on the bus
that does not know the tokens can neither read them off the bus nor forge a request, a reply
or a pose. With no token set there is no key: nothing is signed or checked, and the bus is
as trusted as the host (docs/deployment.md, "Security").
"""

from __future__ import annotations

import hashlib
import hmac
import json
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
    """The attachment of a reply or a pose."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    instance: str = Field(max_length=128)
    mac: str | None = Field(default=None, max_length=128)


@dataclass
class BusAuth:
    """One instance's signer and verifier (see the module docstring); ``key`` None: open."""

    key: bytes | None
    instance: str
    max_skew_s: float = 30.0
    _seen: dict[str, float] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    @classmethod
    def from_tokens(cls, instance: str, *tokens: str | None) -> BusAuth:
        """The key of a deployment whose tokens are ``tokens`` (None if none is set)."""
        secret = "\0".join(t or "" for t in tokens)
        key = None if not any(tokens) else hmac.new(_CONTEXT, secret.encode(), "sha256").digest()
        return cls(key, instance)

    @property
    def enabled(self) -> bool:
        """Whether messages are signed and checked."""
        return self.key is not None

    def _mac(self, *parts: Any) -> str:
        assert self.key is not None
        msg = json.dumps(parts, separators=(",", ":"), sort_keys=True).encode()
        return hmac.new(self.key, msg, hashlib.sha256).hexdigest()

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
        try:
            stamp = _Stamp.model_validate_json(attachment or b"")
        except ValidationError:
            raise Unauthenticated("no valid instance stamp in the attachment") from None
        if self.key is None:
            return stamp.nonce
        want = self._mac("req", key, params, _digest(payload), stamp.t, stamp.nonce, stamp.instance)
        if stamp.mac is None or not hmac.compare_digest(want, stamp.mac):
            raise Unauthenticated("the request's signature does not verify")
        now = time.time()
        if abs(now - stamp.t) > self.max_skew_s:
            raise Unauthenticated(f"the request is {now - stamp.t:.1f} s old")
        with self._lock:
            if stamp.nonce in self._seen:
                raise Unauthenticated("the request was replayed")
            for n in [n for n, until in self._seen.items() if until < now]:
                del self._seen[n]
            self._seen[stamp.nonce] = now + 2 * self.max_skew_s
        return stamp.nonce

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
        """The attachment of a published pose (None when open)."""
        if self.key is None:
            return None
        mac = self._mac("pose", key, _digest(payload))
        return _ReplyStamp(instance=self.instance, mac=mac).model_dump_json().encode()

    def verify_pose(self, key: str, payload: bytes, attachment: bytes | None) -> bool:
        """Whether a pose comes from an instance of this deployment (always, when open)."""
        if self.key is None:
            return True
        try:
            stamp = _ReplyStamp.model_validate_json(attachment or b"")
        except ValidationError:
            return False
        want = self._mac("pose", key, _digest(payload))
        return stamp.mac is not None and hmac.compare_digest(want, stamp.mac)


def _digest(payload: bytes | None) -> str:
    return "" if payload is None else hashlib.sha256(payload).hexdigest()
