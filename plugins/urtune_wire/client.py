"""Client-side zenoh queries shared by the remote driver and the `robots` command.

Every query goes to *all* matching queryables and keeps *every* reply (no consolidation):
zenoh's default would ask one "best" queryable and, for replies on one key, deliver only
one — a participant with a queryable of its own on a robot's key could then answer in the
bridge's place. Here the caller sees each answer, and a signed request
(`signed_request`) takes only the one the bridge signed for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import anyio
import anyio.to_thread

from .auth import AuthError, Signer, Verifier
from .keys import bridge_from_token, key, robot_from_key

__all__ = ["query", "discover", "bridges_of", "signed_request", "SignedReplies", "get_options"]


def get_options() -> dict[str, Any]:
    """Keyword arguments of every zenoh get urtune makes: all queryables, every reply."""
    import zenoh

    return {"target": zenoh.QueryTarget.ALL, "consolidation": zenoh.ConsolidationMode.NONE}


async def query(session: Any, key_expr: str, payload: bytes | None = None, *, timeout: float = 2.0,
                attachment: bytes | None = None) -> list[tuple[str, bytes, bool]]:
    """Run a zenoh get in a worker thread: (key, payload, ok) for every reply."""

    def run() -> list[tuple[str, bytes, bool]]:
        out = []
        for reply in session.get(key_expr, payload=payload, attachment=attachment, timeout=timeout, **get_options()):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes(), True))
            else:
                out.append(("", reply.err.payload.to_bytes(), False))
        return out

    return await anyio.to_thread.run_sync(run)


async def discover(session: Any, pattern: str, *, timeout: float = 2.0) -> list[str]:
    """Robot IDs whose liveliness token matches `pattern` (e.g. `cell1/*`, `**`), sorted."""

    def run() -> list[str]:
        found = set()
        for reply in session.liveliness().get(key(pattern, "alive"), timeout=timeout):
            if reply.ok is not None:
                robot = robot_from_key(str(reply.ok.key_expr), "alive")
                if robot:
                    found.add(robot)
        return sorted(found)

    return await anyio.to_thread.run_sync(run)


def bridges_of_sync(session: Any, pattern: str, *, timeout: float = 2.0) -> dict[str, list[str]]:
    """For every robot matching `pattern`: the runs (epochs) of the bridges announcing it."""
    found: dict[str, set[str]] = {}
    for reply in session.liveliness().get(f"{key(pattern, 'bridge')}/*", timeout=timeout):
        if reply.ok is not None:
            parsed = bridge_from_token(str(reply.ok.key_expr))
            if parsed:
                found.setdefault(parsed[0], set()).add(parsed[1])
    return {robot: sorted(runs) for robot, runs in found.items()}


async def bridges_of(session: Any, pattern: str, *, timeout: float = 2.0) -> dict[str, list[str]]:
    """`bridges_of_sync` in a worker thread."""
    return await anyio.to_thread.run_sync(lambda: bridges_of_sync(session, pattern, timeout=timeout))


@dataclass
class SignedReplies:
    """What came back for one signed request: the reply the bridge signed for it (if any)
    and what was rejected."""

    ok: bool | None = None  # the authentic reply: success (True) or the bridge's error (False); None: none came
    payload: bytes = b""
    meta: bytes = b""
    rejected: int = 0  # replies not signed for this request (forged, for another request) or duplicates
    unsigned_errors: list[bytes] = field(default_factory=list)  # unauthenticated refusals (no lease, overload, ...)

    @property
    def authentic(self) -> bool:
        return self.ok is not None


def signed_request(session: Any, key_expr: str, channel: str, op: str, payload: bytes, signer: Signer,
                   verifier: Verifier, *, timeout: float) -> SignedReplies:
    """One request signed on `channel` (blocking: call from a thread): the reply the bridge
    signed for exactly this request, the rest counted as rejected. Returns as soon as the
    authentic reply is in (a queryable that never answers cannot hold the caller up), after
    taking what else had already arrived."""
    tag = signer.tag(channel, payload)
    out = SignedReplies()
    handler = session.get(key_expr, payload=payload, attachment=tag.encode(), timeout=timeout, **get_options())

    def take(reply: Any) -> None:
        if reply.ok is None:
            raw = reply.err.payload.to_bytes()
            if len(out.unsigned_errors) < 8:
                out.unsigned_errors.append(raw[:4096])
            return
        att = reply.ok.attachment
        body = reply.ok.payload.to_bytes()
        try:
            rtag = verifier.check_reply(channel, tag.n, op, att.to_bytes() if att is not None else None, body)
        except AuthError:
            out.rejected += 1
            return
        if out.ok is not None:  # a second signed reply to one request: a copy, never taken
            out.rejected += 1
            return
        out.ok, out.payload, out.meta = rtag.ok, body, rtag.meta

    for reply in handler:
        take(reply)
        if out.ok is not None:
            while True:  # what else had arrived already (a copy, a forger's answer): counted, not taken
                try:
                    more = handler.try_recv()
                except Exception:  # zenoh: the query is over ("channel is empty and closed")
                    break
                if more is None:
                    break
                take(more)
            break
    return out
