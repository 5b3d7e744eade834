"""The bridge's small JSON objects besides the core messages: attachments, lease and tune
requests, error reports. Documented in docs/network.md.

- command: payload `JointCommand` JSON (empty: "advance one cycle", lock-step only);
  attachment an `auth.AuthTag` with `seq` = the state the command answers.
- state attachment: `{"seq": k, "epoch": "<bridge run id>"}`, plus `lease`, `n`, `mac`
  (signed with the lease key) while a lease is held.
- lease query: payload `{"op": "acquire", "client": "...", "timeout": s}` (no attachment),
  or `{"op": "renew" | "stop" | "release"}` with an `AuthTag` attachment. The grant is
  `{"lease": id, "key": hex, "timeout", "seq", "state", "mode", "epoch"}` (a query reply:
  only the asker receives it); a refusal is an error reply `{"error": ..., "message": ...}`.
- tune query: payload `{"op": "start", "spec": {...}}`, `{"op": "result" | "collect" |
  "cancel", "job": id, "proof": hex}`, `{"op": "jobs", "proofs": {job: hex}}` or
  `{"op": "log", "job": id, "offset": n, "proof": hex}`, each with an `AuthTag`
  attachment; `proof` shows the asker owns the job (`auth.owner_proof`).
- every reply to an authenticated request (lease renew/stop/release, every tune op) is a
  reply sample with an `auth.ReplyTag` attachment, errors included (`{"error", "message"}`
  with `ok: false` in the tag); the unauthenticated refusals (no lease, malformed,
  overload) are error replies without one.
- error publication: `{"kind", "lease", "seq", "message", "epoch"}`; kinds below. Only
  rejections of *authenticated* messages name the lease (and are signed); forged or
  replayed ones are counted and ignored.

Every payload is parsed with `bounded` (size, depth and number bounds) first.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

from . import bounded
from .auth import AuthTag, MalformedTag

__all__ = [
    "WireProtocolError",
    "LEASE_OPS",
    "LEASE_PURPOSES",
    "TUNE_OPS",
    "ERROR_KINDS",
    "dumps",
    "loads_object",
    "StateTag",
    "LeaseRequest",
    "TuneRequest",
]

LEASE_OPS = ("acquire", "renew", "stop", "release")
#: What an `acquire` asks the lease for: "" to command the robot, "jobs" only to read and
#: collect the bridge's edge tunes (`urtune jobs`: granted by a read-only bridge too).
LEASE_PURPOSES = ("", "jobs")
TUNE_OPS = ("start", "result", "collect", "cancel", "jobs", "log")
ERROR_KINDS = ("malformed", "read_only", "stale", "limits", "expired", "busy", "closing", "duplicate")
_JOB_ID = re.compile(r"^[0-9a-f]{6,32}$")
_PROOF = re.compile(r"^[0-9a-f]{64}$")
#: most ownership proofs one `jobs` request may carry
MAX_PROOFS = 256


class WireProtocolError(ValueError):
    """A payload or attachment that is not what the protocol says."""


def dumps(obj: Any) -> bytes:
    """Compact JSON bytes (floats keep their exact repr)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def loads_object(raw: bytes | None, what: str, limits: bounded.Limits = bounded.QUERY) -> dict[str, Any]:
    """Parse a JSON object within `limits` or raise WireProtocolError naming `what`."""
    return bounded.loads_object(raw, what, limits, WireProtocolError)


def _int(d: dict[str, Any], name: str, what: str) -> int:
    v = d.get(name)
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**62:
        raise WireProtocolError(f"{what}.{name}: expected a non-negative integer, got {str(v)[:40]!r}")
    return v


@dataclass(frozen=True, slots=True)
class StateTag:
    """The attachment of a state: its cycle number, the bridge run, and (leased) a MAC."""

    seq: int
    epoch: str
    auth: AuthTag | None = None

    def encode(self) -> bytes:
        if self.auth is None:
            return b'{"seq":%d,"epoch":"%s"}' % (self.seq, self.epoch.encode())
        a = self.auth
        return b'{"seq":%d,"epoch":"%s","lease":"%s","n":%d,"mac":"%s"}' % (
            self.seq, self.epoch.encode(), a.lease.encode(), a.n, a.mac.encode())

    @classmethod
    def decode(cls, raw: bytes | None) -> "StateTag":
        d = loads_object(raw, "state attachment", bounded.COMMAND)
        epoch = d.get("epoch")
        if not isinstance(epoch, str) or len(epoch) > 64:
            raise WireProtocolError("state attachment.epoch: expected a string")
        seq = _int(d, "seq", "state attachment")
        auth = None
        if "mac" in d:
            try:
                auth = AuthTag.from_dict({**d, "seq": seq}, "state attachment")
            except MalformedTag as exc:
                raise WireProtocolError(str(exc)) from None
        return cls(seq, epoch, auth)


@dataclass(frozen=True, slots=True)
class LeaseRequest:
    """A query on `urtune/ID/lease` (the payload; renew/stop/release carry an AuthTag)."""

    op: str
    client: str = ""
    timeout: float | None = None
    purpose: str = ""  # acquire: one of LEASE_PURPOSES

    def encode(self) -> bytes:
        d: dict[str, Any] = {"op": self.op}
        if self.client:
            d["client"] = self.client
        if self.timeout is not None:
            d["timeout"] = self.timeout
        if self.purpose:
            d["purpose"] = self.purpose
        return dumps(d)

    @classmethod
    def decode(cls, raw: bytes | None) -> "LeaseRequest":
        d = loads_object(raw, "lease request")
        op = d.get("op")
        if op not in LEASE_OPS:
            raise WireProtocolError(f"lease request.op: expected one of {', '.join(LEASE_OPS)}, got {str(op)[:40]!r}")
        client = d.get("client", "")
        if not isinstance(client, str):
            raise WireProtocolError("lease request.client: expected a string")
        timeout = d.get("timeout")
        if timeout is not None:
            if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not math.isfinite(timeout) or timeout <= 0:
                raise WireProtocolError(f"lease request.timeout: expected a positive number of seconds, got {str(timeout)[:40]!r}")
            timeout = float(timeout)
        purpose = d.get("purpose", "")
        if purpose not in LEASE_PURPOSES:
            raise WireProtocolError(f"lease request.purpose: expected one of {', '.join(map(repr, LEASE_PURPOSES))}, "
                                    f"got {str(purpose)[:40]!r}")
        return cls(op, client[:200], timeout, purpose)


@dataclass(frozen=True, slots=True)
class TuneRequest:
    """A query on `urtune/ID/tune`: start a job, or ask about one (an AuthTag attached)."""

    op: str
    job: str = ""
    spec: dict[str, Any] | None = None
    offset: int = 0
    proof: str = ""  # owner proof of `job`
    proofs: dict[str, str] | None = None  # jobs: owner proofs of the jobs the asker holds keys for

    def encode(self) -> bytes:
        d: dict[str, Any] = {"op": self.op}
        if self.job:
            d["job"] = self.job
        if self.spec is not None:
            d["spec"] = self.spec
        if self.offset:
            d["offset"] = self.offset
        if self.proof:
            d["proof"] = self.proof
        if self.proofs:
            d["proofs"] = self.proofs
        return dumps(d)

    @classmethod
    def decode(cls, raw: bytes | None) -> "TuneRequest":
        d = loads_object(raw, "tune request")
        op = d.get("op")
        if op not in TUNE_OPS:
            raise WireProtocolError(f"tune request.op: expected one of {', '.join(TUNE_OPS)}, got {str(op)[:40]!r}")
        job = d.get("job", "")
        if op in ("result", "collect", "cancel", "log") and (not isinstance(job, str) or not _JOB_ID.match(job)):
            raise WireProtocolError(f"tune request.job: {op} needs a job id")
        spec = d.get("spec")
        if op == "start" and not isinstance(spec, dict):
            raise WireProtocolError("tune request.spec: start needs a TuneSpec object")
        offset = _int(d, "offset", "tune request") if "offset" in d else 0
        proof = d.get("proof", "")
        if not isinstance(proof, str) or (proof and not _PROOF.match(proof)):
            raise WireProtocolError("tune request.proof: expected 64 hex digits")
        proofs = d.get("proofs")
        if proofs is not None:
            if (not isinstance(proofs, dict) or len(proofs) > MAX_PROOFS
                    or not all(isinstance(k, str) and _JOB_ID.match(k) and isinstance(v, str) and _PROOF.match(v)
                               for k, v in proofs.items())):
                raise WireProtocolError(f"tune request.proofs: expected at most {MAX_PROOFS} job ids with 64-hex-digit proofs")
        return cls(op, job if isinstance(job, str) else "", spec if op == "start" else None, offset, proof, proofs)
