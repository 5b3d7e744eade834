"""Message authentication with the lease key: HMAC-SHA256, sequence numbers, replay guard.

The lease grant (a query reply, which only the querier receives) carries a fresh random
key. Everything the holder sends under the lease — commands, renewals, stop/release, tune
requests — carries an `AuthTag` attachment `{"lease": id, "n": n, "seq": k, "mac": hex}`:
`mac` is HMAC-SHA256 with the key over the protocol version, robot, channel, lease id,
`n` (a counter per channel, strictly increasing), `seq` (the state a command answers, or
-1) and the payload bytes. The receiver checks the MAC (constant time), then that `n` is
above the last one accepted on that channel: a copy, a replay or an out-of-order message
is rejected. The lease id is public (it names the lease in errors); the key never leaves
the grant. The bridge signs what it sends the holder (states, its errors, progress) with
the same key, so the holder can tell the bridge's words from a forger's.

Every reply to an authenticated request (a job's outcome, the job list, a log chunk, a
stop's confirmation, a renewal) carries a `ReplyTag` attachment: HMAC with the lease key
over the request it answers (its channel and counter `n`), the operation, ok or error,
and the reply's bytes. The holder takes only a reply tagged for the very request it sent,
so a reply from anyone else (an impersonator's queryable on the same key) or one meant
for another request is rejected. Jobs are owned: `owner_proof` proves, under the current
lease, that the asker holds the job's owner key (issued in the start reply).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import re
import secrets
import threading
from dataclasses import dataclass
from typing import Any

from . import bounded

__all__ = ["AuthError", "MalformedTag", "AuthTag", "ReplyTag", "Signer", "Verifier", "new_key", "mac", "reply_mac",
           "owner_proof", "check_owner_proof", "CHANNELS", "VERSION"]

VERSION = b"urtune-mac/1"
REPLY_VERSION = b"urtune-reply/1"
OWNER_VERSION = b"urtune-owner/1"
#: holder → bridge: command, renew, lease (stop/release), tune; bridge → holder: state, error, progress
CHANNELS = ("command", "renew", "lease", "tune", "state", "error", "progress")

_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_LEASE_ID = re.compile(r"^[0-9a-f]{8,64}$")


class AuthError(ValueError):
    """A message that fails authentication: bad MAC, wrong lease, replayed or out of order."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind  # "bad_mac" | "replay" | "malformed"


class MalformedTag(AuthError):
    """An authentication attachment that is not even well-formed."""

    def __init__(self, message: str) -> None:
        super().__init__("malformed", message)


def new_key() -> bytes:
    """A fresh 256-bit lease key."""
    return secrets.token_bytes(32)


def mac(key: bytes, robot: str, channel: str, lease: str, n: int, seq: int, payload: bytes) -> str:
    """HMAC-SHA256 (hex) over everything that gives a message its meaning."""
    head = b"|".join((VERSION, robot.encode(), channel.encode(), lease.encode(), str(n).encode(), str(seq).encode()))
    return hmac.new(key, head + b"|" + payload, hashlib.sha256).hexdigest()


@dataclass(frozen=True, slots=True)
class AuthTag:
    """The authentication attachment of one message."""

    lease: str
    n: int
    seq: int
    mac: str

    def encode(self) -> bytes:
        return b'{"lease":"%s","n":%d,"seq":%d,"mac":"%s"}' % (self.lease.encode(), self.n, self.seq, self.mac.encode())

    def to_dict(self) -> dict[str, Any]:
        return {"lease": self.lease, "n": self.n, "seq": self.seq, "mac": self.mac}

    @classmethod
    def decode(cls, raw: bytes | None, what: str = "attachment") -> "AuthTag":
        return cls.from_dict(bounded.loads_object(raw, what, bounded.COMMAND, MalformedTag), what)

    @classmethod
    def from_dict(cls, d: dict[str, Any], what: str = "attachment") -> "AuthTag":
        lease, n, seq, m = d.get("lease"), d.get("n"), d.get("seq", -1), d.get("mac")
        if not isinstance(lease, str) or not _LEASE_ID.match(lease):
            raise MalformedTag(f"{what}.lease: expected the lease id")
        for name, v, low in (("n", n, 1), ("seq", seq, -1)):
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v < 2**62:
                raise MalformedTag(f"{what}.{name}: expected an integer ≥ {low}")
        if not isinstance(m, str) or not _HEX64.match(m):
            raise MalformedTag(f"{what}.mac: expected 64 hex digits")
        return cls(lease, n, seq, m)  # type: ignore[arg-type]


def reply_mac(key: bytes, robot: str, lease: str, channel: str, n: int, op: str, ok: bool, meta: bytes, payload: bytes) -> str:
    """HMAC-SHA256 (hex) of a reply: the request it answers (channel, n), its operation,
    ok or error, its metadata and its bytes."""
    head = b"|".join((REPLY_VERSION, robot.encode(), lease.encode(), channel.encode(), str(n).encode(), op.encode(),
                      b"ok" if ok else b"err", str(len(meta)).encode()))
    return hmac.new(key, head + b"|" + meta + payload, hashlib.sha256).hexdigest()


def owner_proof(owner_key: bytes, robot: str, lease: str, op: str, job: str) -> str:
    """Proof (hex) that the asker holds `job`'s owner key, bound to this lease and request
    kind: a proof seen on the network is worthless under any other lease."""
    msg = b"|".join((OWNER_VERSION, robot.encode(), lease.encode(), op.encode(), job.encode()))
    return hmac.new(owner_key, msg, hashlib.sha256).hexdigest()


def check_owner_proof(owner_key: bytes, robot: str, lease: str, op: str, job: str, proof: Any) -> bool:
    """Whether `proof` is `owner_proof(owner_key, ...)` (constant time)."""
    if not isinstance(proof, str) or not _HEX64.match(proof):
        return False
    return hmac.compare_digest(owner_proof(owner_key, robot, lease, op, job), proof)


@dataclass(frozen=True, slots=True)
class ReplyTag:
    """The authentication attachment of a reply to an authenticated request."""

    lease: str
    channel: str
    n: int
    op: str
    ok: bool
    mac: str
    meta: bytes = b""  # JSON text the reply carries besides its payload (a log chunk's offsets)

    def encode(self) -> bytes:
        d: dict[str, Any] = {"lease": self.lease, "ch": self.channel, "n": self.n, "op": self.op, "ok": self.ok,
                             "mac": self.mac}
        if self.meta:
            d["meta"] = self.meta.decode()
        return json.dumps(d, separators=(",", ":")).encode()

    @classmethod
    def decode(cls, raw: bytes | None) -> "ReplyTag":
        d = bounded.loads_object(raw, "reply attachment", bounded.COMMAND, MalformedTag)
        lease, ch, n, op, ok, m, meta = (d.get(k) for k in ("lease", "ch", "n", "op", "ok", "mac", "meta"))
        if not isinstance(lease, str) or not _LEASE_ID.match(lease):
            raise MalformedTag("reply attachment.lease: expected the lease id")
        if ch not in CHANNELS or not isinstance(op, str) or len(op) > 32 or not isinstance(ok, bool):
            raise MalformedTag("reply attachment: expected channel, op and ok")
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n < 2**62:
            raise MalformedTag("reply attachment.n: expected an integer ≥ 1")
        if not isinstance(m, str) or not _HEX64.match(m):
            raise MalformedTag("reply attachment.mac: expected 64 hex digits")
        if meta is not None and not isinstance(meta, str):
            raise MalformedTag("reply attachment.meta: expected JSON text")
        return cls(lease, ch, n, op, ok, m, (meta or "").encode())


class Signer:
    """Signs messages of one lease: one strictly increasing counter per channel."""

    def __init__(self, key: bytes, robot: str, lease: str) -> None:
        self.key, self.robot, self.lease = key, robot, lease
        self._n = {c: 0 for c in CHANNELS}
        self._lock = threading.Lock()

    def tag(self, channel: str, payload: bytes, seq: int = -1) -> AuthTag:
        with self._lock:
            self._n[channel] += 1
            n = self._n[channel]
        return AuthTag(self.lease, n, seq, mac(self.key, self.robot, channel, self.lease, n, seq, payload))

    def attachment(self, channel: str, payload: bytes, seq: int = -1) -> bytes:
        return self.tag(channel, payload, seq).encode()

    def reply(self, channel: str, n: int, op: str, ok: bool, payload: bytes, meta: bytes = b"") -> bytes:
        """The attachment of a reply to request `n` on `channel` (the bridge's side)."""
        m = reply_mac(self.key, self.robot, self.lease, channel, n, op, ok, meta, payload)
        return ReplyTag(self.lease, channel, n, op, ok, m, meta).encode()


class Verifier:
    """Checks messages of one lease: MAC first, then `n` above the last accepted per channel."""

    def __init__(self, key: bytes, robot: str, lease: str) -> None:
        self.key, self.robot, self.lease = key, robot, lease
        self._last = {c: 0 for c in CHANNELS}
        self._lock = threading.Lock()

    def check(self, channel: str, tag: AuthTag, payload: bytes) -> None:
        """Raise AuthError unless `tag` authenticates `payload` on `channel` and is new."""
        if not secrets.compare_digest(tag.lease, self.lease):
            raise AuthError("bad_mac", "not the current lease")
        want = mac(self.key, self.robot, channel, self.lease, tag.n, tag.seq, payload)
        if not hmac.compare_digest(want, tag.mac):
            raise AuthError("bad_mac", "message authentication failed")
        with self._lock:
            if tag.n <= self._last[channel]:
                raise AuthError("replay", f"{channel} #{tag.n} replayed or out of order (last accepted #{self._last[channel]})")
            self._last[channel] = tag.n

    def check_reply(self, channel: str, n: int, op: str, attachment: bytes | None, payload: bytes) -> ReplyTag:
        """The tag of a reply to our request `n` on `channel`; AuthError unless the bridge
        signed exactly that (another lease, request or operation: rejected)."""
        tag = ReplyTag.decode(attachment)
        if not secrets.compare_digest(tag.lease, self.lease) or tag.channel != channel or tag.n != n or tag.op != op:
            raise AuthError("bad_mac", "a reply to another request")
        want = reply_mac(self.key, self.robot, self.lease, channel, n, op, tag.ok, tag.meta, payload)
        if not hmac.compare_digest(want, tag.mac):
            raise AuthError("bad_mac", "reply authentication failed")
        return tag
